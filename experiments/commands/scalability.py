"""``dpdp scalability``: success against team size, DSL trained with 5 vs the expert (``experiments.studies.scalability``)."""

from __future__ import annotations

import argparse

from .. import studies
from ._flags import add_study_flags, ints, run_study

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_study_flags(p, episodes=300)
    p.add_argument("--teams", default="2,3,4,5,6,7,8,9,10", help="comma-separated team sizes")


def run(args: argparse.Namespace) -> int:
    return run_study(args, studies.scalability, teams=ints(args.teams, "--teams"))
