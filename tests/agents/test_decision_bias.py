import numpy as np
import pytest

from dpdp.agents.mlc_sefron import MLCSefron, decide
from dpdp.agents.sefron import SefronParams


def test_decide_with_bias_by_hand():
    t = np.array([[1.00, 1.20, 2.0, 1.9, 4.0, 3.5]])
    assert decide(t).tolist() == [[1, 0, 0]]
    assert decide(t, 0.15).tolist() == [[1, 1, 0]]  # 2.0 < 1.9 + 0.15, 4.0 >= 3.65
    assert decide(t, 0.6).tolist() == [[1, 1, 1]]  # 4.0 (never fired, T_post) < 3.5 + 0.6
    assert decide(np.array([[2.0, 2.0]])).tolist() == [[0]]  # a tie is "do not assign"


def blobs(rng, n=300):
    X = np.full((n, 4), np.nan)
    Y = rng.integers(0, 2, (n, 2))
    X[:, 0] = 0.0
    X[:, 1] = np.where(Y[:, 0] == 1, 0.5, 2.5) + rng.normal(0, 0.2, n).clip(-0.4, 0.4)
    X[:, 2] = np.where(Y[:, 1] == 1, 0.8, 2.2) + rng.normal(0, 0.3, n).clip(-0.6, 0.6)
    X[:, 3] = rng.uniform(0, 3, n)
    return np.round(X, 2), Y


def test_bias_only_adds_positives_and_round_trips(tmp_path):
    X, Y = blobs(np.random.default_rng(0))
    m = MLCSefron(SefronParams(epochs=3), update_rule="toolbox").fit(X, Y)
    base = m.predict(X)
    m.decision_bias_ms = 0.3
    more = m.predict(X)
    assert np.all(more >= base) and more.sum() >= base.sum()
    m.save(tmp_path / "m.npz", {"observation_mode": "partial"})
    back = MLCSefron.load(tmp_path / "m.npz")
    assert back.decision_bias_ms == 0.3
    np.testing.assert_array_equal(back.predict(X), more)


def test_bias_is_validated_when_used():
    """The constructor stores it as given (scikit-learn contract); fit and predict check it."""
    X, Y = blobs(np.random.default_rng(0))
    with pytest.raises(ValueError, match="decision_bias_ms"):
        MLCSefron(SefronParams(epochs=1), decision_bias_ms=-0.1).fit(X, Y)
    m = MLCSefron(SefronParams(epochs=1)).fit(X, Y)
    m.decision_bias_ms = 9.0  # past T_post = 4 ms
    with pytest.raises(ValueError, match="decision_bias_ms"):
        m.predict(X)


def test_deciding_on_spike_steps_equals_predict():
    """dpdp operating-point sweeps the bias on stored first-spike steps; it must agree with predict."""
    X, Y = blobs(np.random.default_rng(1))
    m = MLCSefron(SefronParams(epochs=2), update_rule="toolbox").fit(X, Y)
    steps = np.round(m.first_spike_times(X) / m.params.dt).astype(np.int64)
    for b in (0.0, 0.07, 0.2, 0.75):
        m.decision_bias_ms = b
        np.testing.assert_array_equal(decide(steps, m.params.steps(b)), m.predict(X))
