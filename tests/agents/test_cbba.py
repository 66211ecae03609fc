"""CBBA: consensus table, bundle release, convergence, equality with SGA, paper cost."""

import math
import random
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest
from cbba_reference import (
    best_insertion,
    graph_components,
    graph_diameter,
    neighbour_lists,
    path_feasible,
    round_bound,
    run_cbba,
    sequential_greedy,
)

from dpdp.agents.cbba import (
    NO_WINNER,
    CBBAMessage,
    _table_action,
    bundle_phase,
    consensus_phase,
    initial_state,
    make_message,
    same_decisions,
)
from dpdp.agents.cbba_tasks import BID_EPS, NO_BID, AgentSpec, PaperCostScore, PriorityScore, Task, TaskTable

N_SEG = 36
W = 2 * math.pi / N_SEG
DMG = PriorityScore(n_segments=N_SEG)  # the plain distance reward 2 pi - d
LEAVE, UPDATE, RESET = 0, 1, 2


# --------------------------------------------------------------------------- helpers


def random_instance(rng, n_agents=None, n_tasks=None, max_bundle=None):
    na = int(rng.integers(2, 9)) if n_agents is None else n_agents
    nt = int(rng.integers(5, 31)) if n_tasks is None else n_tasks
    segs = rng.choice(N_SEG, size=nt, replace=False)
    times = rng.uniform(0.0, 8.0, nt)
    tasks = [Task(int(10 + 3 * j), int(segs[j]), float(times[j])) for j in range(nt)]
    starts = rng.choice(N_SEG, size=na, replace=False)
    ids = rng.permutation(np.arange(na) * 2 + 1)  # non-contiguous ids, unsorted order
    agents = []
    for a in range(na):
        p = rng.uniform(0.3, 1.0)
        allowed = tuple(t.task_id for t in tasks if rng.random() < p)
        agents.append(AgentSpec(int(ids[a]), int(starts[a]), float(rng.uniform(1.0, 1.4)), allowed, max_bundle))
    return agents, tasks


def complete(n):
    return np.ones((n, n), bool)


def line(n):
    return [[j for j in (a - 1, a + 1) if 0 <= j < n] for a in range(n)]


def ring(n):
    return [sorted({(a - 1) % n, (a + 1) % n} - {a}) for a in range(n)]


def random_connected(rng, n):
    adj = np.zeros((n, n), bool)
    order = rng.permutation(n)
    for p in range(1, n):  # random spanning tree, then extra edges
        q = order[int(rng.integers(0, p))]
        adj[order[p], q] = adj[q, order[p]] = True
    extra = rng.random((n, n)) < 0.2
    adj |= extra | extra.T
    np.fill_diagonal(adj, False)
    return adj


def check_result(res, agents, tasks):
    """Conflict-free, agreed, feasible paths, bundles = paths as sets."""
    by_id = {t.task_id: t for t in tasks}
    assert res.converged
    assert res.agreed
    assert res.conflicts == ()
    assert res.rounds_to_converge <= res.round_bound
    held = [t for p in res.paths.values() for t in p]
    assert len(held) == len(set(held))
    for a in agents:
        path = res.paths[a.agent_id]
        assert sorted(path) == sorted(res.bundles[a.agent_id])
        assert set(path) <= set(a.allowed)
        assert path_feasible(a, [by_id[t] for t in path], N_SEG)
        for t in path:
            assert res.winners[t] == a.agent_id
    for t, w in res.winners.items():
        assert w == NO_WINNER or t in res.paths[w]


def stale_block_explains(res, sga, agents, tasks, score):
    """Explain a CBBA != SGA outcome by the known stale-bid blocking effect.

    The first SGA pick (a, j*) that CBBA lacks must be blocked in agent a's converged
    path by tasks a ranks below j* (bid less than c(a, j*), or equal and a higher id) (added while j* looked won by an agent
    whose bid was later released): with them j* is infeasible for a, without them it
    is feasible. Everything SGA picked before (a, j*) must agree.
    """
    by_id = {t.task_id: t for t in tasks}
    spec = {a.agent_id: a for a in agents}
    k = next(n for n, (a, j) in enumerate(sga.order) if res.winners[j] != a)
    a, j = sga.order[k]
    for a2, j2 in sga.order[:k]:
        assert res.winners[j2] == a2
    state = next(s for s in res.states if s.agent_id == a)
    ypos = {t: p for p, t in enumerate(state.task_ids)}
    path = res.paths[a]
    bid_star = sga.bids[j]
    low = [
        t
        for t in path
        if state.y[ypos[t]] < bid_star - BID_EPS or (abs(state.y[ypos[t]] - bid_star) <= BID_EPS and t > j)
    ]
    high = [by_id[t] for t in path if t not in low]
    blocked, _ = best_insertion(score, spec[a], [by_id[t] for t in path], by_id[j])
    free, _ = best_insertion(score, spec[a], high, by_id[j])
    return bool(low) and blocked == NO_BID and free == pytest.approx(bid_star)


def check_against_sga(res, agents, tasks, score):
    sga = sequential_greedy(agents, tasks, score)
    if dict(res.paths) == dict(sga.paths):
        return True
    assert stale_block_explains(res, sga, agents, tasks, score)
    return False


