import numpy as np

from dpdp.worldsim.episode import execute_plans
from dpdp.worldsim.legs import plan_feasible
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.partitioning import adaptive_cuts, adaptive_plans, assign_arcs, naive_cuts, naive_plans, serve_arcs
from dpdp.worldsim.scenario import Scenario, generate_scenario


def test_naive_cuts_are_equal_arcs():
    assert list(naive_cuts(36, 4)) == [0, 9, 18, 27]
    assert list(naive_cuts(36, 5)) == [0, 7, 14, 22, 29]


def test_arcs_go_to_defenders_in_cyclic_order_with_least_movement():
    # arcs start at 0, 9, 18, 27 (middles 4, 13, 22, 31); defenders sit at 13, 22, 31, 4
    arcs, cost = assign_arcs(np.array([13, 22, 31, 4]), naive_cuts(36, 4), 36)
    assert [int(a[len(a) // 2]) for a in arcs] == [13, 22, 31, 4]
    assert cost == 0.0
    assert sorted(np.concatenate(arcs).tolist()) == list(range(36))


def test_adaptive_cuts_follow_the_mass():
    # 12 intruders all in segments 0..11 and no prior: 3 arcs of 4 intruders each
    cuts = adaptive_cuts(np.arange(12), 36, 3, offset=0, prior=0.0)
    assert list(cuts) == [0, 4, 8]
    # with no history the prior alone gives (nearly) equal arcs
    assert list(adaptive_cuts(np.zeros(0, np.int64), 36, 4, offset=0)) == [0, 9, 18, 27]


def test_service_stays_inside_the_arc_and_is_feasible():
    s = Scenario(36, 1.0, np.array([2, 20]), np.array([1, 5, 19, 30]), np.array([1.0, 2.0, 1.0, 3.0]))
    arcs = [np.arange(0, 18), np.arange(18, 36)]
    plans = serve_arcs(s, arcs)
    assert plans == [[0, 1], [2, 3]]


def test_earliest_feasible_first_skips_unreachable():
    # defender at 0 (arc 0..17), intruders at 17 (t=0.2, unreachable) and 3 (t=1.0)
    s = Scenario(36, 1.0, np.array([0]), np.array([17, 3]), np.array([0.2, 1.0]))
    assert serve_arcs(s, [np.arange(36)]) == [[1]]


def test_baselines_on_default_scenarios_are_feasible_and_below_the_optimum():
    from dpdp.worldsim.optimal import optimal_plans

    for k in range(20):
        s = generate_scenario(WorldParams(), np.random.default_rng(k))
        for plans in (naive_plans(s), adaptive_plans(s)):
            assert all(plan_feasible(s, i, p) for i, p in enumerate(plans))
            assert sum(map(len, plans)) <= sum(map(len, optimal_plans(s)))
            assert execute_plans(s, plans).n_captured >= sum(map(len, plans))
