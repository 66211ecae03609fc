"""``dpdp ablation``: DSL with network, expert and all-seen labels: where the pipeline loses (experiments.studies.ablation)."""

from __future__ import annotations

import argparse

from worldsim.world_core import DEFAULT_ALPHA

from .. import studies
from ._flags import add_study_flags, run_study

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_study_flags(p, episodes=300)
    p.add_argument("--alpha", type=float, default=DEFAULT_ALPHA, help="neighbour-effect weight")


def run(args: argparse.Namespace) -> int:
    return run_study(args, studies.ablation, alpha=args.alpha)
