"""The batched, cached training loop (``sefron.OnlineTrainer``) is the plain per-sample loop.

``OnlineTrainer`` evaluates firing times for chunks of upcoming samples and caches them per
(sample, neuron) until that neuron's weights change. The learning rule must not notice:
the reference below is the straightforward loop (one forward pass per sample with the
weights of that moment, then its update), written with the layer's own functions, and
the heads must reproduce its weights: the same updates in the same order. The two roads
compute the potentials behind each firing time as different BLAS products, whose last
bits depend on the CPU's kernels, so the weights are compared to 1e-12 (``WEIGHTS_TOL``);
a different update or order moves them by orders of magnitude more.
"""

import numpy as np
import pytest

from dpdp.agents import sefron as sf
from dpdp.agents.mc_sefron import MCSefron, earliest_class
from dpdp.agents.mlc_sefron import MLCSefron
from dpdp.agents.population import PopulationEncoder
from dpdp.agents.sefron import SILENT, SefronParams

#: Weights of the trainer and of the per-sample loop agree to this (absolute; the weights are O(1)).
WEIGHTS_TOL = dict(rtol=0.0, atol=1e-12)


def per_sample_mc(model_init, X, y, params, orders):
    """MC-SEFRON toolbox rule, one sample at a time, from the head's initialised state."""
    W, theta = model_init
    W = W.copy()
    S = sf.snap_to_grid(X, params)
    td, tm, tp = params.steps(params.T_d), params.steps(params.T_m), params.no_spike_step
    history = []
    for order in orders:
        correct = 0
        for r in order:
            act = np.flatnonzero(S[r] != SILENT)
            s = S[r, act]
            t_hat = sf.fire(sf.potentials(W, act, s, params), theta)
            c = y[r]
            correct += int(earliest_class(t_hat, tp) == c)
            tc = t_hat[c]
            late = t_hat < tc + tm
            late[c] = False
            if not late.any():
                continue
            t_ref = t_hat.copy()
            if tc > td:
                t_ref[c] = td
            t_ref[late] = min(tp, tc + tm)
            k = np.flatnonzero((t_ref != t_hat) & np.isfinite(theta))
            if k.size:
                amp = sf.update_amplitudes(theta[k], s, t_hat[k], t_ref[k], params)
                sf.apply_update(W, k, act, s, amp, params)
        history.append(correct / len(order))
    return W, history


def per_sample_mlc(model_init, X, Y, params, orders, toolbox):
    """MLC-SEFRON (paper eqs. d1/d2 or the toolbox rule per pair), one sample at a time."""
    W, theta = model_init
    W = W.copy()
    S = sf.snap_to_grid(X, params)
    td, tm, tp = params.steps(params.T_d), params.steps(params.T_m), params.no_spike_step
    Yb = Y.astype(bool)
    for order in orders:
        for r in order:
            act = np.flatnonzero(S[r] != SILENT)
            s = S[r, act]
            t_hat = sf.fire(sf.potentials(W, act, s, params), theta)
            t_ref = t_hat.copy()
            for j in range(Yb.shape[1]):
                ta, tn, yj = t_hat[2 * j], t_hat[2 * j + 1], Yb[r, j]
                if toolbox:
                    tc, tw = (ta, tn) if yj else (tn, ta)
                    if not tw < tc + tm:
                        continue
                    tdc, tdw = (td if tc > td else tc), min(tp, tc + tm)
                    t_ref[2 * j], t_ref[2 * j + 1] = (tdc, tdw) if yj else (tdw, tdc)
                elif (ta < tn) != yj:
                    if yj:
                        tda = min(ta, td)
                        t_ref[2 * j], t_ref[2 * j + 1] = tda, max(tn, tda + tm)
                    else:
                        tdn = min(tn, td)
                        t_ref[2 * j], t_ref[2 * j + 1] = max(ta, tdn + tm), tdn
            k = np.flatnonzero((t_ref != t_hat) & np.isfinite(theta))
            if k.size:
                amp = sf.update_amplitudes(theta[k], s, t_hat[k], t_ref[k], params)
                sf.apply_update(W, k, act, s, amp, params)
    return W


def initial_state(model, X):
    """(weights, thresholds) of a fitted head right after its initialisation (from ``init_sample_``)."""
    p = model.params
    S = sf.snap_to_grid(X, p)
    W = np.zeros_like(model.weights_)
    theta = np.full(W.shape[0], np.inf)
    for k, row in enumerate(model.init_sample_):
        if row >= 0:
            W[k], theta[k] = sf.initial_weights(S[row], p)
    return W, theta


def orders_of(n, shuffle_seed, epochs):
    if shuffle_seed is None:
        return [np.arange(n)] * epochs
    rng = np.random.default_rng(shuffle_seed)
    return [rng.permutation(n) for _ in range(epochs)]


