"""Platt scaling: a calibrated probability from a classifier's margin, per label (pure numpy).

Model (Platt 1999): for label j with margin ``m`` (for MLC-SEFRON
``t(do not assign) - t(assign)`` in ms, ``MLCSefron.margins``)

    p_j(m) = sigmoid(a_j m + b_j),   sigmoid(z) = 1 / (1 + exp(-z)),

fitted on held-out data by maximum likelihood with a tiny L2 term, i.e. per label

    minimise  J(a, b) = sum_i [log(1 + exp(z_i)) - y_i z_i] + (l2 / 2) (a^2 + b^2),
              z_i = a m_i + b,

by Newton's method with backtracking (Armijo) line search, all labels at once. For
``l2 > 0`` J is strictly convex with Hessian >= l2 I, so the optimum is finite and unique
also when the two classes are separable in m; Newton converges to it from the start
``(0, logit(base rate))``. A label with only one class in the calibration data
(k positives of n, k = 0 or k = n) is not fitted: ``a = 0`` and
``b = logit((k + 1) / (n + 2))`` (Laplace-smoothed base rate).

Probabilities are clipped to ``[2^-53, 1 - 2^-53]``: never exactly 0 or 1, so that
``log p`` and ``log(1 - p)`` stay finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Platt", "fit_platt", "platt_proba", "sigmoid"]

_P_MIN = 2.0**-53
_ARMIJO = 1e-4


@dataclass(frozen=True, eq=False)
class Platt:
    """Fitted per-label Platt scaling.

    Attributes:
        a: (L,) slopes, 1 / (margin unit) (1/ms for MLC-SEFRON margins).
        b: (L,) intercepts.
        n: number of calibration samples it was fitted on.
    """

    a: np.ndarray
    b: np.ndarray
    n: int

    def __post_init__(self) -> None:
        a, b = np.asarray(self.a, dtype=np.float64), np.asarray(self.b, dtype=np.float64)
        if a.ndim != 1 or a.shape != b.shape or a.size == 0:
            raise ValueError(f"Platt a and b must be equal-length non-empty 1-D arrays, got {a.shape}, {b.shape}")
        if not (np.isfinite(a).all() and np.isfinite(b).all()):
            raise ValueError("Platt a and b must be finite")
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 1:
            raise ValueError(f"Platt n (calibration samples) must be an int >= 1, got {self.n!r}")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "n", int(self.n))


def sigmoid(z: np.ndarray) -> np.ndarray:
    """1 / (1 + exp(-z)) without overflow (exp of -|z| only)."""
    z = np.asarray(z, dtype=np.float64)
    e = np.exp(-np.abs(z))
    return np.where(z >= 0.0, 1.0 / (1.0 + e), e / (1.0 + e))


def _objective(m, y, a, b, l2) -> np.ndarray:
    z = m * a + b
    return (np.logaddexp(0.0, z) - y * z).sum(axis=0) + 0.5 * l2 * (a * a + b * b)


def fit_platt(margins: np.ndarray, Y: np.ndarray, l2: float = 1e-3, max_iter: int = 100, tol: float = 1e-12) -> Platt:
    """Maximum-likelihood Platt scaling per column (module docstring).

    Args:
        margins: (n, L) finite margins.
        Y: (n, L) 0/1 (or bool) labels.
        l2: L2 weight on (a, b), > 0 (keeps separable labels finite).
        max_iter: Newton steps at most; RuntimeError if not converged by then.
        tol: a label stops (after one more full Newton step) when its Newton decrement
            ``g' H^-1 g`` is at most ``tol (1 + J)``.
    """
    m = np.asarray(margins, dtype=np.float64)
    if m.ndim != 2 or m.shape[0] == 0 or m.shape[1] == 0:
        raise ValueError(f"margins must be a non-empty 2-D (n, L) array, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError("margins must be finite")
    Y = np.asarray(Y)
    if Y.shape != m.shape:
        raise ValueError(f"Y has shape {Y.shape}, margins have {m.shape}")
    if not np.all((Y == 0) | (Y == 1)):
        raise ValueError("Y must contain only 0/1")
    if not (isinstance(l2, (int, float)) and math.isfinite(l2) and l2 > 0):
        raise ValueError(f"l2 must be a finite number > 0, got {l2!r}")
    y = Y.astype(np.float64)
    n = m.shape[0]
    k = y.sum(axis=0)
    rate = (k + 1.0) / (n + 2.0)
    a = np.zeros(m.shape[1])
    b = np.log(rate) - np.log1p(-rate)
    todo = (k > 0) & (k < n)  # one-class labels keep a = 0, b = logit(smoothed rate)
    for _ in range(max_iter):
        if not todo.any():
            break
        p = sigmoid(m * a + b)
        r, w = p - y, p * (1.0 - p)
        ga = (r * m).sum(axis=0) + l2 * a
        gb = r.sum(axis=0) + l2 * b
        haa = (w * m * m).sum(axis=0) + l2
        hab = (w * m).sum(axis=0)
        hbb = w.sum(axis=0) + l2
        det = haa * hbb - hab * hab
        da = np.where(todo, (hbb * ga - hab * gb) / det, 0.0)
        db = np.where(todo, (haa * gb - hab * ga) / det, 0.0)
        dec = ga * da + gb * db  # Newton decrement g' H^-1 g, ~ 2 (J - min J)
        j0 = _objective(m, y, a, b, l2)
        last = todo & (dec <= tol * (1.0 + np.abs(j0)))  # take one more full step and stop
        search = todo & ~last
        step = np.ones_like(a)
        for _ in range(60):  # halve a label's step until it decreases J enough (Armijo)
            short = search & (_objective(m, y, a - step * da, b - step * db, l2) > j0 - _ARMIJO * step * dec)
            if not short.any():
                break
            step = np.where(short, 0.5 * step, step)
        a, b = a - step * da, b - step * db
        todo &= ~last
    if todo.any():
        raise RuntimeError(
            f"Platt fit did not converge in {max_iter} Newton steps for labels {np.flatnonzero(todo).tolist()}"
        )
    return Platt(a=a, b=b, n=n)


def platt_proba(margins: np.ndarray, platt: Platt) -> np.ndarray:
    """(n, L) margins -> (n, L) probabilities sigmoid(a m + b), clipped to [2^-53, 1 - 2^-53]."""
    m = np.asarray(margins, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] != platt.a.shape[0]:
        raise ValueError(f"margins must have shape (n, {platt.a.shape[0]}), got {m.shape}")
    return np.clip(sigmoid(m * platt.a + platt.b), _P_MIN, 1.0 - _P_MIN)
