"""Success of every policy on a common set of evaluation scenarios.

Policies (``PolicySpec.name``):

- centralised, planned on the whole world at t = 0 and flown by the world
  (``worldsim.episode.execute_plans``): ``expert`` (the paper's), ``optimal`` (exact),
  ``naive`` and ``adaptive`` partitioning;
- ``expert-replan`` / ``optimal-replan``: the same solvers re-solved centrally at every
  decision of the world (``experiments.rollout.teacher_episode``; the teachers of the
  data set's rollout sampling);
- ``dsl``: the decentralised pipeline, each defender with the MLC-SEFRON of one
  observation mode, its decision pipeline and CBBA, run by the in-process driver
  (``experiments.inprocess``) exactly as the swarm runs it. As ablations its zone labels
  can come from the expert instead of the network (re-solved from the world's state at
  every decision: a perfect classifier) or be 1 for every observed intruder; a user's
  plug-in labeller (``experiments.plugins``) can take the network's place; and as a
  baseline from the local expert (``agents.local_expert``: the expert solved on the
  defender's own view, no learning, no world).

Evaluation scenarios are ``worldsim.scenario.episode_scenario(world, seed, k)`` with the
evaluation seed (default 1, apart from the data set's seed 0), for a team of
``n_defenders``; every policy sees the same scenarios. Work goes to an executor
(``experiments.executor``: this process, a local pool or a Dask cluster) in fixed chunks
whose results are put back in submission order, so results do not depend on the executor.
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import Executor
from pathlib import Path
from typing import Annotated, Callable, Literal, Sequence

import numpy as np
from msgspec import Meta

from dpdp.agents.defender_core import DEFAULT_BONUS, DEFAULT_PRIOR, DEFAULT_URGENCY, DecisionSettings, DefenderSettings
from dpdp.agents.encoding import EncodingParams, zone_labels
from dpdp.agents.local_expert import LocalExpert
from dpdp.protocol.channel import ChannelParams
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.fields import FLOAT_MAX, Finite, Params
from dpdp.protocol.geometry import OBSERVATION_ZONES
from dpdp.protocol.seeds import Stream, stream
from dpdp.worldsim.episode import execute_plans
from dpdp.worldsim.expert import expert_plans
from dpdp.worldsim.optimal import optimal_plans
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.partitioning import adaptive_plans, naive_plans
from dpdp.worldsim.scenario import Scenario, episode_scenario, load_scenario
from dpdp.worldsim.world_core import DEFAULT_REPLAN_ON_SIGHT, DEFAULT_REPLAN_S, DEFAULT_TICK_S, EpisodeConfig, WorldCore

from . import plugins
from .artifacts import encoding_of, load_model_for, resolve_model_path
from .executor import InProcess, make_executor, map_ordered
from .inprocess import run_episode
from .progress import Progress
from .rollout import teacher_episode, teacher_plans
from .run_config import RunConfig, TeamConfig

__all__ = [
    "CENTRAL",
    "REPLANNING",
    "PolicySpec",
    "success_of",
    "successes_of",
    "solve_file",
    "SeenLabels",
    "ExpertLabels",
    "forget_model",
]

CENTRAL: dict[str, Callable[[Scenario], list[list[int]]]] = {
    "expert": expert_plans,
    "optimal": optimal_plans,
    "naive": naive_plans,
    "adaptive": adaptive_plans,
}
REPLANNING = {"expert-replan": "expert", "optimal-replan": "optimal"}


class PolicySpec(Params, frozen=True):
    """What to evaluate.

    Attributes:
        name: a CENTRAL or REPLANNING policy, or "dsl".
        observation: "partial" or "full" (dsl, and the replanning policies' decision times).
        model_path: MLC-SEFRON file (dsl with network labels).
        labeller: a plug-in spec (``experiments.plugins``) in place of the MLC-SEFRON (dsl
            with network labels; "" for none). Each worker loads it itself.
        alpha: neighbour-effect weight (dsl; None: the pipeline's default).
        pipeline: "priority", "paper" or "hybrid" (dsl; ``agents.defender_core``).
        labels: where a DSL defender's zone labels come from: "network" (its MLC-SEFRON),
            "local-expert" (the expert solved on its own view), or, as ablations, "expert" (the expert re-solved from the world's state at each
            decision, a perfect classifier) or "seen" (every observed zone holding an intruder).
        confidence: priority pipeline: "soft" (calibrated probabilities) or "hard" (0/1).
        bonus, urgency: priority pipeline score (rad, rad/s).
        prior: hybrid pipeline: rad of score for a task of the local plan.
        replan_s, replan_on_sight: decisions over time (dsl and replanning policies;
            0 / False: one decision at t = 0, plus re-auctions after losses).
        loss: probability that a defender-to-defender message is lost (dsl).
        round_s: simulated seconds per CBBA round, i.e. message latency (dsl).
        kills: defenders killed at ``kill_time`` s, drawn per scenario from the FAULTS stream (dsl).
        kill_time: when they die, s.
        partition: defenders 0..partition-1 cut off from the others (dsl; 0: no partition),
            from ``partition_from_s`` to ``partition_to_s`` s (None: the end), on tick boundaries.
    """

    name: str
    observation: Literal["partial", "full"] = "partial"
    model_path: str = ""
    labeller: str = ""
    alpha: Finite | None = None
    pipeline: Literal["priority", "paper", "hybrid"] = "priority"
    labels: Literal["network", "expert", "seen", "local-expert"] = "network"
    confidence: Literal["soft", "hard"] = "soft"
    bonus: Finite = DEFAULT_BONUS
    urgency: Finite = DEFAULT_URGENCY
    replan_s: Finite = DEFAULT_REPLAN_S
    replan_on_sight: bool = DEFAULT_REPLAN_ON_SIGHT
    loss: Finite = 0.0
    round_s: Finite = 0.0
    kills: Annotated[int, Meta(ge=0, le=1_000_000)] = 0
    kill_time: Annotated[float, Meta(ge=0.0, le=FLOAT_MAX)] = 2.0
    prior: Finite = DEFAULT_PRIOR
    partition: Annotated[int, Meta(ge=0, le=1_000_000)] = 0
    partition_from_s: Annotated[float, Meta(ge=0.0, lt=1e6)] = 0.0
    partition_to_s: Annotated[float, Meta(ge=0.0, lt=1e6)] | None = None

    def __post_init__(self) -> None:
        known = sorted(CENTRAL) + sorted(REPLANNING) + ["dsl"]
        if self.name not in known:
            raise ConfigError(f"unknown policy {self.name!r}; known: {known}")
        self.decision  # noqa: B018 - validates the decision fields now, not in a worker
        self.episode_config(0, 0, 1)  # likewise the world's fields

    @property
    def decision(self) -> DecisionSettings:
        return DecisionSettings(self.pipeline, self.confidence, self.bonus, self.urgency, self.alpha, self.prior)

    @property
    def zones(self) -> int:
        return OBSERVATION_ZONES[self.observation]

    def episode_config(self, seed: int, k: int, n_defenders: int) -> EpisodeConfig:
        victims = stream(seed, Stream.FAULTS, k).choice(n_defenders, min(self.kills, n_defenders), replace=False)
        tick_s = DEFAULT_TICK_S
        cut = (
            {}
            if not self.partition
            else {
                "partition": tuple(range(min(self.partition, n_defenders))),
                "partition_from_tick": int(round(self.partition_from_s / tick_s)),
                "partition_to_tick": None if self.partition_to_s is None else int(round(self.partition_to_s / tick_s)),
            }
        )
        return EpisodeConfig(
            seed=seed,
            episode=k,
            sensing_zones=self.zones,
            tick_s=tick_s,
            channel=ChannelParams(loss=self.loss, **cut),
            round_s=self.round_s,
            replan_s=self.replan_s,
            replan_on_sight=self.replan_on_sight,
            kills=tuple((int(i), self.kill_time) for i in sorted(victims.tolist())),
        )

    def defender_settings(self, encoding: EncodingParams = EncodingParams()) -> DefenderSettings:
        return DefenderSettings(zones=self.zones, decision=self.decision, encoding=encoding)

    def run_config(
        self,
        world: WorldParams,
        seed: int,
        episodes: int,
        run_id: str,
        timing: Literal["lockstep", "realtime"] = "lockstep",
        latency_ms: float = 0.0,
    ) -> RunConfig:
        """The swarm run (``experiments.swarm.launch``) of this DSL cell on evaluation
        scenarios 0..episodes-1 of ``seed``: the same team, decision rules and channel as
        ``episode_config``, plus, for ``timing="realtime"``, a fixed real-time delay of
        ``latency_ms`` ms on every peer message. Lock-step, its episodes equal this spec's
        in-process ones. ConfigError for what a swarm run cannot express: a policy other
        than the DSL, labels other than the network's or the local expert's (the ablation
        oracles read the world), and crash faults (the study draws new victims in every
        episode; a run kills in episode 0 only)."""
        if self.name != "dsl":
            raise ConfigError(f"policy {self.name!r}: only the DSL runs as a swarm")
        if self.labels not in ("network", "local-expert"):
            raise ConfigError(
                f"labels {self.labels!r}: a swarm's defenders label with the network or the local expert only"
            )
        if self.kills:
            raise ConfigError(
                "kills: the study kills new victims in every episode; a swarm run kills in episode 0 only"
            )
        if latency_ms < 0 or (latency_ms > 0 and timing != "realtime"):
            raise ConfigError(f"latency_ms: a real-time delay >= 0 ms, for timing 'realtime' only, got {latency_ms}")
        channel = self.episode_config(seed, 0, world.n_defenders).channel
        if latency_ms > 0:
            channel = dataclasses.replace(
                channel, latency_kind="fixed", latency_ms=float(latency_ms), latency_ms_max=float(latency_ms)
            )
        template = EpisodeConfig()
        return RunConfig(
            run_id=run_id,
            seed=seed,
            episodes=episodes,
            world=world,
            team=TeamConfig(
                observation=self.observation,
                model=self.model_path,
                labeller=self.labeller,
                decision=self.decision,
                labels=self.labels,
            ),
            timing=timing,
            tick_s=DEFAULT_TICK_S,
            max_cbba_rounds=template.max_cbba_rounds,
            replan_s=self.replan_s,
            replan_on_sight=self.replan_on_sight,
            round_s=self.round_s,
            channel=channel,
        )


class SeenLabels:
    """Ablation labeller: 1 for every observed zone whose intruder channel spikes."""

    def __init__(self, zones: int) -> None:
        self.zones = zones

    def predict(self, X: np.ndarray) -> np.ndarray:
        return (~np.isnan(np.asarray(X)[:, self.zones :])).astype(np.uint8)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return self.predict(X).astype(np.float64)


class _ExpertOracle:
    """The expert re-solved from a world's state, once per decision (tick)."""

    def __init__(self, world: WorldCore) -> None:
        self.world = world
        self._plans: tuple[int, dict] | None = None

    def plans(self) -> dict[int, tuple[int, ...]]:
        if self._plans is None or self._plans[0] != self.world.tick:
            self._plans = (self.world.tick, teacher_plans(self.world, "expert"))
        return self._plans[1]


class ExpertLabels:
    """Ablation labeller of one defender: the expert's plan for it, re-solved from the
    world's state at each decision (a perfect classifier of the expert's labels), mapped
    onto its zones. It reads the world, which no real defender can: in-process only."""

    def __init__(self, oracle: _ExpertOracle, defender: int, zones: int) -> None:
        self.oracle, self.defender, self.zones = oracle, defender, zones

    @classmethod
    def team(cls, world: WorldCore, zones: int) -> list["ExpertLabels"]:
        """One labeller per defender of ``world``, sharing one expert solve per decision."""
        oracle = _ExpertOracle(world)
        return [cls(oracle, i, zones) for i in range(world.scenario.n_defenders)]

    def predict(self, X: np.ndarray) -> np.ndarray:
        w = self.oracle.world
        plan = self.oracle.plans()[self.defender]
        segs = w.scenario.intruder_segments[np.asarray(plan, dtype=np.int64)]
        own = w.segment(self.defender, w.time)
        return np.repeat(zone_labels(own, self.zones, segs, w.scenario.n_segments)[None, :], np.asarray(X).shape[0], 0)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return self.predict(X).astype(np.float64)


_MODELS: dict[str, object] = {}


def _model(path: str, mode: str, calibrated: bool):
    if path not in _MODELS:
        _MODELS[path] = load_model_for(mode, path, calibrated)
    return _MODELS[path]


def forget_model(path: str | Path) -> None:
    """Drop a cached model (a temporary file that will not be evaluated again)."""
    _MODELS.pop(str(Path(path).resolve()), None)


def _labellers(spec: PolicySpec, scenario: Scenario):
    if spec.labels == "local-expert":
        return LocalExpert(scenario.n_segments, spec.zones, scenario.defender_speed)
    if spec.labels == "network" and spec.labeller:
        return plugins.labeller(spec.labeller, spec.observation)
    if spec.labels == "network":
        return _model(spec.model_path, spec.observation, spec.decision.needs_calibration)
    if spec.labels == "seen":
        return SeenLabels(spec.zones)
    return lambda world: ExpertLabels.team(world, spec.zones)


def _one(spec: PolicySpec, world: WorldParams, seed: int, k: int) -> float:
    sc = episode_scenario(world, seed, k)
    if spec.name in CENTRAL:
        return execute_plans(sc, CENTRAL[spec.name](sc)).success
    cfg = spec.episode_config(seed, k, sc.n_defenders)
    if spec.name in REPLANNING:
        return teacher_episode(sc, dataclasses.replace(cfg, kills=(), channel=ChannelParams()), REPLANNING[spec.name])[
            0
        ]
    labellers = _labellers(spec, sc)
    encoding = encoding_of(labellers) if spec.labels == "network" and not spec.labeller else EncodingParams()
    return run_episode(sc, labellers, cfg, spec.defender_settings(encoding)).success


def _chunk(args) -> list[float]:
    spec, world, seed, start, stop = args
    return [_one(spec, world, seed, k) for k in range(start, stop)]


def _resolved(spec: PolicySpec) -> PolicySpec:
    if spec.name == "dsl" and spec.labels == "network" and spec.labeller:
        return dataclasses.replace(spec, labeller=plugins.parse(spec.labeller).spec)
    if spec.name == "dsl" and spec.labels == "network":
        return dataclasses.replace(
            spec, model_path=str(resolve_model_path(spec.observation, spec.model_path).resolve())
        )
    return spec


def successes_of(
    cells: Sequence[tuple[PolicySpec, WorldParams, int]],
    n_scenarios: int,
    executor: Executor | None = None,
    progress: Progress | None = None,
    chunk: int = 50,
) -> list[np.ndarray]:
    """Per-scenario success % of every cell (policy, world, seed) on evaluation scenarios
    0..n-1: all cells' chunks go to ``executor`` at once (``experiments.executor``; None:
    this process), and come back in submission order."""
    jobs = [
        (_resolved(spec), world, seed, s, min(s + chunk, n_scenarios))
        for spec, world, seed in cells
        for s in range(0, n_scenarios, chunk)
    ]
    parts = map_ordered(executor or InProcess(), _chunk, jobs, progress, sizes=[j[4] - j[3] for j in jobs])
    per_cell = -(-n_scenarios // chunk)
    return [
        np.array([v for p in parts[i * per_cell : (i + 1) * per_cell] for v in p], dtype=np.float64)
        for i in range(len(cells))
    ]


def success_of(
    spec: PolicySpec,
    n_scenarios: int,
    seed: int = 1,
    world: WorldParams = WorldParams(),
    n_defenders: int | None = None,
    workers: int = 1,
    chunk: int = 50,
    executor: Executor | None = None,
) -> np.ndarray:
    """Per-scenario success % of ``spec`` on evaluation scenarios 0..n-1 (on ``executor``,
    or on a pool of ``workers`` processes opened for this call)."""
    if n_defenders is not None:
        world = world.for_team(n_defenders)
    if executor is not None:
        return successes_of([(spec, world, seed)], n_scenarios, executor, chunk=chunk)[0]
    with make_executor(workers if -(-n_scenarios // chunk) > 1 else 1) as ex:
        return successes_of([(spec, world, seed)], n_scenarios, ex, chunk=chunk)[0]


def solve_file(path: str, policy: str, one_intruder_per_segment: bool = True) -> dict:
    """A centralised policy ("expert" or "optimal") on a scenario file: its scenario, plans,
    captured intruders and success %."""
    scenario = load_scenario(path, one_intruder_per_segment=one_intruder_per_segment)
    plans = CENTRAL[policy](scenario)
    outcome = execute_plans(scenario, plans)
    return {
        "policy": policy,
        "scenario": scenario,
        "plans": plans,
        "captured": [int(j) for j in outcome.captured.nonzero()[0]],
        "success": outcome.success,
    }
