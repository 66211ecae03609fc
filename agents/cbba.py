"""Consensus-Based Bundle Algorithm (Choi, Brunet, How, IEEE T-RO 25(4), 2009).

A pure, per-agent state machine plus a synchronous round driver and the centralised
sequential greedy oracle (SGA).

Problem (the d-PDP): a task is an intruder with a perimeter segment s_j and an arrival
time t_j (seconds). Agent (defender) i starts in segment S_i at time 0 and moves at most
``speed`` rad/s along the unit circle. A path (ordered task list) is *feasible* when its
tasks are in arrival-time order (ties by task id) and each is reachable from the
previous one (or from the start, t_prev = 0) in time:

    arc(prev_segment, s_j) / speed <= t_j - t_prev   (protocol.geometry.leg_feasible,
                                                      the world's rule and tolerance)

Per agent i, over all tasks j (keyed by task id, sorted) and agents k (keyed by agent
id, sorted), CBBA keeps winning bids y_i[j], winners z_i[j] (-1 = none), timestamps
s_i[k], a bundle b_i (order added) and a path p_i (execution order, here always
arrival-time order).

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

Scores (larger is better, ``NO_BID`` = -inf when no feasible insertion exists):

- ``DistanceRewardScore`` (DMG): c_ij = R - arc(S_i, s_j), a path-independent value
  counted only when the time-order insertion keeps the path feasible. Adding tasks only
  removes feasible insertions, so marginal gains never increase: CBBA equals SGA.
- ``PaperCostScore`` (the paper's eq. l_ij = l_eff_j * arc(S'_i, s_j), lowest cost wins):
  bid = B - l_eff_ij * arc(S'_i, s_j) with S'_i the segment the defender starts that leg
  from (the task before the insertion point, or its start). Not DMG (the leg's start
  changes with the path), so bids are warped: no new bid may exceed a bid already in
  the bundle (Johnson, Ponda, Choi, How 2012). Warping restores convergence and
  conflict-freeness but the result need not equal SGA.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from protocol.geometry import arc_between, leg_feasible

__all__ = [
    "NO_WINNER",
    "NO_BID",
    "BID_EPS",
    "Task",
    "AgentSpec",
    "TaskTable",
    "Score",
    "DistanceRewardScore",
    "PaperCostScore",
    "time_order_insertion",
    "path_feasible",
    "AgentState",
    "CBBAMessage",
    "initial_state",
    "make_message",
    "bundle_phase",
    "consensus_phase",
    "same_decisions",
    "neighbour_lists",
    "graph_components",
    "graph_diameter",
    "round_bound",
    "CBBAResult",
    "Assignment",
    "run_cbba",
    "sequential_greedy",
]

NO_WINNER: int = -1
"""Winner value meaning "no agent" (z_i[j] = -1)."""

NO_BID: float = -math.inf
"""Marginal score of a task that cannot be inserted feasibly."""

BID_EPS: float = 1e-9
"""Bids within BID_EPS of each other are equal; the lower agent (or task) id wins."""


# --------------------------------------------------------------------------- problem


@dataclass(frozen=True)
class Task:
    """One intruder: ``task_id`` (int, unique), perimeter ``segment`` (0..n-1) and
    ``arrival_time`` at the perimeter, seconds from now (finite, >= 0)."""

    task_id: int
    segment: int
    arrival_time: float

    def __post_init__(self) -> None:
        if int(self.task_id) != self.task_id or self.task_id < 0:
            raise ValueError(f"task_id must be a non-negative int, got {self.task_id!r}")
        if int(self.segment) != self.segment or self.segment < 0:
            raise ValueError(f"segment must be a non-negative int, got {self.segment!r}")
        if not math.isfinite(self.arrival_time) or self.arrival_time < 0:
            raise ValueError(f"arrival_time must be finite and >= 0 s, got {self.arrival_time!r}")
        object.__setattr__(self, "task_id", int(self.task_id))
        object.__setattr__(self, "segment", int(self.segment))
        object.__setattr__(self, "arrival_time", float(self.arrival_time))


@dataclass(frozen=True)
class AgentSpec:
    """One defender: ``agent_id`` (int >= 0, unique), ``start_segment`` at time 0,
    ``speed`` (rad/s, > 0), ``allowed`` task ids it may bid on (stored sorted, unique)
    and ``max_bundle`` L_t (tasks, >= 1; None = unlimited)."""

    agent_id: int
    start_segment: int
    speed: float
    allowed: tuple[int, ...]
    max_bundle: int | None = None

    def __post_init__(self) -> None:
        if int(self.agent_id) != self.agent_id or self.agent_id < 0:
            raise ValueError(f"agent_id must be a non-negative int, got {self.agent_id!r}")
        if int(self.start_segment) != self.start_segment or self.start_segment < 0:
            raise ValueError(f"start_segment must be a non-negative int, got {self.start_segment!r}")
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ValueError(f"speed must be finite and > 0 rad/s, got {self.speed!r}")
        if self.max_bundle is not None and (int(self.max_bundle) != self.max_bundle or self.max_bundle < 1):
            raise ValueError(f"max_bundle must be None or an int >= 1, got {self.max_bundle!r}")
        allowed = tuple(sorted({int(t) for t in self.allowed}))
        object.__setattr__(self, "agent_id", int(self.agent_id))
        object.__setattr__(self, "start_segment", int(self.start_segment))
        object.__setattr__(self, "speed", float(self.speed))
        object.__setattr__(self, "allowed", allowed)


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class TaskTable:
    """Tasks as arrays sorted by task id: ``ids`` (int64), ``segments`` (int64),
    ``times`` (float64, s); ``key`` is the tuple of ids. Every agent of one auction
    must use the same table (the same tasks)."""

    ids: np.ndarray
    segments: np.ndarray
    times: np.ndarray
    key: tuple[int, ...]

    @classmethod
    def from_tasks(cls, tasks: Sequence[Task]) -> TaskTable:
        ordered = sorted(tasks, key=lambda t: t.task_id)
        ids = np.array([t.task_id for t in ordered], dtype=np.int64)
        if ids.size and np.any(np.diff(ids) == 0):
            raise ValueError("task ids must be unique")
        segs = np.array([t.segment for t in ordered], dtype=np.int64)
        times = np.array([t.arrival_time for t in ordered], dtype=np.float64)
        return cls(_readonly(ids), _readonly(segs), _readonly(times), tuple(ids.tolist()))

    @property
    def n(self) -> int:
        return len(self.key)

    def positions(self, task_ids) -> np.ndarray:
        """Row of each task id (int64 array); unknown ids raise ValueError."""
        tid = np.asarray(task_ids, dtype=np.int64).reshape(-1)
        pos = np.searchsorted(self.ids, tid)
        if tid.size and (np.any(pos >= self.n) or np.any(self.ids[np.minimum(pos, self.n - 1)] != tid)):
            raise ValueError(f"unknown task ids in {tid.tolist()}")
        return pos.astype(np.int64)

    def task(self, pos: int) -> Task:
        return Task(int(self.ids[pos]), int(self.segments[pos]), float(self.times[pos]))


# --------------------------------------------------------------------------- scores


def time_order_insertion(
    agent: AgentSpec, path_pos: np.ndarray, table: TaskTable, cand_pos: np.ndarray, n_segments: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Insert each candidate into a time-ordered path at its arrival-time position.

    ``path_pos``/``cand_pos`` are rows of ``table``; the path must already be feasible.
    Returns (feasible bool, insertion index int, previous segment S'_i int), one per
    candidate. The index is the number of path tasks ordered before the candidate by
    (arrival_time, task_id); feasible means both the leg into the candidate and the
    leg out of it to the next path task satisfy arc/speed <= time difference.
    """
    path_pos = np.asarray(path_pos, dtype=np.int64)
    cand_pos = np.asarray(cand_pos, dtype=np.int64)
    n_path, n_cand = path_pos.shape[0], cand_pos.shape[0]
    pt, ps = table.times[path_pos], table.segments[path_pos]
    ct, cs = table.times[cand_pos], table.segments[cand_pos]
    idx = np.searchsorted(pt, ct, side="left")
    ties = np.flatnonzero(np.searchsorted(pt, ct, side="right") > idx)
    if ties.size:  # equal arrival times: order by task id
        pid, cid = table.ids[path_pos], table.ids[cand_pos]
        for c in ties.tolist():
            idx[c] += int(np.count_nonzero((pt == ct[c]) & (pid < cid[c])))
    prev_seg = np.concatenate(([agent.start_segment], ps)).astype(np.int64)[idx]
    prev_t = np.concatenate(([0.0], pt))[idx]
    if n_path == 0:
        ok = leg_feasible(arc_between(prev_seg, cs, n_segments), agent.speed, ct - prev_t)
        return ok, idx, prev_seg
    nxt = np.minimum(idx, n_path - 1)
    # one arc call for both legs: prev -> candidate and candidate -> next
    legs = arc_between(np.concatenate((prev_seg, cs)), np.concatenate((cs, ps[nxt])), n_segments)
    budget = np.concatenate((ct - prev_t, pt[nxt] - ct))
    leg_ok = leg_feasible(legs, agent.speed, budget)
    ok = leg_ok[:n_cand] & ((idx >= n_path) | leg_ok[n_cand:])
    return ok, idx, prev_seg


