"""Travel legs between tasks: distances and time feasibility (shared by every solver).

For defender i at segment S_i (or at its start angle, ``Scenario.start_angles``) and
intruder j (segment s_j, arrival t_j), the first leg is feasible when arc(S_i, s_j) / v_D <= t_j; for intruders k then j the next leg is
feasible when k strictly precedes j in the time order (t_k, k) < (t_j, j) — ties broken
by index so two intruders can never form a cycle — and arc(s_k, s_j) / v_D <= t_j - t_k
(paper, eqs. c^f_ij and c^s_kj), as ``protocol.geometry.leg_feasible`` decides.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dpdp.protocol.geometry import arc_between, leg_feasible
from dpdp.protocol.stmta import Legs, legs, time_order

from .scenario import Scenario

__all__ = ["Legs", "legs_of", "plan_feasible", "plan_travel", "time_order"]


def legs_of(scenario: Scenario, intruders: np.ndarray | None = None) -> Legs:
    """Leg tables for the given intruder indices (all intruders by default; ``protocol.stmta.legs``)."""
    idx = np.arange(scenario.n_intruders) if intruders is None else np.asarray(intruders, dtype=np.int64)
    return legs(
        scenario.start_angle_of,
        scenario.intruder_segments[idx],
        scenario.arrival_times[idx],
        scenario.n_segments,
        scenario.defender_speed,
    )


def _ordered(scenario: Scenario, plan: Sequence[int]) -> list[int]:
    return sorted((int(j) for j in plan), key=lambda j: (scenario.arrival_times[j], j))


def plan_feasible(scenario: Scenario, defender: int, plan: Sequence[int]) -> bool:
    """Can ``defender`` capture every intruder of ``plan`` (visited in time order)?"""
    n, v = scenario.n_segments, scenario.defender_speed
    seg, t = None, 0.0
    for j in _ordered(scenario, plan):
        d = (
            float(scenario.first_leg_distances([scenario.intruder_segments[j]])[defender, 0])
            if seg is None
            else float(arc_between(seg, scenario.intruder_segments[j], n))
        )
        if not leg_feasible(d, v, scenario.arrival_times[j] - t):
            return False
        seg, t = int(scenario.intruder_segments[j]), float(scenario.arrival_times[j])
    return True


def plan_travel(scenario: Scenario, defender: int, plan: Sequence[int]) -> float:
    """Arc length flown by ``defender`` visiting ``plan`` in time order, radians."""
    n = scenario.n_segments
    seg, total = None, 0.0
    for j in _ordered(scenario, plan):
        total += (
            float(scenario.first_leg_distances([scenario.intruder_segments[j]])[defender, 0])
            if seg is None
            else float(arc_between(seg, scenario.intruder_segments[j], n))
        )
        seg = int(scenario.intruder_segments[j])
    return total
