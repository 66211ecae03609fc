"""CBBA's problem and scores (Choi, Brunet, How, IEEE T-RO 25(4), 2009), for the d-PDP.

A task is an intruder with a perimeter segment s_j and an arrival time t_j (seconds).
Agent (defender) i starts at time 0 at angle a_i (``AgentSpec.start_angle``; default the
centre of its segment S_i) and moves at most ``speed`` rad/s along the unit circle. A
path (ordered task list) is *feasible* when its tasks are in arrival-time order (ties by
task id) and each is reachable in time from the previous one's segment centre, the
first from the start angle (t_prev = 0):

    d(prev, s_j) / speed <= t_j - t_prev   (protocol.geometry.leg_feasible: the world's
                                            rule and tolerance, so a feasible path is
                                            exactly one the world's controller flies)

Scores (larger is better, ``NO_BID`` = -inf when no feasible insertion exists):

- ``PriorityScore`` (DMG): c_ij = B p_ij + R - d(a_i, s_j) - u t_j, a path-independent
  value counted only when the time-order insertion keeps the path feasible: p_ij is agent
  i's confidence that task j is its own (its classifier's, 0 where it has none), B the
  bonus it is worth (rad), u the urgency (rad/s: an earlier arrival is worth more).
  Adding tasks only removes feasible insertions (a leg through a new task is no shorter
  than the leg it replaces: the triangle inequality of arcs, exact up to the feasibility
  tolerance of 1e-9 s per leg), so marginal gains never increase: CBBA equals SGA
  (property test in tests/agents/test_cbba.py). With B = u = 0 it is the plain distance
  reward R - d.
- ``PaperCostScore`` (the paper's eq. l_ij = l_eff_j * arc(S'_i, s_j), lowest cost wins):
  bid = B - l_eff_ij * arc(S'_i, s_j) with S'_i the segment the defender starts that leg
  from (the task before the insertion point, or its start). Not DMG (the leg's start
  changes with the path), so bids are warped: no new bid may exceed a bid already in
  the bundle (Johnson, Ponda, Choi, How 2012). Warping restores convergence and
  conflict-freeness but the result need not equal SGA.

The per-agent state machine is ``agents.cbba``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar

import numpy as np

from dpdp.protocol.geometry import FEASIBILITY_TOL, arc_between1, arc_from_angle, arc_from_angle1, segment_centre

__all__ = [
    "NO_BID",
    "BID_EPS",
    "Task",
    "AgentSpec",
    "TaskTable",
    "Score",
    "PriorityScore",
    "PaperCostScore",
    "insertion",
]

_TWO_PI = 2.0 * math.pi

NO_BID: float = -math.inf
"""Marginal score of a task that cannot be inserted feasibly."""

BID_EPS: float = 1e-9
"""Bids within BID_EPS of each other are equal; the lower agent (or task) id wins."""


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
    ``speed`` (rad/s, > 0), ``allowed`` task ids it may bid on (stored sorted, unique),
    ``max_bundle`` L_t (tasks, >= 1; None = unlimited) and ``start_angle`` (rad; None:
    the centre of ``start_segment``), where its first leg starts."""

    agent_id: int
    start_segment: int
    speed: float
    allowed: tuple[int, ...]
    max_bundle: int | None = None
    start_angle: float | None = None

    def __post_init__(self) -> None:
        if int(self.agent_id) != self.agent_id or self.agent_id < 0:
            raise ValueError(f"agent_id must be a non-negative int, got {self.agent_id!r}")
        if int(self.start_segment) != self.start_segment or self.start_segment < 0:
            raise ValueError(f"start_segment must be a non-negative int, got {self.start_segment!r}")
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ValueError(f"speed must be finite and > 0 rad/s, got {self.speed!r}")
        if self.max_bundle is not None and (int(self.max_bundle) != self.max_bundle or self.max_bundle < 1):
            raise ValueError(f"max_bundle must be None or an int >= 1, got {self.max_bundle!r}")
        if self.start_angle is not None and not math.isfinite(self.start_angle):
            raise ValueError(f"start_angle must be finite, got {self.start_angle!r}")
        allowed = tuple(sorted({int(t) for t in self.allowed}))
        object.__setattr__(self, "agent_id", int(self.agent_id))
        object.__setattr__(self, "start_segment", int(self.start_segment))
        object.__setattr__(self, "speed", float(self.speed))
        object.__setattr__(self, "allowed", allowed)

    def first_leg(self, segments, n_segments: int) -> np.ndarray:
        """Distance (rad) from the start angle (default: the start segment's centre) to the
        centre of each of ``segments`` (``protocol.geometry.arc_from_angle``, as the world)."""
        return arc_from_angle(self.start(n_segments), segments, n_segments)

    def first_leg1(self, segment: int, n_segments: int) -> float:
        """``first_leg`` of one segment (int), as a float (kept per segment: the start
        never changes)."""
        memo = self.__dict__.setdefault("_first_legs", {})
        key = (segment, n_segments)
        arc = memo.get(key)
        if arc is None:
            arc = memo[key] = arc_from_angle1(self.start(n_segments), segment, n_segments)
        return arc

    def start(self, n_segments: int) -> float:
        """Where the first leg starts (rad): ``start_angle``, or the start segment's centre."""
        if self.start_angle is None:
            return float(segment_centre(self.start_segment, n_segments))
        return float(self.start_angle)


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

    @cached_property
    def row(self) -> dict[int, int]:
        """Row of each task id."""
        return {t: p for p, t in enumerate(self.key)}

    @cached_property
    def rows(self) -> tuple[tuple[int, int, float], ...]:
        """(task id, segment, arrival time) of each row, as plain Python numbers."""
        return tuple(zip(self.key, self.segments.tolist(), self.times.tolist()))

    @classmethod
    def from_tasks(cls, tasks: Sequence[Task]) -> TaskTable:
        """The table of ``tasks`` (any order)."""
        return cls.from_rows([(t.task_id, t.segment, t.arrival_time) for t in tasks])

    @classmethod
    def from_rows(cls, rows: Sequence[tuple[int, int, float]]) -> TaskTable:
        """The table of (task id, segment, arrival time s) rows in any order, each checked as
        ``Task`` checks its fields (Python ints and floats as they are, without making Tasks)."""
        ordered = sorted(rows)
        for tid, seg, t in ordered:
            if type(tid) is not int or type(seg) is not int or type(t) is not float:
                ordered = [(x.task_id, x.segment, x.arrival_time) for x in (Task(*r) for r in ordered)]
                break
            if tid < 0 or seg < 0 or not (0.0 <= t < math.inf):
                Task(tid, seg, t)  # raises the error naming the field
        key = tuple(r[0] for r in ordered)
        if len(set(key)) != len(key):
            raise ValueError("task ids must be unique")
        segs = [r[1] for r in ordered]
        times = [r[2] for r in ordered]
        table = cls(
            _readonly(np.array(key, dtype=np.int64)),
            _readonly(np.array(segs, dtype=np.int64)),
            _readonly(np.array(times, dtype=np.float64)),
            key,
        )
        table.__dict__["rows"] = tuple(zip(key, segs, times))
        return table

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