def path_feasible(agent: AgentSpec, path: Sequence[Task], n_segments: int) -> bool:
    """True when ``path`` is in (arrival_time, task_id) order and every leg satisfies
    arc(prev, s_j) / speed <= t_j - t_prev, starting from (start_segment, t = 0)."""
    prev_seg, prev_t, prev_key = agent.start_segment, 0.0, None
    for task in path:
        key = (task.arrival_time, task.task_id)
        if prev_key is not None and not prev_key < key:
            return False
        if not leg_feasible(arc_between(prev_seg, task.segment, n_segments), agent.speed, task.arrival_time - prev_t):
            return False
        prev_seg, prev_t, prev_key = task.segment, task.arrival_time, key
    return True


class Score(ABC):
    """Marginal score of adding tasks to an agent's path; larger is better.

    ``warp_bids``: when True the bundle phase caps each new bid at the smallest bid
    already in the agent's bundle (bid warping, for scores that are not DMG).
    """

    warp_bids: bool = False

    @abstractmethod
    def best_insertions(
        self, agent: AgentSpec, path_pos: np.ndarray, table: TaskTable, cand_pos: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Best marginal score (float64, ``NO_BID`` if no feasible insertion) and its
        insertion index into the path (int64), for every candidate row ``cand_pos``
        of ``table``, given the agent's current path (rows ``path_pos``)."""

    def best_insertion(self, agent: AgentSpec, path: Sequence[Task], task: Task) -> tuple[float, int]:
        """Single-candidate form of ``best_insertions`` on Task objects."""
        table = TaskTable.from_tasks([*path, task])
        bids, idx = self.best_insertions(
            agent, table.positions([t.task_id for t in path]), table, table.positions([task.task_id])
        )
        return float(bids[0]), int(idx[0])


@dataclass(frozen=True)
class DistanceRewardScore(Score):
    """DMG score: c_ij = reward - arc(S_i, s_j) (rad) if the task can be inserted into
    the time-ordered path feasibly, else ``NO_BID``. Path independent, so the marginal
    gain of a task never grows as the path grows. ``reward`` > pi keeps every bid > 0."""

    n_segments: int = 36
    reward: float = 2.0 * math.pi
    warp_bids: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if self.n_segments < 1:
            raise ValueError("n_segments must be >= 1")
        if not (math.isfinite(self.reward) and self.reward > math.pi):
            raise ValueError(f"reward must be finite and > pi, got {self.reward!r}")

    def best_insertions(self, agent, path_pos, table, cand_pos):
        ok, idx, _ = time_order_insertion(agent, path_pos, table, cand_pos, self.n_segments)
        value = self.reward - arc_between(agent.start_segment, table.segments[cand_pos], self.n_segments)
        return np.where(ok, value, NO_BID), idx


@dataclass(frozen=True)
class PaperCostScore(Score):
    """The paper's bid cost l_ij = l_eff_ij * arc(S'_i, s_j), as a bid B - l_ij.

    ``l_eff[agent_id][task_id]`` (>= 0) is agent i's effective label of task j's
    segment (``agents.effective_labels``); S'_i is the segment of the path task just
    before the insertion point, or the start. The lowest cost is the highest bid;
    ``base`` B only shifts every bid (B = 0 is the negated cost) and changes no
    decision. Infeasible insertions get ``NO_BID``. Not DMG, hence ``warp_bids``.
    """

    l_eff: Mapping[int, Mapping[int, float]]
    n_segments: int = 36
    base: float = 10.0
    warp_bids: bool = True

    def __post_init__(self) -> None:
        if self.n_segments < 1:
            raise ValueError("n_segments must be >= 1")
        if not math.isfinite(self.base):
            raise ValueError("base must be finite")
        for agent_id in sorted(self.l_eff):
            for task_id in sorted(self.l_eff[agent_id]):
                v = self.l_eff[agent_id][task_id]
                if not (math.isfinite(v) and v >= 0):
                    raise ValueError(f"l_eff[{agent_id}][{task_id}]={v!r} must be finite and >= 0")

    def best_insertions(self, agent, path_pos, table, cand_pos):
        ok, idx, prev_seg = time_order_insertion(agent, path_pos, table, cand_pos, self.n_segments)
        weights = self.l_eff.get(agent.agent_id, {})
        try:
            lw = np.array([weights[int(t)] for t in table.ids[cand_pos]], dtype=np.float64)
        except KeyError as exc:
            raise KeyError(f"no l_eff for agent {agent.agent_id}, task {exc.args[0]}") from None
        cost = lw * arc_between(prev_seg, table.segments[cand_pos], self.n_segments)
        return np.where(ok, self.base - cost, NO_BID), idx


# --------------------------------------------------------------------------- agent state


@dataclass(frozen=True, eq=False)
class AgentState:
    """CBBA state of one agent (arrays read-only).

    ``task_ids``/``agent_ids``: sorted keys of ``y``, ``z`` and ``s``.
    ``y`` (float64): winning bids; ``z`` (int64): winning agent ids (``NO_WINNER``);
    ``s`` (float64): time each agent's information was last refreshed (``now`` units);
    ``bundle``: own task ids in the order added; ``path``: the same tasks in execution
    (arrival-time) order.
    """

    agent_id: int
    task_ids: tuple[int, ...]
    agent_ids: tuple[int, ...]
    y: np.ndarray
    z: np.ndarray
    s: np.ndarray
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
        y=_readonly(np.zeros(n, dtype=np.float64)),
        z=_readonly(np.full(n, NO_WINNER, dtype=np.int64)),
        s=_readonly(np.zeros(len(aids), dtype=np.float64)),
        bundle=(),
        path=(),
    )


