"""The exact optimum: most captures, then least total travel (beyond the paper).

Feasible legs form a DAG ordered by time, and defenders never return to a depot, so a
plan is a cover of captured intruders by at most N time-ordered paths, each rooted at
a distinct defender. It is solved exactly as one square assignment
(docs/design.md §6):

- rows: the N defenders, then an "out" copy of each of the M intruders;
- columns: an "in" copy of each intruder, then N route ends;
- defender i -> in j and out k -> in j cost the arc distance when the leg is feasible
  (forbidden otherwise); out j -> in j costs the penalty P (intruder j not captured);
  any row -> route end costs 0.

Each captured intruder is entered once and left once (to the next intruder or a route
end); an uncaptured one is matched to itself. With P larger than any total travel the
minimum cost maximises captures first and travel second. The assignment polytope is
integral, so linear_sum_assignment returns the exact optimum.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from .legs import legs_of
from .scenario import Scenario

__all__ = ["optimal_plans"]


def optimal_plans(scenario: Scenario) -> list[list[int]]:
    """Plans (intruder indices in visiting order) maximising captures, then minimising travel."""
    n_def, m = scenario.n_defenders, scenario.n_intruders
    if m == 0:
        return [[] for _ in range(n_def)]
    legs = legs_of(scenario)
    penalty = 2.0 * math.pi * (m + n_def) + 1.0  # above any total travel
    forbidden = penalty * (m + 1) * 4.0  # above the all-uncaptured solution
    size = n_def + m
    cost = np.full((size, size), forbidden)
    cost[:n_def, :m] = np.where(legs.first_ok, legs.first_dist, forbidden)
    cost[n_def:, :m] = np.where(legs.next_ok, legs.next_dist, forbidden)
    cost[n_def + np.arange(m), np.arange(m)] = penalty
    cost[:, m:] = 0.0
    rows, cols = linear_sum_assignment(cost)
    nxt = np.full(size, -1)
    nxt[rows] = cols
    plans = []
    for i in range(n_def):
        chain, c = [], int(nxt[i])
        while c < m:
            chain.append(c)
            c = int(nxt[n_def + c])
        plans.append(chain)
    return plans
