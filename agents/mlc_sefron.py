"""MLC-SEFRON: the paper's multi-label classifier (binary relevance with neuron pairs).

Architecture (paper, "Architecture of MLC-SEFRON", eq. "label"): label j owns the
neuron pair 2j ("assign", the paper's 2j-1) and 2j+1 ("do not assign", the paper's 2j);
``y_j = 1`` iff ``t_hat(2j) < t_hat(2j+1)`` strictly (ties give 0).

Learning (paper, "MLC-SEFRON learning algorithm"; docs/design.md §8.4):

- Initialisation: before the first epoch, walk the samples in the first epoch's
  presentation order; the first sample with ``y_j = 1`` initialises neuron 2j, the first
  with ``y_j = 0`` initialises 2j+1 (``sefron.initial_weights``). Samples with no input
  before ``T_d`` are passed over (they cannot initialise). Thresholds are never
  updated again. ``init_sample_`` records which row initialised each neuron.
- Every epoch presents every sample once (given order, or a seeded permutation per epoch
  when ``shuffle_seed`` is set). A label is updated only when it is misclassified:
  * escaped intruder (``c_j = 1``, ``t_a >= t_n``; eq. d1):
    ``t^d_a = min(t_a, T_d)``, ``t^d_n = max(t_n, t^d_a + T_m)``;
  * incorrect assignment (``c_j = 0``, ``t_a < t_n``; eq. d2):
    ``t^d_n = min(t_n, T_d)``, ``t^d_a = max(t_a, t^d_n + T_m)``;
  both neurons of the pair then get the SEFRON update towards their desired times
  (a neuron whose desired time equals its actual time is unchanged).
  All labels of one sample are handled at once (they are independent problems).
- ``update_rule="toolbox"`` instead treats each pair as a
  two-class MC-SEFRON problem exactly as the authors' toolbox (MC_SEFRON.m) does: with
  ``t_c`` / ``t_w`` the firing times of the correct / wrong neuron of the pair, a label is
  updated whenever ``t_w < t_c + T_m`` (also when it is correctly classified but inside
  the margin); the correct neuron gets ``t^d_c = T_d`` if ``t_c > T_d`` (else unchanged)
  and the wrong one ``t^d_w = min(T_post, t_c + T_m)`` (margin from the correct neuron's
  *actual* time, not its desired time as in eqs. d1/d2). The estimator's default is
  ``"paper"``, so that eqs. d1/d2 are what ``MLCSefron()`` does; ``dpdp train`` picks the
  rule by the training study (``experiments.training``; docs/results.md), which measures both.
- ``history_[e]`` is the label accuracy of epoch e measured online, i.e. each sample's
  prediction *before* its update (free: that forward pass is needed anyway).

Firing times follow the layer's grid conventions (``agents.sefron``, docs/design.md §8.6):
``t_hat`` is one step after the first crossing, ``T_post`` means "did not fire", and a
crossing at the last grid step gives ``T_post + dt``. The comparisons above (training and
eq. label) use these times literally, so in that rare last-step case the firing neuron
counts as *later* than a silent one (training then treats the label like any other).

Uninitialised neurons (a label that was always 1, or always 0, in training) have zero
weights and threshold +inf: they never fire, so their time is ``T_post``. Hence a label
with only the "assign" neuron predicts 1 exactly when that neuron fires before
``T_post`` (a crossing by ``T_post - 2 dt``), and a label with only the "do not assign"
neuron (or none) predicts 0 unless that neuron's crossing comes at the last grid step.

Calibrated confidence (``margins``, ``calibrate``, ``predict_proba``): per label a Platt
scaling ``p = sigmoid(a m + b)`` of the margin ``m = t(do not assign) - t(assign)`` (ms),
fitted by maximum likelihood on held-out data (``agents.platt``) and saved with the model.
"""

from __future__ import annotations

import os
from typing import Callable, Mapping

import numpy as np

