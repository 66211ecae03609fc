"""The defender speed at which the paper's expert captures 85 % (``dpdp calibrate``).

The paper gives no speeds. Success grows monotonically with the speed limit (a faster
defender can fly every slower plan), so bisection over ``defender_speed`` on a fixed set
of scenarios (seed stream SCENARIO, scenarios 0..K-1, the same for every speed: only
the speed changes) finds the speed whose mean expert success is the target.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from dpdp.protocol.errors import ConfigError
from dpdp.worldsim.episode import execute_plans
from dpdp.worldsim.expert import expert_plans
from dpdp.worldsim.optimal import optimal_plans
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import episode_scenario

__all__ = ["mean_success", "calibrate_speed"]


def mean_success(world: WorldParams, policy, n_scenarios: int, seed: int) -> tuple[float, float]:
    """Mean and standard deviation of the per-scenario success %, scenarios 0..n-1 of ``seed``."""
    values = [
        execute_plans(sc, policy(sc)).success for sc in (episode_scenario(world, seed, k) for k in range(n_scenarios))
    ]
    return float(np.mean(values)), float(np.std(values))


def calibrate_speed(
    n_scenarios: int = 2000,
    seed: int = 12345,
    target: float = 85.0,
    lo: float = 0.6,
    hi: float = 2.0,
    steps: int = 12,
    report: Callable[[str], None] = print,
    world: WorldParams = WorldParams(),
) -> dict:
    """Bisect ``defender_speed`` (rad/s) for the expert's ``target`` success on scenarios
    0..n-1 of ``seed`` in ``world`` (its speed is the one changed); returns the speed
    (rounded to 1e-3) and both policies' success there."""
    if n_scenarios < 1 or seed < 0 or steps < 1 or not 0 < lo < hi:
        raise ConfigError(
            f"calibrate needs --scenarios >= 1, --seed >= 0, --steps >= 1 and 0 < --lo < --hi; got "
            f"{n_scenarios}, {seed}, {steps}, {lo}, {hi}"
        )
    base = world
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        s, _ = mean_success(dataclasses.replace(base, defender_speed=mid), expert_plans, n_scenarios, seed)
        report(f"  speed {mid:.4f} rad/s: expert {s:.2f} %")
        lo, hi = (mid, hi) if s < target else (lo, mid)
    speed = round(0.5 * (lo + hi), 3)
    world = dataclasses.replace(base, defender_speed=speed)
    se, de = mean_success(world, expert_plans, n_scenarios, seed)
    so, do = mean_success(world, optimal_plans, n_scenarios, seed)
    return {
        "speed": speed,
        "expert": se,
        "expert_std": de,
        "optimum": so,
        "optimum_std": do,
        "scenarios": n_scenarios,
        "seed": seed,
    }
