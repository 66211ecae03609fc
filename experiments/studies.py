"""Shared plumbing of the paper's studies: common options, models, and result files.

Every result file starts with a provenance record (command, seeds, configs, model
digests, code version) so a table can be traced to the command that made it:
CSV files carry it as a ``# {json}`` first line, Markdown files as a trailing block.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from protocol.errors import ConfigError

from .evaluate_labels_cmd import load_model_for
from .provenance import code_version, file_digest
from .train_cmd import default_model_path

__all__ = ["add_common", "model_path", "provenance", "write_csv", "write_markdown", "mean_3sigma"]


def add_common(p: argparse.ArgumentParser, episodes: int) -> None:
    p.add_argument("--episodes", type=int, default=episodes, help="evaluation scenarios per cell")
    p.add_argument("--seed", type=int, default=1, help="evaluation seed (the data set uses seed 0)")
    p.add_argument("--model-partial", help="MLC-SEFRON for partial observation (default: the shipped one)")
    p.add_argument("--model-full", help="MLC-SEFRON for full observation (default: the shipped one)")
    p.add_argument("--score", choices=["paper", "dmg"], default="paper", help="CBBA score of the DSL defenders")
    p.add_argument("--out-dir", default="results")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))


def model_path(args: argparse.Namespace, mode: str) -> str:
    path = getattr(args, f"model_{mode}") or default_model_path(mode)
    if not Path(path).exists():
        raise ConfigError(f"{path}: no {mode}-observation model; run `dpdp train --observation {mode}`")
    load_model_for(mode, path)  # fail now, with a clear error, not inside a worker
    return str(path)


def _shown(path) -> str:
    """A path as given, relative to the working directory when it lies below it."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def provenance(args: argparse.Namespace, extra: dict | None = None) -> dict:
    rec = {"command": "dpdp " + " ".join(sys.argv[1:]) if sys.argv and sys.argv[0].endswith("dpdp") else None,
           "episodes": args.episodes, "seed": args.seed, "score": args.score, "code_version": code_version()}
    for mode in ("partial", "full"):
        p = getattr(args, f"model_{mode}") or default_model_path(mode)
        if Path(p).exists():
            rec[f"model_{mode}"] = {"path": _shown(p), "digest": file_digest(p)}
    rec.update(extra or {})
    return rec


def mean_3sigma(values: np.ndarray) -> tuple[float, float]:
    """Mean and 3 x standard deviation (population) of per-scenario success %."""
    return float(np.mean(values)), 3.0 * float(np.std(values))


def write_csv(path: Path, header: list[str], rows: list[list], prov: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        fh.write(f"# {json.dumps(prov, sort_keys=True)}\n")
        fh.write(",".join(header) + "\n")
        for r in rows:
            fh.write(",".join(f"{v:.4f}" if isinstance(v, float) else str(v) for v in r) + "\n")


def write_markdown(path: Path, title: str, header: list[str], rows: list[list], prov: dict,
                   notes: str = "") -> None:
    lines = [f"# {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        lines.append("| " + " | ".join(f"{v:.2f}" if isinstance(v, float) else str(v) for v in r) + " |")
    if notes:
        lines += ["", notes]
    lines += ["", "Provenance:", "", "```json", json.dumps(prov, indent=1, sort_keys=True), "```", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
