"""``dpdp training-study``: train candidate MLC-SEFRON configurations and compare their
held-out label quality and DSL success (how the shipped training was chosen;
``experiments.training.training_table``)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..artifacts import default_dataset_path
from ..report import print_rows, provenance, write_table
from ..training import TrainingCandidate, training_table

__all__ = ["add_arguments", "run"]

DEFAULT_CANDIDATES = (
    "rule=toolbox,margin=0.2,epochs=6 rule=toolbox,margin=0.05,epochs=6 "
    "rule=toolbox,margin=0.5,epochs=6 rule=paper,margin=0.05,epochs=6 "
    "rule=toolbox,margin=0.2,epochs=6,smote=1 rule=toolbox,margin=0.2,epochs=6,n=30000 "
    "rule=toolbox,margin=0.2,epochs=6,order=1 rule=toolbox,margin=0.2,epochs=6,order=2"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--observation", choices=["partial", "full"], default="partial")
    p.add_argument("--data", help="data set (default data/dataset_<mode>.npz)")
    p.add_argument(
        "--candidates",
        default=DEFAULT_CANDIDATES,
        help="space-separated candidates, each KEY=VALUE,... with keys rule, margin, n, epochs, order, smote",
    )
    p.add_argument("--select-episodes", type=int, default=100, help="validation episodes per epoch")
    p.add_argument("--calibration-seed", type=int, default=2)
    p.add_argument("--calibration-scenarios", type=int, default=300)
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--out-dir", default="results")


def run(args: argparse.Namespace) -> int:
    data = Path(args.data) if args.data else default_dataset_path(args.observation)
    table = training_table(
        args.observation,
        data,
        [TrainingCandidate.parse(c) for c in args.candidates.split()],
        args.select_episodes,
        args.calibration_seed,
        args.calibration_scenarios,
        args.workers,
    )
    print_rows(table, digits=4)
    files = write_table(
        table,
        args.out_dir,
        provenance(
            candidates=args.candidates,
            select_episodes=args.select_episodes,
            calibration_seed=args.calibration_seed,
            calibration_scenarios=args.calibration_scenarios,
        ),
    )
    print(f"-> {', '.join(map(str, files))}")
    return 0