# --------------------------------------------------------------------------- scores


def insertion(
    agent: AgentSpec, path_pos: Sequence[int], table: TaskTable, cand: int, n_segments: int
) -> tuple[bool, int, int]:
    """Insert candidate row ``cand`` into a time-ordered path at its arrival-time position.

    ``path_pos`` are rows of ``table`` (the path, already feasible). Returns (feasible,
    insertion index, previous segment S'_i). The index is the number of path tasks ordered
    before the candidate by (arrival_time, task_id); feasible means both the leg into the
    candidate (from the previous task's segment, or the start angle at t = 0) and the leg
    out of it to the next path task satisfy arc / speed <= time difference
    (``protocol.geometry.leg_feasible1``).
    """
    rows = table.rows
    cid, cs, ct = rows[cand]
    idx = 0
    for p in path_pos:
        pid, _, pt = rows[p]
        if pt < ct or (pt == ct and pid < cid):
            idx += 1
    # the legs' rules inlined (protocol.geometry.arc_between1, leg_feasible1: the same
    # operations in the same order): this runs for every candidate of every bundle step
    speed, w = agent.speed, _TWO_PI / n_segments
    if idx == 0:
        prev_seg = agent.start_segment
        ok = agent.first_leg1(cs, n_segments) / speed <= ct + FEASIBILITY_TOL
    else:
        _, prev_seg, prev_t = rows[path_pos[idx - 1]]
        d = (cs - prev_seg) % n_segments
        ok = min(d, n_segments - d) * w / speed <= (ct - prev_t) + FEASIBILITY_TOL
    if ok and idx < len(path_pos):
        _, ns, nt = rows[path_pos[idx]]
        d = (ns - cs) % n_segments
        ok = min(d, n_segments - d) * w / speed <= (nt - ct) + FEASIBILITY_TOL
    return ok, idx, prev_seg


