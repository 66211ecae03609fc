"""Population (Gaussian receptive field) encoding of real-valued features into spike times.

The toolbox's scheme (``generate_population.m``, ``population_encoding.m``; docs/design.md
§8.5): each feature, min-max scaled to [0, 1] with the training data's range, feeds
``n_fields`` Gaussian receptive fields with centres ``(2j - 3) / (2 (n_fields - 2))``
for j = 1..n_fields (for 6 fields: (j - 1.5)/4) and width (standard deviation)
``1 / (overlap (n_fields - 2))`` (for 6 fields, overlap 0.7: 1/2.8). A field with
strength ``phi = exp(-(x - c)^2 / (2 width^2))`` spikes at
``round(T/dt (1 - phi)) + 1`` grid steps (halves rounded up), i.e. at ``dt * step`` ms.
The ``+ 1`` is the toolbox's (its 1-based index is used as the time): the first of the
three grid conventions of docs/design.md §8.6, which together with the layer's two
(``agents.sefron``) reproduce the toolbox's published results. So spikes lie in
[dt, T + dt] (in [dt, T] for the default 6 fields and overlap 0.7 on [0, 1]), the
layer's input window. Every input spikes once (no silent inputs).

``transform`` min-max scales with the training range (``fit``); values outside it are
clipped to [0, 1] and a constant training feature maps to 0.5. ``encode`` takes features
already on the [0, 1] scale as they are, as the toolbox does (its data files come
pre-scaled). Output column ``f * n_fields + j`` is field j of feature f.
"""

from __future__ import annotations

import numpy as np

from dpdp.agents.sefron import SefronParams

__all__ = ["PopulationEncoder"]


class PopulationEncoder:
    """Fit per-feature min/max, then encode (n, d) features as (n, d * n_fields) spike times (ms).

    Args:
        n_fields: receptive fields per feature (>= 3).
        overlap: the toolbox's overlap factor (width = 1 / (overlap (n_fields - 2))).
        params: supplies ``T`` (ms) and ``dt`` (ms) of the spike grid.
    """

    def __init__(self, n_fields: int = 6, overlap: float = 0.7, params: SefronParams = SefronParams()) -> None:
        if isinstance(n_fields, bool) or not isinstance(n_fields, (int, np.integer)) or n_fields < 3:
            raise ValueError(f"n_fields must be an int >= 3, got {n_fields!r}")
        if not overlap > 0:
            raise ValueError(f"overlap must be positive, got {overlap!r}")
        self.n_fields = int(n_fields)
        self.overlap = float(overlap)
        self.params = params
        j = np.arange(1, self.n_fields + 1)
        # the toolbox's operation order (generate_population.m), so the floats agree too
        self.centres_ = (2.0 * j - 3.0) / 2.0 / (self.n_fields - 2)
        self.width_ = 1.0 / self.overlap / (self.n_fields - 2)

    @staticmethod
    def _check(X: object) -> np.ndarray:
        if not isinstance(X, np.ndarray):
            raise TypeError(f"X must be a numpy array, got {type(X).__name__}")
        if X.ndim != 2 or X.shape[0] == 0 or X.shape[1] == 0:
            raise ValueError(f"X must be a non-empty 2-D (n_samples, n_features) array, got shape {X.shape}")
        if not (np.issubdtype(X.dtype, np.floating) or np.issubdtype(X.dtype, np.integer)):
            raise TypeError(f"X must be numeric, got dtype {X.dtype}")
        X = X.astype(np.float64)
        if not np.all(np.isfinite(X)):
            raise ValueError("X must be finite (no NaN/inf) for population coding")
        return X

    def fit(self, X: np.ndarray) -> "PopulationEncoder":
        """Record each feature's training min and max."""
        X = self._check(X)
        self.min_ = X.min(axis=0)
        self.max_ = X.max(axis=0)
        return self

    def scale(self, X: np.ndarray) -> np.ndarray:
        """Min-max scale to [0, 1] with the training range (clipped; constant feature -> 0.5)."""
        if not hasattr(self, "min_"):
            raise RuntimeError("PopulationEncoder is not fitted: call fit() first")
        X = self._check(X)
        if X.shape[1] != self.min_.shape[0]:
            raise ValueError(f"X has {X.shape[1]} features, the encoder was fitted with {self.min_.shape[0]}")
        span = self.max_ - self.min_
        safe = np.where(span > 0, span, 1.0)
        z = np.where(span > 0, (X - self.min_) / safe, 0.5)
        return np.clip(z, 0.0, 1.0)

    def encode(self, Z: np.ndarray) -> np.ndarray:
        """(n, d) features on the [0, 1] scale (not clipped) -> (n, d * n_fields) spike times, ms.

        ``step = floor(T/dt (1 - phi) + 1/2) + 1``, time ``dt * step``; needs no ``fit``.
        """
        z = self._check(Z)
        phi = np.exp(-((z[:, :, None] - self.centres_[None, None, :]) ** 2) / (2.0 * self.width_**2))
        steps = np.floor(self.params.steps(self.params.T) * (1.0 - phi) + 0.5) + 1.0
        return (steps * self.params.dt).reshape(z.shape[0], -1)

    def transform(self, X: np.ndarray) -> np.ndarray:
        """(n, d) features -> (n, d * n_fields) float64 spike times in ms: ``encode(scale(X))``."""
        return self.encode(self.scale(X))

    def fit_transform(self, X: np.ndarray) -> np.ndarray:
        return self.fit(X).transform(X)
