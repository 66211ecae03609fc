"""MLC-SEFRON (both update rules) against an independent loop-per-synapse implementation.

The reference below is written straight from docs/design.md §8 / the paper's equations with
Python loops over synapses and float times (ms) on the grid, under the toolbox's grid
conventions (docs/design.md §8.6): a synapse spiking at s reads its weight function one
step early, w(s - dt) (w(0) for a spike at 0 ms, as the d-PDP defender channels do), and
a neuron whose potential first exceeds its threshold at grid time c fires at c + dt
(T_post if it never does). The vectorised estimator must reproduce its weights and
thresholds after two epochs on real d-PDP samples.
"""

import numpy as np
import pytest

from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.sefron import SefronParams
from dpdp.experiments.dataset import DatasetConfig, generate_dataset

DT, T, TP, TD, TAU, TS, SIG, TM, LR = 0.01, 3.0, 4.0, 2.0, 3.0, 1.6, 0.55, 0.05, 0.5
Q = np.round(np.arange(0, T + DT / 2, DT), 2)
TGRID = np.round(np.arange(0, TP + DT / 2, DT), 2)


def eps(x):
    return np.where(x > 0, x / TAU * np.exp(1 - x / TAU), 0.0)


def fractions(t, s):
    out = np.zeros(len(s))
    for i, si in enumerate(s):
        if np.isnan(si) or abs(t - si) < 1e-9:
            continue
        causal = t - si > 0
        side = [j for j, sj in enumerate(s) if not np.isnan(sj) and ((t - sj > 1e-9) if causal else (t - sj < -1e-9))]
        total = sum(np.exp(-abs(t - s[j]) / TS) for j in side)
        out[i] = (1 if causal else -1) * np.exp(-abs(t - si) / TS) / total
    return out


def helper_potential(t, s):
    u = fractions(t, s)
    return sum(u[i] * float(eps(t - s[i])) for i in range(len(s)) if not np.isnan(s[i]))


def fire(w, theta, s):
    v = np.zeros(len(TGRID))
    for i, si in enumerate(s):
        if not np.isnan(si):
            v += w[i, max(int(round(si / DT)) - 1, 0)] * eps(TGRID - si)  # w(s - dt), w(0) at 0 ms
    idx = np.flatnonzero(v > theta)
    return round(TGRID[idx[0]] + DT, 2) if len(idx) else TP  # one step after the crossing


def gauss(si):
    return np.exp(-((Q - si) ** 2) / (2 * SIG**2))


def desired_times(rule, y, ta, tn):
    """(t^d_a, t^d_n), or None when the label is left alone."""
    if rule == "toolbox":  # each pair as a 2-class MC-SEFRON (docs/design.md §8.4)
        tc, tw = (ta, tn) if y else (tn, ta)
        if not tw < round(tc + TM, 2):
            return None
        tdc, tdw = (TD if tc > TD else tc), min(TP, round(tc + TM, 2))
        return (tdc, tdw) if y else (tdw, tdc)
    if (ta < tn) == y:
        return None
    if y:  # escaped intruder (paper eq. d1)
        tda = min(ta, TD)
        return tda, max(tn, round(tda + TM, 2))
    tdn = min(tn, TD)  # incorrect assignment (paper eq. d2)
    return max(ta, round(tdn + TM, 2)), tdn


def reference(X, Y, epochs, rule="paper"):
    n_in, L = X.shape[1], Y.shape[1]
    W = np.zeros((2 * L, n_in, len(Q)))
    th = np.full(2 * L, np.inf)
    for k in range(2 * L):
        j, want = k // 2, k % 2 == 0
        for r in range(len(X)):
            if Y[r, j] == want:
                u = fractions(TD, X[r])
                for i in range(n_in):
                    if not np.isnan(X[r, i]):
                        W[k, i] = u[i] * gauss(X[r, i])
                th[k] = helper_potential(TD, X[r])
                break
    for _ in range(epochs):
        for r in range(len(X)):
            s = X[r]
            t = [fire(W[k], th[k], s) for k in range(2 * L)]
            for j in range(L):
                ta, tn = t[2 * j], t[2 * j + 1]
                wanted = desired_times(rule, Y[r, j], ta, tn)
                if wanted is None:
                    continue
                tda, tdn = wanted
                for k, t_ref, t_hat in ((2 * j, tda, ta), (2 * j + 1, tdn, tn)):
                    if abs(t_ref - t_hat) < 1e-9:
                        continue
                    e = th[k] / helper_potential(t_ref, s) - th[k] / helper_potential(t_hat, s)
                    u = fractions(t_ref, s)
                    for i in range(n_in):
                        if not np.isnan(s[i]):
                            W[k, i] += LR * u[i] * e * gauss(s[i])
    return W, th


@pytest.fixture(scope="module")
def dpdp_samples():
    ds = generate_dataset(DatasetConfig(n_scenarios=8, n_train=40, seed=5), ("partial",))["partial"]
    X = np.round(ds.X_train / DT) * DT
    assert np.any(X == 0.0)  # defender channels spike at 0 ms: the w(0) read is exercised
    return X, ds.Y_train[:, 6:9].astype(bool)  # three central zones: both classes occur


@pytest.mark.parametrize("rule", ["paper", "toolbox"])
def test_vectorised_estimator_equals_the_loop_reference(dpdp_samples, rule):
    X, Y = dpdp_samples
    W, th = reference(X, Y, epochs=2, rule=rule)
    model = MLCSefron(SefronParams(epochs=2), update_rule=rule).fit(X, Y.astype(np.uint8))
    assert np.isfinite(th).all()
    np.testing.assert_allclose(model.thresholds_, th, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.weights_, W, rtol=0, atol=1e-11)
    W0, _ = reference(X, Y, epochs=0)
    assert np.abs(W - W0).max() > 0.05  # updates really happened, not just the initialisation