def make_message(state: AgentState) -> CBBAMessage:
    """The (y, z, s) an agent sends to its neighbours."""
    return CBBAMessage(
        sender=state.agent_id,
        y=tuple(state.y.tolist()),
        z=tuple(state.z.tolist()),
        s=tuple(state.s.tolist()),
    )


def _beats(y_a, a, y_b, b):
    """Bid (y_a by agent a) beats (y_b by agent b): larger by more than BID_EPS, or
    within BID_EPS and a < b. Vectorised over numpy arrays."""
    return (y_a > y_b + BID_EPS) | ((np.abs(y_a - y_b) <= BID_EPS) & (a < b))


def _pick(bids: np.ndarray) -> int:
    """Index of the best bid; bids within BID_EPS of the best go to the first (lowest
    id, since candidates are sorted by id)."""
    best = bids.max()
    return int(np.flatnonzero(bids >= best - BID_EPS)[0])


def bundle_phase(state: AgentState, agent: AgentSpec, table: TaskTable, score: Score) -> AgentState:
    """CBBA phase 1: greedily grow the bundle (see module docstring).

    Candidates are the agent's allowed tasks not in its bundle; each is scored at its
    best insertion into the current path; a candidate qualifies when its bid is finite
    and beats the known winning bid. The highest raw marginal score among qualifying
    tasks is added (ties: lower task id); with ``score.warp_bids`` the stored bid is
    min(raw, smallest bid in the bundle).
    """
    if state.agent_id != agent.agent_id:
        raise ValueError(f"state of agent {state.agent_id} used with agent {agent.agent_id}")
    if table.key != state.task_ids:
        raise ValueError("task table does not match the state's task ids")
    i = agent.agent_id
    limit = table.n if agent.max_bundle is None else agent.max_bundle
    if len(state.bundle) >= limit or not agent.allowed:
        return state
    allowed_pos = table.positions(agent.allowed)
    y, z = state.y.copy(), state.z.copy()
    bundle, path = list(state.bundle), list(state.path)
    path_pos = table.positions(path).tolist()
    in_bundle = np.zeros(table.n, dtype=bool)
    in_bundle[path_pos] = True
    floor = float(np.min(y[path_pos])) if path_pos else math.inf
    warp = score.warp_bids
    while len(bundle) < limit:
        cand = allowed_pos[~in_bundle[allowed_pos]]
        if cand.size == 0:
            break
        raw, ins = score.best_insertions(agent, np.asarray(path_pos, dtype=np.int64), table, cand)
        bid = np.minimum(raw, floor) if warp else raw
        zc = z[cand]
        qualifies = np.isfinite(raw) & ((zc == NO_WINNER) | _beats(bid, i, y[cand], zc))
        sel = np.flatnonzero(qualifies)
        if sel.size == 0:
            break
        k = sel[_pick(raw[sel])]
        pos = int(cand[k])
        tid = table.key[pos]
        bundle.append(tid)
        path.insert(int(ins[k]), tid)
        path_pos.insert(int(ins[k]), pos)
        y[pos], z[pos] = bid[k], i
        in_bundle[pos] = True
        floor = min(floor, float(bid[k]))
    return AgentState(i, state.task_ids, state.agent_ids, _readonly(y), _readonly(z), state.s, tuple(bundle), tuple(path))


