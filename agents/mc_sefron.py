"""MC-SEFRON: multi-class SEFRON head, one output neuron per class, earliest spike wins.

Training follows the authors' toolbox (``MC_SEFRON.m``; docs/design.md §8.4):

- Initialisation pre-pass in the first epoch's presentation order: the first sample of
  class c (with some input before ``T_d``) initialises neuron c (``sefron.initial_weights``);
  thresholds are never updated again.
- Every epoch presents every sample; with t_c the correct neuron's firing time:
  nothing happens if every wrong neuron fires at or after ``t_c + T_m``. Otherwise the
  correct neuron gets ``t_ref = T_d`` if it fired later than ``T_d`` (it is only ever
  pulled earlier) and each wrong neuron firing before ``t_c + T_m`` gets
  ``t_ref = min(T_post, t_c + T_m)``; other neurons are left alone.
- Firing times follow the layer's grid conventions (``agents.sefron``): ``T_post`` means
  "did not fire", a crossing at the last grid step gives ``T_post + dt``.
- Prediction: the earliest neuron; ties go to the lowest class index (as the toolbox's
  ``validate.m`` does: its interpolating tie-break branch is unreachable, ``size(val, 1)``
  of a row vector is always 1); when the earliest time is ``T_post`` (no neuron fired
  before the others' "did not fire") the prediction is ``-1`` (a miss). Labels must be
  non-negative integers, so -1 never collides with a class.
- ``history_[e]``: online training accuracy of epoch e (prediction before each update).
  The fitted attributes hold the current state while ``fit`` runs, so a ``progress``
  callback may call ``predict`` (that is how the toolbox's per-epoch accuracies are
  measured: after the epoch, on the whole set).
"""

from __future__ import annotations

import os
from typing import Callable, Mapping

import numpy as np

from dpdp.agents import sefron as sf
from dpdp.agents._estimator import EstimatorContract, sample_weighted_mean
from dpdp.agents._sefron_io import load_model, save_model
from dpdp.agents.sefron import SefronParams

__all__ = ["MCSefron", "earliest_class"]

_KIND = "mc_sefron"
NO_SPIKE = -1


def earliest_class(t_steps: np.ndarray, no_spike: int) -> np.ndarray:
    """(..., C) firing times -> (...,) index of the earliest (lowest index on ties).

    -1 (a miss) when the earliest time equals ``no_spike`` ("did not fire", T_post): a
    neuron whose crossing came at the last grid step has time T_post + dt (sefron
    convention 3), fires, but cannot win against a neuron that did not fire (toolbox).
    """
    t_steps = np.asarray(t_steps)
    idx = np.argmin(t_steps, axis=-1)  # argmin returns the first minimum
    return np.where(t_steps.min(axis=-1) != no_spike, idx, NO_SPIKE)


def _desired_times(t_hat: np.ndarray, c: np.ndarray, td: int, tm: int, tp: int) -> np.ndarray:
    """Desired firing steps (b, C) of samples with firing steps t_hat (b, C) and correct neurons c (b,).

    Toolbox rule (module docstring, docs/design.md §8.4), with t_c = t_hat[c]: the wrong
    neurons firing before ``t_c + T_m`` get ``min(T_post, t_c + T_m)``; if there is any,
    the correct neuron gets ``T_d`` when ``t_c > T_d``; every other entry stays ``t_hat``.
    """
    b = np.arange(t_hat.shape[0])
    tc = t_hat[b, c]
    early = t_hat < (tc + tm)[:, None]
    early[b, c] = False
    t_ref = np.where(early, np.minimum(tp, tc + tm)[:, None], t_hat)
    t_ref[b, c] = np.where(early.any(axis=1) & (tc > td), td, tc)
    return t_ref


