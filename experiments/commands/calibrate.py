"""``dpdp calibrate``: bisection of the defender speed for the expert's 85 % (paper: no speeds given)."""

from __future__ import annotations

import argparse

from ..calibrate import calibrate_speed
from ._flags import add_world_flags, world_of

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenarios", type=int, default=2000)
    p.add_argument("--seed", type=int, default=12345, help="kept apart from the data set seed 0")
    p.add_argument("--target", type=float, default=85.0, help="expert success %% to hit")
    p.add_argument("--lo", type=float, default=0.6)
    p.add_argument("--hi", type=float, default=2.0)
    p.add_argument("--steps", type=int, default=12)
    add_world_flags(p)
    p.add_argument("--defenders", type=int, default=5, help="team size")


def run(args: argparse.Namespace) -> int:
    r = calibrate_speed(args.scenarios, args.seed, args.target, args.lo, args.hi, args.steps, world=world_of(args))
    print(f"calibrated defender_speed = {r['speed']} rad/s over {r['scenarios']} scenarios (seed {r['seed']}):")
    print(f"  expert  {r['expert']:.2f} % (std {r['expert_std']:.2f})")
    print(f"  optimum {r['optimum']:.2f} % (std {r['optimum_std']:.2f})")
    return 0
