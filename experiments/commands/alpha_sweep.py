"""``dpdp alpha-sweep``: DSL success against the neighbour-effect weight alpha, both pipelines (``experiments.studies.alpha_sweep``)."""

from __future__ import annotations

import argparse

from .. import studies
from ._flags import add_study_flags, floats, run_study

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_study_flags(p, episodes=300)
    p.set_defaults(seed=2)
    p.add_argument("--alphas", default="0,0.25,0.5,0.75,1.0")


def run(args: argparse.Namespace) -> int:
    return run_study(args, studies.alpha_sweep, alphas=floats(args.alphas, "--alphas"))
