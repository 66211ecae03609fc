"""The Python API: evaluate a policy or your own labeller, the paper's tables with your
labeller in the DSL columns, and a swarm run with it (docs/api.md).

- ``evaluate(policy, n, seed, observation)``: per-scenario success % of a policy on the
  evaluation scenarios 0..n-1 of ``seed`` (``worldsim.scenario.episode_scenario``), and its
  ``summary()``. ``policy`` is a centralised policy (``"expert"``, ``"optimal"``,
  ``"naive"``, ``"adaptive"``, ``"expert-replan"``, ``"optimal-replan"``), the DSL with the
  MLC-SEFRON (``"dsl"``) or its ablations (``"seen"``, ``"expert-labels"``), a plug-in
  labeller (a spec ``"module:factory"`` / ``"path/to/file.py:factory"``, or the factory
  function itself: ``experiments.plugins``) in the DSL, or a ``PolicySpec``.
- ``table1`` / ``ablation``: the paper's Table I and the label ablation
  (``experiments.studies``), with a plug-in labeller in place of the MLC-SEFRON, written
  under ``out_dir`` (if given) as the commands write them.
- ``swarm``: a run of world and defender processes over Zenoh (``experiments.swarm``), or
  the same lock-step run in this process, with a plug-in labeller.

Scenarios run on the executor seam of the studies (``experiments.executor``): ``workers``
local processes, a Dask cluster at ``dask``, or an ``executor`` you opened; the results do
not depend on which. Bad input is a ``ConfigError`` naming what is wrong, as on the
command line.
"""

from __future__ import annotations

import inspect
import time
from concurrent.futures import Executor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from dpdp.protocol.errors import ConfigError
from dpdp.worldsim.params import WorldParams

from . import plugins, studies
from .evaluation import CENTRAL, REPLANNING, PolicySpec
from .executor import make_executor
from .report import Table, all_captured, mean_3sigma, write_table
from .run_config import RunConfig

__all__ = ["Evaluation", "evaluate", "table1", "ablation", "swarm", "labeller_spec"]

Factory = Callable[[str], object]
#: The DSL's label ablations by the name ``evaluate`` takes.
ABLATIONS = {"seen": "seen", "expert-labels": "expert"}


@dataclass(frozen=True, eq=False)
class Evaluation:
    """What ``evaluate`` gives: ``success[k]`` is the success % of scenario k of ``seed``."""

    policy: str
    observation: str
    seed: int
    success: np.ndarray

    @property
    def all_captured(self) -> np.ndarray:
        """Per scenario: was every intruder captured (a success of 100 %)."""
        return self.success == 100.0

    def summary(self) -> dict:
        """Scenarios, mean success %, 3 sigma of the per-scenario success, all-captured %."""
        mean, three_sigma = mean_3sigma(self.success)
        return {
            "policy": self.policy,
            "observation": self.observation,
            "seed": self.seed,
            "scenarios": int(self.success.shape[0]),
            "mean_success": mean,
            "three_sigma": three_sigma,
            "all_captured": all_captured(self.success),
        }


def labeller_spec(labeller: str | Factory) -> str:
    """The plug-in spec of a labeller given as a spec or as its factory function: the
    function's module and name, or its source file when the module is a script (``__main__``)
    or a plug-in file; every worker process loads it from there."""
    if isinstance(labeller, str):
        return plugins.parse(labeller).spec
    if not callable(labeller):
        raise ConfigError(f"labeller: expected a plug-in spec or a factory function, got {type(labeller).__name__}")
    name, module = getattr(labeller, "__qualname__", ""), getattr(labeller, "__module__", None)
    if not name.isidentifier():
        raise ConfigError(f"labeller: {name or labeller!r} is not a module-level function; a worker could not find it")
    if module and module != "__main__" and not module.startswith(plugins.FILE_MODULE_PREFIX):
        return plugins.parse(f"{module}:{name}").spec
    try:
        source = inspect.getsourcefile(labeller)
    except TypeError:
        source = None
    if not source or not Path(source).is_file():
        raise ConfigError(f"labeller: {name} is defined in no file a worker could load; put it in a module or file")
    return plugins.parse(f"{source}:{name}").spec


@contextmanager
def _executor(executor: Executor | None, workers: int, dask: str | None) -> Iterator[Executor | None]:
    if executor is not None:
        yield executor
    else:
        with make_executor(workers, dask) as ex:
            yield ex


def _settings(
    episodes: int,
    seed: int,
    executor,
    world: WorldParams,
    models: dict | None,
    labeller,
    progress: bool | None,
    label: str,
) -> studies.StudySettings:
    spec = labeller if labeller is None or isinstance(labeller, str) else labeller_spec(labeller)  # as given
    return studies.StudySettings(episodes, seed, dict(models or {}), executor, world, progress, label, labeller=spec)


