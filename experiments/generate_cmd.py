"""``dpdp generate``: the paper's data set (both observation modes from one pass)."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from protocol.errors import ConfigError

from .artifacts import load_toml

from .dataset import DatasetConfig, generate_dataset, save_dataset
from .progress import Progress

__all__ = ["add_arguments", "run", "default_dataset_path"]


def default_dataset_path(mode: str, out_dir: str | Path = "data") -> Path:
    return Path(out_dir) / f"dataset_{mode}.npz"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML file with a [dataset] table (and [dataset.world], [dataset.encoding])")
    p.add_argument("--scenarios", type=int, help="number of scenarios (default 10,000)")
    p.add_argument("--train", type=int, help="training samples, taken first (default 10,000)")
    p.add_argument("--teacher", choices=["expert", "optimal"])
    p.add_argument("--seed", type=int)
    p.add_argument("--observation", choices=["partial", "full", "both"], default="both")
    p.add_argument("--out-dir", default="data", help="writes dataset_<mode>.npz here")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))


def config_from_args(args: argparse.Namespace) -> DatasetConfig:
    data = {}
    if args.config:
        doc = load_toml(args.config)
        unknown = sorted(set(doc) - {"dataset"})
        if unknown:
            raise ConfigError(f"{args.config}: unknown table(s) {unknown}; expected [dataset]")
        data = dict(doc.get("dataset", {}))
    for key, value in (("n_scenarios", args.scenarios), ("n_train", args.train), ("teacher", args.teacher),
                       ("seed", args.seed)):
        if value is not None:
            data[key] = value
    return DatasetConfig.from_dict(data)


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    modes = ("partial", "full") if args.observation == "both" else (args.observation,)
    t0 = time.perf_counter()
    with Progress(config.n_scenarios, "scenarios") as bar:
        sets = generate_dataset(config, modes, workers=args.workers, progress=lambda d, t: bar.update(d))
    elapsed = time.perf_counter() - t0
    for mode, ds in sets.items():
        path = default_dataset_path(mode, args.out_dir)
        save_dataset(ds, path)
        print(f"{path}: {ds.X_train.shape[0]} train + {ds.X_test.shape[0]} test samples, "
              f"{ds.Y_train.shape[1]} zones, teacher {config.teacher}, seed {config.seed}")
    print(f"generated {config.n_scenarios} scenarios in {elapsed:.1f} s")
    return 0