# --------------------------------------------------------------------------- Table 1


def test_table_rows_sender_thinks_itself():
    s_k, s_i, pos = [5.0, 5.0, 5.0, 5.0], [5.0, 5.0, 3.0, 5.0], {0: 0, 1: 1, 2: 2, 3: 3}
    i, k = 0, 1
    assert _table_action(i, k, 2.0, k, 1.0, i, s_k, s_i, pos) == UPDATE  # outbids me
    assert _table_action(i, k, 1.0, k, 2.0, i, s_k, s_i, pos) == LEAVE
    assert _table_action(i, k, 1.0, k, 1.0, i, s_k, s_i, pos) == LEAVE  # tie: lower id 0 keeps it
    assert _table_action(1, 0, 1.0, 0, 1.0, 1, s_k, s_i, pos) == UPDATE  # tie: sender 0 < 1
    assert _table_action(i, k, 0.5, k, 9.0, k, s_k, s_i, pos) == UPDATE
    assert _table_action(i, k, 0.5, k, 0.0, NO_WINNER, s_k, s_i, pos) == UPDATE
    # receiver thinks m = 2; sender fresher on m (5 > 3): update even with a lower bid
    assert _table_action(i, k, 0.5, k, 9.0, 2, s_k, s_i, pos) == UPDATE
    # receiver thinks m = 3, not fresher: update only on a better bid
    assert _table_action(i, k, 0.5, k, 9.0, 3, s_k, s_i, pos) == LEAVE
    assert _table_action(i, k, 9.5, k, 9.0, 3, s_k, s_i, pos) == UPDATE


def test_table_rows_sender_thinks_receiver():
    s_k, s_i, pos = [5.0, 5.0, 5.0, 5.0], [5.0, 5.0, 3.0, 5.0], {0: 0, 1: 1, 2: 2, 3: 3}
    i, k = 0, 1
    assert _table_action(i, k, 4.0, i, 3.0, i, s_k, s_i, pos) == LEAVE
    assert _table_action(i, k, 4.0, i, 3.0, k, s_k, s_i, pos) == RESET
    assert _table_action(i, k, 4.0, i, 3.0, 2, s_k, s_i, pos) == RESET  # fresher on m=2
    assert _table_action(i, k, 4.0, i, 3.0, 3, s_k, s_i, pos) == LEAVE
    assert _table_action(i, k, 4.0, i, 0.0, NO_WINNER, s_k, s_i, pos) == LEAVE


def test_table_rows_sender_thinks_third_agent():
    pos = {0: 0, 1: 1, 2: 2, 3: 3}
    i, k, m, n = 0, 1, 2, 3
    fresh_m = [5.0, 5.0, 5.0, 2.0]  # sender: fresher on m only (receiver below)
    s_i = [5.0, 5.0, 3.0, 3.0]
    assert _table_action(i, k, 2.0, m, 1.0, i, fresh_m, s_i, pos) == UPDATE
    assert _table_action(i, k, 1.0, m, 2.0, i, fresh_m, s_i, pos) == LEAVE
    assert _table_action(i, k, 2.0, m, 1.0, i, s_i, s_i, pos) == LEAVE  # not fresher
    assert _table_action(i, k, 2.0, m, 1.0, k, fresh_m, s_i, pos) == UPDATE
    assert _table_action(i, k, 2.0, m, 1.0, k, s_i, s_i, pos) == RESET
    assert _table_action(i, k, 2.0, m, 1.0, m, fresh_m, s_i, pos) == UPDATE
    assert _table_action(i, k, 2.0, m, 1.0, m, s_i, s_i, pos) == LEAVE
    assert _table_action(i, k, 2.0, m, 0.0, NO_WINNER, fresh_m, s_i, pos) == UPDATE
    assert _table_action(i, k, 2.0, m, 0.0, NO_WINNER, s_i, s_i, pos) == LEAVE
    # receiver thinks n = 3
    both = [5.0, 5.0, 5.0, 5.0]
    assert _table_action(i, k, 1.0, m, 2.0, n, both, s_i, pos) == UPDATE  # fresher on m and n
    assert _table_action(i, k, 3.0, m, 2.0, n, fresh_m, s_i, pos) == UPDATE  # fresher m, better bid
    assert _table_action(i, k, 1.0, m, 2.0, n, fresh_m, s_i, pos) == LEAVE  # fresher m, worse bid
    fresh_n_old_m = [5.0, 5.0, 1.0, 5.0]  # sender fresher on n, older on m
    assert _table_action(i, k, 3.0, m, 2.0, n, fresh_n_old_m, s_i, pos) == RESET
    assert _table_action(i, k, 3.0, m, 2.0, n, [5.0, 5.0, 3.0, 5.0], s_i, pos) == LEAVE  # equal on m


