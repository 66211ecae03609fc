"""``dpdp table2``: paper Table II: mean and 3 sigma over many runs, with the partitioning baselines (experiments.studies.table2)."""

from __future__ import annotations

import argparse

from worldsim.world_core import DEFAULT_ALPHA

from .. import studies
from ._flags import add_study_flags, run_study

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_study_flags(p, episodes=1000)
    p.add_argument("--alpha", type=float, default=DEFAULT_ALPHA, help="neighbour-effect weight")


def run(args: argparse.Namespace) -> int:
    return run_study(args, studies.table2, alpha=args.alpha)