from dpdp.agents import sefron as sf
from dpdp.agents._estimator import EstimatorContract, NotCalibratedError, sample_weighted_mean
from dpdp.agents._sefron_io import load_model, save_model
from dpdp.agents.platt import Platt, fit_platt, platt_proba
from dpdp.agents.sefron import SefronParams

__all__ = ["MLCSefron", "ProgressFn", "UPDATE_RULES", "decide"]

ProgressFn = Callable[[int, int, float], None]
"""progress(epoch (1-based), n_epochs, train_label_accuracy of that epoch).

While ``fit`` runs, the fitted attributes already hold the current state, so a progress
callback may call ``predict`` (e.g. to monitor a held-out split)."""

UPDATE_RULES = ("paper", "toolbox")
"""``paper``: eqs. d1/d2, misclassified labels only; ``toolbox``: MC-SEFRON toolbox rule per pair."""

_KIND = "mlc_sefron"


def _validate_labels(Y: object, n_samples: int | None) -> np.ndarray:
    if Y is None:
        raise ValueError("this estimator requires y to be passed, but the target y is None")
    if isinstance(Y, (list, tuple)):
        Y = np.asarray(Y)
    if not isinstance(Y, np.ndarray):
        raise TypeError(f"Y must be a numpy array of 0/1 labels, got {type(Y).__name__}")
    if Y.ndim != 2:
        raise ValueError(f"Y must be 2-D (n_samples, n_labels), got shape {Y.shape}")
    if n_samples is not None and Y.shape[0] != n_samples:
        raise ValueError(f"X has {n_samples} rows but Y has {Y.shape[0]}")
    if Y.shape[1] == 0:
        raise ValueError("Y must have at least one label column")
    if not (np.issubdtype(Y.dtype, np.integer) or np.issubdtype(Y.dtype, np.floating) or Y.dtype == bool):
        raise TypeError(f"Y must be numeric or bool, got dtype {Y.dtype}")
    bad = ~((Y == 0) | (Y == 1))
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ValueError(f"Y must contain only 0/1; Y[{r}, {c}] = {Y[r, c].item()!r}")
    return Y.astype(bool)