def test_table_rows_sender_knows_no_winner():
    s_k, s_i, pos = [5.0, 5.0, 5.0, 5.0], [5.0, 5.0, 3.0, 5.0], {0: 0, 1: 1, 2: 2, 3: 3}
    i, k = 0, 1
    assert _table_action(i, k, 0.0, NO_WINNER, 3.0, i, s_k, s_i, pos) == LEAVE
    assert _table_action(i, k, 0.0, NO_WINNER, 3.0, k, s_k, s_i, pos) == UPDATE
    assert _table_action(i, k, 0.0, NO_WINNER, 3.0, 2, s_k, s_i, pos) == UPDATE
    assert _table_action(i, k, 0.0, NO_WINNER, 3.0, 3, s_k, s_i, pos) == LEAVE
    assert _table_action(i, k, 0.0, NO_WINNER, 0.0, NO_WINNER, s_k, s_i, pos) == LEAVE


# --------------------------------------------------------------------------- phases


def _state(agent_id, task_ids, agent_ids, y, z, s, bundle, path):
    st = initial_state(agent_id, task_ids, agent_ids)
    return type(st)(
        agent_id, st.task_ids, st.agent_ids, np.array(y, float), np.array(z), np.array(s, float), bundle, path
    )


def test_release_first_outbid_task_and_later_ones():
    # agent 0 added 1, 2, 3 (path order by time 3, 1, 2); agent 1 outbids it on task 2
    st = _state(0, [1, 2, 3, 4], [0, 1], [5.0, 4.0, 3.0, 0.0], [0, 0, 0, -1], [0.0, 0.0], (1, 2, 3), (3, 1, 2))
    msg = CBBAMessage(1, (0.0, 4.5, 3.5, 2.0), (-1, 1, 1, 1), (0.0, 0.0))
    out = consensus_phase(st, [msg], now=1.0)
    # task 1: sender knows no winner, receiver thinks itself -> leave (still its own)
    # task 2: outbid -> (4.5, 1); task 3: outbid too -> (3.5, 1); task 4: update to (2, 1)
    assert out.bundle == (1,)
    assert out.path == (1,)
    np.testing.assert_array_equal(out.z, [0, 1, 1, 1])
    np.testing.assert_allclose(out.y, [5.0, 4.5, 3.5, 2.0])
    np.testing.assert_array_equal(out.s, [1.0, 1.0])


def test_release_resets_later_tasks_still_believed_won():
    st = _state(0, [1, 2, 3], [0, 1], [5.0, 4.0, 3.0], [0, 0, 0], [0.0, 0.0], (1, 2, 3), (2, 3, 1))
    msg = CBBAMessage(1, (6.0, 0.0, 0.0), (1, -1, -1), (0.0, 0.0))
    out = consensus_phase(st, [msg], now=1.0)
    assert out.bundle == () and out.path == ()
    np.testing.assert_array_equal(out.z, [1, -1, -1])  # 2, 3 reset (were still "mine")
    np.testing.assert_allclose(out.y, [6.0, 0.0, 0.0])


def test_release_keeps_path_order_of_survivors():
    st = _state(0, [1, 2, 3], [0, 1], [5.0, 4.0, 3.0], [0, 0, 0], [0.0, 0.0], (1, 2, 3), (2, 1, 3))
    msg = CBBAMessage(1, (0.0, 0.0, 9.0), (-1, -1, 1), (0.0, 0.0))
    out = consensus_phase(st, [msg], now=1.0)
    assert out.bundle == (1, 2) and out.path == (2, 1)


def test_timestamps_refresh_direct_now_others_max():
    st = _state(0, [1], [0, 1, 2, 3], [0.0], [-1], [0.0, 0.0, 0.0, 4.0], (), ())
    m1 = CBBAMessage(1, (0.0,), (-1,), (2.0, 2.0, 7.0, 1.0))
    m2 = CBBAMessage(2, (0.0,), (-1,), (2.0, 3.0, 2.0, 6.0))
    out = consensus_phase(st, [m2, m1], now=9.0)
    np.testing.assert_array_equal(out.s, [9.0, 9.0, 9.0, 6.0])


def test_multi_hop_timestamp_rule_uses_sent_stamps():
    # Receiver 0 thinks 2 wins (old info, s_0[2]=1); sender 1 relays fresher news (s_1[2]=3)
    # that 3 wins at a lower bid: rule "m | n": fresher on m=3? s_1[3]=3 > s_0[3]=0 and on
    # n=2: 3 > 1 -> update, although the bid is lower.
    st = _state(0, [7], [0, 1, 2, 3], [5.0], [2], [0.0, 0.0, 1.0, 0.0], (), ())
    msg = CBBAMessage(1, (4.0,), (3,), (0.0, 3.0, 3.0, 3.0))
    out = consensus_phase(st, [msg], now=4.0)
    assert out.z[0] == 3 and out.y[0] == 4.0


def test_message_order_does_not_matter():
    py = random.Random(5)
    for seed in range(30):
        agents, tasks = random_instance(np.random.default_rng(seed), n_agents=5)
        table = TaskTable.from_tasks(tasks)
        ids = [a.agent_id for a in agents]
        states = [initial_state(a.agent_id, table.key, ids) for a in agents]
        for r in range(1, 4):
            states = [bundle_phase(s, a, table, DMG) for s, a in zip(states, agents)]
            msgs = [make_message(s) for s in states]
            new = []
            for p, s in enumerate(states):
                received = [msgs[q] for q in range(len(agents)) if q != p]
                ref = consensus_phase(s, received, float(r))
                for _ in range(3):
                    py.shuffle(received)
                    out = consensus_phase(s, received, float(r))
                    assert same_decisions(out, ref) and np.array_equal(out.s, ref.s)
                new.append(ref)
            states = new


