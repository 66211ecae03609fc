"""MLC-SEFRON with K neurons per class of each zone (a pool of prototypes per decision).

The paper's MLC-SEFRON (``agents.mlc_sefron``) gives zone j one "assign" and one "do not
assign" neuron. A SEFRON neuron initialised from one sample answers best to views like
that sample, so one neuron per class is one prototype per class. Here each class of zone
j owns K neurons; the class's firing time is the earliest of its pool:

- neuron index ``(2 j + c) K + k`` for class c (0 assign, 1 do not assign), member k;
- ``t_a(j) = min_k t_hat((2 j) K + k)``, ``t_n(j) = min_k t_hat((2 j + 1) K + k)``, and
  ``y_j = 1`` iff ``t_a < t_n`` (the paper's eq. label on the pools);
- initialisation: in the first epoch's order, the k-th sample (k = 0..K-1) with
  ``y_j = c`` that can initialise (an input before ``T_d``) initialises member k of class
  c (``sefron.initial_weights``); thresholds are never updated again; a member with no
  such sample stays silent (threshold +inf, never updated);
- update (the toolbox rule of ``mlc_sefron`` on the pools, winner-take-all inside a
  pool): with ``t_c`` the correct pool's time, a zone is updated when the wrong pool
  fires before ``t_c + T_m``; then the correct pool's earliest member (lowest k on a tie)
  gets ``t_ref = T_d`` if it fired later than ``T_d`` (else unchanged), and every member
  of the wrong pool firing before ``t_c + T_m`` gets ``t_ref = min(T_post, t_c + T_m)``.

K = 1 is exactly ``MLCSefron(update_rule="toolbox")`` (tests/agents/test_mlc_sefron_pool.py).
The forward pass and the update are ``agents.sefron``'s (``OnlineTrainer``).
"""

from __future__ import annotations

import numpy as np

from dpdp.agents import sefron as sf
from dpdp.agents.mlc_sefron import _validate_labels, decide
from dpdp.agents.platt import Platt, fit_platt, platt_proba
from dpdp.agents.sefron import SefronParams

__all__ = ["PooledMLCSefron"]


