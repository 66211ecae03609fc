"""MLCSefron: decision rule, learning, initialisation, persistence and input validation."""

import numpy as np
import pytest

from dpdp.agents import sefron as sf
from dpdp.agents.mc_sefron import MCSefron
from dpdp.agents.mlc_sefron import MLCSefron, _desired_times, _desired_times_toolbox, decide
from dpdp.agents.sefron import SefronParams


def mlc_data(n, seed, m=4):
    """d-PDP-like toy: defender channels 0..m-1 (zone 1 always at 0 ms), intruder channels
    m..2m-1; label z = 1 iff an intruder is in zone z and arrives before 1.5 ms."""
    rng = np.random.default_rng(seed)
    X = np.full((n, 2 * m), np.nan)
    X[:, :m] = np.where(rng.random((n, m)) < 0.4, 0.0, np.nan)
    X[:, 1] = 0.0
    pres = rng.random((n, m)) < 0.7
    t = rng.uniform(0.0, 3.0, (n, m))
    X[:, m:] = np.where(pres, t, np.nan)
    return X, (pres & (t < 1.5)).astype(np.uint8)


@pytest.fixture(scope="module")
def data():
    return mlc_data(200, 1)


@pytest.fixture(scope="module")
def fitted(data):
    X, Y = data
    return MLCSefron(SefronParams(epochs=5)).fit(X, Y)


def test_decision_rule_is_strict():
    t = np.array([[1.0, 2.0, 2.0, 2.0, 3.0, 1.0, 4.0, 4.0]])
    np.testing.assert_array_equal(decide(t), [[1, 0, 0, 0]])
    assert decide(t).dtype == np.uint8


def test_desired_times_paper_equations():
    # label 0 escaped intruder (c=1): t_a = 2.5 >= t_n = 1.0 -> t^d_a = T_d = 200, t^d_n = 205
    # label 1 escaped, assign already early: t_a = 1.5 >= t_n = 1.2 -> t^d_a = 150, t^d_n = 155
    # label 2 incorrect assignment (c=0): t_a = 1.0 < t_n = 3.0 -> t^d_n = 200, t^d_a = 205
    # label 3 incorrect, t_n already early and far: t_a = 0.5 < t_n = 1.0 -> t^d_n = 100, t^d_a = 105
    ta = np.array([250, 150, 100, 50])
    tn = np.array([100, 120, 300, 100])
    y = np.array([1, 1, 0, 0])
    tda, tdn = _desired_times(ta, tn, y, 200, 5)
    np.testing.assert_array_equal(tda, [200, 150, 205, 105])
    np.testing.assert_array_equal(tdn, [205, 155, 200, 100])
    # elementwise: a batch of samples (b, L) gives the same per entry
    tda2, tdn2 = _desired_times(np.stack([ta, ta]), np.stack([tn, tn]), np.stack([y, y]), 200, 5)
    np.testing.assert_array_equal(tda2, [tda, tda])
    np.testing.assert_array_equal(tdn2, [tdn, tdn])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_learning_improves_training_accuracy(seed):
    X, Y = mlc_data(200, seed)
    # same initialisation, (numerically) no learning: the baseline
    frozen = MLCSefron(SefronParams(epochs=1, learning_rate=1e-12)).fit(X, Y)
    learned = MLCSefron(SefronParams(epochs=2)).fit(X, Y)
    np.testing.assert_array_equal(frozen.thresholds_, learned.thresholds_)
    acc0 = (frozen.predict(X) == Y).mean()
    acc2 = (learned.predict(X) == Y).mean()
    assert acc2 > acc0 + 0.15
    assert acc2 > 0.84 and (Y == 0).mean() < 0.72  # above the always-0 predictor
    assert learned.history_[1] > learned.history_[0]
    Xt, Yt = mlc_data(200, seed + 100)
    assert (learned.predict(Xt) == Yt).mean() > 0.75


def test_fitted_model_records_history(fitted):
    assert len(fitted.history_) == 5 and all(0.7 < h <= 1.0 for h in fitted.history_)


def test_initialisation_uses_first_sample_of_each_class(data, fitted):
    X, Y = data
    for j in range(Y.shape[1]):
        assert fitted.init_sample_[2 * j] == np.flatnonzero(Y[:, j] == 1)[0]
        assert fitted.init_sample_[2 * j + 1] == np.flatnonzero(Y[:, j] == 0)[0]


def test_first_spike_times_shape_and_consistency(data, fitted):
    X, _ = data
    t = fitted.first_spike_times(X[:50])
    assert t.shape == (50, 8)
    assert np.all((t >= 0.01) & (t <= 4.01))  # firing times are crossing + dt (sefron convention 3)
    np.testing.assert_array_equal(fitted.predict(X[:50]), decide(t))
    # batched prediction equals one-by-one prediction
    one_by_one = np.concatenate([fitted.predict(X[i : i + 1]) for i in range(50)])
    np.testing.assert_array_equal(one_by_one, fitted.predict(X[:50]))