def test_priority_score_has_diminishing_marginal_gains_a_new_task_only_removes_insertions():
    """CBBA's convergence to SGA needs DMG (agents.cbba_tasks module doc): a task k added to
    a feasible path never makes a candidate j feasible that was not, nor raises its value.
    It holds by the triangle inequality: a leg through k is no shorter than the one it
    replaces. 400 random instances (with and without a start angle off the centres), every
    (j, k) pair of tasks outside a greedily built path, with and without bonus and urgency."""
    rng = np.random.default_rng(20261212)
    checked = made_feasible = 0
    for case in range(400):
        n = int(rng.choice([12, 36, 70]))
        nt = int(rng.integers(4, 14))
        tasks = [Task(j, int(rng.integers(n)), float(rng.uniform(0.0, 6.0))) for j in range(nt)]
        table = TaskTable.from_tasks(tasks)
        angle = float(rng.uniform(0, 2 * math.pi)) if case % 2 else None
        agent = AgentSpec(0, int(rng.integers(n)), float(rng.uniform(0.3, 2.0)), tuple(range(nt)), start_angle=angle)
        conf = {0: {j: float(rng.uniform(0, 1)) for j in range(nt)}}
        score = (
            PriorityScore(conf, n, float(rng.uniform(0, 3)), float(rng.uniform(0, 0.5)))
            if case % 3
            else PriorityScore(n_segments=n)
        )
        path: list[int] = []
        for j in rng.permutation(nt)[: int(rng.integers(0, nt))]:
            value, idx = score.best_insertion(agent, path, table, int(j))
            if value != NO_BID:
                path.insert(idx, int(j))
        outside = [j for j in range(nt) if j not in path]
        for k in outside:
            k_value, k_idx = score.best_insertion(agent, path, table, k)
            if k_value == NO_BID:
                continue
            longer = path[:k_idx] + [k] + path[k_idx:]
            assert path_feasible(agent, [tasks[table.key[p]] for p in longer], n)
            for j in outside:
                if j == k:
                    continue
                before, _ = score.best_insertion(agent, path, table, j)
                after, _ = score.best_insertion(agent, longer, table, j)
                assert after <= before, (case, j, k, before, after)
                checked += 1
                made_feasible += before != NO_BID and after == NO_BID
    assert checked > 2000 and made_feasible > 100  # many pairs, and k often does remove j's insertion


def test_bundle_phase_hand_built_dmg():
    # start segment 0, speed 1 rad/s; tasks: A seg 3 at t=1 (arc 3w=0.52: ok),
    # B seg 18 at t=2 (arc pi from A: needs 2.6 s > 1 s: infeasible after A),
    # C seg 6 at t=3 (from A: 3w=0.52 <= 2 s: ok)
    tasks = [Task(1, 3, 1.0), Task(2, 18, 2.0), Task(3, 6, 3.0)]
    agent = AgentSpec(0, 0, 1.0, (1, 2, 3))
    table = TaskTable.from_tasks(tasks)
    st = bundle_phase(initial_state(0, table.key, [0]), agent, table, DMG)
    # values 2pi - arc: A 2pi-3w, B pi (B alone infeasible: pi/1 > 2 s), C 2pi-6w
    assert st.bundle == (1, 3) and st.path == (1, 3)
    np.testing.assert_allclose(st.y, [2 * math.pi - 3 * W, 0.0, 2 * math.pi - 6 * W])
    np.testing.assert_array_equal(st.z, [0, -1, 0])


def test_bundle_phase_respects_known_winner_and_limit():
    tasks = [Task(1, 1, 5.0), Task(2, 2, 5.5), Task(3, 3, 6.0)]
    agent = AgentSpec(4, 0, 1.0, (1, 2, 3), max_bundle=1)
    table = TaskTable.from_tasks(tasks)
    st = initial_state(4, table.key, [2, 4])
    st = type(st)(4, st.task_ids, st.agent_ids, (99.0, 0.0, 0.0), (2, -1, -1), st.s, (), ())
    out = bundle_phase(st, agent, table, DMG)
    assert out.bundle == (2,)  # task 1 held by agent 2 with a higher bid; limit 1
    # equal bid: lower agent id keeps it
    st2 = type(st)(4, st.task_ids, st.agent_ids, (2 * math.pi - W, 0.0, 0.0), (2, -1, -1), st.s, (), ())
    assert bundle_phase(st2, agent, table, DMG).bundle == (2,)
    agent0 = AgentSpec(0, 0, 1.0, (1, 2, 3), max_bundle=1)
    st3 = initial_state(0, table.key, [0, 2])
    st3 = type(st3)(0, st3.task_ids, st3.agent_ids, (2 * math.pi - W, 0.0, 0.0), (2, -1, -1), st3.s, (), ())
    assert bundle_phase(st3, agent0, table, DMG).bundle == (1,)  # tie, 0 < 2 wins


@dataclass(frozen=True)
class _EveryCandidate(PriorityScore):
    """The same score, bundled the generic way: every candidate scored at every step."""

    path_independent: ClassVar[bool] = False


