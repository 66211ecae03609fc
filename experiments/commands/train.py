"""``dpdp train``: train an MLC-SEFRON on a data set from ``dpdp generate``."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from dpdp.agents.mlc_sefron import UPDATE_RULES

from ..artifacts import default_dataset_path, default_model_path
from ..progress import Progress
from ..training import DEFAULT_EPOCHS, train_file

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--observation", choices=["partial", "full"], default="partial")
    p.add_argument("--data", help="data set (default data/dataset_<mode>.npz)")
    p.add_argument("--out", help="model file (default experiments/models/mlc_sefron_<mode>.npz)")
    p.add_argument("--epochs", type=int, help=f"passes over the data (default {DEFAULT_EPOCHS})")
    p.add_argument("--order-seed", type=int, default=0, help="seed of the per-epoch presentation order; -1: as given")
    p.add_argument(
        "--update-rule",
        choices=list(UPDATE_RULES),
        default="toolbox",
        help="toolbox: each zone's neuron pair trained as the authors' MC-SEFRON toolbox does "
        "(default, it converges on this data); paper: eqs. d1/d2 as printed",
    )
    p.add_argument(
        "--margin",
        type=float,
        default=0.2,
        help="T_m, the spike-time margin, ms (default 0.2: results/training_<mode>.md; the paper's 0.05 is measured there)",
    )
    p.add_argument("--oversample", action="store_true", help="balance rare zones with spike-aware SMOTE (paper)")
    p.add_argument("--oversample-seed", type=int, default=0)
    p.add_argument(
        "--holdout",
        type=int,
        default=0,
        help="keep the last N training samples out and print their label accuracy after every epoch",
    )
    p.add_argument("--n-train", type=int, default=0, help="use only the first N training samples (0: all)")
    p.add_argument("--calibration-seed", type=int, default=2, help="seed of the held-out calibration data")
    p.add_argument("--calibration-scenarios", type=int, default=300, help="scenarios of the calibration data")
    p.add_argument(
        "--select-episodes",
        type=int,
        default=0,
        help="keep the epoch with the best DSL success on this many validation episodes (0: the last)",
    )
    p.add_argument(
        "--test-rows",
        type=int,
        default=0,
        help="after every epoch, print the label accuracy and exact match on the first N rows of the data "
        "set's test split (0: none)",
    )
    p.add_argument(
        "--decision-bias-ms",
        type=float,
        default=0.0,
        help="operating point stored in the model: label 1 iff t(assign) < t(do not assign) + bias (ms)",
    )
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))


def run(args: argparse.Namespace) -> int:
    data = Path(args.data) if args.data else default_dataset_path(args.observation)
    out = Path(args.out) if args.out else default_model_path(args.observation)
    epochs = DEFAULT_EPOCHS[args.observation] if args.epochs is None else args.epochs
    with Progress(max(epochs, 1), f"train {args.observation}") as bar:
        model, meta = train_file(
            args.observation,
            data,
            out,
            args.epochs,
            None if args.order_seed < 0 else args.order_seed,
            args.update_rule,
            args.margin,
            args.oversample_seed if args.oversample else None,
            args.holdout,
            lambda e, n, acc: bar.update(e, note=f"train label acc {acc:.4f}", force=True),
            args.n_train,
            args.calibration_seed,
            args.calibration_scenarios,
            args.select_episodes,
            args.workers,
            test_rows=args.test_rows,
            decision_bias_ms=args.decision_bias_ms,
        )
    print(
        f"{out}: {meta['epochs']} epochs on {meta['train_samples']} samples (+{meta['synthetic_samples']} synthetic) "
        f"in {meta['train_seconds']} s"
    )
    print(f"training label accuracy per epoch: {', '.join(f'{a:.4f}' for a in model.history_)}")
    print(
        f"calibrated on {meta['calibration']['samples']} held-out samples (seed {args.calibration_seed}): log-loss "
        f"{meta['calibration']['log_loss']:.4f}"
    )
    if args.select_episodes:
        print(
            f"held-out DSL success per epoch ({args.select_episodes} episodes): "
            f"{', '.join(f'{a:.2f}' for a in meta['held_out_dsl_success'])}; kept epoch {meta['selected_epoch']}"
        )
    if args.test_rows:
        print(
            f"test split ({args.test_rows} rows) per epoch, label accuracy / exact match: "
            + ", ".join(f"{c['label_accuracy']:.4f} / {c['exact_match']:.4f}" for c in meta["test_curve"])
        )
    if args.holdout:
        curve = meta["holdout_accuracy"]
        best = int(np.argmax(curve)) + 1
        print(f"held-out label accuracy per epoch ({args.holdout} samples): {', '.join(f'{a:.4f}' for a in curve)}")
        print(f"best held-out epoch: {best} ({curve[best - 1]:.4f})")
    return 0
