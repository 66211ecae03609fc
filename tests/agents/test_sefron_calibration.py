"""Calibrated confidence of MLC-SEFRON: Platt scaling of the pair margin (agents/platt.py)."""

import math
from pathlib import Path

import numpy as np
import pytest

from dpdp.agents.mlc_sefron import MLCSefron, decide
from dpdp.agents.platt import Platt, fit_platt, platt_proba, sigmoid
from dpdp.agents.sefron import SefronParams

SHIPPED = sorted((Path(__file__).resolve().parents[2] / "experiments" / "models").glob("mlc_sefron_*.npz"))


def logistic_sample(rng, n, a, b):
    m = rng.uniform(-3.0, 3.0, (n, len(a)))
    return m, (rng.random(m.shape) < sigmoid(m * np.asarray(a) + np.asarray(b))).astype(np.uint8)


def test_sigmoid_golden_and_no_overflow():
    np.testing.assert_allclose(
        sigmoid(np.array([0.0, 1.0, -2.0])), [0.5, 0.7310585786300049, 0.11920292202211755], rtol=1e-15
    )
    assert sigmoid(np.array([-1000.0, 1000.0])).tolist() == [0.0, 1.0]  # no overflow warning (warnings are errors)


def test_fit_by_hand_two_groups_and_one_class_labels():
    # label 0: margin -1 ms with 1 positive of 4, +1 ms with 3 of 4. The ML fit of two groups
    # reproduces both rates: -a + b = logit(1/4) = -ln 3, a + b = ln 3 -> a = ln 3, b = 0.
    # label 1: never positive in 8 samples -> a = 0, b = logit(1/10) = -ln 9.
    # label 2: always positive -> b = logit(9/10) = ln 9.
    m = np.repeat([[-1.0], [1.0]], 4, axis=0) * np.ones((1, 3))
    Y = np.zeros((8, 3), dtype=np.uint8)
    Y[[0, 4, 5, 6], 0] = 1
    Y[:, 2] = 1
    c = fit_platt(m, Y, l2=1e-12)
    np.testing.assert_allclose(c.a, [math.log(3), 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(c.b, [0.0, -math.log(9), math.log(9)], atol=1e-9)
    assert c.n == 8
    np.testing.assert_allclose(
        platt_proba(np.array([[-1.0, 5.0, -5.0], [1.0, 0.0, 0.0]]), c), [[0.25, 0.1, 0.9], [0.75, 0.1, 0.9]], atol=1e-9
    )
    # the L2 term shrinks (a, b) towards 0: a little for l2 = 1e-3, a lot for l2 = 10
    assert c.a[0] - 1e-3 < fit_platt(m, Y, l2=1e-3).a[0] < c.a[0]
    assert fit_platt(m, Y, l2=10.0).a[0] < 0.5 * c.a[0]


def test_recovers_a_known_logistic_model():
    a, b = np.array([1.5, -0.8, 0.0]), np.array([-0.5, 0.3, 1.0])
    m, Y = logistic_sample(np.random.default_rng(3), 20_000, a, b)
    c = fit_platt(m, Y)
    # standard errors at n = 20,000 are ~0.02-0.03; 0.08 is about 3 of them
    np.testing.assert_allclose(c.a, a, atol=0.08)
    np.testing.assert_allclose(c.b, b, atol=0.08)


def test_separable_label_stays_finite_and_monotone():
    m = np.linspace(-2.0, 2.0, 41)[:, None]
    Y = (m > 0).astype(np.uint8)  # perfectly separated by the margin's sign
    c = fit_platt(m, Y)
    assert np.isfinite(c.a).all() and c.a[0] > 10.0
    p = platt_proba(np.linspace(-5, 5, 101)[:, None], c)[:, 0]
    assert np.all(np.diff(p) >= 0.0) and p[0] > 0.0 and p[-1] < 1.0  # clipped into (0, 1)
    assert p[0] == 2.0**-53 and p[-1] == 1.0 - 2.0**-53


def test_fit_errors():
    m, Y = np.zeros((4, 2)), np.zeros((4, 2), dtype=np.uint8)
    with pytest.raises(ValueError, match="l2 must be"):
        fit_platt(m, Y, l2=0.0)
    with pytest.raises(ValueError, match=r"Y has shape \(4, 1\)"):
        fit_platt(m, Y[:, :1])
    with pytest.raises(ValueError, match="only 0/1"):
        fit_platt(m, Y + 2)
    with pytest.raises(ValueError, match="finite"):
        fit_platt(np.full((4, 2), np.nan), Y)
    with pytest.raises(ValueError, match=r"shape \(n, 2\)"):
        platt_proba(np.zeros((3, 3)), Platt(a=np.zeros(2), b=np.zeros(2), n=4))


# ------------------------------------------------------------------------------ MLCSefron


def mlc_data(n, seed, m=4):
    """Defender channels 0..m-1 (zone 1 always at 0 ms), intruder channels m..2m-1;
    label z = 1 iff an intruder is in zone z and arrives before 1.5 ms."""
    rng = np.random.default_rng(seed)
    X = np.full((n, 2 * m), np.nan)
    X[:, :m] = np.where(rng.random((n, m)) < 0.4, 0.0, np.nan)
    X[:, 1] = 0.0
    pres = rng.random((n, m)) < 0.7
    t = np.round(rng.uniform(0.0, 3.0, (n, m)), 2)
    X[:, m:] = np.where(pres, t, np.nan)
    return X, (pres & (t < 1.5)).astype(np.uint8)


@pytest.fixture(scope="module")
def calibrated():
    X, Y = mlc_data(300, 1)
    Xc, Yc = mlc_data(400, 2)
    return MLCSefron(SefronParams(epochs=3), update_rule="toolbox").fit(X, Y).calibrate(Xc, Yc), (Xc, Yc)


def test_margins_are_pair_differences(calibrated):
    model, (Xc, _) = calibrated
    t = model.first_spike_times(Xc)
    m = model.margins(Xc)
    np.testing.assert_allclose(m, t[:, 1::2] - t[:, 0::2], atol=1e-12)
    np.testing.assert_array_equal(m > 0, decide(t) == 1)  # positive margin = "assign" fired first


def test_calibration_on_held_out_data(calibrated):
    model, (Xc, Yc) = calibrated
    c = model.calibration_
    assert c.n == 400 and c.a.shape == (4,)
    assert np.all(c.a > 0)  # an earlier "assign" spike means a more likely assignment
    p = model.predict_proba(Xc)
    assert p.shape == (400, 4) and p.dtype == np.float64 and np.all((p > 0) & (p < 1))
    np.testing.assert_allclose(p, sigmoid(model.margins(Xc) * c.a + c.b), rtol=1e-15)
    # maximum likelihood: no worse log-loss than the constant base-rate model on the same data
    rate = Yc.mean(axis=0)
    loss = -(Yc * np.log(p) + (1 - Yc) * np.log(1 - p)).mean(axis=0)
    base = -(rate * np.log(rate) + (1 - rate) * np.log(1 - rate))
    assert np.all(loss < base - 0.05)
    # monotone in the margin, per label
    for j in range(4):
        o = np.argsort(model.margins(Xc)[:, j], kind="stable")
        assert np.all(np.diff(p[o, j]) >= 0.0)


def test_uncalibrated_refit_and_errors(calibrated):
    X, Y = mlc_data(100, 5)
    m = MLCSefron(SefronParams(epochs=1))
    with pytest.raises(RuntimeError, match="not fitted"):
        m.calibrate(X, Y)
    m.fit(X, Y)
    with pytest.raises(RuntimeError, match="not calibrated: call calibrate"):
        m.predict_proba(X)
    with pytest.raises(ValueError, match="Y has 3 labels but the model has 4"):
        m.calibrate(X, Y[:, :3])
    m.calibrate(X, Y)
    assert m.calibration_ is not None
    m.fit(X, Y)  # a new fit invalidates the old calibration
    assert m.calibration_ is None


def test_calibration_round_trips_through_the_model_file(tmp_path, calibrated):
    model, (Xc, _) = calibrated
    path = tmp_path / "cal.npz"
    model.save(path, {"observation_mode": "partial"})
    back = MLCSefron.load(path)
    np.testing.assert_array_equal(back.calibration_.a, model.calibration_.a)
    np.testing.assert_array_equal(back.calibration_.b, model.calibration_.b)
    assert back.calibration_.n == 400
    np.testing.assert_array_equal(back.predict_proba(Xc), model.predict_proba(Xc))
    # an uncalibrated model saves no calibration and loads as uncalibrated
    bare = MLCSefron(SefronParams(epochs=1)).fit(*mlc_data(50, 7))
    bare.save(tmp_path / "bare.npz", {})
    assert MLCSefron.load(tmp_path / "bare.npz").calibration_ is None
    # a damaged calibration is named
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    np.savez(tmp_path / "bad.npz", **{**data, "platt_a": np.zeros(3)})
    with pytest.raises(ValueError, match="calibration arrays"):
        MLCSefron.load(tmp_path / "bad.npz")


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_model_files_are_calibrated(path):
    """The defenders' default (soft confidences) needs the calibration: the shipped files carry it."""
    model = MLCSefron.load(path)
    assert model.calibration_ is not None and model.weights_.shape[2] == model.params.n_q
    x = np.full((1, model.n_inputs_), np.nan)
    x[0, model.n_inputs_ // 4] = 0.0  # the observer alone in its central zone
    p = model.predict_proba(x)
    assert p.shape == (1, model.n_labels_) and np.all((p > 0) & (p < 1))


def test_a_file_saved_without_calibration_loads_uncalibrated(tmp_path):
    X, Y = mlc_data(40, 0)
    MLCSefron(SefronParams(epochs=1)).fit(X, Y).save(tmp_path / "m.npz", {})
    model = MLCSefron.load(tmp_path / "m.npz")
    assert model.calibration_ is None
    with pytest.raises(RuntimeError, match="not calibrated"):
        model.predict_proba(X[:1])