def test_bundle_phase_by_value_equals_scoring_every_candidate():
    """A path-independent score's bundle phase tries candidates best value first and stops
    at the first that qualifies (``agents.cbba._pick_by_value``); it must pick exactly what
    scoring every candidate and ``_pick`` does. 1,500 random instances: ties made on
    purpose (no bonus, no urgency: mirror segments score alike; others' bids equal to ours
    or within BID_EPS), others holding tasks, bundle limits, and a second call continuing a
    bundle; the outputs compared bit for bit."""
    rng = np.random.default_rng(20261221)
    continued = tied = 0
    for case in range(1500):
        n = int(rng.choice([12, 36, 40]))
        nt = int(rng.integers(1, 16))
        segs = rng.integers(n, size=nt)
        times = rng.choice([1.0, 2.0, 3.5], size=nt) if case % 4 == 0 else rng.uniform(0.0, 6.0, nt)
        tasks = [Task(10 + 2 * j, int(segs[j]), float(times[j])) for j in range(nt)]
        table = TaskTable.from_tasks(tasks)
        me, other = (3, 1) if case % 2 else (1, 3)
        allowed = tuple(t.task_id for t in tasks if rng.random() < 0.8)
        limit = None if case % 3 else int(rng.integers(1, 4))
        angle = float(rng.uniform(0, 2 * math.pi)) if case % 5 == 1 else None
        agent = AgentSpec(me, int(rng.integers(n)), float(rng.uniform(0.2, 2.0)), allowed, limit, start_angle=angle)
        if case % 3 == 0:
            score = PriorityScore(n_segments=n)
        else:
            conf = {me: {t.task_id: float(rng.choice([0.0, 0.5, rng.uniform(0, 1)])) for t in tasks}}
            score = PriorityScore(conf, n, float(rng.uniform(0, 2)), float(rng.choice([0.0, rng.uniform(0, 0.5)])))
        generic = _EveryCandidate(score.confidence, n, score.bonus, score.urgency)
        st = initial_state(me, table.key, sorted((me, other)))
        y, z = list(st.y), list(st.z)
        for p in range(nt):  # the other agent holds some tasks, at bids near ours (ties on purpose)
            if rng.random() < 0.4:
                v = score.value(agent, table, p)
                y[p] = v + float(rng.choice([0.0, BID_EPS / 2, -BID_EPS / 2, 0.3, -0.3]))
                z[p] = other
                tied += y[p] == v
        st = type(st)(me, st.task_ids, st.agent_ids, tuple(y), tuple(z), st.s, (), ())
        fast, slow = bundle_phase(st, agent, table, score), bundle_phase(st, agent, table, generic)
        assert (fast.bundle, fast.path) == (slow.bundle, slow.path), case
        np.testing.assert_array_equal(fast.y, slow.y)
        np.testing.assert_array_equal(fast.z, slow.z)
        if limit is not None and fast.bundle:  # continue the bundle under a larger limit
            agent2 = AgentSpec(me, agent.start_segment, agent.speed, allowed, limit + 2, start_angle=angle)
            fast2, slow2 = bundle_phase(fast, agent2, table, score), bundle_phase(slow, agent2, table, generic)
            assert (fast2.bundle, fast2.path) == (slow2.bundle, slow2.path), case
            np.testing.assert_array_equal(fast2.y, slow2.y)
            continued += len(fast2.bundle) > len(fast.bundle)
    assert continued > 50 and tied > 100


def test_a_path_independent_score_ranks_once_per_agent_and_table():
    """``Score.ranked``: the candidates by value (reward - first leg - urgency * t), best
    first; kept for the same agent and table (the bundle phase of every round of an
    auction), computed afresh for another table or agent."""
    tasks = [Task(1, 1, 1.0), Task(2, 17, 1.0), Task(3, 2, 2.0)]
    table = TaskTable.from_tasks(tasks)
    agent = AgentSpec(0, 0, 1.0, (1, 2, 3))
    score = PriorityScore(n_segments=36, urgency=0.1)
    first = score.ranked(agent, table)
    assert [row for _, row in first] == [0, 2, 1]  # tasks 1, 3, 2
    assert [v for v, _ in first] == pytest.approx(
        [2 * math.pi - W - 0.1, 2 * math.pi - 2 * W - 0.2, 2 * math.pi - 17 * W - 0.1]
    )
    assert score.ranked(agent, table) is first
    again = TaskTable.from_tasks(tasks)
    assert score.ranked(agent, again) == first and score.ranked(agent, again) is not first
    assert score.ranked(AgentSpec(0, 0, 1.0, (2,)), table) == (first[2],)


# --------------------------------------------------------------------------- drivers


def test_sga_hand_built():
    # two agents at segments 0 and 18, speed 1; tasks near each
    tasks = [Task(1, 1, 1.0), Task(2, 17, 1.0), Task(3, 2, 2.0)]
    agents = [AgentSpec(0, 0, 1.0, (1, 2, 3)), AgentSpec(1, 18, 1.0, (1, 2, 3))]
    sga = sequential_greedy(agents, tasks, DMG)
    assert sga.order == ((0, 1), (1, 2), (0, 3))
    assert dict(sga.paths) == {0: (1, 3), 1: (2,)}
    assert sga.bids[3] == pytest.approx(2 * math.pi - 2 * W)
    res = run_cbba(agents, tasks, DMG, complete(2))
    assert dict(res.paths) == dict(sga.paths)
    check_result(res, agents, tasks)


