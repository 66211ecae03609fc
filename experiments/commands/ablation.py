"""``dpdp ablation``: DSL pipelines crossed with five sources of zone labels (``experiments.studies.ablation``)."""

from __future__ import annotations

import argparse

from .. import studies
from ._flags import add_labeller_flag, add_study_flags, run_study

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_labeller_flag(p)
    add_study_flags(p, episodes=300)


def run(args: argparse.Namespace) -> int:
    return run_study(args, studies.ablation)
