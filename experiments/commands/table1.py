"""``dpdp table1``: paper Table I: expert, the paper's DSL, the priority DSL and its all-seen control, the gate and the hybrid with local-expert labels (``experiments.studies.table1``)."""

from __future__ import annotations

import argparse

from .. import studies
from ._flags import add_labeller_flag, add_study_flags, run_study

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_labeller_flag(p)
    add_study_flags(p, episodes=1000)


def run(args: argparse.Namespace) -> int:
    return run_study(args, studies.table1)
