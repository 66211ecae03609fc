"""Partitioning baselines: naive and adaptive partitioning (paper, Table II).

Both cut the perimeter into N arcs, give each defender one arc, and let each defender
serve only the intruders whose segment lies in its arc, greedily: in arrival order, an
intruder is added to the defender's chain when it is reachable in time from the previous
one (or from the start), earliest feasible first.

- **Naive partitioning**: N fixed arcs of (nearly) equal length. Cut points are segment
  boundaries round(k * n / N), k = 0..N-1, starting at segment 0.
- **Adaptive partitioning** (Macharet, Chen, Shishika, Pappas, Kumar, IROS 2020). Its text
  could not be checked; this is a *reconstruction*: the arcs are chosen so that each holds
  an equal share of the estimated arrival distribution. The estimate is a histogram over
  segments of the intruders the defenders know of (here all of them, as for the expert)
  plus ``prior`` pseudo-arrivals spread uniformly (a Dirichlet prior, so an empty or tiny
  history falls back to the naive arcs). Cut points are the segment boundaries where the
  cumulative mass crosses k/N; of the n rotations of the cut pattern (where the first cut
  may start), the one with the least total movement is used.

Arcs are given to defenders in cyclic order (defenders sorted by angle, arcs in
anticlockwise order, every cyclic shift tried) with the least total arc distance from each
defender to its arc's middle segment; ties go to the smaller shift.
"""

from __future__ import annotations

import numpy as np

from dpdp.protocol.geometry import arc_between

from .legs import plan_feasible
from .scenario import Scenario

__all__ = ["naive_cuts", "adaptive_cuts", "assign_arcs", "serve_arcs", "naive_plans", "adaptive_plans"]


def naive_cuts(n_segments: int, n_arcs: int) -> np.ndarray:
    """Start segments of N (nearly) equal arcs: round(k * n / N)."""
    return np.round(np.arange(n_arcs) * n_segments / n_arcs).astype(np.int64)


def adaptive_cuts(
    intruder_segments: np.ndarray, n_segments: int, n_arcs: int, offset: int, prior: float = 1.0
) -> np.ndarray:
    """Start segments of N arcs of equal estimated arrival mass, the first cut at ``offset``.

    The mass of segment s is count(s) + prior / n. Walking anticlockwise from ``offset``,
    the k-th cut is the first segment boundary where the cumulative mass reaches k/N of the
    total; every arc holds at least one segment.
    """
    mass = np.bincount(intruder_segments, minlength=n_segments).astype(float) + prior / n_segments
    order = (offset + np.arange(n_segments)) % n_segments
    cum = np.cumsum(mass[order])
    total = cum[-1]
    cuts = [0]
    for k in range(1, n_arcs):
        pos = int(np.searchsorted(cum, k * total / n_arcs - 1e-12) + 1)
        pos = min(max(pos, cuts[-1] + 1), n_segments - (n_arcs - k))
        cuts.append(pos)
    return order[np.array(cuts)]


def _arc_members(cuts: np.ndarray, n_segments: int) -> list[np.ndarray]:
    starts = np.asarray(cuts)
    out = []
    for k in range(starts.shape[0]):
        a, b = int(starts[k]), int(starts[(k + 1) % starts.shape[0]])
        length = (b - a) % n_segments or n_segments
        out.append((a + np.arange(length)) % n_segments)
    return out


def assign_arcs(defenders: np.ndarray, cuts: np.ndarray, n_segments: int) -> tuple[list[np.ndarray], float]:
    """Arc (array of segments) of each defender, and the total movement of the assignment."""
    arcs = _arc_members(cuts, n_segments)
    mids = np.array([a[len(a) // 2] for a in arcs])
    by_angle = np.lexsort((np.arange(defenders.shape[0]), defenders))
    n = len(arcs)
    best = None
    for shift in range(n):
        target = mids[(np.arange(n) + shift) % n]
        cost = float(arc_between(defenders[by_angle], target, n_segments).sum())
        if best is None or cost < best[0] - 1e-12:
            best = (cost, shift)
    cost, shift = best
    result: list[np.ndarray] = [np.zeros(0, np.int64)] * n
    for rank, i in enumerate(by_angle):
        result[int(i)] = arcs[(rank + shift) % n]
    return result, cost


def serve_arcs(scenario: Scenario, arcs: list[np.ndarray]) -> list[list[int]]:
    """Greedy earliest-feasible-first chains, each defender inside its own arc."""
    order = np.lexsort((np.arange(scenario.n_intruders), scenario.arrival_times))
    plans = []
    for i, arc in enumerate(arcs):
        mine = np.zeros(scenario.n_segments, bool)
        mine[arc] = True
        chain: list[int] = []
        for j in order.tolist():
            if mine[scenario.intruder_segments[j]] and plan_feasible(scenario, i, chain + [j]):
                chain.append(j)
        plans.append(chain)
    return plans


def naive_plans(scenario: Scenario) -> list[list[int]]:
    """Naive partitioning: fixed equal arcs, greedy service inside each."""
    arcs, _ = assign_arcs(
        scenario.defenders, naive_cuts(scenario.n_segments, scenario.n_defenders), scenario.n_segments
    )
    return serve_arcs(scenario, arcs)


def adaptive_plans(scenario: Scenario, prior: float = 1.0) -> list[list[int]]:
    """Adaptive partitioning (reconstruction, see module docstring)."""
    n = scenario.n_segments
    best = None
    for offset in range(n):
        cuts = adaptive_cuts(scenario.intruder_segments, n, scenario.n_defenders, offset, prior)
        arcs, cost = assign_arcs(scenario.defenders, cuts, n)
        if best is None or cost < best[0] - 1e-12:
            best = (cost, arcs)
    return serve_arcs(scenario, best[1])
