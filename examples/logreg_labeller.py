"""A plug-in labeller: one logistic regression per zone, in plain numpy.

Use it in place of the MLC-SEFRON in any DSL column or run::

    dpdp table1 --labeller examples/logreg_labeller.py:factory --episodes 200
    dpdp swarm --labeller examples/logreg_labeller.py:factory --defenders 3

``factory(observation)`` loads the weights ``examples/train_logreg.py`` wrote beside this
file (``logreg_<observation>.npz``). Features of a view (2m spike times in ms, NaN silent;
``dpdp.agents.encoding``): for each zone, whether a defender is there, whether an
intruder is there, and that intruder's urgency 1 - t / T (T = the 3 ms input window, so
1 at arrival and 0 at the 8 s horizon); then a bias. Zone z's probability is
sigmoid(w_z . features), its label 1 when that is at least 0.5.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["LogRegLabeller", "features", "factory", "WINDOW_MS"]

#: The spike encoding's input window, ms (``EncodingParams.window_ms``).
WINDOW_MS = 3.0
HERE = Path(__file__).resolve().parent


def features(X: np.ndarray) -> np.ndarray:
    """(n, 2m) spike times -> (n, 3m + 1): defender present, intruder present, urgency, bias."""
    X = np.asarray(X, dtype=np.float64)
    m = X.shape[1] // 2
    present = ~np.isnan(X)
    urgency = np.where(present[:, m:], 1.0 - np.nan_to_num(X[:, m:]) / WINDOW_MS, 0.0)
    return np.hstack([present.astype(np.float64), urgency, np.ones((X.shape[0], 1))])


class LogRegLabeller:
    """Zone z's probability is sigmoid(features(X) @ W[:, z]) (``W``: (3m + 1, m))."""

    def __init__(self, W: np.ndarray) -> None:
        self.W = np.asarray(W, dtype=np.float64)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        z = features(X) @ self.W
        return 1.0 / (1.0 + np.exp(-np.clip(z, -60.0, 60.0)))

    def predict(self, X: np.ndarray) -> np.ndarray:
        return (self.predict_proba(X) >= 0.5).astype(np.uint8)


def factory(observation: str) -> LogRegLabeller:
    """The labeller of ``observation`` ("partial" or "full") from ``logreg_<observation>.npz``."""
    with np.load(HERE / f"logreg_{observation}.npz", allow_pickle=False) as z:
        return LogRegLabeller(z["W"])
