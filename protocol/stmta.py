"""The paper's expert as a pure solver on plain arrays, for the world and for a defender.

Paper, "Expert policy-based data generation", eqs. c^f_ij, c^s_kj and the assignment
problem (delta^f, delta^s). For defender i at angle a_i and intruder j (segment s_j,
arrival t_j): the first leg is feasible when arc(a_i, s_j) / v_D <= t_j; for intruders
k then j the next leg is feasible when k strictly precedes j in the time order
(t_k, k) < (t_j, j) (ties broken by index, so two intruders never form a cycle) and
arc(s_k, s_j) / v_D <= t_j - t_k (``protocol.geometry.leg_feasible``).

The assignment: rows are the N defenders followed by the M intruders as "previous
task", columns the M intruders as "next task". An entry is the arc distance when the
leg is feasible, ``kappa`` when it breaks the speed limit and forbidden (a large finite
number) when it would go back in time or is a self-loop. When the optimum uses a kappa
entry, the earliest arriving intruder matched through one is removed and the problem
solved again, until none is used (the paper's "sequential removal", a heuristic).
Chains are decoded by following successors from each defender.

It lives here, not in ``worldsim``, because a defender solves it on the scenario it
decodes from its own observation (``agents.local_expert``) and agents never see the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from .geometry import arc_between, arc_from_angle, leg_feasible

__all__ = ["Legs", "legs", "time_order", "expert_chains"]


def time_order(arrival_times: np.ndarray) -> np.ndarray:
    """Rank of each intruder in the strict order (t_j, j)."""
    order = np.lexsort((np.arange(arrival_times.shape[0]), arrival_times))
    rank = np.empty_like(order)
    rank[order] = np.arange(order.shape[0])
    return rank


@dataclass(frozen=True, eq=False)
class Legs:
    """first_dist/first_ok: (N, M); next_dist/next_ok/precedes: (M, M) indexed [k, j]."""

    first_dist: np.ndarray
    first_ok: np.ndarray
    next_dist: np.ndarray
    next_ok: np.ndarray
    precedes: np.ndarray


def legs(
    start_angles: np.ndarray, segments: np.ndarray, arrival_times: np.ndarray, n_segments: int, speed: float
) -> Legs:
    """Leg tables of defenders at ``start_angles`` (rad) and intruders at ``segments``
    arriving after ``arrival_times`` (s), at ``speed`` rad/s (module doc)."""
    segs = np.asarray(segments, dtype=np.int64)
    t = np.asarray(arrival_times, dtype=np.float64)
    first = arc_from_angle(np.asarray(start_angles, dtype=np.float64)[:, None], segs[None, :], n_segments)
    nxt = arc_between(segs[:, None], segs[None, :], n_segments)
    rank = time_order(t)
    precedes = rank[:, None] < rank[None, :]
    budget = t[None, :] - t[:, None]
    return Legs(
        first_dist=first,
        first_ok=leg_feasible(first, speed, t[None, :]),
        next_dist=nxt,
        next_ok=precedes & leg_feasible(nxt, speed, budget),
        precedes=precedes,
    )


def _decode(n_def: int, active: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> list[list[int]]:
    first = {}
    succ = {}
    for r, c in zip(rows.tolist(), cols.tolist()):
        if r < n_def:
            first[r] = c
        else:
            succ[r - n_def] = c
    plans = []
    for i in range(n_def):
        chain, c = [], first.get(i)
        while c is not None:
            chain.append(int(active[c]))
            c = succ.get(c)
        plans.append(chain)
    return plans


def expert_chains(
    start_angles: np.ndarray, segments: np.ndarray, arrival_times: np.ndarray, n_segments: int, speed: float
) -> list[list[int]]:
    """Every defender's chain (intruder indices in visiting order) under the expert (module doc)."""
    n_def = int(np.asarray(start_angles).shape[0])
    t_all = np.asarray(arrival_times, dtype=np.float64)
    m_all = int(t_all.shape[0])
    lg = legs(start_angles, segments, t_all, n_segments, speed)
    kappa = 2.0 * math.pi * (m_all + n_def) + 1.0  # above any total of feasible legs
    forbidden = kappa * (m_all + 1) * 4.0  # above any assignment built from kappa entries
    full = np.vstack(
        [
            np.where(lg.first_ok, lg.first_dist, kappa),
            np.where(lg.next_ok, lg.next_dist, np.where(lg.precedes, kappa, forbidden)),
        ]
    )
    active = np.arange(m_all)
    while active.size:
        cost = full[np.concatenate([np.arange(n_def), n_def + active])][:, active]
        rows, cols = linear_sum_assignment(cost)
        bad = cols[cost[rows, cols] >= kappa]
        if bad.size == 0:
            return _decode(n_def, active, rows, cols)
        t = t_all[active[bad]]
        drop = bad[np.lexsort((active[bad], t))[0]]
        active = np.delete(active, drop)
    return [[] for _ in range(n_def)]
