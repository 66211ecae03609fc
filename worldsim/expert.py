"""The paper's expert: STMTA as a linear sum assignment with sequential removal.

Paper, "Expert policy-based data generation", eqs. c^f_ij, c^s_kj and the assignment
problem (delta^f, delta^s); the solver itself is ``protocol.stmta.expert_chains`` (a
defender solves the same problem on its own view, ``agents.local_expert``). Defenders
start at ``Scenario.start_angle_of``.
"""

from __future__ import annotations

from dpdp.protocol.stmta import expert_chains

from .scenario import Scenario

__all__ = ["expert_plans"]


def expert_plans(scenario: Scenario) -> list[list[int]]:
    """Plans (intruder indices in visiting order) of every defender under the expert."""
    return expert_chains(
        scenario.start_angle_of,
        scenario.intruder_segments,
        scenario.arrival_times,
        scenario.n_segments,
        scenario.defender_speed,
    )
