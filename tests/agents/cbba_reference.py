"""Reference drivers of CBBA that only the tests use: the synchronous round driver
(``run_cbba``), the centralised sequential greedy oracle (``sequential_greedy``, SGA),
communication-graph helpers, a whole-path feasibility check and the single-candidate
form of a score. Theorem 1 of Choi, Brunet, How (2009): with a DMG score and
a connected graph of diameter D, synchronous CBBA converges within min(N_t, L_t N_a) D
rounds to the SGA assignment.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dpdp.agents.cbba import (
    NO_WINNER,
    AgentState,
    _pick,
    bundle_phase,
    consensus_phase,
    initial_state,
    make_message,
    same_decisions,
)
from dpdp.agents.cbba_tasks import BID_EPS, NO_BID, AgentSpec, Score, Task, TaskTable
from dpdp.protocol.geometry import arc_between, leg_feasible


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


def path_feasible(agent: AgentSpec, path: Sequence[Task], n_segments: int) -> bool:
    """True when ``path`` is in (arrival_time, task_id) order and every leg satisfies
    d(prev, s_j) / speed <= t_j - t_prev, starting from the agent's start at t = 0."""
    prev_seg, prev_t, prev_key = None, 0.0, None
    for task in path:
        key = (task.arrival_time, task.task_id)
        if prev_key is not None and not prev_key < key:
            return False
        d = (
            agent.first_leg(task.segment, n_segments)
            if prev_seg is None
            else arc_between(prev_seg, task.segment, n_segments)
        )
        if not leg_feasible(d, agent.speed, task.arrival_time - prev_t):
            return False
        prev_seg, prev_t, prev_key = task.segment, task.arrival_time, key
    return True


def best_insertion(score: Score, agent: AgentSpec, path: Sequence[Task], task: Task) -> tuple[float, int]:
    """Single-candidate form of ``score.best_insertions`` on Task objects: (bid, insertion index)."""
    table = TaskTable.from_tasks([*path, task])
    bids, idx = score.best_insertions(
        agent, table.positions([t.task_id for t in path]), table, table.positions([task.task_id])
    )
    return float(bids[0]), int(idx[0])
