"""Success of every policy on a common set of evaluation scenarios.

Policies:

- centralised, planned on the whole world at t = 0 and flown by the world
  (``worldsim.episode.execute_plans``): ``expert`` (the paper's), ``optimal`` (exact),
  ``naive`` and ``adaptive`` partitioning;
- ``dsl``: the decentralised pipeline, each defender with the MLC-SEFRON of one
  observation mode, the neighbour effect ``alpha`` and CBBA, run by the in-process
  driver (``experiments.inprocess``) exactly as the swarm runs it.

Evaluation scenarios are ``worldsim.scenario.episode_scenario(world, seed, k)`` with the
evaluation seed (default 1, apart from the data set's seed 0), for a team of
``n_defenders``; every policy sees the same scenarios. Work is spread over worker
processes (spawned) in fixed chunks, so results do not depend on the worker count.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from agents.defender_core import DefenderSettings
from agents.encoding import OBSERVATION_ZONES, zone_labels
from protocol.channel import ChannelParams
from protocol.seeds import Stream, stream
from worldsim.episode import execute_plans
from worldsim.expert import expert_plans
from worldsim.optimal import optimal_plans
from worldsim.params import WorldParams
from worldsim.partitioning import adaptive_plans, naive_plans
from worldsim.scenario import Scenario, episode_scenario, load_scenario
from worldsim.world_core import EpisodeConfig

from .artifacts import load_model_for
from .inprocess import run_episode

__all__ = ["CENTRAL", "PolicySpec", "success_of", "solve_file"]

CENTRAL: dict[str, Callable[[Scenario], list[list[int]]]] = {
    "expert": expert_plans,
    "optimal": optimal_plans,
    "naive": naive_plans,
    "adaptive": adaptive_plans,
}


@dataclass(frozen=True)
class PolicySpec:
    """What to evaluate.

    Attributes:
        name: a CENTRAL policy or "dsl".
        observation: "partial" or "full" (dsl only).
        model_path: MLC-SEFRON file (dsl only).
        alpha: neighbour-effect weight (dsl only).
        score: CBBA score, "paper" or "dmg" (dsl only).
        loss: probability that a defender-to-defender message is lost (dsl only).
        round_s: simulated seconds per CBBA round, i.e. message latency (dsl only).
        kills: defenders killed at ``kill_time`` s, drawn per scenario from the FAULTS
            stream (dsl only).
        kill_time: when they die, s.
        labels: where a DSL defender's zone labels come from: "network" (its MLC-SEFRON),
            or, as ablations, "expert" (the expert's own labels for that defender at t = 0,
            a perfect classifier) or "seen" (every observed zone holding an intruder).
    """

    name: str
    observation: str = "partial"
    model_path: str = ""
    alpha: float = 0.0
    score: str = "paper"
    loss: float = 0.0
    round_s: float = 0.0
    kills: int = 0
    kill_time: float = 2.0
    labels: str = "network"

    def __post_init__(self) -> None:
        if self.name not in CENTRAL and self.name != "dsl":
            raise ValueError(f"unknown policy {self.name!r}; known: {sorted(CENTRAL) + ['dsl']}")
        if self.labels not in ("network", "expert", "seen"):
            raise ValueError(f"labels must be 'network', 'expert' or 'seen', got {self.labels!r}")


_MODELS: dict[str, object] = {}


class FixedLabels:
    """Ablation labeller: always answers the same zone labels (the expert's, at t = 0)."""

    def __init__(self, labels: np.ndarray) -> None:
        self.labels = np.asarray(labels, dtype=np.uint8)

    def predict(self, X: np.ndarray) -> np.ndarray:
        return np.repeat(self.labels[None, :], np.asarray(X).shape[0], axis=0)


class SeenLabels:
    """Ablation labeller: 1 for every observed zone whose intruder channel spikes."""

    def __init__(self, zones: int) -> None:
        self.zones = zones

    def predict(self, X: np.ndarray) -> np.ndarray:
        return (~np.isnan(np.asarray(X)[:, self.zones:])).astype(np.uint8)


def _labellers(spec: "PolicySpec", sc: Scenario, m: int):
    if spec.labels == "network":
        return _model(spec.model_path, spec.observation)
    if spec.labels == "seen":
        return SeenLabels(m)
    plans = expert_plans(sc)
    return [FixedLabels(zone_labels(int(sc.defenders[i]), m, sc.intruder_segments[np.asarray(plans[i], np.int64)],
                                    sc.n_segments)) for i in range(sc.n_defenders)]


def _model(path: str, mode: str):
    if path not in _MODELS:
        _MODELS[path] = load_model_for(mode, path)
    return _MODELS[path]


def _chunk(args) -> list[float]:
    spec, world, seed, start, stop = args
    out = []
    for k in range(start, stop):
        sc = episode_scenario(world, seed, k)
        if spec.name in CENTRAL:
            out.append(execute_plans(sc, CENTRAL[spec.name](sc)).success)
        else:
            m = OBSERVATION_ZONES[spec.observation]
            victims = stream(seed, Stream.FAULTS, k).choice(sc.n_defenders, min(spec.kills, sc.n_defenders),
                                                            replace=False)
            cfg = EpisodeConfig(seed=seed, episode=k, sensing_zones=m, alpha=spec.alpha,
                                channel=ChannelParams(loss=spec.loss), round_s=spec.round_s,
                                kills=tuple((int(i), spec.kill_time) for i in sorted(victims.tolist())))
            res = run_episode(sc, _labellers(spec, sc, m), cfg, DefenderSettings(zones=m, score=spec.score))
            out.append(res.success)
    return out


def success_of(spec: PolicySpec, n_scenarios: int, seed: int = 1, world: WorldParams = WorldParams(),
               n_defenders: int | None = None, workers: int = 1, chunk: int = 50) -> np.ndarray:
    """Per-scenario success % of ``spec`` on evaluation scenarios 0..n-1."""
    if n_defenders is not None:
        world = world.for_team(n_defenders)
    if spec.name == "dsl" and spec.labels == "network":
        spec = dataclasses.replace(spec, model_path=str(Path(spec.model_path).resolve()))
    jobs = [(spec, world, seed, s, min(s + chunk, n_scenarios)) for s in range(0, n_scenarios, chunk)]
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            parts = list(pool.map(_chunk, jobs))
    else:
        parts = [_chunk(j) for j in jobs]
    return np.array([v for p in parts for v in p], dtype=np.float64)


def solve_file(path: str, policy: str, one_intruder_per_segment: bool = True) -> dict:
    """A centralised policy ("expert" or "optimal") on a scenario file: its scenario, plans,
    captured intruders and success %."""
    scenario = load_scenario(path, one_intruder_per_segment=one_intruder_per_segment)
    plans = CENTRAL[policy](scenario)
    outcome = execute_plans(scenario, plans)
    return {"policy": policy, "scenario": scenario, "plans": plans,
            "captured": [int(j) for j in outcome.captured.nonzero()[0]], "success": outcome.success}
