"""Turning plans into captures: the world decides what a plan achieves.

``execute_plans`` flies every defender's chain from t = 0 with the controller of
``worldsim.motion`` and applies the capture rule at every intruder's arrival time.
Success percentage (paper, eq. S_p) = captured / total * 100; a scenario without
intruders counts as 100 %.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .motion import Trajectory, captors, fly_chain
from .scenario import Scenario

__all__ = ["Outcome", "execute_plans", "success_percent", "validate_plans"]


def success_percent(captured: int, total: int) -> float:
    """Paper's S_p = captured / total * 100 (100 when there is no intruder)."""
    return 100.0 if total == 0 else 100.0 * captured / total


@dataclass(frozen=True, eq=False)
class Outcome:
    """What happened in one scenario.

    Attributes:
        captured: (M,) bool, intruder j captured.
        captor: (M,) int, the capturing defender (lowest index among those present), -1 if none.
        trajectories: one Trajectory per defender.
    """

    captured: np.ndarray
    captor: np.ndarray
    trajectories: tuple[Trajectory, ...]

    @property
    def n_captured(self) -> int:
        return int(self.captured.sum())

    @property
    def success(self) -> float:
        return success_percent(self.n_captured, int(self.captured.shape[0]))


def validate_plans(scenario: Scenario, plans: Sequence[Sequence[int]]) -> None:
    """Plans must be one list per defender of valid, distinct intruder indices."""
    if len(plans) != scenario.n_defenders:
        raise ValueError(f"expected {scenario.n_defenders} plans (one per defender), got {len(plans)}")
    seen = {}
    for i, plan in enumerate(plans):
        for j in plan:
            if not 0 <= int(j) < scenario.n_intruders:
                raise ValueError(f"plan of defender {i}: intruder index {j} out of range")
            if int(j) in seen:
                raise ValueError(f"intruder {j} is in the plans of defenders {seen[int(j)]} and {i}")
            seen[int(j)] = i


def execute_plans(scenario: Scenario, plans: Sequence[Sequence[int]]) -> Outcome:
    """Fly each defender's chain (visited in arrival-time order) and apply the capture rule."""
    validate_plans(scenario, plans)
    n = scenario.n_segments
    trajs = []
    for i, plan in enumerate(plans):
        idx = np.asarray(sorted(plan, key=lambda j: (scenario.arrival_times[j], j)), dtype=np.int64)
        trajs.append(
            fly_chain(
                float(scenario.start_angle_of[i]),
                0.0,
                scenario.intruder_segments[idx],
                scenario.arrival_times[idx],
                scenario.defender_speed,
                n,
            )
        )
    m = scenario.n_intruders
    if m == 0:
        return Outcome(np.zeros(0, bool), np.zeros(0, np.int64), tuple(trajs))
    angles = np.stack([tr.angle_at(scenario.arrival_times) for tr in trajs])  # (N, M)
    captor = captors(angles, scenario.intruder_segments, n)
    return Outcome(captor >= 0, captor, tuple(trajs))
