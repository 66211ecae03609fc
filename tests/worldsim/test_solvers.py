"""Expert and exact optimum against brute force on small instances."""

import itertools
import math

import numpy as np
import pytest

from dpdp.worldsim.episode import execute_plans
from dpdp.worldsim.expert import expert_plans
from dpdp.worldsim.legs import plan_feasible, plan_travel
from dpdp.worldsim.optimal import optimal_plans
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import Scenario, generate_scenario

W = 2 * math.pi / 36


def brute_force(s: Scenario) -> tuple[int, float]:
    """Most captures, then least travel, over every assignment of intruders to defenders or none."""
    best = (-1, math.inf)
    for owner in itertools.product(range(-1, s.n_defenders), repeat=s.n_intruders):
        plans = [[j for j in range(s.n_intruders) if owner[j] == i] for i in range(s.n_defenders)]
        if not all(plan_feasible(s, i, p) for i, p in enumerate(plans)):
            continue
        caps = sum(map(len, plans))
        travel = sum(plan_travel(s, i, p) for i, p in enumerate(plans))
        if caps > best[0] or (caps == best[0] and travel < best[1] - 1e-12):
            best = (caps, travel)
    return best


def small(seed: int) -> Scenario:
    rng = np.random.default_rng(seed)
    n_def = int(rng.integers(1, 4))
    m = int(rng.integers(0, 7 if n_def < 3 else 6))
    return Scenario(
        36,
        float(rng.uniform(0.3, 1.5)),
        rng.choice(36, n_def, replace=False),
        rng.choice(36, m, replace=False),
        np.sort(rng.uniform(0.05, 4.0, m)),
    )


def summary(s, plans):
    assert all(plan_feasible(s, i, p) for i, p in enumerate(plans)), "every planned chain must be feasible"
    return sum(map(len, plans)), sum(plan_travel(s, i, p) for i, p in enumerate(plans))


@pytest.mark.parametrize("seed", range(60))
def test_optimum_equals_brute_force_and_expert_never_beats_it(seed):
    s = small(seed)
    caps, travel = brute_force(s)
    oc, ot = summary(s, optimal_plans(s))
    assert oc == caps
    assert ot == pytest.approx(travel, abs=1e-9)
    ec, et = summary(s, expert_plans(s))
    assert ec <= oc
    if ec == oc:
        assert et >= ot - 1e-9


def test_hand_built_chain():
    # one defender at 0, intruders at seg 1 (t=1) and seg 3 (t=2), speed 1 rad/s: both in one chain
    s = Scenario(36, 1.0, np.array([0]), np.array([3, 1]), np.array([2.0, 1.0]))
    assert expert_plans(s) == [[1, 0]]
    assert optimal_plans(s) == [[1, 0]]
    assert execute_plans(s, [[1, 0]]).success == 100.0


def test_expert_drops_the_earliest_infeasible_intruder():
    # one defender at 0; seg 18 at t=0.5 is unreachable (pi s needed), seg 1 at t=1 is easy
    s = Scenario(36, 1.0, np.array([0]), np.array([18, 1]), np.array([0.5, 1.0]))
    assert expert_plans(s) == [[1]]
    assert optimal_plans(s) == [[1]]


def test_two_defenders_split_by_distance():
    s = Scenario(36, 1.0, np.array([0, 18]), np.array([2, 20]), np.array([1.0, 1.0]))
    assert expert_plans(s) == [[0], [1]]
    assert optimal_plans(s) == [[0], [1]]


def test_no_intruders():
    s = Scenario(36, 1.0, np.array([0, 4]), np.zeros(0, np.int64), np.zeros(0))
    assert expert_plans(s) == [[], []]
    assert optimal_plans(s) == [[], []]
    assert execute_plans(s, [[], []]).success == 100.0


def test_default_distribution_expert_close_to_optimum():
    """On default scenarios the expert captures no more than the optimum (world execution aside)."""
    rng = np.random.default_rng(7)
    for _ in range(40):
        s = generate_scenario(WorldParams(), rng)
        ec, _ = summary(s, expert_plans(s))
        oc, _ = summary(s, optimal_plans(s))
        assert ec <= oc
        # the world never captures fewer than planned
        assert execute_plans(s, expert_plans(s)).n_captured >= ec
