"""CBBA, one agent's state machine (Choi, Brunet, How, IEEE T-RO 25(4), 2009): pure functions.

Per agent i, over all tasks j (keyed by task id, sorted) and agents k (keyed by agent
id, sorted), CBBA keeps winning bids y_i[j], winners z_i[j] (-1 = none), timestamps
s_i[k], a bundle b_i (order added) and a path p_i (execution order, here always
arrival-time order). The problem (tasks, agents, feasibility) and the scores are in
``agents.cbba_tasks``.

Bundle phase (``bundle_phase``): repeatedly add the task whose best marginal score over
all insertion positions of p_i is highest (ties: lower task id), provided that bid beats
the known winning bid y_i[j] ("beats": larger by more than ``BID_EPS``, or within
``BID_EPS`` and a lower agent id; any finite bid beats "no winner"); stop at the bundle
limit L_t or when no task qualifies.

Consensus phase (``consensus_phase``): for every received message (sorted by sender id)
and every task, apply the update / reset / leave table (Table 1 of Choi et al. 2009)
using the sender's timestamps as sent and the receiver's timestamps from before this
phase; then refresh the timestamps (direct neighbours: ``now``; everyone else: the
maximum over the neighbours' sent values and the receiver's own, which equals the
paper's max over neighbours on a fixed graph); then release the first bundle task the
agent was outbid on and every task added after it (resetting y, z of those later tasks
where the agent still thought it was the winner), keeping the path's order.

Guarantee (the paper's Theorem 1): with a score that has diminishing marginal gain (DMG)
and a connected graph of diameter D, synchronous CBBA converges within
min(N_t, L_t * N_a) * D rounds to the SGA assignment. Measured caveat: convergence,
conflict-freeness and the round bound hold in every test, but the SGA equality fails
on rare instances (3 of 300 paper-sized 5 x 31 instances, 0 of 800 smaller ones): an
agent adds task x while a better task j* looks won by another agent's bid that is
already being released; when j* frees up, x (never outbid) makes j* infeasible and the
fixed point differs from SGA. This follows the paper's bundle phase exactly (the
bundle is continued, never rebuilt), so it is a property of CBBA, not of this code.
The synchronous driver and the SGA oracle the tests compare against live in
``tests/agents/cbba_reference.py``.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import compress
from operator import ne, or_

from .cbba_tasks import BID_EPS, AgentSpec, Score, TaskTable

__all__ = [
    "NO_WINNER",
    "AgentState",
    "CBBAMessage",
    "initial_state",
    "make_message",
    "bundle_phase",
    "consensus_phase",
    "same_decisions",
]

NO_WINNER: int = -1
"""Winner value meaning "no agent" (z_i[j] = -1)."""


@dataclass(frozen=True, eq=False)
class AgentState:
    """CBBA state of one agent, immutable.

    ``task_ids``/``agent_ids``: sorted keys of ``y``, ``z`` and ``s``.
    ``y`` (floats): winning bids; ``z`` (ints): winning agent ids (``NO_WINNER``);
    ``s`` (floats): time each agent's information was last refreshed (``now`` units);
    ``bundle``: own task ids in the order added; ``path``: the same tasks in execution
    (arrival-time) order. Tuples of Python numbers, not arrays: a round reads and writes
    them item by item, and building, converting and comparing small arrays cost more than
    the work (docs/benchmarks.md).
    """

    agent_id: int
    task_ids: tuple[int, ...]
    agent_ids: tuple[int, ...]
    y: tuple[float, ...]
    z: tuple[int, ...]
    s: tuple[float, ...]
    bundle: tuple[int, ...]
    path: tuple[int, ...]


@dataclass(frozen=True)
class CBBAMessage:
    """What an agent broadcasts after its bundle phase: its (y, z, s) as plain tuples
    aligned with the shared sorted task ids and agent ids."""

    sender: int
    y: tuple[float, ...]
    z: tuple[int, ...]
    s: tuple[float, ...]


def initial_state(agent_id: int, task_ids: Sequence[int], agent_ids: Sequence[int]) -> AgentState:
    """Empty state: no winners (y = 0, z = -1), timestamps 0, empty bundle and path."""
    tids = tuple(sorted(int(t) for t in task_ids))
    aids = tuple(sorted(int(a) for a in agent_ids))
    if len(set(tids)) != len(tids) or len(set(aids)) != len(aids):
        raise ValueError("task ids and agent ids must be unique")
    if int(agent_id) not in aids:
        raise ValueError(f"agent {agent_id} not among agent ids {aids}")
    n = len(tids)
    return AgentState(
        agent_id=int(agent_id),
        task_ids=tids,
        agent_ids=aids,
        y=(0.0,) * n,
        z=(NO_WINNER,) * n,
        s=(0.0,) * len(aids),
        bundle=(),
        path=(),
    )


def make_message(state: AgentState) -> CBBAMessage:
    """The (y, z, s) an agent sends to its neighbours."""
    return CBBAMessage(sender=state.agent_id, y=state.y, z=state.z, s=state.s)


def _beats1(y_a: float, a: int, y_b: float, b: int) -> bool:
    """Bid (y_a by agent a) beats (y_b by agent b): larger by more than BID_EPS, or
    within BID_EPS and a < b."""
    return y_a > y_b + BID_EPS or (abs(y_a - y_b) <= BID_EPS and a < b)


def _pick(bids) -> int:
    """Index of the best bid; bids within BID_EPS of the best go to the first (lowest
    id, since candidates are sorted by id)."""
    best = max(bids)
    return next(k for k, b in enumerate(bids) if b >= best - BID_EPS)


def _pick_by_value(by_value, taken, agent, path_pos, table, score, floor, warp, y, z):
    """The pick of one step of the bundle phase for a ``path_independent`` score: the same
    as scoring every candidate and taking ``_pick`` of the qualifying ones, without
    scoring those that cannot win. ``by_value``: (value, row) best first; a feasible
    candidate's raw score is its value, so whether its bid beats the known winner is
    known before its insertion is tried. The best qualifying value is the first found;
    then only values within ``BID_EPS`` of it can tie, and the lowest row (task id) among
    the qualifying ones of that band wins. Returns (bid, row, insertion index) or None."""
    i = agent.agent_id
    band, picked = -math.inf, None
    for value, pos in by_value:
        if value < band:
            break
        if pos in taken:
            continue
        bid = min(value, floor) if warp else value
        if z[pos] != NO_WINNER and not _beats1(bid, i, y[pos], z[pos]):
            continue
        ok, ins = score.fits(agent, path_pos, table, pos)
        if not ok:
            continue  # no feasible insertion into this path
        if picked is None:
            band, picked = value - BID_EPS, (bid, pos, ins)
        elif pos < picked[1]:
            picked = (bid, pos, ins)
    return picked


def bundle_phase(state: AgentState, agent: AgentSpec, table: TaskTable, score: Score) -> AgentState:
    """CBBA phase 1: greedily grow the bundle (see module docstring).

    Candidates are the agent's allowed tasks not in its bundle; each is scored at its
    best insertion into the current path; a candidate qualifies when its bid is finite
    and beats the known winning bid. The highest raw marginal score among qualifying
    tasks is added (ties: lower task id); with ``score.warp_bids`` the stored bid is
    min(raw, smallest bid in the bundle).

    A ``path_independent`` score (``PriorityScore``) makes the same picks with less work:
    its candidates are ranked by value once per auction (``Score.ranked``), and each step tries them best first,
    the insertion only of one whose bid beats the known winner, up to the first feasible
    one and the ties within ``BID_EPS`` of it (``_pick_by_value``). A team of 20 in-process
    tried 29,510 insertions instead of 124,934 (two episodes of seed 11, profiled).
    """
    if state.agent_id != agent.agent_id:
        raise ValueError(f"state of agent {state.agent_id} used with agent {agent.agent_id}")
    if table.key != state.task_ids:
        raise ValueError("task table does not match the state's task ids")
    i = agent.agent_id
    limit = table.n if agent.max_bundle is None else agent.max_bundle
    if len(state.bundle) >= limit or not agent.allowed:
        return state
    row = table.row
    try:
        allowed_pos = [row[t] for t in agent.allowed]
        path_pos = [row[t] for t in state.path]
    except KeyError as exc:
        raise ValueError(f"unknown task id {exc.args[0]}") from None
    y, z = list(state.y), list(state.z)
    bundle, path = list(state.bundle), list(state.path)
    taken = set(path_pos)
    floor = min(y[p] for p in path_pos) if path_pos else math.inf
    warp = score.warp_bids
    # a path-independent score: candidates by value, best first (then by row, i.e. task id)
    by_value = score.ranked(agent, table) if score.path_independent else None
    while len(bundle) < limit:
        if by_value is None:
            qualifying = []  # (raw, bid, row, insertion index), by task id
            for pos in allowed_pos:
                if pos in taken:
                    continue
                raw, ins = score.best_insertion(agent, path_pos, table, pos)
                if not math.isfinite(raw):
                    continue
                bid = min(raw, floor) if warp else raw
                if z[pos] == NO_WINNER or _beats1(bid, i, y[pos], z[pos]):
                    qualifying.append((raw, bid, pos, ins))
            if not qualifying:
                break
            _, bid, pos, ins = qualifying[_pick([q[0] for q in qualifying])]
        else:
            picked = _pick_by_value(by_value, taken, agent, path_pos, table, score, floor, warp, y, z)
            if picked is None:
                break
            bid, pos, ins = picked
        tid = table.key[pos]
        bundle.append(tid)
        path.insert(ins, tid)
        path_pos.insert(ins, pos)
        y[pos], z[pos] = bid, i
        taken.add(pos)
        floor = min(floor, bid)
    return AgentState(i, state.task_ids, state.agent_ids, tuple(y), tuple(z), state.s, tuple(bundle), tuple(path))


_LEAVE, _UPDATE, _RESET = 0, 1, 2


def _table_action(i, k, y_kj, z_kj, y_ij, z_ij, s_k, s_i, pos) -> int:
    """Table 1 of Choi et al. 2009: receiver i's action for one task on a message from k.

    ``s_k`` are the sender's timestamps as sent, ``s_i`` the receiver's from before
    this phase (both indexed by ``pos[agent id]``); s_ka > s_ia means the sender has
    fresher information about agent a. m, n are agents other than i and k.

    sender z_kj | receiver z_ij | action
    k           | i             | update if y_kj beats y_ij
    k           | k             | update
    k           | m             | update if s_km > s_im or y_kj beats y_ij
    k           | none          | update
    i           | i             | leave
    i           | k             | reset
    i           | m             | reset if s_km > s_im
    i           | none          | leave
    m           | i             | update if s_km > s_im and y_kj beats y_ij
    m           | k             | update if s_km > s_im, else reset
    m           | m             | update if s_km > s_im
    m           | n             | update if s_km > s_im and s_kn > s_in;
                |               | update if s_km > s_im and y_kj beats y_ij;
                |               | reset if s_kn > s_in and s_im > s_km
    m           | none          | update if s_km > s_im
    none        | i             | leave
    none        | k             | update
    none        | m             | update if s_km > s_im
    none        | none          | leave

    Anything not listed: leave. update: (y_ij, z_ij) = (y_kj, z_kj); reset:
    (y_ij, z_ij) = (0, none). "beats" compares (bid, bidder id) as ``_beats1``.
    """
    if z_kj == k:  # sender thinks it wins
        if z_ij == i:
            return _UPDATE if _beats1(y_kj, k, y_ij, i) else _LEAVE
        if z_ij == k or z_ij == NO_WINNER:
            return _UPDATE
        m = z_ij
        return _UPDATE if s_k[pos[m]] > s_i[pos[m]] or _beats1(y_kj, k, y_ij, m) else _LEAVE
    if z_kj == i:  # sender thinks the receiver wins
        if z_ij == i or z_ij == NO_WINNER:
            return _LEAVE
        if z_ij == k:
            return _RESET
        m = z_ij
        return _RESET if s_k[pos[m]] > s_i[pos[m]] else _LEAVE
    if z_kj == NO_WINNER:  # sender knows no winner
        if z_ij == i or z_ij == NO_WINNER:
            return _LEAVE
        if z_ij == k:
            return _UPDATE
        m = z_ij
        return _UPDATE if s_k[pos[m]] > s_i[pos[m]] else _LEAVE
    m = z_kj  # sender thinks a third agent m wins
    pm = pos[m]
    fresher_m = s_k[pm] > s_i[pm]
    if z_ij == i:
        return _UPDATE if fresher_m and _beats1(y_kj, m, y_ij, i) else _LEAVE
    if z_ij == k:
        return _UPDATE if fresher_m else _RESET
    if z_ij == m or z_ij == NO_WINNER:
        return _UPDATE if fresher_m else _LEAVE
    pn = pos[z_ij]  # receiver thinks a fourth agent n wins
    fresher_n = s_k[pn] > s_i[pn]
    if fresher_m and (fresher_n or _beats1(y_kj, m, y_ij, z_ij)):
        return _UPDATE
    if fresher_n and s_i[pm] > s_k[pm]:
        return _RESET
    return _LEAVE


def consensus_phase(state: AgentState, received: Sequence[CBBAMessage], now: float) -> AgentState:
    """CBBA phase 2: apply Table 1 (``_table_action``) to every received message,
    refresh timestamps, release outbid bundle tasks (see the module docstring).

    ``received`` holds at most one message per neighbour (any order; processed sorted
    by sender id, each message against the (y, z) left by the previous one). ``now``
    is the receiver's current time (any monotone unit; the synchronous driver uses the
    round number). Tasks on which sender and receiver already agree (same z and y)
    are skipped: no rule changes them.
    """
    i = state.agent_id
    msgs = sorted(received, key=lambda m: m.sender)
    senders = [m.sender for m in msgs]
    pos = {a: p for p, a in enumerate(state.agent_ids)}
    n_tasks, n_agents = len(state.task_ids), len(state.agent_ids)
    winners = {*pos, NO_WINNER}
    for p, m in enumerate(msgs):
        if m.sender not in pos or m.sender == i or (p and msgs[p - 1].sender == m.sender):
            raise ValueError(f"bad senders {senders} for agent {i}")
        if len(m.y) != n_tasks or len(m.z) != n_tasks or len(m.s) != n_agents:
            raise ValueError(f"message from {m.sender} has the wrong length")
        if not winners.issuperset(m.z):
            raise ValueError(f"message from {m.sender} names unknown winners")

    y, z = list(state.y), list(state.z)
    s_i = state.s
    rows = range(n_tasks)
    for m in msgs:
        k, y_k, z_k, s_k = m.sender, m.y, m.z, m.s
        # tasks on which they already agree are skipped: every rule leaves (or copies) the
        # same values; a task's rule changes only that task, so the list can be made first
        for j in compress(rows, map(or_, map(ne, z_k, z), map(ne, y_k, y))):
            act = _table_action(i, k, y_k[j], z_k[j], y[j], z[j], s_k, s_i, pos)
            if act == _UPDATE:
                y[j], z[j] = float(y_k[j]), int(z_k[j])
            elif act == _RESET:
                y[j], z[j] = 0.0, NO_WINNER

    s_new = list(s_i)
    for m in msgs:
        s_new = list(map(max, s_new, m.s))
    for a in (*senders, i):
        s_new[pos[a]] = float(now)

    bundle, path = state.bundle, state.path
    if bundle:
        tids = state.task_ids  # sorted, unique (initial_state): a task's row by bisection
        rows_b = [bisect_left(tids, t) for t in bundle]
        first = next((n for n, p in enumerate(rows_b) if z[p] != i), None)
        if first is not None:
            for p in rows_b[first + 1 :]:
                if z[p] == i:
                    y[p], z[p] = 0.0, NO_WINNER
            bundle = bundle[:first]
            keep = set(bundle)
            path = tuple(t for t in path if t in keep)
    return AgentState(i, state.task_ids, state.agent_ids, tuple(y), tuple(z), tuple(s_new), bundle, path)


def same_decisions(a: AgentState, b: AgentState) -> bool:
    """Equal y, z, bundle and path (timestamps excluded: they advance every round)."""
    return a.bundle == b.bundle and a.path == b.path and a.z == b.z and a.y == b.y