class MLCSefron(EstimatorContract):
    """Multi-label SEFRON classifier, a scikit-learn estimator (``agents._estimator``).

    The constructor only stores its arguments (``fit`` checks them); ``get_params`` /
    ``set_params`` (also ``params__<field>``, e.g. ``params__epochs``) make ``clone``,
    ``GridSearchCV`` and ``cross_val_score`` work; tags: multi-label, NaN inputs allowed
    (NaN = a silent input). ``score`` is the subset accuracy (every label of a row right),
    as for scikit-learn's multi-label classifiers. ``predict_proba`` exists once the model
    is calibrated (``calibrate``; before, ``hasattr(model, "predict_proba")`` is False).
    scikit-learn's ``parametrize_with_checks`` checks it cannot pass (docs/sklearn.md has the
    full list): those whose X lies outside the spike-time window [0, T + dt] ms (most
    fitting checks: an input is a spike time); non-float, complex, object or non-ndarray X
    (refused, not coerced); 1-D or multi-class targets (it learns a 2-D 0/1 label
    matrix); ``check_parameters_default_constructible`` (the default ``params`` is a
    frozen ``SefronParams``, not a scalar); ``check_estimators_unfitted`` (it raises
    dpdp's ``NotFittedError``, not scikit-learn's, which stays optional).

    Args:
        params: layer constants (``SefronParams``), ``params.epochs`` passes in ``fit``.
        shuffle_seed: None -> samples in the given order every epoch; an int -> a fresh
            permutation per epoch from ``np.random.default_rng(shuffle_seed)``.
        update_rule: "paper" (default; eqs. d1/d2, only misclassified labels) or
            "toolbox" (each pair as a 2-class MC-SEFRON with margin updates, module doc).
        decision_bias_ms: operating point of the output layer, ms: label 1 iff
            t(assign) < t(do not assign) + bias. 0 is the paper's rule (eq. label); a
            positive bias trades precision for recall. It does not affect training.

    Fitted attributes: ``weights_`` (2L, n_inputs, n_q) float64, ``thresholds_`` (2L,)
    (+inf = uninitialised), ``n_labels_``, ``n_inputs_``, ``init_sample_`` (2L,) row
    index that initialised each neuron (-1 = none), ``history_`` (list of per-epoch online
    training label accuracies), ``meta_`` (metadata of a loaded model), ``calibration_``
    (``agents.platt.Platt`` set by ``calibrate``, None before; ``fit`` resets it).
    """

    def __init__(
        self,
        params: SefronParams = SefronParams(),
        shuffle_seed: int | None = None,
        *,
        update_rule: str = "paper",
        decision_bias_ms: float = 0.0,
    ) -> None:
        # scikit-learn contract: store the arguments as given; ``fit`` checks them
        self.params = params
        self.shuffle_seed = shuffle_seed
        self.update_rule = update_rule
        self.decision_bias_ms = decision_bias_ms

    def _check_params(self) -> SefronParams:
        """The constructor arguments are valid (one ValueError / TypeError naming the bad one)."""
        params = self.params
        if not isinstance(params, SefronParams):
            raise TypeError(f"params must be a SefronParams, got {type(params).__name__}")
        seed = self.shuffle_seed
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise TypeError(f"shuffle_seed must be an int or None, got {seed!r}")
        if self.update_rule not in UPDATE_RULES:
            raise ValueError(f"update_rule must be one of {UPDATE_RULES}, got {self.update_rule!r}")
        self._bias_steps()
        return params

    def _bias_steps(self) -> int:
        """``decision_bias_ms`` (checked: a number in [0, T_post]) in grid steps."""
        b, p = self.decision_bias_ms, self.params
        if isinstance(b, bool) or not (isinstance(b, (int, float, np.floating, np.integer)) and 0.0 <= b <= p.T_post):
            raise ValueError(f"decision_bias_ms must be in [0, T_post={p.T_post}] ms, got {b!r}")
        return p.steps(float(b))

    # ------------------------------------------------------------------ fitting
    def fit(self, X: np.ndarray, Y: np.ndarray, progress: ProgressFn | None = None) -> "MLCSefron":
        """Train on spike times X (n, n_inputs; ms, NaN = silent) and 0/1 labels Y (n, L)."""
        p = self._check_params()
        Yb = _validate_labels(Y, None)  # the target first: its type errors are the clearer ones
        X = sf.validate_spike_matrix(X, p)
        Yb = _validate_labels(Yb, X.shape[0])
        n, n_in = X.shape
        L = Yb.shape[1]
        S = sf.snap_to_grid(X, p)

        W = np.zeros((2 * L, n_in, p.n_q))
        theta = np.full(2 * L, np.inf)
        rng = np.random.default_rng(self.shuffle_seed) if self.shuffle_seed is not None else None
        orders = self._order(n, rng)
        first_order = next(orders)
        init_sample = self._initialise(W, theta, S, Yb, first_order)

        # Expose the (in-place updated) state while fitting, so ``progress`` may call
        # ``predict`` on held-out data after each epoch.
        self.weights_, self.thresholds_ = W, theta
        self.n_labels_, self.n_inputs_, self.init_sample_ = L, n_in, init_sample
        self.history_ = history = []
        self.meta_ = {}
        self.calibration_ = None
        td, tm, tpost = p.steps(p.T_d), p.steps(p.T_m), p.no_spike_step
        toolbox = self.update_rule == "toolbox"
        trainer = sf.OnlineTrainer(S, W, theta, p)

        def targets(rows: np.ndarray, t_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            ta, tn, y = t_hat[:, 0::2], t_hat[:, 1::2], Yb[rows]
            wrong = (ta < tn) != y
            if toolbox:  # the wrong neuron of the pair is not behind the correct one by T_m
                update = np.where(y, tn - ta, ta - tn) < tm
                tda, tdn = _desired_times_toolbox(ta, tn, y, td, tm, tpost)
            else:  # misclassified labels
                update = wrong
                tda, tdn = _desired_times(ta, tn, y, td, tm)
            t_ref = t_hat.copy()
            t_ref[:, 0::2] = np.where(update, tda, ta)
            t_ref[:, 1::2] = np.where(update, tdn, tn)
            return t_ref, L - np.count_nonzero(wrong, axis=1)

        order = first_order
        for epoch in range(p.epochs):
            if epoch > 0:
                order = next(orders)
            n_correct = trainer.epoch(order, targets)
            acc = n_correct / float(n * L)
            history.append(acc)
            if progress is not None:
                progress(epoch + 1, p.epochs, acc)

        return self

    @staticmethod
    def _order(n: int, rng: np.random.Generator | None):
        while True:
            yield np.arange(n) if rng is None else rng.permutation(n)

    def _initialise(self, W, theta, S, Yb, order) -> np.ndarray:
        """Initialisation strategy: first valid sample (in ``order``) of each neuron's class."""
        L = Yb.shape[1]
        valid = sf.can_initialise(S, self.params)[order]
        want = np.empty((order.shape[0], 2 * L), dtype=bool)
        want[:, 0::2] = Yb[order]
        want[:, 1::2] = ~Yb[order]
        want &= valid[:, None]
        has = want.any(axis=0)
        first = order[want.argmax(axis=0)]
        init_sample = np.where(has, first, -1)
        for row in np.unique(init_sample[has]):
            neurons = np.flatnonzero(init_sample == row)
            w0, th0 = sf.initial_weights(S[row], self.params)
            W[neurons] = w0[None]
            theta[neurons] = th0
        return init_sample

    # ------------------------------------------------------------------ prediction
    def first_spike_times(self, X: np.ndarray) -> np.ndarray:
        """(n, 2L) first-spike times in ms; column 2j = assign, 2j+1 = do not assign."""
        self._check_fitted()
        steps = sf.spike_steps_of(self.weights_, self.thresholds_, X, self.params, self.n_inputs_)
        return sf.steps_to_ms(steps, self.params)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(n, L) uint8 labels: 1 iff t(assign) < t(do not assign) + decision_bias_ms (paper eq.
        label when the bias is 0)."""
        self._check_fitted()
        steps = sf.spike_steps_of(self.weights_, self.thresholds_, X, self.params, self.n_inputs_)
        return decide(steps, self._bias_steps())

    def warm(self) -> "MLCSefron":
        """Build the parameter set's lookup tables (``sefron.tables``, cached per process) and
        run one forward pass now, so that the first real prediction does not pay for them.

        A defender process warms its model before it joins (``experiments.processes``): cold,
        the tables took about 30 ms of CPU (a profiled run) inside the first observation of
        each process, and with 70 defender processes on 2 cores that held the first decision
        of an episode back by over a second. Predictions are unchanged (the tables are a pure function of the
        parameters)."""
        self._check_fitted()
        self.predict(np.zeros((1, self.n_inputs_)))
        return self

    # ------------------------------------------------------------------ confidence
    def margins(self, X: np.ndarray) -> np.ndarray:
        """(n, L) float64 ms: ``t(do not assign) - t(assign)`` per label; > 0 means "assign" fired first.

        Multiples of dt in [-T_post, T_post] (firing times lie in [dt, T_post + dt]).
        ``predict`` is ``margin > -decision_bias_ms``; the margin itself ignores the bias.
        """
        self._check_fitted()
        steps = sf.spike_steps_of(self.weights_, self.thresholds_, X, self.params, self.n_inputs_)
        return sf.steps_to_ms(steps[:, 1::2] - steps[:, 0::2], self.params)

    def calibrate(self, X: np.ndarray, Y: np.ndarray, l2: float = 1e-3) -> "MLCSefron":
        """Fit the per-label Platt scaling of ``margins`` on held-out (X, Y) (``agents.platt``).

        Use data the model was not trained on. ``l2`` is the L2 weight on (a, b) (a in 1/ms).
        A label with one class in (X, Y) gets ``a = 0``, ``b = logit`` of its smoothed base rate.
        """
        self._check_fitted()
        m = self.margins(X)
        Yb = _validate_labels(Y, m.shape[0])
        if Yb.shape[1] != self.n_labels_:
            raise ValueError(f"Y has {Yb.shape[1]} labels but the model has {self.n_labels_}")
        self.calibration_ = fit_platt(m, Yb, l2=l2)
        return self

    @property
    def predict_proba(self) -> Callable[[np.ndarray], np.ndarray]:
        """(n, L) float64 in (0, 1): calibrated P(label = 1) = sigmoid(a_j margin_j + b_j).

        Only a calibrated model has it: reading it otherwise raises ``NotCalibratedError``
        (a RuntimeError and an AttributeError)."""
        self._check_fitted()
        if self.calibration_ is None:
            raise NotCalibratedError(
                "MLCSefron is not calibrated: call calibrate(X, Y) on held-out data first "
                "(model files saved before calibration existed carry none)"
            )
        return self._predict_proba

    def _predict_proba(self, X: np.ndarray) -> np.ndarray:
        return platt_proba(self.margins(X), self.calibration_)

    def score(self, X: np.ndarray, Y: np.ndarray, sample_weight=None) -> float:
        """Subset accuracy: the (weighted) share of rows whose every label ``predict`` gets right."""
        Yb = _validate_labels(Y, np.shape(X)[0] if np.ndim(X) == 2 else -1)
        return sample_weighted_mean((self.predict(X) == Yb).all(axis=1), sample_weight)

    def __sklearn_tags__(self):
        return self._base_tags(multi_label=True)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike, meta: Mapping) -> None:
        """Write weights, thresholds, params, label/input counts, the calibration (if any) and
        ``meta`` (JSON) to one .npz."""
        self._check_fitted()
        save_model(
            path,
            _KIND,
            self.params,
            meta,
            {
                "weights": self.weights_.astype(np.float64),
                "thresholds": self.thresholds_.astype(np.float64),
                "n_labels": np.int64(self.n_labels_),
                "n_inputs": np.int64(self.n_inputs_),
                "init_sample": self.init_sample_.astype(np.int64),
                "history": np.asarray(self.history_, dtype=np.float64),
                "update_rule": np.array(self.update_rule),
                "decision_bias_ms": np.float64(self.decision_bias_ms),
                **_calibration_arrays(self.calibration_),
            },
        )

    @classmethod
    def load(cls, path: str | os.PathLike, expected: Mapping | None = None) -> "MLCSefron":
        """Read a model written by ``save``; ``expected`` metadata must match (ValueError otherwise).

        Files written before calibration existed load with ``calibration_ = None``.
        """
        params, meta, a = load_model(
            path,
            _KIND,
            ("weights", "thresholds", "n_labels", "n_inputs", "init_sample", "history"),
            expected,
            optional=("update_rule", "decision_bias_ms") + _CALIBRATION_KEYS,
        )
        L, n_in = int(a["n_labels"]), int(a["n_inputs"])
        if a["weights"].shape != (2 * L, n_in, params.n_q) or a["thresholds"].shape != (2 * L,):
            raise ValueError(
                f"{path}: inconsistent model arrays: weights {a['weights'].shape}, thresholds "
                f"{a['thresholds'].shape} for {L} labels, {n_in} inputs, n_q={params.n_q}"
            )
        # files written before update_rule existed were trained with the paper rule
        rule = str(a.get("update_rule", "paper"))
        if rule not in UPDATE_RULES:
            raise ValueError(f"{path}: unknown update_rule {rule!r}")
        model = cls(params, update_rule=rule, decision_bias_ms=float(a.get("decision_bias_ms", 0.0)))
        model.weights_ = a["weights"].astype(np.float64)
        model.thresholds_ = a["thresholds"].astype(np.float64)
        model.n_labels_, model.n_inputs_ = L, n_in
        model.init_sample_ = a["init_sample"].astype(np.int64)
        model.history_ = [float(x) for x in a["history"]]
        model.meta_ = meta
        model.calibration_ = _calibration_of(a, L, path)
        return model


_CALIBRATION_KEYS = ("platt_a", "platt_b", "platt_n")


def _calibration_arrays(c: Platt | None) -> dict[str, np.ndarray]:
    """Model-file arrays of a calibration (none when uncalibrated)."""
    if c is None:
        return {}
    return {"platt_a": c.a.astype(np.float64), "platt_b": c.b.astype(np.float64), "platt_n": np.int64(c.n)}


def _calibration_of(a: Mapping[str, np.ndarray], n_labels: int, path) -> Platt | None:
    """The calibration stored in a model file, None for files without one (older versions)."""
    present = [k for k in _CALIBRATION_KEYS if k in a]
    if not present:
        return None
    if len(present) != len(_CALIBRATION_KEYS):
        raise ValueError(f"{path}: incomplete calibration, has {present} of {list(_CALIBRATION_KEYS)}")
    if a["platt_a"].shape != (n_labels,) or a["platt_b"].shape != (n_labels,):
        raise ValueError(
            f"{path}: calibration arrays {a['platt_a'].shape}, {a['platt_b'].shape} do not fit {n_labels} labels"
        )
    try:
        return Platt(a=a["platt_a"], b=a["platt_b"], n=int(a["platt_n"]))
    except ValueError as exc:
        raise ValueError(f"{path}: bad calibration ({exc})") from exc


def decide(t_pair: np.ndarray, bias=0) -> np.ndarray:
    """Paper eq. label: (..., 2L) first-spike times -> (..., L) uint8, 1 iff t[2j] < t[2j+1] + bias
    (bias in the units of ``t_pair``; 0 is the paper's rule)."""
    t_pair = np.asarray(t_pair)
    return (t_pair[..., 0::2] < t_pair[..., 1::2] + bias).astype(np.uint8)


def _desired_times(ta, tn, y, td: int, tm: int):
    """Desired firing steps (t^d_a, t^d_n) of label pairs with times ta, tn and labels y (paper eqs. d1, d2).

    Elementwise over any shape; meaningful for misclassified labels (the only ones updated):
    escaped intruder (y = 1): ``t^d_a = min(t_a, T_d)``, ``t^d_n = max(t_n, t^d_a + T_m)``;
    incorrect assignment (y = 0): ``t^d_n = min(t_n, T_d)``, ``t^d_a = max(t_a, t^d_n + T_m)``.
    """
    esc = np.asarray(y).astype(bool)  # escaped intruder: should assign, did not
    tda_esc = np.minimum(ta, td)
    tdn_esc = np.maximum(tn, tda_esc + tm)
    tdn_inc = np.minimum(tn, td)
    tda_inc = np.maximum(ta, tdn_inc + tm)
    return np.where(esc, tda_esc, tda_inc), np.where(esc, tdn_esc, tdn_inc)


def _desired_times_toolbox(ta, tn, y, td: int, tm: int, tpost: int):
    """Desired firing steps (t^d_a, t^d_n) of label pairs under the MC-SEFRON toolbox rule.

    Elementwise; with c the correct neuron (assign if y = 1) and w the wrong one:
    ``t^d_c = T_d`` if ``t_c > T_d`` else ``t_c``; ``t^d_w = min(T_post, t_c + T_m)``
    (toolbox MC_SEFRON.m; applied to labels with ``t_w < t_c + T_m`` only).
    """
    esc = np.asarray(y, dtype=bool)
    tc = np.where(esc, ta, tn)
    tdc = np.minimum(tc, td)  # T_d if t_c > T_d, else t_c
    tdw = np.minimum(tc + tm, tpost)
    return np.where(esc, tdc, tdw), np.where(esc, tdw, tdc)
