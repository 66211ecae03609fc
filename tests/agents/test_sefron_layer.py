"""Golden values for the SEFRON layer (agents/sefron.py), computed by hand (see comments).

All layer functions work on grid steps (dt = 0.01 ms): step 100 is 1 ms.
"""

import math

import numpy as np
import pytest

from dpdp.agents import sefron as sf
from dpdp.agents.sefron import SILENT, SefronParams

P = SefronParams()
G1 = math.exp(-(0.01**2) / (2 * 0.55**2))  # G(-dt): a Gaussian centred at s, read one step early


def test_kernel_golden_values():
    # eps(x) = x/tau exp(1 - x/tau), tau = 3: peak 1 at 3; 0.5 e^0.5 at 1.5; 2 e^-1 at 6; 0 for x <= 0
    got = sf.kernel(np.array([-1.0, 0.0, 1.5, 3.0, 6.0]), 3.0)
    np.testing.assert_allclose(got, [0.0, 0.0, 0.8243606353500641, 1.0, 0.7357588823428847], rtol=1e-15)


def test_params_defaults_and_grid():
    assert (P.dt, P.T, P.T_post, P.T_d, P.tau, P.tau_s, P.sigma, P.T_m, P.learning_rate, P.epochs) == (
        0.01,
        3.0,
        4.0,
        2.0,
        3.0,
        1.6,
        0.55,
        0.05,
        0.5,
        100,
    )
    assert (P.n_q, P.n_t, P.no_spike_step) == (301, 401, 400)
    assert SefronParams.from_dict(P.to_dict()) == P


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"dt": -0.01}, "dt: must be > 0"),
        ({"T_d": 4.0}, "T_d < T_post"),
        ({"T": 5.0}, "T <= T_post"),
        ({"T_d": 2.005}, "not a whole multiple of dt"),
        ({"epochs": 0}, "epochs: must be >= 1"),
        ({"tau": float("nan")}, "tau: NaN not allowed"),
        ({"T_d": 3.99, "T_m": 0.05}, r"T_d \+ T_m <= T_post"),
        ({"learning_rate": True}, "learning_rate: expected a number"),
    ],
)
def test_params_validation(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        SefronParams(**kwargs)


def test_snap_to_grid_rounds_to_nearest_step():
    steps = sf.snap_to_grid(np.array([0.0, 0.0149, 0.0151, 1.004, 1.006, 2.996, 3.0, 3.01, np.nan]), P)
    np.testing.assert_array_equal(steps, [0, 1, 2, 100, 101, 300, 300, 301, SILENT])
    # the snapped time is what the layer sees: an input at 0.0149 ms acts exactly like 0.01 ms
    w = np.linspace(0.5, 1.5, P.n_q)[None, None, :]
    a = sf.spike_steps_of(w, np.array([0.3]), np.array([[0.0149]]), P, 1)
    b = sf.spike_steps_of(w, np.array([0.3]), np.array([[0.01]]), P, 1)
    assert a.tolist() == b.tolist() and 0 < a[0, 0] < P.no_spike_step


# 3-input example: spikes at 0, 1 and 2.5 ms (steps 0, 100, 250), postsynaptic time
# t = 2 ms, tau_s = 1.6 ms. r = (2, 1, -0.5): a = (e^-1.25, e^-0.625, e^-0.3125); causal
# u_i = a_i / (a_0 + a_1), the single acausal input gets -1.
S3 = np.array([0, 100, 250])
U0, U1 = 0.3486451353339457, 0.6513548646660542
# V_u(2) = u0 eps(2) + u1 eps(1) (the acausal input has eps = 0)
V2 = 0.747271002784129
# at 2.5 ms: r = (2.5, 1.5, 0): the third input has r = 0 -> u = 0
V25 = 0.880180944259221


def test_stdp_fractions_three_inputs():
    u = sf.stdp_fractions(np.array([200]), S3, P)
    assert u.shape == (1, 3)
    np.testing.assert_allclose(u[0], [U0, U1, -1.0], rtol=1e-14)
    assert U0 == pytest.approx(math.exp(-1.25) / (math.exp(-1.25) + math.exp(-0.625)), rel=1e-15)
    u25 = sf.stdp_fractions(250, S3, P)[0]
    assert u25[2] == 0.0 and u25[:2].sum() == pytest.approx(1.0, abs=1e-15)
    # silent inputs contribute nothing
    np.testing.assert_allclose(sf.stdp_fractions(200, np.array([0, SILENT, 250]), P)[0], [1.0, 0.0, -1.0])
    # no input before t: all fractions acausal, summing to -1
    a, b = math.exp(-0.5 / 1.6), math.exp(-1.5 / 1.6)
    np.testing.assert_allclose(
        sf.stdp_fractions(50, np.array([100, 200]), P)[0], [-a / (a + b), -b / (a + b)], rtol=1e-15
    )


def test_helper_potential_three_inputs():
    np.testing.assert_allclose(sf.helper_potential(np.array([200, 250]), S3, P), [V2, V25], rtol=1e-14)
    assert sf.helper_potential(50, np.array([100, 200]), P).tolist() == [0.0]
    # fractions at T_post + dt (a crossing at the last grid step) are defined too
    assert sf.helper_potential(401, S3, P)[0] > 0.0


def test_weight_read_one_step_early_and_spike_at_zero():
    """Convention 2: a spike at step s reads w(s - 1); a spike at step 0 reads w(0)."""
    np.testing.assert_array_equal(sf.weight_read_steps(np.array([0, 1, 2, 250, 300, 301])), [0, 0, 1, 249, 299, 300])
    # weight function w(q) = 1 + q / 1000 (q in steps), one input: v(t) = w(read(s)) eps(t - s)
    w = (1.0 + np.arange(P.n_q) / 1000.0)[None, None, :]
    v = {s: sf.potentials(w, np.array([0]), np.array([s]), P)[0] for s in (0, 1, 2, 301)}
    # eps(3 ms) = 1 is reached 300 steps after the spike
    assert (v[0][300], v[1][301], v[2][302]) == (1.0, 1.0, pytest.approx(1.001, rel=1e-15))
    assert v[301][-1] == pytest.approx(1.3 * sf.kernel(0.99, 3.0), rel=1e-15)  # w(T) read by a spike at T + dt
    np.testing.assert_array_equal(v[0][:-1], v[1][1:])  # 0 ms and 0.01 ms both read w(0)
    assert v[0][0] == 0.0  # v(0) = 0 always: eps(x) = 0 for x <= 0


def test_threshold_and_weight_initialisation():
    w, theta = sf.initial_weights(S3, P)
    assert theta == pytest.approx(V2, rel=1e-14)
    assert w.shape == (3, P.n_q)
    np.testing.assert_allclose([w[0, 0], w[1, 100], w[2, 250]], [U0, U1, -1.0], rtol=1e-14)
    assert w[0, 55] == pytest.approx(U0 * math.exp(-0.5), rel=1e-14)  # one sigma = 0.55 ms away
    # On its own sample the neuron reads w_0(0) = U0 (spike at 0 ms) and w_1(0.99) = U1 G1,
    # so v(2 ms) = U0 eps(2) + U1 G1 eps(1) falls short of theta by U1 (1 - G1) eps(1);
    # it crosses at the next step (2.01 ms) and fires one step later, at 2.02 ms.
    v = sf.potentials(w[None], np.arange(3), S3, P)[0]
    assert v[200] == pytest.approx(U0 * sf.kernel(2.0, 3.0) + U1 * G1 * sf.kernel(1.0, 3.0), rel=1e-14)
    assert v[200] < theta < v[201]
    assert sf.fire(v[None], np.array([theta])).tolist() == [202]
    with pytest.raises(ValueError, match="before T_d"):
        sf.initial_weights(np.array([250, SILENT]), P)
    np.testing.assert_array_equal(sf.can_initialise(np.array([[250, SILENT], [199, 300]]), P), [False, True])
    # a silent input of the initialising sample gets an all-zero weight function
    assert not sf.initial_weights(np.array([0, SILENT]), P)[0][1].any()


def test_one_update_step_golden():
    # neuron initialised on S3 (theta = V_u(2)), fired at 2.5 ms, should fire at 2 ms:
    # e = theta/V_u(2) - theta/V_u(2.5) = 1 - V2/V25; Delta_i = lambda u_i(2) e
    w, theta = sf.initial_weights(S3, P)
    amp = sf.update_amplitudes(np.array([theta]), S3, np.array([250]), np.array([200]), P)
    e = 1.0 - V2 / V25
    assert e == pytest.approx(0.15100297540178165, rel=1e-12)
    np.testing.assert_allclose(amp[0], [0.02632322639739132, 0.0491782613034995, -0.07550148770089082], rtol=1e-12)
    W = w[None].copy()
    sf.apply_update(W, np.array([0]), np.arange(3), S3, amp, P)
    # the change is Delta_i G(q - s_i) over the whole window, centred at the spike
    np.testing.assert_allclose(W[0, 0, 0] - w[0, 0], amp[0, 0], rtol=1e-14)
    np.testing.assert_allclose(W[0, 1, 155] - w[1, 155], amp[0, 1] * math.exp(-0.5), rtol=1e-12)
    # no change when the neuron already fires at its reference time
    assert sf.update_amplitudes(np.array([theta]), S3, np.array([200]), np.array([200]), P)[0].tolist() == [0, 0, 0]


def test_fire_one_step_after_the_strict_crossing():
    """Convention 3 on the grid: t_hat = crossing + 1; T_post (400) = did not fire."""
    grid = np.arange(P.n_t) * P.dt
    v = sf.kernel(grid, P.tau)[None]  # one input at 0 ms with weight 1
    oracle = np.flatnonzero(sf.kernel(grid, P.tau) > 0.5)[0]
    assert sf.fire(v, np.array([0.5])).tolist() == [oracle + 1]
    assert sf.fire(v, np.array([v[0, 37]])).tolist() == [39]  # strict: equal at 37 is no crossing
    assert sf.fire(v, np.array([2.0])).tolist() == [P.no_spike_step]  # eps <= 1: never
    assert sf.fire(v, np.array([np.inf])).tolist() == [P.no_spike_step]  # uninitialised neuron
    step = np.zeros((2, P.n_t))
    step[0, 400] = step[1, 399] = 1.0  # crossing at the last step / one before it
    # the last step gives T_post + dt, a (late) spike; one before gives T_post, read as "did not fire"
    assert sf.fire(step, np.array([0.5, 0.5])).tolist() == [401, 400]


def test_batched_rows_equal_active_input_form():
    """first_spike_steps (whole rows, silent inputs) equals fire(potentials) on active inputs."""
    rng = np.random.default_rng(0)
    W = rng.normal(0.0, 0.5, (4, 6, P.n_q))
    theta = np.array([0.2, 0.5, 1.0, np.inf])
    S = rng.integers(0, P.n_q + 1, (30, 6))
    S[rng.random(S.shape) < 0.3] = SILENT
    S[:, 0] = 0  # every row has an input, as validate_spike_matrix demands
    batched = sf.first_spike_steps(W, theta, S, P)
    single = np.array([sf.fire(sf.potentials(W, act, s, P), theta) for act, s in sf.active_inputs(S)])
    np.testing.assert_array_equal(batched, single)
    assert (batched[:, 3] == P.no_spike_step).all() and (batched[:, :3] < P.no_spike_step).any()


def test_step_arguments_are_checked():
    with pytest.raises(ValueError, match=r"postsynaptic times t must be grid steps in 0..401"):
        sf.helper_potential(402, S3, P)
    with pytest.raises(ValueError, match=r"spike steps s must be grid steps in 0..301 \(or SILENT\)"):
        sf.stdp_fractions(200, np.array([0, -2]), P)
    with pytest.raises(ValueError, match="integer grid steps"):
        sf.initial_weights(np.array([0.0, 1.0]), P)


def test_validate_spike_matrix_errors():
    np.testing.assert_array_equal(sf.validate_spike_matrix(np.array([[0.0, 3.01]]), P), [[0.0, 3.01]])
    with pytest.raises(TypeError, match="float dtype"):
        sf.validate_spike_matrix(np.zeros((2, 2), dtype=np.int64), P)
    with pytest.raises(ValueError, match="2-D"):
        sf.validate_spike_matrix(np.zeros(3), P)
    with pytest.raises(ValueError, match=r"row\(s\) 1: every input is silent"):
        sf.validate_spike_matrix(np.array([[0.0, np.nan], [np.nan, np.nan]]), P)
    with pytest.raises(ValueError, match=r"outside the input window \[0, T \+ dt\] = \[0, 3.01\] ms"):
        sf.validate_spike_matrix(np.array([[0.0, 3.02]]), P)
    with pytest.raises(ValueError, match="outside the input window"):
        sf.validate_spike_matrix(np.array([[-0.01, 1.0]]), P)
    with pytest.raises(ValueError, match="infinite"):
        sf.validate_spike_matrix(np.array([[0.0, np.inf]]), P)