_LEAVE, _UPDATE, _RESET = 0, 1, 2


def _beats1(y_a: float, a: int, y_b: float, b: int) -> bool:
    """Scalar ``_beats``."""
    return y_a > y_b + BID_EPS or (abs(y_a - y_b) <= BID_EPS and a < b)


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
    (y_ij, z_ij) = (0, none). "beats" compares (bid, bidder id) as ``_beats``.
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
    for p, m in enumerate(msgs):
        if m.sender not in pos or m.sender == i or (p and msgs[p - 1].sender == m.sender):
            raise ValueError(f"bad senders {senders} for agent {i}")
        if len(m.y) != n_tasks or len(m.z) != n_tasks or len(m.s) != n_agents:
            raise ValueError(f"message from {m.sender} has the wrong length")
        if any(w != NO_WINNER and w not in pos for w in m.z):
            raise ValueError(f"message from {m.sender} names unknown winners")

    y, z = state.y.tolist(), state.z.tolist()
    s_i = state.s.tolist()
    for m in msgs:
        k, y_k, z_k, s_k = m.sender, m.y, m.z, m.s
        for j in range(n_tasks):
            if z_k[j] == z[j] and y_k[j] == y[j]:
                continue  # already agree: every rule leaves (or copies) the same values
            act = _table_action(i, k, y_k[j], z_k[j], y[j], z[j], s_k, s_i, pos)
            if act == _UPDATE:
                y[j], z[j] = float(y_k[j]), int(z_k[j])
            elif act == _RESET:
                y[j], z[j] = 0.0, NO_WINNER

    s_new = list(s_i)
    for m in msgs:
        s_new = [max(a, b) for a, b in zip(s_new, m.s)]
    for a in (*senders, i):
        s_new[pos[a]] = float(now)

    bundle, path = state.bundle, state.path
    if bundle:
        tpos = {t: p for p, t in enumerate(state.task_ids)}
        first = next((n for n, t in enumerate(bundle) if z[tpos[t]] != i), None)
        if first is not None:
            for t in bundle[first + 1 :]:
                if z[tpos[t]] == i:
                    y[tpos[t]], z[tpos[t]] = 0.0, NO_WINNER
            bundle = bundle[:first]
            keep = set(bundle)
            path = tuple(t for t in path if t in keep)
    return AgentState(
        i,
        state.task_ids,
        state.agent_ids,
        _readonly(np.array(y, dtype=np.float64)),
        _readonly(np.array(z, dtype=np.int64)),
        _readonly(np.array(s_new, dtype=np.float64)),
        bundle,
        path,
    )


