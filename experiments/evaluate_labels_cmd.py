"""``dpdp evaluate-labels``: per-zone precision, recall and F1 on the test split (paper Fig. 5).

Writes ``results/labels_<mode>.csv`` (zone, precision, recall, F1, support) with a
header comment recording the model and data set digests, and ``results/labels_<mode>.png``
(the three curves over the zones, like the paper's figure).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from agents.mlc_sefron import MLCSefron
from protocol.errors import ConfigError

from .dataset import load_dataset
from .generate_cmd import default_dataset_path
from .label_metrics import ZoneMetrics, zone_metrics
from .provenance import code_version, file_digest
from .train_cmd import default_model_path

__all__ = ["add_arguments", "run", "load_model_for", "plot_zone_metrics"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--observation", choices=["partial", "full", "both"], default="both")
    p.add_argument("--data-dir", default="data")
    p.add_argument("--model", help="model file (one mode only; default the shipped model)")
    p.add_argument("--out-dir", default="results")
    p.add_argument("--limit", type=int, default=0, help="evaluate only the first N test samples (0: all)")


def load_model_for(mode: str, path: str | Path | None = None) -> MLCSefron:
    """Load a model and insist that it was trained for ``mode``."""
    path = Path(path) if path else default_model_path(mode)
    if not path.exists():
        raise ConfigError(f"{path}: no model; run `dpdp train --observation {mode}` first")
    try:
        return MLCSefron.load(path, expected={"observation_mode": mode})
    except (ValueError, OSError, KeyError) as exc:
        text = str(exc)
        raise ConfigError(text if str(path) in text else f"{path}: {text}") from exc


def plot_zone_metrics(metrics: ZoneMetrics, title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    zones = range(1, metrics.f1.shape[0] + 1)
    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=120)
    ax.plot(zones, metrics.recall, "-o", color="purple", label="Recall", ms=3)
    ax.plot(zones, metrics.f1, "-s", color="blue", label="F1-score", ms=3)
    ax.plot(zones, metrics.precision, "-^", color="red", label="Precision", ms=3)
    ax.set_xlabel("zone")
    ax.set_ylabel("score")
    ax.set_ylim(0, 1.02)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower center", ncol=3, fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    modes = ("partial", "full") if args.observation == "both" else (args.observation,)
    if args.model and len(modes) > 1:
        raise ConfigError("--model needs --observation partial or full")
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for mode in modes:
        data = default_dataset_path(mode, args.data_dir)
        if not data.exists():
            raise ConfigError(f"{data}: no data set; run `dpdp generate` first")
        ds = load_dataset(data)
        model_path = Path(args.model) if args.model else default_model_path(mode)
        model = load_model_for(mode, model_path)
        X, Y = (ds.X_test[: args.limit], ds.Y_test[: args.limit]) if args.limit else (ds.X_test, ds.Y_test)
        m = zone_metrics(Y, model.predict(X))
        header = {"model": str(model_path), "model_digest": file_digest(model_path), "data": str(data),
                  "data_digest": file_digest(data), "test_samples": int(X.shape[0]), "code_version": code_version(),
                  "label_accuracy": round(m.label_accuracy, 6)}
        csv = out_dir / f"labels_{mode}.csv"
        with open(csv, "w") as fh:
            fh.write(f"# {json.dumps(header, sort_keys=True)}\n")
            fh.write("zone,precision,recall,f1,support\n")
            for z, p, r, f, s in m.rows():
                fh.write(f"{z},{p:.4f},{r:.4f},{f:.4f},{s}\n")
        plot_zone_metrics(m, f"MLC-SEFRON, {mode} observation ({X.shape[0]} test samples)",
                          out_dir / f"labels_{mode}.png")
        print(f"{mode}: label accuracy {m.label_accuracy:.4f}; F1 per zone {m.f1.min():.3f} .. {m.f1.max():.3f} "
              f"-> {csv}, {out_dir / f'labels_{mode}.png'}")
    return 0
