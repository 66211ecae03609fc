"""``dpdp evaluate-labels``: per-zone precision, recall and F1 on the test split (paper Fig. 5),
of the MLC-SEFRON or of a plug-in labeller (``--labeller``, ``experiments.plugins``)."""

from __future__ import annotations

import argparse

from dpdp.protocol.errors import ConfigError

from .. import plugins
from ..artifacts import default_dataset_path, load_model_for, resolve_model_path
from ..label_studies import zone_label_table
from ..report import provenance, write_table
from ._flags import add_labeller_flag

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--observation", choices=["partial", "full", "both"], default="both")
    p.add_argument("--data-dir", default="data")
    p.add_argument("--model", help="model file (one mode only; default the shipped model)")
    add_labeller_flag(p)
    p.add_argument("--out-dir", default="results")
    p.add_argument("--limit", type=int, default=0, help="evaluate only the first N test samples (0: all)")


def run(args: argparse.Namespace) -> int:
    modes = ("partial", "full") if args.observation == "both" else (args.observation,)
    if args.model and len(modes) > 1:
        raise ConfigError("--model needs --observation partial or full")
    if args.model and args.labeller:
        raise ConfigError("--model and --labeller exclude each other: evaluate one labeller at a time")
    for mode in modes:  # a broken plug-in or a missing data set fails before any evaluation
        if args.labeller:
            plugins.labeller(args.labeller, mode)
        data = default_dataset_path(mode, args.data_dir)
        if not data.exists():
            raise ConfigError(f"{data}: no data set; run `dpdp generate` first")
    for mode in modes:
        data = default_dataset_path(mode, args.data_dir)
        if args.labeller:  # the plug-in's source file stands where the model file would
            model, path = plugins.labeller(args.labeller, mode), plugins.parse(args.labeller).source()
        else:
            path = resolve_model_path(mode, args.model)
            model = load_model_for(mode, path)
        table = zone_label_table(mode, model, path, data, args.limit)
        files = write_table(table, args.out_dir, provenance({mode: path}))
        f1 = table.column(3)
        print(
            f"{mode}: label accuracy {table.extra['label_accuracy']:.4f}; F1 per zone {min(f1):.3f} .. "
            f"{max(f1):.3f} -> {', '.join(map(str, files))}"
        )
    return 0
