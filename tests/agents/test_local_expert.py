"""The local expert (agents.local_expert): hand-computed cases and the world expert as oracle."""

import numpy as np
import pytest

from dpdp.agents.encoding import EncodingParams, encode_observation, zone_labels
from dpdp.agents.local_expert import LocalExpert, pooled_chain
from dpdp.protocol.geometry import central_zone, segment_centre
from dpdp.worldsim.expert import expert_plans
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import Scenario, episode_scenario

N, SPEED = 36, 1.1
C15 = central_zone(15)  # 7: the observer's own zone in partial observation


def x_of(own, others, intruders, m=15, params=EncodingParams()):
    """The encoded view of a defender in segment ``own`` (intruders: (segment, time to arrival))."""
    segs = [s for s, _ in intruders]
    times = [t for _, t in intruders]
    return encode_observation(N, m, own, others, segs, times, params)


def test_one_defender_one_intruder_reachable_or_not():
    # two segments away: 2 * 10 deg = 0.349 rad, 0.317 s at 1.1 rad/s
    le = LocalExpert(N, 15, SPEED)
    assert le.chain(x_of(10, [], [(12, 2.0)])) == [C15 + 2]
    assert le.chain(x_of(10, [], [(12, 0.2)])) == []  # 0.2 s < 0.317 s: out of reach
    labels = le.predict(np.stack([x_of(10, [], [(12, 2.0)]), x_of(10, [], [(12, 0.2)])]))
    assert labels.shape == (2, 15) and labels.dtype == np.uint8
    assert labels[0].tolist() == [1 if z == C15 + 2 else 0 for z in range(15)]
    assert labels[1].sum() == 0
    assert le.predict_proba(x_of(10, [], [(12, 2.0)])[None, :])[0, C15 + 2] == 1.0


def test_two_defenders_contesting():
    # observer in segment 10, teammate in 14; intruder a in 8 (t = 2 s), b in 13 (t = 3 s).
    # Split: observer -> a (2 segments) + teammate -> b (1) = 3 segments of travel; the
    # observer chaining a then b (2 + 5 = 7, 5 segments in 1 s: 0.79 s, feasible) costs
    # more, so the expert splits: the observer takes a, the teammate b.
    le = LocalExpert(N, 15, SPEED)
    intr = [(8, 2.0), (13, 3.0)]
    assert le.chain(x_of(10, [14], intr)) == [C15 - 2]
    assert le.chain(x_of(14, [10], intr)) == [C15 - 1]
    # the teammate out of view: the observer alone chains both
    assert le.chain(x_of(10, [], intr)) == [C15 - 2, C15 + 3]


def test_refuses_a_wrong_shape():
    with pytest.raises(ValueError, match="30 inputs"):
        LocalExpert(N, 15, SPEED).chain(np.zeros(36))


#: a grid fine enough that the decoded arrival times equal the world's up to round-off
FINE = EncodingParams(dt_ms=1e-12)


def test_full_view_equals_the_world_expert_on_many_seeds():
    """With every zone and teammate in view, the local chain is the world expert's chain
    for that defender once the three differences of the module doc are removed: the
    arrival times are encoded on a fine grid, the circle is turned so that the observer
    sits where the local expert puts it (zone z on segment z), and the world's defenders
    are listed in the local expert's row order (zone order). 40 scenarios x 5 defenders."""
    world = WorldParams()
    le = LocalExpert(N, N, world.defender_speed, FINE)
    c = central_zone(N)
    checked = 0
    for k in range(40):
        sc = episode_scenario(world, 0, k)
        for i in range(sc.n_defenders):
            own = int(sc.defenders[i])
            others = [int(s) for j, s in enumerate(sc.defenders) if j != i]
            x = encode_observation(N, N, own, others, sc.intruder_segments, sc.arrival_times, FINE)
            turn = lambda s: (np.asarray(s) - own + c) % N  # noqa: E731
            team = np.sort(turn(sc.defenders))
            turned = Scenario(N, sc.defender_speed, team, turn(sc.intruder_segments), sc.arrival_times)
            world_chain = expert_plans(turned)[int(np.searchsorted(team, c))]
            assert le.chain(x) == [int(turn(sc.intruder_segments[j])) for j in world_chain]
            checked += 1
    assert checked == 200