def test_uninitialised_label_predictions():
    X, Y = mlc_data(60, 3)
    Y = Y.copy()
    Y[:, 0] = 0  # label 0: never assigned -> only the "do not assign" neuron exists
    m = MLCSefron(SefronParams(epochs=2)).fit(X, Y)
    assert m.init_sample_[0] == -1 and np.isinf(m.thresholds_[0])
    assert np.all(m.first_spike_times(X)[:, 0] == 4.0)
    assert np.all(m.predict(X)[:, 0] == 0)


def test_shuffle_is_seeded_and_deterministic(data):
    X, Y = data
    a = MLCSefron(SefronParams(epochs=2), shuffle_seed=7).fit(X, Y)
    b = MLCSefron(SefronParams(epochs=2), shuffle_seed=7).fit(X, Y)
    c = MLCSefron(SefronParams(epochs=2), shuffle_seed=8).fit(X, Y)
    np.testing.assert_array_equal(a.weights_, b.weights_)
    assert not np.array_equal(a.weights_, c.weights_)
    first = np.random.default_rng(7).permutation(X.shape[0])
    assert a.init_sample_[0] == first[Y[first, 0] == 1][0]


def test_progress_callback(data):
    X, Y = data
    calls = []
    m = MLCSefron(SefronParams(epochs=3)).fit(X, Y, progress=lambda e, n, acc: calls.append((e, n, acc)))
    assert [c[:2] for c in calls] == [(1, 3), (2, 3), (3, 3)]
    assert [c[2] for c in calls] == m.history_


def test_save_load_round_trip(tmp_path, data, fitted):
    X, _ = data
    path = tmp_path / "model.npz"
    meta = {"observation_mode": "full", "dataset_digest": "abc", "code_version": "0.1.0"}
    fitted.save(path, meta)
    back = MLCSefron.load(path, expected={"observation_mode": "full"})
    np.testing.assert_array_equal(back.predict(X), fitted.predict(X))
    np.testing.assert_array_equal(back.first_spike_times(X), fitted.first_spike_times(X))
    assert back.weights_.dtype == np.float64 and back.meta_ == meta
    assert back.params == fitted.params and back.history_ == fitted.history_
    with pytest.raises(ValueError, match="'observation_mode' is 'full', expected 'partial'"):
        MLCSefron.load(path, expected={"observation_mode": "partial"})
    with pytest.raises(ValueError, match="has no 'seed'"):
        MLCSefron.load(path, expected={"seed": 1})
    with pytest.raises(ValueError, match="expected a 'mc_sefron' model"):
        MCSefron.load(path)
    junk = tmp_path / "junk.npz"
    np.savez(junk, a=np.zeros(2))
    with pytest.raises(ValueError, match="not a SEFRON model file"):
        MLCSefron.load(junk)
    with pytest.raises(ValueError, match="JSON"):
        fitted.save(tmp_path / "x.npz", {"bad": object()})


def test_warm_builds_the_tables_and_changes_no_prediction(data, fitted):
    X, _ = data
    before = fitted.predict(X)
    sf.tables.cache_clear()
    assert fitted.warm() is fitted
    assert sf.tables.cache_info().currsize == 1 and sf.tables.cache_info().misses == 1
    np.testing.assert_array_equal(fitted.predict(X), before)
    assert sf.tables.cache_info().misses == 1  # the prediction found the tables built
    with pytest.raises(RuntimeError, match="not fitted"):
        MLCSefron(SefronParams()).warm()


def test_input_validation(data, fitted):
    X, Y = data
    m = MLCSefron(SefronParams(epochs=1))
    with pytest.raises(RuntimeError, match="not fitted"):
        m.predict(X)
    with pytest.raises(TypeError, match="float dtype"):
        m.fit(np.zeros((3, 8), dtype=np.int64), Y[:3])
    with pytest.raises(ValueError, match="2-D"):
        m.fit(X[0], Y)
    with pytest.raises(ValueError, match="rows"):
        m.fit(X, Y[:10])
    with pytest.raises(ValueError, match="only 0/1"):
        m.fit(X, Y * 2)
    Xs = X.copy()
    Xs[5] = np.nan
    with pytest.raises(ValueError, match=r"row\(s\) 5"):
        m.fit(Xs, Y)
    Xo = X.copy()
    Xo[2, 6] = 3.2
    with pytest.raises(ValueError, match=r"X\[2, 6\] = 3.2"):
        m.fit(Xo, Y)
    with pytest.raises(ValueError, match="10 inputs but the model was fitted with 8"):
        fitted.predict(np.zeros((2, 10)))


