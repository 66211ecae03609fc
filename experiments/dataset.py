"""The training data: one sample per defender per decision, from its own view.

Paper, "Expert policy-based data generation": 10,000 scenarios with a team of 5 give
50,000 samples, one per defender at t = 0; each sample is the 2m-input spike encoding of
one defender's observation (agents.encoding) with the m-zone labels of the teacher's
assignment for that defender (expert by default, the exact optimum as an option).

Labels of the defender's own view (``labels = "local-expert"``, beyond the paper): the
teacher still flies the rollouts, so the views are the same, but each sample's label is the
local expert's chain on that sample's own encoded X (``agents.local_expert``: the
paper's expert solved on what the defender sees). The teacher's labels depend on
defenders and intruders outside the view, which no classifier of X can learn; these
labels are a function of X, so a perfect classifier of them exists.

Decisions over time (beyond the paper): a defender that re-decides meets views the t = 0
data never shows (defenders mid-flight, fewer intruders, shorter times to arrival). So
samples are taken at the *decisions* of a teacher rollout (``experiments.rollout``): the
world runs with the DSL's decision rule (``replan_s``, ``replan_on_sight``), and at each
decision the teacher is re-solved from the world's state, its plans label every alive
defender's Observation, and the world flies them. ``replan_s = 0`` without
``replan_on_sight`` gives exactly the paper's t = 0 data. Observations are the world's
own (``worldsim.observation``) and encoded by ``encode_observation``, the road a
defender uses at run time.

The first ``n_train`` samples (scenario-major, then decision, then defender order) are
the training split, the rest the test split. Scenario k is ``episode_scenario(world,
seed, k)``, so the data set is a pure function of (config, seed): the same seed gives the
same bytes, whatever the number of worker processes.
"""

from __future__ import annotations

import dataclasses
import io
import json
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Callable, Literal

import msgspec
import numpy as np
from msgspec import Meta

from dpdp.agents.encoding import EncodingParams, encode_observation, zone_labels
from dpdp.agents.local_expert import LocalExpert
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.fields import Params, UInt64, from_doc
from dpdp.protocol.geometry import OBSERVATION_ZONES, check_observation
from dpdp.protocol.messages import Observation
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import Scenario, episode_scenario
from dpdp.worldsim.world_core import DEFAULT_REPLAN_ON_SIGHT, DEFAULT_REPLAN_S, EpisodeConfig

from .artifacts import default_dataset_path, load_toml
from .progress import Progress
from .provenance import code_version, config_digest
from .rollout import teacher_episode

__all__ = [
    "DatasetConfig",
    "Dataset",
    "sample_of",
    "scenario_samples",
    "generate_dataset",
    "generate_files",
    "load_dataset",
    "save_dataset",
]