@pytest.mark.parametrize("topology", ["complete", "line", "ring", "random"])
def test_dmg_equals_sga_over_random_instances(topology):
    equal = 0
    n_runs = 200 if topology == "complete" else 60
    for seed in range(n_runs):
        rng = np.random.default_rng([seed, 17])
        agents, tasks = random_instance(rng)
        n = len(agents)
        graph = {"complete": complete, "line": line, "ring": ring}.get(topology, lambda k: random_connected(rng, k))(n)
        res = run_cbba(agents, tasks, DMG, graph)
        check_result(res, agents, tasks)
        equal += check_against_sga(res, agents, tasks, DMG)
    # every one of these small instances converges to the SGA assignment (a mismatch would
    # have to be one of the explained stale-bid blocks, checked in check_against_sga)
    assert equal == n_runs


def test_dmg_with_bundle_limit_equals_sga_mostly():
    equal = 0
    for seed in range(60):
        rng = np.random.default_rng([seed, 23])
        agents, tasks = random_instance(rng, max_bundle=int(np.random.default_rng(seed).integers(1, 4)))
        res = run_cbba(agents, tasks, DMG, ring(len(agents)))
        check_result(res, agents, tasks)
        for a in agents:
            assert len(res.paths[a.agent_id]) <= a.max_bundle
        sga = sequential_greedy(agents, tasks, DMG)
        equal += dict(res.paths) == dict(sga.paths)
    assert equal >= 0.9 * 60


def test_disconnected_components_converge_separately():
    checked = 0
    for seed in range(40):
        rng = np.random.default_rng([seed, 31])
        agents, tasks = random_instance(rng, n_agents=int(rng.integers(4, 9)))
        n = len(agents)
        cut = n // 2
        adj = np.zeros((n, n), bool)
        adj[:cut, :cut] = random_connected(rng, cut)
        adj[cut:, cut:] = random_connected(rng, n - cut)
        nbrs = neighbour_lists(adj, n)
        assert graph_components(nbrs) == (tuple(range(cut)), tuple(range(cut, n)))
        res = run_cbba(agents, tasks, DMG, adj)
        assert res.converged and res.agreed
        for comp in (agents[:cut], agents[cut:]):
            sub = run_cbba(comp, tasks, DMG, complete(len(comp)))
            want = {a.agent_id: res.paths[a.agent_id] for a in comp}
            assert want == dict(sub.paths)  # identical to running the component alone
            checked += check_against_sga(sub, comp, tasks, DMG)
        for t in res.conflicts:  # a task held in both components, never twice in one
            holders = [a for a in agents if t in res.paths[a.agent_id]]
            assert len(holders) == 2 and (agents.index(holders[0]) < cut) != (agents.index(holders[1]) < cut)
    assert checked >= 0.9 * 80


def test_round_bound_and_diameter():
    assert graph_diameter(neighbour_lists(line(5), 5)) == 4
    assert graph_diameter(neighbour_lists(ring(6), 6)) == 3
    assert graph_diameter(neighbour_lists(complete(4), 4)) == 1
    two = [[1], [0], [3], [2, 4], [3]]  # components {0,1} (D=1), {2,3,4} (D=2)
    assert graph_diameter(neighbour_lists(two, 5)) == 2
    agents = [AgentSpec(a, a, 1.0, (1,), max_bundle=2) for a in range(5)]
    assert round_bound(agents, 20, neighbour_lists(line(5), 5)) == 10 * 4
    assert round_bound(agents, 7, neighbour_lists(line(5), 5)) == 7 * 4


def test_graph_validation():
    with pytest.raises(ValueError):
        neighbour_lists([[1], []], 2)
    bad = np.zeros((3, 3), bool)
    bad[0, 1] = True
    with pytest.raises(ValueError):
        neighbour_lists(bad, 3)


def test_single_agent_takes_greedy_chain():
    rng = np.random.default_rng(2)
    agents, tasks = random_instance(rng, n_agents=1, n_tasks=20)
    res = run_cbba(agents, tasks, DMG, complete(1))
    check_result(res, agents, tasks)
    assert dict(res.paths) == dict(sequential_greedy(agents, tasks, DMG).paths)


# --------------------------------------------------------------------------- paper cost


def test_paper_cost_closer_defender_wins():
    task = Task(5, 10, 4.0)
    agents = [AgentSpec(0, 4, 1.2, (5,)), AgentSpec(1, 12, 1.2, (5,))]  # arcs 6w and 2w
    score = PaperCostScore({0: {5: 1.0}, 1: {5: 1.0}}, n_segments=N_SEG)
    res = run_cbba(agents, [task], score, complete(2))
    assert res.winners == {5: 1}
    assert dict(res.paths) == {0: (), 1: (5,)}
    assert res.states[0].y[0] == pytest.approx(10.0 - 2 * W)