# --------------------------------------------------------------------- update_rule="toolbox"


def test_desired_times_toolbox_rule():
    # T_d = 200, T_m = 5, T_post = 400 (steps)
    # label 0 (c=1) correct neuron a late (250) -> t^d_a = 200; wrong n (100) -> min(400, 250 + 5) = 255
    # label 1 (c=1) a early (150) keeps 150; n -> 155
    # label 2 (c=0) correct n never fired (400) -> t^d_n = 200; wrong a -> min(400, 405) = 400
    # label 3 (c=0) correct but inside the margin: n at 100, a at 103 -> t^d_n = 100, t^d_a = 105
    ta = np.array([250, 150, 100, 103])
    tn = np.array([100, 120, 400, 100])
    y = np.array([1, 1, 0, 0])
    tda, tdn = _desired_times_toolbox(ta, tn, y, 200, 5, 400)
    np.testing.assert_array_equal(tda, [200, 150, 400, 105])
    np.testing.assert_array_equal(tdn, [255, 155, 200, 100])


def _one_label_times(model, x):
    return model.first_spike_times(x[None, :])[0]


def test_toolbox_rule_updates_correct_labels_inside_the_margin_only():
    # sample 0 (y=1) initialises "assign", sample 1 (y=0) "do not assign". After
    # initialisation each neuron fires at 2.02 ms on its own sample (one step after the
    # crossing just past T_d, test_sefron_layer); "do not assign" (weight G(q - 1 ms) on
    # input 1 only) on sample 0 reads G(-0.51 ms) = 0.6506 at 0.5 ms and needs
    # eps(t - 0.5) > eps(1) / 0.6506 = 0.998, i.e. t ~ 3.3 ms; "assign" never fires on
    # sample 1 (its input 0 is silent there): both correct, margins 1.31 and 1.98 ms.
    X = np.array([[0.0, 0.5], [np.nan, 1.0]])
    Y = np.array([[1], [0]], dtype=np.uint8)
    init = MLCSefron(SefronParams(epochs=1, learning_rate=1e-300), update_rule="toolbox").fit(X, Y)
    np.testing.assert_allclose(init.first_spike_times(X), [[2.02, 3.33], [4.0, 2.02]])
    for T_m in (0.05, 1.5):
        paper = MLCSefron(SefronParams(epochs=1, T_m=T_m)).fit(X, Y)
        np.testing.assert_array_equal(paper.weights_, init.weights_)  # nothing misclassified
    small = MLCSefron(SefronParams(epochs=1, T_m=1.0), update_rule="toolbox").fit(X, Y)
    np.testing.assert_array_equal(small.weights_, init.weights_)  # both outside the margin
    # T_m = 1.5 ms: sample 0 is inside the margin (3.33 < 2.02 + 1.5), sample 1 is not
    p = SefronParams(epochs=1, T_m=1.5)
    big = MLCSefron(p, update_rule="toolbox").fit(X, Y)
    assert big.history_ == [1.0]
    # correct neuron (2.02 > T_d) pulled to T_d = 2.00, wrong one to min(4, 2.02 + 1.5) = 3.52 ms,
    # on sample 0 only
    want = init.weights_.copy()
    s0 = np.array([0, 50])
    amp = sf.update_amplitudes(init.thresholds_, s0, np.array([202, 333]), np.array([200, 352]), p)
    sf.apply_update(want, np.array([0, 1]), np.arange(2), s0, amp, p)
    assert np.abs(amp).min() > 1e-4
    np.testing.assert_array_equal(big.weights_, want)
    assert big.first_spike_times(X[:1])[0, 0] == pytest.approx(2.01)


def test_toolbox_rule_learns_and_round_trips(tmp_path):
    X, Y = mlc_data(200, 1)
    m = MLCSefron(SefronParams(epochs=3, T_m=0.2), update_rule="toolbox").fit(X, Y)
    assert (m.predict(X) == Y).mean() > 0.85 > (Y == 0).mean()
    path = tmp_path / "tb.npz"
    m.save(path, {"observation_mode": "partial"})
    back = MLCSefron.load(path)
    assert back.update_rule == "toolbox"
    np.testing.assert_array_equal(back.predict(X), m.predict(X))
    with pytest.raises(ValueError, match="update_rule must be one of"):
        MLCSefron(update_rule="margin").fit(X, Y)


def test_progress_callback_may_predict_while_fitting():
    X, Y = mlc_data(100, 2)
    seen = []
    m = MLCSefron(SefronParams(epochs=2))
    m.fit(X, Y, progress=lambda e, n, acc: seen.append(m.predict(X).copy()))
    assert len(seen) == 2
    np.testing.assert_array_equal(seen[-1], m.predict(X))