def test_default_encoding_agrees_with_the_world_expert_mostly():
    """On the world as it is (default encoding: 27 ms steps; the world's row order) the
    zone labels at t = 0 with full observation match the world expert's labels for most
    (scenario, defender) pairs: 226 of these 300; with the fine grid 274, so the rounding of
    arrival times makes 48 of the 74 differences and the choice among equal-cost
    assignments (row order and turned angles) the rest (module doc)."""
    world = WorldParams()
    le = LocalExpert(N, N, world.defender_speed)
    same = total = 0
    for k in range(60):
        sc = episode_scenario(world, 0, k)
        plans = expert_plans(sc)
        for i in range(sc.n_defenders):
            own = int(sc.defenders[i])
            others = [int(s) for j, s in enumerate(sc.defenders) if j != i]
            x = encode_observation(N, N, own, others, sc.intruder_segments, sc.arrival_times, EncodingParams())
            want = zone_labels(own, N, sc.intruder_segments[np.asarray(plans[i], dtype=np.int64)], N)
            same += int(np.array_equal(le.predict(x[None, :])[0], want))
            total += 1
    assert same / total >= 0.7, same / total


def test_pooled_chain_hand_case():
    # observer 0 in segment 10, teammate 1 in segment 30; intruder 7 in segment 28 (2 s),
    # intruder 3 in segment 12 (2 s). The teammate is 2 segments from 7, the observer 2 from
    # 3: each takes its near one, whoever told whom.
    angles = {0: float(segment_centre(10, N)), 1: float(segment_centre(30, N))}
    seen = {7: (28, 2.0), 3: (12, 2.0)}
    assert pooled_chain(0, angles, seen, N, SPEED) == (3,)
    assert pooled_chain(1, angles, seen, N, SPEED) == (7,)
    # without the teammate the observer can reach only 3 (18 segments to 28 in 2 s: 3.14 rad > 2.2)
    assert pooled_chain(0, {0: angles[0]}, seen, N, SPEED) == (3,)
    assert pooled_chain(0, angles, {7: (28, 2.0), 3: (12, -1.0)}, N, SPEED) == ()  # arrived: out of play
    assert pooled_chain(0, angles, {}, N, SPEED) == ()


@pytest.mark.parametrize("seed", [0, 1])
def test_pooled_chain_of_the_whole_view_is_the_world_expert(seed):
    """Oracle: pooling every defender and intruder of a scenario, each defender's chain is
    the one the world's expert gives it (columns in (arrival, id) order on both sides)."""
    disjoint = 0
    for k in range(20):
        sc = episode_scenario(WorldParams(), seed, k)
        order = np.lexsort((np.arange(sc.n_intruders), sc.arrival_times))
        sorted_sc = Scenario(
            sc.n_segments, sc.defender_speed, sc.defenders, sc.intruder_segments[order], sc.arrival_times[order]
        )
        plans = expert_plans(sorted_sc)
        angles = {i: float(a) for i, a in enumerate(sorted_sc.start_angle_of)}
        seen = {
            int(order[j]): (int(sorted_sc.intruder_segments[j]), float(sorted_sc.arrival_times[j]))
            for j in range(sc.n_intruders)
        }
        chains = [pooled_chain(i, angles, seen, sc.n_segments, sc.defender_speed) for i in range(sc.n_defenders)]
        assert chains == [tuple(int(order[j]) for j in p) for p in plans]
        flat = [t for c in chains for t in c]
        assert len(flat) == len(set(flat))
        disjoint += len(flat) > 0
    assert disjoint == 20