class DatasetConfig(Params, frozen=True):
    """How a data set is made.

    Attributes:
        n_scenarios: scenarios solved by the teacher (paper: 10,000 at t = 0; default 3,000
            rollouts of about 40 decisions x defenders each).
        n_train: samples in the training split, taken first (paper: 10,000 of 50,000).
        teacher: "expert" (the paper's) or "optimal" (the exact optimum): who flies the
            rollouts and, with ``labels = "teacher"``, labels them.
        labels: "teacher" (the teacher's plan for the defender, the paper's) or
            "local-expert" (the local expert's chain on the sample's own X, module doc).
        seed: run seed; scenario k is ``episode_scenario(world, seed, k)``.
        replan_s: the rollout re-decides every this many simulated seconds (0: t = 0 only).
        replan_on_sight: the rollout also re-decides when a defender first sees an intruder.
        tick_s: the rollout's world tick, s.
        world: the scenario distribution.
        encoding: the spike encoding.
    """

    n_scenarios: Annotated[int, Meta(ge=1, le=10_000_000)] = 3_000
    n_train: Annotated[int, Meta(ge=0)] = 100_000
    teacher: Literal["expert", "optimal"] = "expert"
    labels: Literal["teacher", "local-expert"] = "teacher"
    seed: UInt64 = 0
    replan_s: Annotated[float, Meta(ge=0.0, lt=1e6)] = DEFAULT_REPLAN_S
    replan_on_sight: bool = DEFAULT_REPLAN_ON_SIGHT
    tick_s: Annotated[float, Meta(gt=0.0, le=1e3)] = 0.1
    world: WorldParams = msgspec.field(default_factory=WorldParams)
    encoding: EncodingParams = msgspec.field(default_factory=EncodingParams)

    def episode_config(self, mode: str, k: int) -> EpisodeConfig:
        """The world config of scenario k's rollout in observation ``mode``."""
        return EpisodeConfig(
            seed=self.seed,
            episode=k,
            sensing_zones=OBSERVATION_ZONES[mode],
            tick_s=self.tick_s,
            replan_s=self.replan_s,
            replan_on_sight=self.replan_on_sight,
        )

    @classmethod
    def from_dict(cls, data) -> "DatasetConfig":
        return from_doc(cls, data, "dataset")

    @classmethod
    def load(cls, path: str | Path | None, overrides: dict | None = None) -> "DatasetConfig":
        """The ``[dataset]`` table of a TOML file (None: defaults), with non-None ``overrides``
        (a dict value overrides keys of that nested table, e.g. ``{"world": {"n_segments": 72}}``)."""
        data = {}
        if path:
            doc = load_toml(path)
            unknown = sorted(set(doc) - {"dataset"})
            if unknown:
                raise ConfigError(f"{path}: unknown table(s) {unknown}; expected [dataset]")
            data = dict(doc.get("dataset", {}))
        for key, value in (overrides or {}).items():
            if isinstance(value, dict):  # a nested table (world, encoding): only its given keys change
                value = {**data.get(key, {}), **{k: v for k, v in value.items() if v is not None}} or None
            if value is not None:
                data[key] = value
        return cls.from_dict(data)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True, eq=False)
class Dataset:
    """Samples of one observation mode. X: (n, 2m) spike times in ms (NaN silent); Y: (n, m) 0/1."""

    X_train: np.ndarray
    Y_train: np.ndarray
    X_test: np.ndarray
    Y_test: np.ndarray
    meta: dict


def sample_of(
    obs: Observation, plan, intruder_segments: np.ndarray, n_segments: int, m: int, enc: EncodingParams
) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of one defender at one decision: its spikes (the run-time road) and the zone
    labels of the intruders ``plan`` gives it (segments outside its view cannot be labelled)."""
    x = encode_observation(
        n_segments,
        m,
        obs.own_segment,
        [s for _, s in obs.defenders],
        [s for _, s, _ in obs.intruders],
        [t for _, _, t in obs.intruders],
        enc,
    )
    y = zone_labels(obs.own_segment, m, intruder_segments[np.asarray(plan, dtype=np.int64)], n_segments)
    return x, y


def scenario_samples(
    config: DatasetConfig, mode: str, k: int, scenario: Scenario | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Every sample of scenario k's teacher rollout: (X (d, 2m), Y (d, m)), decision-major
    (``scenario``: scenario k, when the caller has it)."""
    sc = episode_scenario(config.world, config.seed, k) if scenario is None else scenario
    m = OBSERVATION_ZONES[mode]
    _, decided = teacher_episode(sc, config.episode_config(mode, k), config.teacher, samples_only=True)
    rows = [sample_of(d.observation, d.plan, sc.intruder_segments, sc.n_segments, m, config.encoding) for d in decided]
    X = np.stack([x for x, _ in rows]) if rows else np.zeros((0, 2 * m))
    Y = np.stack([y for _, y in rows]) if rows else np.zeros((0, m), np.uint8)
    if config.labels == "local-expert":
        Y = LocalExpert(sc.n_segments, m, sc.defender_speed, config.encoding).predict(X)
    return X, Y


def _chunk(args) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    config, modes, start, stop = args
    # scenario by scenario, every mode in turn: the teacher's plans of one scenario serve
    # each mode (experiments.rollout keeps the last few)
    parts = {mode: [] for mode in modes}
    for k in range(start, stop):
        sc = episode_scenario(config.world, config.seed, k)
        for mode in modes:
            parts[mode].append(scenario_samples(config, mode, k, sc))
    return {
        mode: (np.concatenate([x for x, _ in p]), np.concatenate([y for _, y in p]).astype(np.uint8))
        for mode, p in parts.items()
    }