def test_paper_cost_label_weight_can_flip_the_winner():
    # costs: agent 0: 1.0 * 3w = 3w; agent 1: 2.0 * 2w = 4w -> the farther agent 0 wins
    task = Task(5, 10, 4.0)
    agents = [AgentSpec(0, 7, 1.2, (5,)), AgentSpec(1, 12, 1.2, (5,))]
    score = PaperCostScore({0: {5: 1.0}, 1: {5: 2.0}}, n_segments=N_SEG)
    res = run_cbba(agents, [task], score, line(2))
    assert res.winners == {5: 0}
    bid, idx = best_insertion(score, agents[1], [], task)
    assert (bid, idx) == (pytest.approx(10.0 - 4 * W), 0)


def test_paper_cost_leg_starts_at_previous_task():
    # agent at 0; path (A: seg 5 at t=2); inserting B (seg 7, t=5) after A costs l*arc(5, 7)
    a = AgentSpec(0, 0, 1.0, (1, 2, 3))
    score = PaperCostScore({0: {1: 1.0, 2: 1.5, 3: 1.0}}, n_segments=N_SEG, base=0.0)
    A, B, C = Task(1, 5, 2.0), Task(2, 7, 5.0), Task(3, 1, 1.0)
    assert best_insertion(score, a, [A], B) == (pytest.approx(-1.5 * 2 * W), 1)
    # C before A: leg from the start (arc 1w), and C -> A must stay feasible (4w <= 1 s)
    assert best_insertion(score, a, [A], C) == (pytest.approx(-1.0 * W), 0)
    # too far: seg 20 at t=1 from seg 0 needs 16w = 2.79 s
    assert best_insertion(score, a, [], Task(3, 20, 1.0))[0] == NO_BID


def test_paper_cost_random_instances_converge_conflict_free_warped():
    for seed in range(60):
        rng = np.random.default_rng([seed, 41])
        agents, tasks = random_instance(rng)
        l_eff = {a.agent_id: {t: float(rng.choice([1.0, 1.5, 2.0])) for t in a.allowed} for a in agents}
        score = PaperCostScore(l_eff, n_segments=N_SEG)
        graph = ring(len(agents)) if seed % 2 else complete(len(agents))
        res = run_cbba(agents, tasks, score, graph)
        check_result(res, agents, tasks)
        for st in res.states:  # warping: bids non-increasing in the order added
            bids = [st.y[st.task_ids.index(t)] for t in st.bundle]
            assert all(b2 <= b1 for b1, b2 in zip(bids, bids[1:]))


def test_paper_cost_missing_label_raises():
    score = PaperCostScore({0: {1: 1.0}}, n_segments=N_SEG)
    with pytest.raises(KeyError):
        best_insertion(score, AgentSpec(0, 0, 1.0, (1, 2)), [], Task(2, 3, 5.0))
    with pytest.raises(ValueError):
        PaperCostScore({0: {1: -1.0}})


def test_validation():
    with pytest.raises(ValueError):
        AgentSpec(0, 0, 0.0, ())
    with pytest.raises(ValueError):
        Task(0, 0, -1.0)
    with pytest.raises(ValueError):
        PriorityScore(reward=3.0)
    with pytest.raises(ValueError):
        PriorityScore(urgency=-1.0)
    with pytest.raises(ValueError):
        PriorityScore({0: {1: -0.5}})
    with pytest.raises(ValueError):
        run_cbba([AgentSpec(0, 0, 1.0, (99,))], [Task(1, 0, 1.0)], DMG, complete(1))
    st = initial_state(0, [1], [0, 1])
    with pytest.raises(ValueError):
        consensus_phase(st, [CBBAMessage(1, (0.0,), (-1,), (0.0,))], 1.0)  # wrong s length
    with pytest.raises(ValueError):
        consensus_phase(st, [CBBAMessage(1, (0.0,), (5,), (0.0, 0.0))], 1.0)  # unknown winner


def paper_like_instance(seed):
    """5 defenders, 31 intruders on distinct segments over 8 s, ~60 % allowed each."""
    rng = np.random.default_rng(seed)
    segs = rng.choice(N_SEG, size=31, replace=False)
    times = np.sort(rng.uniform(0, 8, 31))
    tasks = [Task(j, int(segs[j]), float(times[j])) for j in range(31)]
    starts = rng.choice(N_SEG, size=5, replace=False)
    agents = [
        AgentSpec(i, int(starts[i]), float(rng.uniform(1.0, 1.4)), tuple(t for t in range(31) if rng.random() < 0.6))
        for i in range(5)
    ]
    return agents, tasks


def test_paper_sized_instances_sga_except_documented_stale_blocks():
    mismatches = []
    for seed in range(300):
        agents, tasks = paper_like_instance(seed)
        res = run_cbba(agents, tasks, DMG, complete(5))
        check_result(res, agents, tasks)
        if not check_against_sga(res, agents, tasks, DMG):  # asserts the explanation
            mismatches.append(seed)
    # Theorem 1 of Choi et al. claims equality; these converged fixed points differ (see
    # stale_block_explains). Seed 92: agent 4 holds task 19 (bid 4.54) which blocks
    # task 20 (SGA bid 4.71), added while task 20 looked won by agent 3's stale bid.
    assert mismatches == [92, 220, 272]


# --------------------------------------------------------------------------- priority score


