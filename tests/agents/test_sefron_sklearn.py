"""MLC-SEFRON and MC-SEFRON under scikit-learn's estimator contract (docs/sklearn.md)."""

from __future__ import annotations

import hashlib
import warnings
from importlib.resources import files

import numpy as np
import pytest

from dpdp.agents._estimator import NotCalibratedError, NotFittedError
from dpdp.agents.mc_sefron import MCSefron
from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.sefron import SefronParams

sklearn = pytest.importorskip("sklearn")
from sklearn.base import clone  # noqa: E402
from sklearn.model_selection import GridSearchCV, KFold, StratifiedKFold, cross_val_score  # noqa: E402
from sklearn.utils import get_tags  # noqa: E402
from sklearn.utils.estimator_checks import parametrize_with_checks  # noqa: E402

#: a coarse grid (dt = 0.1 ms) and one epoch: each check fits in milliseconds
TINY = SefronParams(epochs=1, dt=0.1, T_m=0.1)


def mlc_blobs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Two labels; input j spikes early (0.5 ms) when label j is 1, late (2.5 ms) when 0."""
    rng = np.random.default_rng(seed)
    Y = rng.integers(0, 2, (n, 2)).astype(np.uint8)
    X = np.empty((n, 3))
    X[:, :2] = np.where(Y == 1, 0.5, 2.5) + rng.uniform(-0.3, 0.3, (n, 2))
    X[:, 2] = np.nan  # a silent input: allowed (tag allow_nan)
    return np.round(X, 1), Y


def mc_blobs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Three classes; input c spikes at 0.5 ms for class c, the others at 2.5 ms."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 3, n)
    X = np.where(np.arange(3)[None, :] == y[:, None], 0.5, 2.5) + rng.uniform(-0.3, 0.3, (n, 3))
    return np.round(X, 1), y


# ---------------------------------------------------------------- the contract by hand


def test_init_stores_arguments_as_given_and_fit_checks_them():
    m = MLCSefron(TINY, 3, update_rule="margin", decision_bias_ms=-1)
    assert (m.params, m.shuffle_seed, m.update_rule, m.decision_bias_ms) == (TINY, 3, "margin", -1)
    assert not [k for k in vars(m) if k.endswith("_")]  # no fitted state before fit
    X, Y = mlc_blobs(20, 0)
    with pytest.raises(ValueError, match="update_rule must be one of"):
        m.fit(X, Y)
    with pytest.raises(TypeError, match="params must be a SefronParams"):
        MCSefron(params={"epochs": 1}).fit(*mc_blobs(20, 0))


def test_get_params_set_params_and_nested_fields():
    m = MLCSefron(TINY, update_rule="toolbox")
    shallow = m.get_params(deep=False)
    assert shallow == {"decision_bias_ms": 0.0, "params": TINY, "shuffle_seed": None, "update_rule": "toolbox"}
    deep = m.get_params()
    assert deep["params__epochs"] == 1 and deep["params__dt"] == 0.1 and shallow.items() <= deep.items()
    assert m.set_params(params__epochs=4, shuffle_seed=2) is m
    assert m.params == SefronParams(epochs=4, dt=0.1, T_m=0.1) and m.shuffle_seed == 2
    with pytest.raises(ValueError, match="Invalid parameter 'epochs' for estimator MLCSefron"):
        m.set_params(epochs=3)
    with pytest.raises(ValueError, match="params__bogus"):
        m.set_params(params__bogus=3)
    assert repr(m) == "MLCSefron(params=" + repr(m.params) + ", shuffle_seed=2, update_rule='toolbox')"


def test_clone_gives_an_unfitted_copy_that_fits_the_same():
    X, Y = mlc_blobs(40, 1)
    m = MLCSefron(TINY, shuffle_seed=5).fit(X, Y)
    c = clone(m)
    assert c.get_params() == m.get_params() and not hasattr(c, "weights_")
    np.testing.assert_array_equal(c.fit(X, Y).weights_, m.weights_)  # same path twice: bit for bit


def test_tags_say_multilabel_and_nan_inputs():
    t = get_tags(MLCSefron())
    assert t.estimator_type == "classifier" and t.classifier_tags.multi_label and t.input_tags.allow_nan
    t = get_tags(MCSefron())
    assert t.classifier_tags.multi_class and not t.classifier_tags.multi_label and t.input_tags.allow_nan
    assert sklearn.base.is_classifier(MLCSefron()) and sklearn.base.is_classifier(MCSefron())


def test_score_is_subset_accuracy_and_accuracy():
    X, Y = mlc_blobs(30, 2)
    m = MLCSefron(TINY).fit(X, Y)
    Yw = Y.copy()
    Yw[:10, 0] ^= 1  # ten rows now have a wrong label 0 wherever the model was right
    rows_right = (m.predict(X) == Yw).all(axis=1)
    assert m.score(X, Yw) == pytest.approx(rows_right.mean(), abs=1e-15)
    w = np.arange(30.0)
    assert m.score(X, Yw, sample_weight=w) == pytest.approx((rows_right * w).sum() / w.sum(), rel=1e-12)
    Xc, yc = mc_blobs(30, 2)
    c = MCSefron(TINY).fit(Xc, yc)
    assert c.score(Xc, yc) == pytest.approx((c.predict(Xc) == yc).mean(), abs=1e-15)


def test_unfitted_and_uncalibrated_errors_are_what_sklearn_expects():
    m = MLCSefron(TINY)
    X, Y = mlc_blobs(30, 3)
    with pytest.raises(NotFittedError) as e:
        m.predict(X)
    assert isinstance(e.value, (RuntimeError, ValueError, AttributeError))
    assert not hasattr(m, "predict_proba") and not hasattr(m, "n_features_in_")
    m.fit(X, Y)
    assert m.n_features_in_ == 3 and not hasattr(m, "predict_proba")
    with pytest.raises(NotCalibratedError, match="not calibrated"):
        m.predict_proba(X)
    p = m.calibrate(X, Y).predict_proba(X)
    assert p.shape == (30, 2) and np.all((p > 0) & (p < 1))


# ---------------------------------------------------------------- scikit-learn's tools


def test_cross_val_score_on_both_heads():
    X, Y = mlc_blobs(60, 4)
    s = cross_val_score(MLCSefron(SefronParams(epochs=2, dt=0.1, T_m=0.1)), X, Y, cv=KFold(3))
    assert s.shape == (3,) and np.all((0.0 <= s) & (s <= 1.0))
    assert s.mean() > 0.7  # two clean labels: most rows get both right
    Xc, yc = mc_blobs(60, 4)
    est = MCSefron(SefronParams(epochs=2, dt=0.1, T_m=0.1))
    s = cross_val_score(est, Xc, yc, cv=3)  # a classifier: stratified folds
    by_hand = [clone(est).fit(Xc[tr], yc[tr]).score(Xc[te], yc[te]) for tr, te in StratifiedKFold(3).split(Xc, yc)]
    np.testing.assert_array_equal(s, by_hand)  # the same fits, the same path
    assert s.mean() > 0.45  # three classes: chance is 1/3


def test_grid_search_over_rule_and_nested_epochs():
    X, Y = mlc_blobs(60, 5)
    grid = {"update_rule": ["paper", "toolbox"], "params__epochs": [1, 2]}
    gs = GridSearchCV(MLCSefron(TINY), grid, cv=KFold(3)).fit(X, Y)
    assert len(gs.cv_results_["params"]) == 4
    best = gs.best_params_
    assert gs.best_estimator_.params.epochs == best["params__epochs"]
    assert gs.best_estimator_.update_rule == best["update_rule"]
    assert gs.best_score_ == pytest.approx(np.max(gs.cv_results_["mean_test_score"]), abs=1e-15)
    # refit on all the data is the same path as fitting the best configuration by hand
    by_hand = MLCSefron(TINY).set_params(**best).fit(X, Y)
    np.testing.assert_array_equal(gs.best_estimator_.predict(X), by_hand.predict(X))


# ---------------------------------------------------------------- the shipped model files

#: golden sha256 over (predictions, margins, probabilities) of each shipped model on the fixed
#: input below: the estimator contract must not change what a model file predicts
SHIPPED = {
    "mlc_sefron_full.npz": (72, "2da5c9e2b1930450eb994084d9783e7d5c790a6d5da8470e2b2803075fed4edf"),
    "mlc_sefron_partial.npz": (30, "1feaed938e692c7ed9a0c3bec397250de358f8fc7d1a0b5343f3c72ea92b050b"),
}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_models_load_and_predict_as_before(name):
    m = MLCSefron.load(files("dpdp.experiments") / "models" / name)
    n_in, digest = SHIPPED[name]
    assert m.n_inputs_ == n_in and m.calibration_ is not None
    rng = np.random.default_rng(34)
    X = np.round(rng.uniform(0, m.params.T, (64, m.n_inputs_)), 2)
    X[rng.random(X.shape) < 0.6] = np.nan
    X[:, 0] = np.where(np.isnan(X).all(axis=1), 1.0, X[:, 0])
    h = hashlib.sha256(m.predict(X).tobytes() + m.margins(X).tobytes() + m.predict_proba(X).tobytes())
    assert h.hexdigest() == digest


# ---------------------------------------------------------------- scikit-learn's own checks

_WINDOW = (
    "the check's X holds values outside the spike-time window [0, T + dt] ms (negative, or past "
    "T); inputs are spike times, so such X is refused with a ValueError"
)
_DTYPE = "X must be float spike times in ms (NaN = silent); this dtype is refused with a TypeError"
_COMMON = {
    "check_parameters_default_constructible": "the default of params is a SefronParams instance (a frozen, "
    "immutable dataclass), not a scalar",
    "check_estimators_unfitted": "raises dpdp's NotFittedError (RuntimeError, ValueError, AttributeError), not "
    "sklearn.exceptions.NotFittedError: scikit-learn is optional",
    "check_classifier_data_not_an_array": "X must be a numpy array; other array-likes are refused, not coerced",
    "check_estimators_dtypes": _DTYPE,
    "check_complex_data": _DTYPE,
    "check_dtype_object": _DTYPE,
    **{
        c: _WINDOW
        for c in (
            "check_classifiers_classes",
            "check_classifiers_train",
            "check_estimators_fit_returns_self",
            "check_estimators_overwrite_params",
            "check_estimators_pickle",
            "check_fit_check_is_fitted",
            "check_fit_idempotent",
            "check_n_features_in",
            "check_n_features_in_after_fitting",
            "check_pipeline_consistency",
            "check_readonly_memmap_input",
            "check_positive_only_tag_during_fit",
        )
    },
}
_ONE_D = "the check gives a 1-D target; MLC-SEFRON learns a 2-D 0/1 label matrix (n_samples, n_labels)"
EXPECTED_FAILURES = {
    "MLCSefron": {
        **_COMMON,
        "check_estimators_dtypes": "the check's target has three classes; a multi-label target is 0/1",
        "check_classifiers_one_label": _ONE_D,
        "check_classifiers_regression_target": _ONE_D,
        "check_classifier_not_supporting_multiclass": _ONE_D,
        "check_fit2d_1feature": "the check's target has three classes; a multi-label target is 0/1",
        **{
            c: _WINDOW
            for c in (
                "check_classifier_multioutput",
                "check_classifiers_multilabel_representation_invariance",
                "check_classifiers_multilabel_output_format_predict",
                "check_classifiers_multilabel_output_format_predict_proba",
                "check_classifiers_multilabel_output_format_decision_function",
            )
        },
    },
    "MCSefron": {
        **_COMMON,
        "check_classifiers_one_label": "with one class there is one output neuron; a sample it does not fire "
        "for before T_post is a miss (-1), not that class",
        "check_supervised_y_2d": "a (n, 1) target is refused (y must be 1-D), not raveled with a warning",
    },
}


#: scikit-learn warns that the heads do not subclass its BaseEstimator: by design (docs/sklearn.md)
_NOT_BASE = ".*does not inherit from `sklearn.base.BaseEstimator`"
with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=_NOT_BASE, category=UserWarning)
    _checks = parametrize_with_checks(
        [MLCSefron(TINY), MCSefron(TINY)],
        xfail_strict=True,
        expected_failed_checks=lambda est: EXPECTED_FAILURES[type(est).__name__],
    )


@pytest.mark.filterwarnings(f"ignore:{_NOT_BASE}:UserWarning")
@_checks
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_the_docs_list_every_expected_failure():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[2] / "docs" / "sklearn.md").read_text()
    for est, checks in EXPECTED_FAILURES.items():
        for c in checks:
            assert f"`{c}`" in doc, (est, c)
