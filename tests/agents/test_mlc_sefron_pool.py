"""PooledMLCSefron (agents.mlc_sefron_pool): K = 1 is the toolbox MLC-SEFRON; pools initialise from distinct samples."""

import dataclasses

import numpy as np
import pytest

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.mlc_sefron_pool import PooledMLCSefron
from dpdp.agents.sefron import SefronParams, initial_weights, snap_to_grid


def _data(n=120, seed=0):
    rng = np.random.default_rng(seed)
    X = np.full((n, 8), np.nan)
    X[:, 1] = 0.0
    on = rng.random((n, 4)) < 0.6
    X[:, 4:] = np.where(on, np.round(rng.uniform(0, 3, (n, 4)), 2), np.nan)
    Y = (on & (np.nan_to_num(X[:, 4:], nan=9) < 1.5)).astype(np.uint8)
    return X, Y


def test_one_neuron_per_class_is_the_toolbox_mlc_sefron():
    X, Y = _data()
    p = dataclasses.replace(SefronParams(), epochs=3, T_m=0.2)
    a = MLCSefron(p, shuffle_seed=4, update_rule="toolbox").fit(X, Y)
    b = PooledMLCSefron(p, neurons_per_class=1, shuffle_seed=4).fit(X, Y)
    np.testing.assert_array_equal(a.weights_, b.weights_)
    np.testing.assert_array_equal(a.thresholds_, b.thresholds_)
    assert a.history_ == b.history_
    np.testing.assert_array_equal(a.predict(X), b.predict(X))


def test_pools_initialise_from_the_first_k_samples_of_each_class():
    X, Y = _data()
    p = dataclasses.replace(SefronParams(), epochs=1)
    m = PooledMLCSefron(p, neurons_per_class=3)
    W, th, S = np.zeros((2 * 4 * 3, 8, p.n_q)), np.full(24, np.inf), snap_to_grid(X, p)
    m._initialise(W, th, S, Y.astype(bool), np.arange(X.shape[0]))
    for c, rows in ((0, np.flatnonzero(Y[:, 2] == 1)[:3]), (1, np.flatnonzero(Y[:, 2] == 0)[:3])):
        for k, r in enumerate(rows):
            w0, t0 = initial_weights(S[r], p)
            np.testing.assert_array_equal(W[(2 * 2 + c) * 3 + k], w0)
            assert th[(2 * 2 + c) * 3 + k] == t0
    assert np.isfinite(th).all()  # every zone has at least 3 samples of each class here
    with pytest.raises(ValueError):
        PooledMLCSefron(neurons_per_class=0)