def same_decisions(a: AgentState, b: AgentState) -> bool:
    """Equal y, z, bundle and path (timestamps excluded: they advance every round)."""
    return (
        a.bundle == b.bundle
        and a.path == b.path
        and np.array_equal(a.z, b.z)
        and np.array_equal(a.y, b.y)
    )


# --------------------------------------------------------------------------- graphs


def neighbour_lists(graph, n_agents: int) -> tuple[tuple[int, ...], ...]:
    """Normalise a communication graph over agent positions 0..n-1.

    ``graph`` is a symmetric (n, n) boolean/0-1 matrix (diagonal ignored) or a sequence
    of n neighbour lists. Returns sorted neighbour tuples without self loops.
    """
    if isinstance(graph, np.ndarray) and graph.ndim == 2:
        adj = graph.astype(bool)
        if adj.shape != (n_agents, n_agents):
            raise ValueError(f"adjacency shape {adj.shape} != ({n_agents}, {n_agents})")
        if not np.array_equal(adj, adj.T):
            raise ValueError("adjacency must be symmetric")
        return tuple(tuple(int(j) for j in np.flatnonzero(adj[a]) if j != a) for a in range(n_agents))
    lists = [sorted({int(j) for j in nb} - {a}) for a, nb in enumerate(graph)]
    if len(lists) != n_agents:
        raise ValueError(f"{len(lists)} neighbour lists for {n_agents} agents")
    for a, nb in enumerate(lists):
        for j in nb:
            if not 0 <= j < n_agents:
                raise ValueError(f"neighbour {j} of {a} out of range")
            if a not in lists[j]:
                raise ValueError(f"graph not symmetric: {a}->{j} without {j}->{a}")
    return tuple(tuple(nb) for nb in lists)