class PooledMLCSefron:
    """Multi-label SEFRON with ``neurons_per_class`` neurons per class and zone (module doc).

    Fitted attributes: ``weights_`` (2LK, n_inputs, n_q), ``thresholds_`` (2LK,),
    ``n_labels_``, ``n_inputs_``, ``history_`` (online label accuracy per epoch),
    ``calibration_`` (after ``calibrate``).
    """

    def __init__(
        self, params: SefronParams = SefronParams(), neurons_per_class: int = 2, shuffle_seed: int | None = None
    ) -> None:
        if (
            isinstance(neurons_per_class, bool)
            or not isinstance(neurons_per_class, (int, np.integer))
            or neurons_per_class < 1
        ):
            raise ValueError(f"neurons_per_class must be an int >= 1, got {neurons_per_class!r}")
        self.params, self.K, self.shuffle_seed = params, int(neurons_per_class), shuffle_seed
        self.history_: list[float] = []
        self.calibration_: Platt | None = None
        self.meta_: dict = {}

    def fit(self, X: np.ndarray, Y: np.ndarray, progress=None) -> "PooledMLCSefron":
        """Train on spike times X (n, n_inputs; ms, NaN silent) and 0/1 labels Y (n, L)."""
        p, K = self.params, self.K
        X = sf.validate_spike_matrix(X, p)
        Yb = _validate_labels(Y, X.shape[0])
        n, n_in = X.shape
        L = Yb.shape[1]
        S = sf.snap_to_grid(X, p)
        W = np.zeros((2 * L * K, n_in, p.n_q))
        theta = np.full(2 * L * K, np.inf)
        rng = np.random.default_rng(self.shuffle_seed) if self.shuffle_seed is not None else None
        order = np.arange(n) if rng is None else rng.permutation(n)
        self._initialise(W, theta, S, Yb, order)
        self.weights_, self.thresholds_, self.n_labels_, self.n_inputs_ = W, theta, L, n_in
        self.history_, self.calibration_ = [], None
        td, tm, tpost = p.steps(p.T_d), p.steps(p.T_m), p.no_spike_step
        trainer = sf.OnlineTrainer(S, W, theta, p)

        def targets(rows: np.ndarray, t_hat: np.ndarray):
            B = rows.shape[0]
            T = t_hat.reshape(B, L, 2, K)
            win = T.argmin(axis=3)  # (B, L, 2): earliest member of each pool, lowest k on ties
            g = np.take_along_axis(T, win[..., None], axis=3)[..., 0]
            ta, tn, y = g[..., 0], g[..., 1], Yb[rows]
            wrong = (ta < tn) != y
            update = np.where(y, tn - ta, ta - tn) < tm
            c = np.where(y, 0, 1)  # the correct pool
            tc = np.where(y, ta, tn)
            ref = T.copy()
            bi, li = np.nonzero(update)
            ci = c[bi, li]
            ki = win[bi, li, ci]
            ref[bi, li, ci, ki] = np.minimum(T[bi, li, ci, ki], td)
            wrong_pool = ref[bi, li, 1 - ci]  # (u, K)
            limit = np.minimum(tc[bi, li] + tm, tpost)[:, None]
            push = T[bi, li, 1 - ci] < (tc[bi, li] + tm)[:, None]
            ref[bi, li, 1 - ci] = np.where(push, limit, wrong_pool)
            return ref.reshape(B, -1), L - np.count_nonzero(wrong, axis=1)

        for epoch in range(p.epochs):
            if epoch > 0 and rng is not None:
                order = rng.permutation(n)
            acc = trainer.epoch(order, targets) / float(n * L)
            self.history_.append(acc)
            if progress is not None:
                progress(epoch + 1, p.epochs, acc)
        return self

    def _initialise(self, W, theta, S, Yb, order) -> None:
        K = self.K
        valid = sf.can_initialise(S, self.params)[order]
        for j in range(Yb.shape[1]):
            for c, want in ((0, Yb[order, j]), (1, ~Yb[order, j])):
                rows = order[want & valid][:K]
                for k, row in enumerate(rows):
                    w0, th0 = sf.initial_weights(S[row], self.params)
                    W[(2 * j + c) * K + k], theta[(2 * j + c) * K + k] = w0, th0

    def pair_steps(self, X: np.ndarray) -> np.ndarray:
        """(n, 2L) firing steps of the pools: column 2j = assign, 2j+1 = do not assign."""
        steps = sf.spike_steps_of(self.weights_, self.thresholds_, X, self.params, self.n_inputs_)
        return steps.reshape(steps.shape[0], self.n_labels_, 2, self.K).min(axis=3).reshape(steps.shape[0], -1)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(n, L) uint8: 1 iff the assign pool fires strictly first (eq. label on the pools)."""
        return decide(self.pair_steps(X))

    def margins(self, X: np.ndarray) -> np.ndarray:
        """(n, L) ms: t(do not assign pool) - t(assign pool)."""
        s = self.pair_steps(X)
        return sf.steps_to_ms(s[:, 1::2] - s[:, 0::2], self.params)

    def calibrate(self, X: np.ndarray, Y: np.ndarray, l2: float = 1e-3) -> "PooledMLCSefron":
        """Per-label Platt scaling of ``margins`` on held-out (X, Y), as ``MLCSefron.calibrate``."""
        self.calibration_ = fit_platt(self.margins(X), _validate_labels(Y, np.asarray(X).shape[0]), l2=l2)
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        if self.calibration_ is None:
            raise RuntimeError("PooledMLCSefron is not calibrated: call calibrate(X, Y) on held-out data first")
        return platt_proba(self.margins(X), self.calibration_)
