"""``dpdp table2``: paper Table II: mean and 3 sigma over many runs, with the baselines (``experiments.studies.table2``)."""

from __future__ import annotations

import argparse

from .. import studies
from ._flags import add_study_flags, run_study

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_study_flags(p, episodes=1000)


def run(args: argparse.Namespace) -> int:
    return run_study(args, studies.table2)