def _bfs(nbrs: Sequence[Sequence[int]], src: int) -> dict[int, int]:
    dist = {src: 0}
    queue = deque([src])
    while queue:
        a = queue.popleft()
        for b in nbrs[a]:
            if b not in dist:
                dist[b] = dist[a] + 1
                queue.append(b)
    return dist


def graph_components(nbrs: Sequence[Sequence[int]]) -> tuple[tuple[int, ...], ...]:
    """Connected components (sorted position tuples), ordered by their smallest member."""
    seen: set[int] = set()
    comps = []
    for a in range(len(nbrs)):
        if a not in seen:
            comp = tuple(sorted(_bfs(nbrs, a)))
            seen.update(comp)
            comps.append(comp)
    return tuple(comps)


def graph_diameter(nbrs: Sequence[Sequence[int]]) -> int:
    """Largest hop distance within any connected component (0 for isolated agents)."""
    return max((max(_bfs(nbrs, a).values()) for a in range(len(nbrs))), default=0)


def round_bound(agents: Sequence[AgentSpec], n_tasks: int, nbrs: Sequence[Sequence[int]]) -> int:
    """Theorem 1 bound min(N_t, sum_i L_i) * D rounds (sum_i L_i = L_t * N_a for equal
    limits; unlimited agents count N_t; D = largest component diameter, at least 1)."""
    total = sum(n_tasks if a.max_bundle is None else a.max_bundle for a in agents)
    return min(n_tasks, total) * max(graph_diameter(nbrs), 1)


