"""``dpdp operating-point``: choose the MLC-SEFRON decision bias on held-out data (``--write`` stores it)."""

from __future__ import annotations

import argparse

from ..artifacts import load_model_for, resolve_model_path
from ..label_studies import operating_point_table
from ..report import print_rows, provenance, write_table
from ._flags import add_executor_flags, executor_of, floats

__all__ = ["add_arguments", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--observation", choices=["partial", "full", "both"], default="both")
    p.add_argument("--model", help="model file (one mode only; default the shipped model)")
    p.add_argument("--validation-seed", type=int, default=2)
    p.add_argument("--validation-scenarios", type=int, default=1000)
    p.add_argument("--biases", default="0,0.05,0.1,0.2,0.3,0.5,0.75,1.0,1.5")
    p.add_argument(
        "--dsl-episodes", type=int, default=100, help="validation episodes per bias for DSL success (0: skip)"
    )
    p.add_argument("--write", action="store_true", help="store the chosen bias in the model file")
    p.add_argument("--out-dir", default="results")
    add_executor_flags(p)


def run(args: argparse.Namespace) -> int:
    modes = ("partial", "full") if args.observation == "both" else (args.observation,)
    biases = floats(args.biases, "--biases")
    with executor_of(args) as executor:
        for mode in modes:
            path = resolve_model_path(mode, args.model)
            model = load_model_for(mode, path)
            table, best = operating_point_table(
                mode,
                model,
                path,
                biases,
                args.validation_seed,
                args.validation_scenarios,
                args.dsl_episodes,
                executor,
                args.progress,
            )
            print_rows(table, digits=4)
            files = write_table(table, args.out_dir, provenance({mode: path}))
            print(f"{mode}: best micro-F1 at bias {best} ms -> {files[0]}")
            if args.write:
                model.decision_bias_ms = best
                keys = ("validation_seed", "validation_scenarios", "criterion", "model_digest")
                model.save(
                    path,
                    {**model.meta_, "decision_bias_ms": best, "operating_point": {k: table.extra[k] for k in keys}},
                )
                print(f"{path}: decision bias set to {best} ms")
    return 0