def evaluate(
    policy: str | Factory | PolicySpec,
    n: int,
    seed: int = 1,
    observation: str = "partial",
    *,
    workers: int = 1,
    dask: str | None = None,
    executor: Executor | None = None,
    world: WorldParams = WorldParams(),
    model: str | None = None,
    progress: bool | None = False,
    **knobs,
) -> Evaluation:
    """Per-scenario success of ``policy`` (module doc) on scenarios 0..n-1 of ``seed``.

    ``observation``: what a DSL defender observes (and when a re-deciding policy decides);
    ``model``: the MLC-SEFRON file of ``"dsl"`` (default: the shipped one of the mode);
    ``knobs``: ``PolicySpec`` fields of the DSL (``pipeline``, ``confidence``, ``alpha``,
    ``bonus``, ``urgency``, ``replan_s``, ``replan_on_sight``, ``loss``, ``round_s``,
    ``kills``, ``kill_time``)."""
    is_name = isinstance(policy, str) and ":" not in policy
    labeller = None if isinstance(policy, PolicySpec) or is_name else policy
    with _executor(executor, workers, dask) as ex:
        s = _settings(n, seed, ex, world, {observation: model}, labeller, progress, "evaluate")
        if isinstance(policy, PolicySpec):
            spec, name = policy, policy.name
        elif labeller is not None:
            spec, name = s.dsl(observation, **knobs), f"dsl with {s.labeller}"
        elif policy in CENTRAL or policy in REPLANNING:
            spec, name = PolicySpec(policy, observation, **knobs), policy
        elif policy == "dsl":
            spec, name = s.dsl(observation, **knobs), "dsl"
        elif policy in ABLATIONS:
            spec, name = s.dsl(observation, labels=ABLATIONS[policy], **knobs), policy
        else:
            known = sorted(CENTRAL) + sorted(REPLANNING) + ["dsl", *ABLATIONS]
            raise ConfigError(f"unknown policy {policy!r}; known: {known}, or a plug-in module:factory")
        return Evaluation(name, observation, seed, s.success(spec))


def _study(
    study,
    labeller,
    episodes: int,
    seed: int,
    workers: int,
    dask: str | None,
    executor: Executor | None,
    world: WorldParams,
    models: dict | None,
    progress: bool | None,
    out_dir: str | Path | None,
) -> Table:
    _settings(episodes, seed, None, world, models, labeller, progress, study.__name__)  # bad settings fail first
    with _executor(executor, workers, dask) as ex:
        s = _settings(episodes, seed, ex, world, models, labeller, progress, study.__name__)
        table = study(s)
    if out_dir is not None:
        write_table(table, out_dir, s.provenance())
    return table


def table1(
    labeller: str | Factory | None = None,
    episodes: int = 1000,
    seed: int = 1,
    *,
    workers: int = 1,
    dask: str | None = None,
    executor: Executor | None = None,
    world: WorldParams = WorldParams(),
    models: dict | None = None,
    progress: bool | None = False,
    out_dir: str | Path | None = None,
) -> Table:
    """The paper's Table I (``studies.table1``) with ``labeller`` in every DSL column (None:
    the MLC-SEFRON of ``models``, {"partial": path, "full": path}, default the shipped ones);
    with ``out_dir`` also written there (``report.write_table``)."""
    return _study(studies.table1, labeller, episodes, seed, workers, dask, executor, world, models, progress, out_dir)


def ablation(
    labeller: str | Factory | None = None,
    episodes: int = 300,
    seed: int = 1,
    *,
    workers: int = 1,
    dask: str | None = None,
    executor: Executor | None = None,
    world: WorldParams = WorldParams(),
    models: dict | None = None,
    progress: bool | None = False,
    out_dir: str | Path | None = None,
) -> Table:
    """The label ablation (``studies.ablation``) with ``labeller`` in the network's columns."""
    return _study(studies.ablation, labeller, episodes, seed, workers, dask, executor, world, models, progress, out_dir)


def swarm(
    labeller: str | Factory | None = None,
    defenders: int = 3,
    episodes: int = 1,
    seed: int = 0,
    observation: str = "partial",
    *,
    out: str | Path = "runs",
    in_process: bool = False,
    run_id: str | None = None,
    config: dict | None = None,
) -> dict:
    """A run of ``defenders`` defender processes and a world over Zenoh (``experiments.swarm.
    launch``), or with ``in_process`` the same lock-step run in this process
    (``experiments.inprocess.run_inprocess``), with ``labeller`` in every defender (None: the
    MLC-SEFRON). ``config``: further ``RunConfig`` keys (a nested dict, as in run.json).
    Returns the run's summary (per-episode ``success``, ``mean_success``, ``out``, ...)."""
    from .inprocess import run_inprocess
    from .swarm import launch

    doc = {**(config or {})}
    doc["run_id"] = run_id or doc.get("run_id") or f"api-{time.strftime('%Y%m%d-%H%M%S')}-{time.monotonic_ns() % 10**6}"
    doc.update(seed=seed, episodes=episodes)
    doc["world"] = {**doc.get("world", {}), "n_defenders": defenders}
    doc["team"] = {**doc.get("team", {}), "observation": observation}
    if labeller is not None:
        doc["team"]["labeller"] = labeller_spec(labeller)
    run = RunConfig.from_doc(doc)
    return run_inprocess(run, out) if in_process else launch(run, out)