class Score(ABC):
    """Marginal score of adding tasks to an agent's path; larger is better.

    ``warp_bids``: when True the bundle phase caps each new bid at the smallest bid
    already in the agent's bundle (bid warping, for scores that are not DMG).
    """

    warp_bids: bool = False
    #: True when a candidate's score is the same wherever it is inserted feasibly (only
    #: feasibility depends on the path): then ``value`` gives it, and ``best_insertion``
    #: returns exactly ``value`` or ``NO_BID``. The bundle phase then tries candidates from
    #: the best value down and stops at the first that qualifies (``agents.cbba.bundle_phase``).
    path_independent: ClassVar[bool] = False

    def value(self, agent: AgentSpec, table: TaskTable, cand: int) -> float:
        """The score of candidate row ``cand`` wherever it is feasibly inserted (only for a
        ``path_independent`` score)."""
        raise NotImplementedError(f"{type(self).__name__} is not path independent")

    def ranked(self, agent: AgentSpec, table: TaskTable) -> tuple[tuple[float, int], ...]:
        """(value, row) of every task ``agent`` may bid on whose ``value`` is finite, best
        value first, then by row (task id): the order in which the bundle phase tries a
        ``path_independent`` score's candidates. The values depend on neither the path nor
        the round, so the ranking is computed once per (agent, table) and kept with this
        score (a decision's score lives as long as its auction; a subclass keeps a
        ``__dict__``), keyed by the identity of the agent and the table."""
        memo = self.__dict__.setdefault("_ranked", {})
        key = (id(agent), id(table))
        hit = memo.get(key)
        if hit is not None and hit[0] is agent and hit[1] is table:
            return hit[2]
        row = table.row
        ranked = tuple(
            sorted(
                (
                    (v, pos)
                    for pos in (row[t] for t in agent.allowed)
                    if math.isfinite(v := self.value(agent, table, pos))
                ),
                key=lambda vp: (-vp[0], vp[1]),
            )
        )
        if len(memo) >= 256:  # one decision's agents and tables; keep it bounded anyway
            memo.clear()
        memo[key] = (agent, table, ranked)
        return ranked

    def fits(self, agent: AgentSpec, path_pos: Sequence[int], table: TaskTable, cand: int) -> tuple[bool, int]:
        """Whether candidate row ``cand`` has a feasible insertion into the path and its
        index (``best_insertion`` without the score; a ``path_independent`` score's score
        there is its ``value``)."""
        raw, idx = self.best_insertion(agent, path_pos, table, cand)
        return raw != NO_BID, idx

    @abstractmethod
    def best_insertion(
        self, agent: AgentSpec, path_pos: Sequence[int], table: TaskTable, cand: int
    ) -> tuple[float, int]:
        """Best marginal score (``NO_BID`` if no feasible insertion) of candidate row
        ``cand`` of ``table`` and its insertion index into the path, given the agent's
        current path (rows ``path_pos``, a list of ints)."""

    def best_insertions(
        self, agent: AgentSpec, path_pos: np.ndarray, table: TaskTable, cand_pos: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``best_insertion`` of every candidate row ``cand_pos``: scores (float64) and
        insertion indices (int64)."""
        path = [int(p) for p in np.asarray(path_pos).reshape(-1)]
        best = [self.best_insertion(agent, path, table, int(c)) for c in np.asarray(cand_pos).reshape(-1)]
        return (
            np.array([b for b, _ in best], dtype=np.float64).reshape(-1),
            np.array([i for _, i in best], dtype=np.int64).reshape(-1),
        )


@dataclass(frozen=True)
class PriorityScore(Score):
    """DMG score (module doc): c_ij = bonus * p_ij + reward - d(start_i, s_j) - urgency * t_j
    if the task can be inserted into the time-ordered path feasibly, else ``NO_BID``.

    ``confidence[agent_id][task_id]`` is p_ij (>= 0; missing: 0); ``bonus`` (rad) and
    ``urgency`` (rad/s) are >= 0. Path independent, so the marginal gain of a task never
    grows as the path grows. ``reward`` > pi keeps the distance part positive.
    """

    confidence: Mapping[int, Mapping[int, float]] = field(default_factory=dict)
    n_segments: int = 36
    bonus: float = 0.0
    urgency: float = 0.0
    reward: float = 2.0 * math.pi
    warp_bids: ClassVar[bool] = False
    path_independent: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if self.n_segments < 1:
            raise ValueError("n_segments must be >= 1")
        if not (math.isfinite(self.reward) and self.reward > math.pi):
            raise ValueError(f"reward must be finite and > pi, got {self.reward!r}")
        for name in ("bonus", "urgency"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        for agent_id in sorted(self.confidence):
            for task_id, v in sorted(self.confidence[agent_id].items()):
                if not (math.isfinite(v) and v >= 0):
                    raise ValueError(f"confidence[{agent_id}][{task_id}]={v!r} must be finite and >= 0")

    def value(self, agent, table, cand):
        tid, seg, t = table.rows[cand]
        value = self.reward - agent.first_leg1(seg, self.n_segments)
        if self.urgency:
            value = value - self.urgency * t
        if self.bonus:
            value = value + self.bonus * self.confidence.get(agent.agent_id, {}).get(tid, 0.0)
        return value

    def best_insertion(self, agent, path_pos, table, cand):
        ok, idx, _ = insertion(agent, path_pos, table, cand, self.n_segments)
        return (self.value(agent, table, cand) if ok else NO_BID), idx

    def fits(self, agent, path_pos, table, cand):
        ok, idx, _ = insertion(agent, path_pos, table, cand, self.n_segments)
        return ok, idx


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

    def best_insertion(self, agent, path_pos, table, cand):
        ok, idx, prev_seg = insertion(agent, path_pos, table, cand, self.n_segments)
        tid, seg, _ = table.rows[cand]
        try:
            lw = float(self.l_eff.get(agent.agent_id, {})[tid])
        except KeyError:
            raise KeyError(f"no l_eff for agent {agent.agent_id}, task {tid}") from None
        if not ok:
            return NO_BID, idx
        return self.base - lw * arc_between1(prev_seg, seg, self.n_segments), idx
