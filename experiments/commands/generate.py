"""``dpdp generate``: the training data sets of both observation modes (``experiments.dataset``)."""

from __future__ import annotations

import argparse
import os

from ..dataset import generate_files

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML file with a [dataset] table (and [dataset.world], [dataset.encoding])")
    p.add_argument("--scenarios", type=int, help="number of scenarios (default 3,000)")
    p.add_argument("--train", type=int, help="training samples, taken first (default 100,000)")
    p.add_argument("--teacher", choices=["expert", "optimal"])
    p.add_argument(
        "--labels",
        choices=["teacher", "local-expert"],
        help="teacher (default): the teacher's plan for each defender; local-expert: the expert solved on "
        "the sample's own encoded view (a function of the classifier's input)",
    )
    p.add_argument(
        "--replan-s",
        type=float,
        help="sample every decision of a teacher rollout re-deciding every S s "
        "(default 1; 0: t = 0 only, the paper's data set)",
    )
    p.add_argument(
        "--replan-on-sight",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the rollout also re-decides when a defender first sees an intruder",
    )
    p.add_argument("--seed", type=int)
    p.add_argument("--segments", type=int, help="segments of the circle (default 36; full observation needs 36)")
    p.add_argument("--defenders", type=int, help="team size (default 5)")
    p.add_argument("--observation", choices=["partial", "full", "both"], default="both")
    p.add_argument("--out-dir", default="data", help="writes dataset_<mode>.npz here")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))


def run(args: argparse.Namespace) -> int:
    overrides = {
        "n_scenarios": args.scenarios,
        "n_train": args.train,
        "teacher": args.teacher,
        "labels": args.labels,
        "seed": args.seed,
        "replan_s": args.replan_s,
        "replan_on_sight": args.replan_on_sight,
        "world": {"n_segments": args.segments, "n_defenders": args.defenders},
    }
    modes = ("partial", "full") if args.observation == "both" else (args.observation,)
    for line in generate_files(args.config, overrides, modes, args.out_dir, args.workers):
        print(line)
    return 0