def _validate_classes(y: object, n_samples: int | None) -> np.ndarray:
    if y is None:
        raise ValueError("this estimator requires y to be passed, but the target y is None")
    if isinstance(y, (list, tuple)):
        y = np.asarray(y)
    if not isinstance(y, np.ndarray):
        raise TypeError(f"y must be a numpy array of class labels, got {type(y).__name__}")
    if y.ndim != 1:
        raise ValueError(f"y must be 1-D (n_samples,), got shape {y.shape}")
    if n_samples is not None and y.shape[0] != n_samples:
        raise ValueError(f"X has {n_samples} rows but y has {y.shape[0]}")
    if np.issubdtype(y.dtype, np.floating):
        if not np.all(np.isfinite(y)) or not np.all(y == np.round(y)):
            raise ValueError("Unknown label type: y must hold whole-number class labels, got continuous values")
    elif not np.issubdtype(y.dtype, np.integer):
        raise TypeError(f"y must be an integer array, got dtype {y.dtype}")
    y = y.astype(np.int64)
    if (y < 0).any():
        raise ValueError(f"class labels must be >= 0, got {int(y.min())}")
    return y


class MCSefron(EstimatorContract):
    """Multi-class SEFRON classifier, a scikit-learn estimator (``agents._estimator``); see
    the module docstring.

    Args:
        params: layer constants (``SefronParams``), ``params.epochs`` passes in ``fit``.
        shuffle_seed: None -> samples in the given order every epoch; an int -> a fresh
            permutation per epoch from ``np.random.default_rng(shuffle_seed)``.

    The constructor only stores its arguments (``fit`` checks them); ``get_params`` /
    ``set_params`` (also ``params__<field>``) make ``clone``, ``GridSearchCV`` and
    ``cross_val_score`` work; tags: multi-class, NaN inputs allowed (NaN = a silent input).
    ``score`` is the accuracy (a miss, -1, is wrong). It has no ``predict_proba``: first
    spike times are not probabilities and the head has no calibration.

    scikit-learn's ``parametrize_with_checks`` checks it cannot pass (docs/sklearn.md has the
    full list): those whose X lies outside the spike-time window [0, T + dt] ms (most
    fitting checks); non-float, complex, object or non-ndarray X (refused, not coerced);
    ``check_classifiers_one_label`` (one neuron that does not fire is a miss, -1);
    ``check_supervised_y_2d`` (a column target is refused); the default ``params`` (a
    frozen ``SefronParams``) and its own ``NotFittedError``, as for MLC-SEFRON.

    Fitted attributes: ``classes_`` (sorted labels), ``weights_`` (C, n_inputs, n_q),
    ``thresholds_`` (C,) (+inf = never initialised), ``n_inputs_`` (= ``n_features_in_``),
    ``init_sample_``, ``history_``, ``meta_``.
    """

    def __init__(self, params: SefronParams = SefronParams(), shuffle_seed: int | None = None) -> None:
        # scikit-learn contract: store the arguments as given; ``fit`` checks them
        self.params = params
        self.shuffle_seed = shuffle_seed

    def _check_params(self) -> SefronParams:
        """The constructor arguments are valid (one ValueError / TypeError naming the bad one)."""
        if not isinstance(self.params, SefronParams):
            raise TypeError(f"params must be a SefronParams, got {type(self.params).__name__}")
        seed = self.shuffle_seed
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise TypeError(f"shuffle_seed must be an int or None, got {seed!r}")
        return self.params

    def score(self, X: np.ndarray, y: np.ndarray, sample_weight=None) -> float:
        """Accuracy: the (weighted) share of rows ``predict`` gets right (a miss, -1, is wrong)."""
        y = _validate_classes(y, np.shape(X)[0] if np.ndim(X) == 2 else -1)
        return sample_weighted_mean(self.predict(X) == y, sample_weight)

    def __sklearn_tags__(self):
        return self._base_tags(multi_label=False)

    def fit(
        self, X: np.ndarray, y: np.ndarray, progress: Callable[[int, int, float], None] | None = None
    ) -> "MCSefron":
        """Train on spike times X (n, n_inputs; ms, NaN = silent) and class labels y (n,)."""
        p = self._check_params()
        y = _validate_classes(y, None)  # the target first: its type errors are the clearer ones
        X = sf.validate_spike_matrix(X, p)
        y = _validate_classes(y, X.shape[0])
        classes, yi = np.unique(y, return_inverse=True)
        n, n_in = X.shape
        C = classes.shape[0]
        S = sf.snap_to_grid(X, p)
        rng = np.random.default_rng(self.shuffle_seed) if self.shuffle_seed is not None else None

        def order_of_epoch() -> np.ndarray:
            return np.arange(n) if rng is None else rng.permutation(n)

        W = np.zeros((C, n_in, p.n_q))
        theta = np.full(C, np.inf)
        order = order_of_epoch()
        valid = sf.can_initialise(S, p)
        init_sample = np.full(C, -1, dtype=np.int64)
        for c in range(C):
            rows = order[(yi[order] == c) & valid[order]]
            if rows.size:
                init_sample[c] = rows[0]
                W[c], theta[c] = sf.initial_weights(S[rows[0]], p)

        # Expose the (in-place updated) state while fitting, so ``progress`` may call
        # ``predict`` (e.g. on held-out data) after each epoch.
        self.classes_, self.weights_, self.thresholds_ = classes, W, theta
        self.n_inputs_, self.init_sample_ = n_in, init_sample
        self.history_ = history = []
        self.meta_ = {}
        trainer = sf.OnlineTrainer(S, W, theta, p)
        td, tm, tp = p.steps(p.T_d), p.steps(p.T_m), p.no_spike_step

        def targets(rows: np.ndarray, t_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            c = yi[rows]
            return _desired_times(t_hat, c, td, tm, tp), earliest_class(t_hat, tp) == c

        for epoch in range(p.epochs):
            if epoch > 0:
                order = order_of_epoch()
            n_correct = trainer.epoch(order, targets)
            acc = n_correct / float(n)
            history.append(acc)
            if progress is not None:
                progress(epoch + 1, p.epochs, acc)
        return self

    def first_spike_times(self, X: np.ndarray) -> np.ndarray:
        """(n, C) first-spike times in ms, one column per class of ``classes_``."""
        self._check_fitted()
        steps = sf.spike_steps_of(self.weights_, self.thresholds_, X, self.params, self.n_inputs_)
        return sf.steps_to_ms(steps, self.params)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(n,) int64 class labels; -1 (a miss) where the earliest firing time is T_post (did not fire)."""
        self._check_fitted()
        steps = sf.spike_steps_of(self.weights_, self.thresholds_, X, self.params, self.n_inputs_)
        idx = earliest_class(steps, self.params.no_spike_step)
        return np.where(idx >= 0, self.classes_[np.maximum(idx, 0)], NO_SPIKE).astype(np.int64)

    def save(self, path: str | os.PathLike, meta: Mapping) -> None:
        """Write the model and ``meta`` (JSON) to one .npz."""
        self._check_fitted()
        save_model(
            path,
            _KIND,
            self.params,
            meta,
            {
                "weights": self.weights_.astype(np.float64),
                "thresholds": self.thresholds_.astype(np.float64),
                "classes": self.classes_.astype(np.int64),
                "n_inputs": np.int64(self.n_inputs_),
                "init_sample": self.init_sample_.astype(np.int64),
                "history": np.asarray(self.history_, dtype=np.float64),
            },
        )

    @classmethod
    def load(cls, path: str | os.PathLike, expected: Mapping | None = None) -> "MCSefron":
        """Read a model written by ``save``; ``expected`` metadata must match (ValueError otherwise)."""
        params, meta, a = load_model(
            path, _KIND, ("weights", "thresholds", "classes", "n_inputs", "init_sample", "history"), expected
        )
        C, n_in = a["classes"].shape[0], int(a["n_inputs"])
        if a["weights"].shape != (C, n_in, params.n_q) or a["thresholds"].shape != (C,):
            raise ValueError(f"{path}: inconsistent model arrays for {C} classes, {n_in} inputs")
        model = cls(params)
        model.classes_ = a["classes"].astype(np.int64)
        model.weights_ = a["weights"].astype(np.float64)
        model.thresholds_ = a["thresholds"].astype(np.float64)
        model.n_inputs_ = n_in
        model.init_sample_ = a["init_sample"].astype(np.int64)
        model.history_ = [float(x) for x in a["history"]]
        model.meta_ = meta
        return model
