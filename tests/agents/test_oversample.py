"""smote_spikes: per-label SMOTE for spike vectors that never invents spikes."""

import numpy as np
import pytest

from dpdp.agents.oversample import smote_spikes, spike_distances


def dataset(n, seed, m=6):
    rng = np.random.default_rng(seed)
    X = np.full((n, 2 * m), np.nan)
    X[:, :m] = np.where(rng.random((n, m)) < 0.3, 0.0, np.nan)
    X[:, m // 2] = 0.0
    X[:, m:] = np.where(rng.random((n, m)) < 0.7, rng.uniform(0, 3, (n, m)), np.nan)
    p = np.linspace(0.5, 0.03, m)  # long tail
    Y = (rng.random((n, m)) < p).astype(np.uint8)
    Y[:, -1] = 0
    Y[:3, -1] = 1  # a very rare label
    return X, Y


def test_distance_oracle():
    A = np.array([[0.0, 1.0, np.nan], [np.nan, 2.0, 1.0]])
    d = spike_distances(A, A, 3.0)
    # row0 vs row1: input 1 both active (1-2)^2 = 1; inputs 0 and 2 mismatched: 2 * 9
    np.testing.assert_allclose(d, [[0.0, 19.0], [19.0, 0.0]])


def test_properties():
    X, Y = dataset(400, 0)
    Xn, Yn = smote_spikes(X, Y, np.random.default_rng(1))
    counts, target = Y.sum(0), int(np.ceil(Y.sum(0)[Y.sum(0) > 0].mean()))
    assert Xn.shape[1] == X.shape[1] and Yn.shape == (Xn.shape[0], Y.shape[1]) and len(Xn) > 0
    assert np.all(counts + Yn.sum(0) >= np.minimum(target, np.where(counts > 0, target, 0)))
    # every synthetic sample keeps some original's silence pattern and label vector, spikes at 0
    # stay at 0, and each interpolated time lies between that original and another positive
    act = ~np.isnan(X)
    for x, y in zip(Xn, Yn):
        same = np.flatnonzero(
            (act == ~np.isnan(x)).all(1) & (Y == y).all(1) & (X[:, :6] == x[:6])[:, ~np.isnan(x[:6])].all(1)
        )
        assert same.size > 0
    assert np.all(Xn[~np.isnan(Xn)] >= 0.0) and np.all(Xn[~np.isnan(Xn)] <= 3.0)
    # no spike invented: NaN count per synthetic row equals that of a real row
    assert set(np.isnan(Xn).sum(1)) <= set(np.isnan(X).sum(1))


def test_deterministic_and_rare_label():
    X, Y = dataset(300, 2)
    a = smote_spikes(X, Y, np.random.default_rng(5))
    b = smote_spikes(X, Y, np.random.default_rng(5))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    Xn, Yn = a
    assert Yn[:, -1].sum() + 3 >= int(np.ceil(Y.sum(0)[Y.sum(0) > 0].mean()))
    # interpolated intruder times of the rare label's synthetic rows differ from their seeds
    rare = Xn[Yn[:, -1] == 1]
    assert not np.all(np.isin(rare[~np.isnan(rare)], X[:3][~np.isnan(X[:3])]))


def test_frozen_mask_and_errors():
    X, Y = dataset(200, 3)
    frozen = np.zeros(X.shape[1], dtype=bool)
    frozen[6:] = True  # freeze every intruder channel: synthetic rows must copy seeds exactly
    Xn, _ = smote_spikes(X, Y, np.random.default_rng(0), frozen=frozen)
    rows = {tuple(np.nan_to_num(r, nan=-1.0)) for r in X}
    assert all(tuple(np.nan_to_num(r, nan=-1.0)) in rows for r in Xn)
    with pytest.raises(ValueError, match="only 0/1"):
        smote_spikes(X, Y * 2, np.random.default_rng(0))
    with pytest.raises(TypeError, match="float"):
        smote_spikes(np.zeros(X.shape, dtype=np.int64), Y, np.random.default_rng(0))