# --------------------------------------------------------------------------- drivers


@dataclass(frozen=True)
class CBBAResult:
    """Outcome of ``run_cbba``.

    ``paths``/``bundles``: agent id -> task ids (execution / added order).
    ``winners``: task id -> agent whose path holds it (-1: nobody); a task in several
    paths (only possible across disconnected components) maps to the lowest such id
    and is listed in ``conflicts``.
    ``rounds``: rounds executed (including the final quiet round when converged);
    ``rounds_to_converge``: last round that changed any y, z, bundle or path;
    ``converged``: a full round changed nothing; ``agreed``: every agent's z equals the
    winners held by the paths of its own component; ``round_bound``: Theorem 1 bound.
    """

    paths: Mapping[int, tuple[int, ...]]
    bundles: Mapping[int, tuple[int, ...]]
    winners: Mapping[int, int]
    conflicts: tuple[int, ...]
    rounds: int
    rounds_to_converge: int
    converged: bool
    agreed: bool
    round_bound: int
    states: tuple[AgentState, ...]


@dataclass(frozen=True)
class Assignment:
    """Centralised assignment: ``paths`` agent id -> task ids in execution order,
    ``winners`` task id -> agent id (-1: nobody), ``bids`` task id -> winning marginal
    score (NO_BID if unassigned), ``order``: (agent id, task id) in selection order."""

    paths: Mapping[int, tuple[int, ...]]
    winners: Mapping[int, int]
    bids: Mapping[int, float]
    order: tuple[tuple[int, int], ...]


def _check_agents(agents: Sequence[AgentSpec], table: TaskTable) -> None:
    ids = [a.agent_id for a in agents]
    if len(set(ids)) != len(ids):
        raise ValueError(f"agent ids must be unique, got {ids}")
    for a in agents:
        table.positions(a.allowed)  # raises on unknown task ids


