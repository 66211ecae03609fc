"""PopulationEncoder: the toolbox's 6 Gaussian receptive fields, golden values."""

import math

import numpy as np
import pytest

from dpdp.agents.population import PopulationEncoder


def test_centres_and_width_match_toolbox():
    enc = PopulationEncoder()
    np.testing.assert_allclose(enc.centres_, [-0.125, 0.125, 0.375, 0.625, 0.875, 1.125])
    assert enc.width_ == pytest.approx(1.0 / 2.8)


def test_spike_times_golden():
    enc = PopulationEncoder().fit(np.array([[0.0], [8.0]]))
    # 1.0 scales to 0.125: field 2 has phi = 1 -> step 0 + 1 -> 0.01 ms; field 1 (distance 0.25):
    # phi = exp(-0.0625 / (2 / 2.8^2)) = 0.78270..., 300 (1 - phi) = 65.19 -> 65 + 1 -> 0.66 ms
    phi = math.exp(-0.0625 / (2.0 * (1 / 2.8) ** 2))
    assert phi == pytest.approx(0.7827045382418681)
    s = enc.transform(np.array([[1.0]]))[0]
    assert s.shape == (6,)
    assert s[1] == pytest.approx(0.01) and s[0] == pytest.approx(0.66)
    # field 6 (distance 1.0): phi = exp(-1 / 0.2551) ~ 0.0198 -> round(294.06) + 1 = 295 steps
    assert s[5] == pytest.approx(2.95)
    # all on the 0.01 ms grid and inside [0.01, 3] (the toolbox's +1 step: no spike at 0)
    grid = enc.transform(np.linspace(-2, 10, 50)[:, None])
    np.testing.assert_allclose(grid * 100, np.round(grid * 100), atol=1e-9)
    assert grid.min() == pytest.approx(0.01) and grid.max() <= 3.0


def test_encode_takes_unit_scale_features_unclipped():
    enc = PopulationEncoder()  # encode needs no fit: the toolbox's pre-scaled data
    np.testing.assert_array_equal(
        enc.encode(np.array([[0.125]])), PopulationEncoder().fit(np.array([[0.0], [8.0]])).transform(np.array([[1.0]]))
    )
    # far outside [0, 1] every phi is ~0: round(300 (1 - phi)) + 1 = 301 steps = T + dt
    np.testing.assert_allclose(enc.encode(np.array([[9.0]]))[0], 3.01)


def test_clipping_constant_feature_and_errors():
    enc = PopulationEncoder().fit(np.array([[0.0, 5.0], [1.0, 5.0]]))
    z = enc.scale(np.array([[-1.0, 7.0], [2.0, 5.0]]))
    np.testing.assert_array_equal(z, [[0.0, 0.5], [1.0, 0.5]])
    assert enc.transform(np.array([[0.5, 5.0]])).shape == (1, 12)
    with pytest.raises(ValueError, match="fitted with 2"):
        enc.transform(np.zeros((1, 3)))
    with pytest.raises(RuntimeError, match="not fitted"):
        PopulationEncoder().transform(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="finite"):
        enc.fit(np.array([[np.nan, 1.0]]))