def toy_spikes(n, n_in, seed, silent=0.3):
    rng = np.random.default_rng(seed)
    X = rng.uniform(0.0, 3.0, (n, n_in))
    X[rng.random(X.shape) < silent] = np.nan
    X[:, 0] = rng.uniform(0.0, 1.5, n)  # an input before T_d: every sample can initialise
    return X


@pytest.mark.parametrize("shuffle_seed", [None, 4])
def test_mc_fit_equals_the_per_sample_loop(shuffle_seed):
    rng = np.random.default_rng(1)
    Xf = np.concatenate([c + rng.normal(0.0, 0.6, (30, 4)) for c in np.eye(4)[:3] * 2.0])
    X = PopulationEncoder().fit(Xf).transform(Xf)
    X[rng.random(X.shape) < 0.2] = np.nan  # silent inputs: padded rows in the trainer
    y = np.repeat(np.arange(3), 30)
    p = SefronParams(epochs=12)
    model = MCSefron(p, shuffle_seed=shuffle_seed).fit(X, y)
    init = initial_state(model, X)
    W, history = per_sample_mc(init, X, y, p, orders_of(len(y), shuffle_seed, p.epochs))
    assert np.abs(W - init[0]).max() > 0.05  # updates happened
    np.testing.assert_allclose(model.weights_, W, **WEIGHTS_TOL)
    assert model.history_ == history


@pytest.mark.parametrize("rule", ["paper", "toolbox"])
@pytest.mark.parametrize("shuffle_seed", [None, 2])
def test_mlc_fit_equals_the_per_sample_loop(rule, shuffle_seed):
    X = toy_spikes(120, 12, 3)
    X[:, 1] = np.where(np.random.default_rng(0).random(120) < 0.5, 0.0, np.nan)  # defender-like 0 ms
    Y = (np.nan_to_num(X[:, 2:6], nan=9.0) < 1.5).astype(np.uint8)
    p = SefronParams(epochs=3, T_m=0.2)
    model = MLCSefron(p, shuffle_seed=shuffle_seed, update_rule=rule).fit(X, Y)
    init = initial_state(model, X)
    W = per_sample_mlc(init, X, Y, p, orders_of(len(Y), shuffle_seed, p.epochs), rule == "toolbox")
    assert np.abs(W - init[0]).max() > 0.05
    np.testing.assert_allclose(model.weights_, W, **WEIGHTS_TOL)


def test_chunk_of_one_is_the_same_training():
    """max_chunk=1 (no look-ahead, no reuse across samples) gives the same weights."""
    X = toy_spikes(60, 8, 5)
    y = np.random.default_rng(5).integers(0, 3, 60)
    p = SefronParams(epochs=5)
    model = MCSefron(p).fit(X, y)
    S = sf.snap_to_grid(X, p)
    W, theta = initial_state(model, X)
    td, tm, tp = p.steps(p.T_d), p.steps(p.T_m), p.no_spike_step
    from dpdp.agents.mc_sefron import _desired_times

    trainer = sf.OnlineTrainer(S, W, theta, p, max_chunk=1)
    for _ in range(p.epochs):
        trainer.epoch(
            np.arange(60), lambda rows, t: (_desired_times(t, y[rows], td, tm, tp), earliest_class(t, tp) == y[rows])
        )
    assert np.abs(W - initial_state(model, X)[0]).max() > 0.05  # updates happened
    np.testing.assert_allclose(W, model.weights_, **WEIGHTS_TOL)


def test_potentials_of_some_neurons_or_samples_equal_the_full_pass():
    """The same sums whichever neurons (two or more) and samples are asked for (the cache relies on it).

    Each selection is a different BLAS product, and OpenBLAS picks its kernel by CPU, so the
    sums agree to a stated tolerance (1e-12, far below any firing threshold's margin), not
    bit for bit; the same call twice is bit for bit."""
    p = SefronParams()
    rng = np.random.default_rng(0)
    W = rng.normal(0.0, 0.5, (7, 10, p.n_q))
    S = rng.integers(0, p.n_q + 1, (9, 10))
    S[rng.random(S.shape) < 0.3] = SILENT
    inputs = np.arange(10)
    full = np.stack([sf.potentials(W, inputs, S[b], p) for b in range(9)])
    close = dict(rtol=1e-12, atol=1e-12)
    batched = sf.potentials(W, inputs, S, p)
    np.testing.assert_allclose(batched, full, **close)
    np.testing.assert_array_equal(sf.potentials(W, inputs, S, p), batched)
    for neurons in ([0, 1], [2, 5, 6], [6, 0, 3, 4]):
        np.testing.assert_allclose(sf.potentials(W, inputs, S, p, neurons=np.array(neurons)), full[:, neurons], **close)
    eps = sf.tables(p).eps_rows[S]
    np.testing.assert_allclose(sf.potentials(W, inputs, S, p, eps=eps), full, **close)