def run_cbba(
    agents: Sequence[AgentSpec],
    tasks: Sequence[Task],
    score: Score,
    graph,
    max_rounds: int | None = None,
) -> CBBAResult:
    """Synchronous CBBA: each round every agent runs ``bundle_phase``, then every agent
    receives its neighbours' messages from that round and runs ``consensus_phase`` with
    now = round number. ``graph`` is over positions in ``agents`` (see
    ``neighbour_lists``). Stops after a round that changed no agent's y, z, bundle or
    path, or after ``max_rounds`` (default: ``round_bound`` + 2).
    """
    table = TaskTable.from_tasks(tasks)
    _check_agents(agents, table)
    nbrs = neighbour_lists(graph, len(agents))
    bound = round_bound(agents, table.n, nbrs)
    if max_rounds is None:
        max_rounds = bound + 2
    agent_ids = [a.agent_id for a in agents]
    task_ids = table.ids.tolist()
    states = [initial_state(a.agent_id, task_ids, agent_ids) for a in agents]
    rounds, last_change, converged = 0, 0, False
    for r in range(1, max_rounds + 1):
        bid = [bundle_phase(st, a, table, score) for st, a in zip(states, agents)]
        msgs = [make_message(st) for st in bid]
        new = [consensus_phase(bid[p], [msgs[q] for q in nbrs[p]], float(r)) for p in range(len(agents))]
        changed = any(not same_decisions(a, b) for a, b in zip(states, new))
        states, rounds = new, r
        if changed:
            last_change = r
        else:
            converged = True
            break

    paths = {a.agent_id: st.path for a, st in sorted(zip(agents, states), key=lambda x: x[0].agent_id)}
    bundles = {a.agent_id: st.bundle for a, st in sorted(zip(agents, states), key=lambda x: x[0].agent_id)}
    holders: dict[int, list[int]] = {int(t): [] for t in task_ids}
    for aid in sorted(paths):
        for t in paths[aid]:
            holders[t].append(aid)
    winners = {t: (h[0] if h else NO_WINNER) for t, h in holders.items()}
    conflicts = tuple(t for t, h in holders.items() if len(h) > 1)

    agreed = True
    for comp in graph_components(nbrs):
        members = {agents[p].agent_id for p in comp}
        expected = np.array(
            [next((a for a in holders[t] if a in members), NO_WINNER) for t in task_ids], dtype=np.int64
        )
        if any(not np.array_equal(states[p].z, expected) for p in comp):
            agreed = False
    return CBBAResult(
        paths=paths,
        bundles=bundles,
        winners=winners,
        conflicts=conflicts,
        rounds=rounds,
        rounds_to_converge=last_change,
        converged=converged,
        agreed=agreed,
        round_bound=bound,
        states=tuple(states),
    )


def sequential_greedy(agents: Sequence[AgentSpec], tasks: Sequence[Task], score: Score) -> Assignment:
    """Centralised sequential greedy assignment (SGA), the CBBA oracle.

    Repeatedly pick, over all agents with room in their bundle and all their allowed
    unassigned tasks, the (agent, task) with the best marginal score at its best
    insertion (ties within BID_EPS: lower agent id, then lower task id); insert it;
    stop when no finite score remains. Raw scores, no bid warping.
    """
    table = TaskTable.from_tasks(tasks)
    _check_agents(agents, table)
    order_agents = sorted(agents, key=lambda a: a.agent_id)
    paths: dict[int, list[int]] = {a.agent_id: [] for a in order_agents}
    assigned = np.zeros(table.n, dtype=bool)
    bids = {int(t): NO_BID for t in table.ids}
    winners = {int(t): NO_WINNER for t in table.ids}
    allowed = {a.agent_id: table.positions(a.allowed) for a in order_agents}
    order = []
    while True:
        best = None  # (bid, agent, task position, insertion index)
        for a in order_agents:
            limit = table.n if a.max_bundle is None else a.max_bundle
            if len(paths[a.agent_id]) >= limit:
                continue
            cand = allowed[a.agent_id][~assigned[allowed[a.agent_id]]]
            if cand.size == 0:
                continue
            raw, ins = score.best_insertions(a, table.positions(paths[a.agent_id]), table, cand)
            ok = np.flatnonzero(np.isfinite(raw))
            if ok.size == 0:
                continue
            k = ok[_pick(raw[ok])]
            if best is None or raw[k] > best[0] + BID_EPS:
                best = (float(raw[k]), a.agent_id, int(cand[k]), int(ins[k]))
        if best is None:
            break
        bid, aid, pos, ins = best
        tid = int(table.ids[pos])
        paths[aid].insert(ins, tid)
        assigned[pos] = True
        bids[tid], winners[tid] = bid, aid
        order.append((aid, tid))
    return Assignment(
        paths={a: tuple(p) for a, p in paths.items()},
        winners=winners,
        bids=bids,
        order=tuple(order),
    )