def test_priority_score_by_hand():
    """c = bonus * p + 2 pi - d(start angle, s_j) - urgency * t_j, feasible insertions only."""
    start = 0.05  # rad, inside segment 0 (centre 5 deg = 0.0873 rad)
    agent = AgentSpec(0, 0, 1.0, (1, 2, 3), start_angle=start)
    tasks = [Task(1, 1, 1.0), Task(2, 35, 2.0), Task(3, 18, 1.0)]  # 3 is half a circle away: too far in 1 s
    table = TaskTable.from_tasks(tasks)
    score = PriorityScore({0: {1: 0.5, 2: 1.0}}, N_SEG, bonus=2.0, urgency=3.0)
    bids, idx = score.best_insertions(agent, np.zeros(0, np.int64), table, table.positions([1, 2, 3]))
    d1 = (1.5 * W) - start  # to the centre of segment 1
    d2 = start + 0.5 * W  # backwards to the centre of segment 35
    np.testing.assert_allclose(
        bids[:2], [2.0 * 0.5 + 2 * math.pi - d1 - 3.0 * 1.0, 2.0 * 1.0 + 2 * math.pi - d2 - 3.0 * 2.0]
    )
    assert bids[2] == NO_BID and list(idx) == [0, 0, 0]


def test_first_leg_feasibility_is_the_worlds_controller():
    """A task is feasible from a start angle exactly when the world's controller (fly_chain,
    same rule and tolerance) flies to its segment's centre by its arrival time."""
    from dpdp.protocol.geometry import segment_centre, segment_of_angle
    from dpdp.worldsim.motion import fly_chain

    rng = np.random.default_rng(0)
    both = set()
    for _ in range(2000):
        a, seg, t, v = rng.uniform(-7, 7), int(rng.integers(N_SEG)), rng.uniform(0.01, 3), rng.uniform(0.5, 2)
        agent = AgentSpec(0, int(segment_of_angle(a, N_SEG)), v, (0,), start_angle=a)
        table = TaskTable.from_tasks([Task(0, seg, t)])
        bid = PriorityScore(n_segments=N_SEG).best_insertions(agent, np.zeros(0, np.int64), table, np.array([0]))[0][0]
        flown = fly_chain(a, 0.0, [seg], [t], v, N_SEG).angle_at(t)
        there = abs(math.remainder(float(flown) - float(segment_centre(seg, N_SEG)), 2 * math.pi)) < 1e-9
        assert (bid > NO_BID) == there
        both.add(there)
    assert both == {True, False}


EQUAL_URGENCY_0, EQUAL_URGENCY_30 = 60, 51  # of 60 seeded instances


@pytest.mark.parametrize("urgency", [0.0, 30.0])
def test_priority_score_with_confidences_and_start_angles_equals_sga(urgency):
    rng = np.random.default_rng(11)
    equal = 0
    for _ in range(60):
        agents, tasks = random_instance(rng)
        agents = [
            AgentSpec(
                a.agent_id,
                a.start_segment,
                a.speed,
                a.allowed,
                start_angle=float((a.start_segment + rng.uniform(0, 1)) * W),
            )
            for a in agents
        ]
        conf = {a.agent_id: {t: float(rng.choice([0.0, rng.uniform(0, 1)])) for t in a.allowed} for a in agents}
        score = PriorityScore(conf, N_SEG, bonus=1.5, urgency=urgency)
        res = run_cbba(agents, tasks, score, random_connected(rng, len(agents)))
        check_result(res, agents, tasks)
        equal += check_against_sga(res, agents, tasks, score)
    # the rest differ by stale blocks, each one explained (check_against_sga asserts it)
    assert equal == {0.0: EQUAL_URGENCY_0, 30.0: EQUAL_URGENCY_30}[urgency]


def test_bundle_phase_is_idempotent_on_every_state_an_auction_reaches():
    """bundle_phase(bundle_phase(x)) makes the same decisions as bundle_phase(x): its loop
    stops only when no candidate qualifies, and a second call starts from that same point.
    DefenderCore relies on it to skip the bundle phase after a consensus that changed
    nothing (agents.defender_core, _play_round)."""
    checked = 0
    for seed in range(120):
        rng = np.random.default_rng([seed, 31])
        agents, tasks = random_instance(rng, max_bundle=None if seed % 3 else int(rng.integers(1, 4)))
        table = TaskTable.from_tasks(tasks)
        score = DMG if seed % 2 else PaperCostScore({a.agent_id: {t: 1.0 for t in a.allowed} for a in agents}, N_SEG)
        ids, tids = [a.agent_id for a in agents], table.ids.tolist()
        states = [initial_state(a.agent_id, tids, ids) for a in agents]
        for r in range(1, 8):  # complete graph, lock-step rounds, as in run_cbba
            bid = [bundle_phase(st, a, table, score) for st, a in zip(states, agents)]
            for b, a in zip(bid, agents):
                again = bundle_phase(b, a, table, score)
                assert same_decisions(again, b) and np.array_equal(again.s, b.s), (seed, r, a.agent_id)
                checked += 1
            msgs = [make_message(b) for b in bid]
            states = [
                consensus_phase(bid[p], [msgs[q] for q in range(len(agents)) if q != p], float(r))
                for p in range(len(agents))
            ]
    assert checked > 3000