def generate_dataset(
    config: DatasetConfig,
    modes=("partial", "full"),
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Dataset]:
    """Data sets for the given observation modes (one teacher rollout per scenario and mode)."""
    for mode in modes:
        if mode not in OBSERVATION_ZONES:
            raise ConfigError(f"observation mode must be one of {sorted(OBSERVATION_ZONES)}, got {mode!r}")
        check_observation(mode, config.world.n_segments)
    chunk = 250
    jobs = [(config, tuple(modes), s, min(s + chunk, config.n_scenarios)) for s in range(0, config.n_scenarios, chunk)]
    parts = []
    if workers > 1:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            for i, part in enumerate(pool.map(_chunk, jobs)):
                parts.append(part)
                if progress:
                    progress(jobs[i][3], config.n_scenarios)
    else:
        for job in jobs:
            parts.append(_chunk(job))
            if progress:
                progress(job[3], config.n_scenarios)
    result = {}
    for mode in modes:
        X = np.concatenate([p[mode][0] for p in parts])
        Y = np.concatenate([p[mode][1] for p in parts])
        if config.n_train > X.shape[0]:
            raise ConfigError(
                f"n_train={config.n_train} exceeds the {X.shape[0]} samples of {config.n_scenarios} "
                f"scenarios ({mode} observation)"
            )
        meta = {
            "format": "dpdp-dataset/2",
            "observation_mode": mode,
            "zones": OBSERVATION_ZONES[mode],
            "teacher": config.teacher,
            "labels": config.labels,
            "seed": config.seed,
            "config": config.to_dict(),
            "config_digest": config_digest(config.to_dict()),
            "code_version": code_version(),
            "split": {"train": config.n_train, "test": int(X.shape[0]) - config.n_train},
            "sample_order": "scenario-major, then decision, then defender; train = first n_train samples",
        }
        n = config.n_train
        result[mode] = Dataset(X[:n], Y[:n], X[n:], Y[n:], meta)
    return result


def save_dataset(ds: Dataset, path: str | Path) -> None:
    """One .npz: X_train, Y_train, X_test, Y_test and the metadata as JSON (byte-stable)."""
    buf = io.BytesIO()
    np.savez_compressed(
        buf,
        X_train=ds.X_train,
        Y_train=ds.Y_train,
        X_test=ds.X_test,
        Y_test=ds.Y_test,
        meta=np.frombuffer(json.dumps(ds.meta, sort_keys=True).encode(), dtype=np.uint8),
    )
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_bytes(buf.getvalue())


def load_dataset(path: str | Path) -> Dataset:
    """Read a data set written by save_dataset; a clear error for anything else."""
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = sorted({"X_train", "Y_train", "X_test", "Y_test", "meta"} - set(z.files))
            if missing:
                raise ConfigError(f"{path}: not a dpdp data set (missing {missing})")
            meta = json.loads(z["meta"].tobytes().decode())
            return Dataset(z["X_train"], z["Y_train"], z["X_test"], z["Y_test"], meta)
    except (OSError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{path}: cannot read data set: {exc}") from exc


def generate_files(
    config_path: str | None, overrides: dict, modes, out_dir: str | Path = "data", workers: int = 1
) -> list[str]:
    """Generate the data sets of ``modes`` and write ``<out_dir>/dataset_<mode>.npz``;
    returns one line per file written plus the timing."""
    import time

    config = DatasetConfig.load(config_path, overrides)
    t0 = time.perf_counter()
    with Progress(config.n_scenarios, "scenarios") as bar:
        sets = generate_dataset(config, modes, workers=workers, progress=lambda d, t: bar.update(d))
    lines = []
    for mode, ds in sets.items():
        path = default_dataset_path(mode, out_dir)
        save_dataset(ds, path)
        lines.append(
            f"{path}: {ds.X_train.shape[0]} train + {ds.X_test.shape[0]} test samples, "
            f"{ds.Y_train.shape[1]} zones, teacher {config.teacher}, labels {config.labels}, seed {config.seed}"
        )
    lines.append(f"generated {config.n_scenarios} scenarios in {time.perf_counter() - t0:.1f} s")
    return lines
