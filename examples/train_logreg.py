"""Train the example plug-in (``logreg_labeller.py``): one L2-regularised logistic regression
per zone on the training split of the project's data set, fitted by Newton's method.

    dpdp generate --scenarios 1500 --train 40000      # data/dataset_<mode>.npz
    python examples/train_logreg.py --data-dir data   # examples/logreg_<mode>.npz

Each zone's weights minimise the mean log loss plus ``l2`` / 2 * |w|^2 (the bias too);
Newton's method stops when no weight moves by more than 1e-8 or after 50 steps. The
output records the data set's digest, the settings and the test split's label accuracy.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from dpdp.experiments.artifacts import default_dataset_path
from dpdp.experiments.dataset import load_dataset
from dpdp.experiments.provenance import code_version, file_digest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from logreg_labeller import LogRegLabeller, features  # noqa: E402


def fit_zone(F: np.ndarray, y: np.ndarray, l2: float, steps: int = 50) -> np.ndarray:
    """Weights of one zone: Newton's method on the mean log loss + l2 / 2 |w|^2."""
    n, d = F.shape
    w = np.zeros(d)
    for _ in range(steps):
        p = 1.0 / (1.0 + np.exp(-np.clip(F @ w, -60.0, 60.0)))
        grad = F.T @ (p - y) / n + l2 * w
        hess = (F * (p * (1.0 - p))[:, None]).T @ F / n + l2 * np.eye(d)
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.abs(step).max() < 1e-8:
            break
    return w


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-dir", default="data")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent))
    ap.add_argument("--l2", type=float, default=1e-4)
    ap.add_argument("--observation", choices=["partial", "full", "both"], default="both")
    args = ap.parse_args()
    for mode in ("partial", "full") if args.observation == "both" else (args.observation,):
        path = default_dataset_path(mode, args.data_dir)
        ds = load_dataset(path)
        F, Y = features(ds.X_train), ds.Y_train.astype(np.float64)
        W = np.stack([fit_zone(F, Y[:, z], args.l2) for z in range(Y.shape[1])], axis=1)
        accuracy = float((LogRegLabeller(W).predict(ds.X_test) == ds.Y_test).mean())
        meta = {
            "observation": mode,
            "data": path.name,
            "data_digest": file_digest(path),
            "l2": args.l2,
            "train_samples": int(F.shape[0]),
            "test_samples": int(ds.X_test.shape[0]),
            "test_label_accuracy": round(accuracy, 6),
            "data_meta": ds.meta,
            "code_version": code_version(),
        }
        out = Path(args.out) / f"logreg_{mode}.npz"
        np.savez(out, W=W, meta=np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8))
        print(f"{mode}: {W.shape[1]} zones, test label accuracy {accuracy:.4f} -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
