"""A central teacher flying an episode in the real world core, re-solved at every decision.

``teacher_episode`` drives a ``WorldCore`` exactly as the swarm does (same observations,
same decision times: start, every ``replan_s``, first sightings, losses), but instead of
the defenders' auction a central solver (the expert or the exact optimum) plans the
whole team from the world's snapshot at each decision (``WorldCore.snapshot``: the
alive defenders at their angles, the live intruders with their remaining times). It
returns the episode's success and, for every decision, each defender's ``Observation``
with the teacher's plan for it: the views a defender meets and the labels the teacher
gives them (the data set's rollout sampling), and the "expert re-deciding" baseline.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Callable

import numpy as np

from dpdp.protocol.errors import ConfigError
from dpdp.protocol.messages import Observation, RoundDone
from dpdp.worldsim.expert import expert_plans
from dpdp.worldsim.optimal import optimal_plans
from dpdp.worldsim.scenario import Scenario
from dpdp.worldsim.world_core import EpisodeConfig, KillRequest, ToDefender, WorldCore, WorldPhase

__all__ = ["TEACHERS", "Decided", "teacher_plans", "teacher_episode"]

TEACHERS: dict[str, Callable[[Scenario], list[list[int]]]] = {"expert": expert_plans, "optimal": optimal_plans}


@dataclass(frozen=True)
class Decided:
    """One defender at one decision: what it observed and the intruder ids the teacher gave it."""

    observation: Observation
    plan: tuple[int, ...]


#: The last few solved snapshots: a data set rolls every scenario out once per observation
#: mode, and the teacher (a pure function of the snapshot) plans a decision the same in each.
_SOLVED: OrderedDict[tuple, list[list[int]]] = OrderedDict()
_SOLVED_MAX = 8


def _array_key(a: np.ndarray | None) -> tuple | None:
    return None if a is None else (a.dtype.str, a.shape, a.tobytes())


def _solve(teacher: str, state: Scenario) -> list[list[int]]:
    """``TEACHERS[teacher](state)``, remembered for the last ``_SOLVED_MAX`` snapshots (read only)."""
    key = (
        teacher,
        state.n_segments,
        float(state.defender_speed),
        *(_array_key(a) for a in (state.defenders, state.intruder_segments, state.arrival_times, state.start_angles)),
    )
    plans = _SOLVED.get(key)
    if plans is None:
        plans = _SOLVED[key] = TEACHERS[teacher](state)
        if len(_SOLVED) > _SOLVED_MAX:
            _SOLVED.popitem(last=False)
    return plans


def teacher_plans(world: WorldCore, teacher: str) -> dict[int, tuple[int, ...]]:
    """The teacher's plans (intruder ids) for every alive defender, solved from ``world.snapshot()``."""
    state, alive, live = world.snapshot()
    plans = _solve(teacher, state)
    return {i: tuple(int(live[j]) for j in plans[row]) for row, i in enumerate(alive)}


def teacher_episode(
    scenario: Scenario, config: EpisodeConfig, teacher: str = "expert", samples_only: bool = False
) -> tuple[float | None, list[Decided]]:
    """Fly ``scenario`` under ``config`` with the teacher deciding centrally (module doc).

    ``samples_only``: the caller wants only the decisions, so the episode stops as soon as
    no further decision can come (a config that re-decides neither over time nor on
    sight decides once, at t = 0: the paper's data set, and stops once the teacher has
    planned it); the success is then None.
    """
    if config.kills or config.timing_mode != "lockstep":
        raise ConfigError("a teacher rollout runs lock-step, without crash faults")
    world = WorldCore(scenario, config)
    decided: list[Decided] = []
    pending = world.start()
    decides_once = samples_only and not config.replan_s and not config.replan_on_sight
    while not world.ended:
        if decides_once and decided:
            return None, decided
        observations = {o.defender: o.msg for o in pending if isinstance(o, ToDefender)}
        if world.phase is WorldPhase.AUCTION:
            plans = teacher_plans(world, teacher)
            decided += [Decided(observations[i], plans[i]) for i in world.alive]
            if decides_once:
                return None, decided  # the only decision is taken: nothing to fly
            d = world.decision
            r = 0
            while world.phase is WorldPhase.AUCTION:  # quiet rounds naming the teacher's plans end it
                for i in world.alive:
                    world.handle(
                        RoundDone(sender=i, episode=config.episode, tick=d.tick, round=r, changed=False, path=plans[i])
                    )
                r += 1
        pending = world.step()
        assert not any(isinstance(o, KillRequest) for o in pending)
    return world.success, decided
