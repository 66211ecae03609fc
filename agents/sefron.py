"""The SEFRON layer: time-varying synaptic weights, first-spike times and the learning rule.

Pure functions on integer grid steps and a frozen parameter dataclass; the estimators in
``mlc_sefron`` and ``mc_sefron`` are thin stateful shells over exactly these functions
(there is no second, private copy of the equations). The rule follows
docs/design.md §8 (itself the authors' Matlab toolbox, github
Abeegithan/MC-SEFRON) and the paper's section "MLC-SEFRON Architecture & Learning
Algorithm". Times in ms exist only at the edges (``snap_to_grid``, ``steps_to_ms``).

Grids
-----
- Input grid ``q = 0, 1, ..., T/dt`` (``n_q`` points): a layer's weights have shape
  ``(n_neurons, n_inputs, n_q)``, ``weights[k, i, q] = w_ki(q dt)``.
- Output grid ``t = 0, 1, ..., T_post/dt`` (``n_t`` points): potentials are evaluated there.
- Input spike times (ms) are snapped to the nearest step, halves rounded up
  (``floor(s / dt + 1/2)``). Accepted spike times: ``[0, T + dt]`` (steps ``0 .. n_q``,
  see convention 1). NaN marks a silent input (step ``SILENT = -1`` inside): it
  contributes nothing anywhere.

The toolbox's three grid conventions (docs/design.md §8.6) are *the* convention here
-----------------------------------------------------------------------------------
There is no switch: these are what reproduces the toolbox's published results (see
``tests/agents/test_sefron_iris.py``), so a second convention would only be a second code
path.

1. **Input spikes one step late** is an encoder convention
   (``population.PopulationEncoder`` stores ``round(T (1 - phi) / dt) + 1`` steps); the
   layer takes spike steps as given. Hence the input window ``[0, T + dt]``: the toolbox's
   encoder emits steps ``1 .. T/dt + 1``.
2. **Weights read one step early** (``weight_read_steps``): a synapse whose input spikes at
   step ``s`` contributes ``w(s - 1)``; the Gaussians of its weight changes stay centred at
   ``s``. Spikes at steps ``1 .. n_q`` read exactly the stored grid ``0 .. T/dt``.
   **A spike at step 0** (never in the toolbox's own data, but the d-PDP defender channel
   always spikes at 0 ms) reads ``w(0)``: ``read(s) = max(s - 1, 0)``, i.e. the weight
   function is held constant one step to the left of its grid. (Any other choice would
   need a grid point at ``-dt`` that the model files do not have; the difference to the
   Gaussian sum's true value at ``-dt`` is a factor ``exp(-dt^2 / (2 sigma^2)) = 0.99983``
   for a Gaussian centred at 0.)
3. **Firing times one step late** (``fire``): ``t_hat = c + 1`` where ``c`` is the first
   output step with ``v(c) > theta`` (strict, no interpolation), and ``t_hat = T_post/dt``
   (``params.no_spike_step``) when ``v`` never crosses. ``t_hat`` is *the* firing time
   everywhere afterwards (STDP fractions, ``V_u(t_hat)``, margin tests, the ``T_d``
   comparison, predictions). On the grid this means: ``t_hat`` takes values
   ``1 .. T_post/dt + 1``; a crossing at ``T_post - dt`` gives ``T_post`` and is
   indistinguishable from no spike; a crossing at the last step ``T_post`` gives
   ``T_post + dt`` and **is** a spike ("did not fire" is ``t_hat == T_post`` exactly,
   not ``t_hat >= T_post``). ``v(0) = 0`` always (``eps(x) = 0`` for ``x <= 0``), so a
   crossing at step 0 needs ``theta < 0``, which no initialised neuron has.

Equations (paper, section "MLC-SEFRON Architecture & Learning Algorithm"; docs/design.md §8.2-8.4)
--------------------------------------------------------------------------------------------------
- kernel ``eps(x) = x/tau exp(1 - x/tau)`` for x > 0, else 0 (``kernel``);
- potential (eq. "potential", ``potentials``): ``v_k(t) = sum_i w_ki(read(s_i)) eps(t - s_i)``;
- STDP fractions (``stdp_fractions``): ``u_i(t) = a_i / sum_{r_j>0} a_j`` (causal,
  ``r_i = t - s_i > 0``), ``-a_i / sum_{r_j<0} a_j`` (acausal), 0 when ``r_i = 0``, the
  input is silent or its side is empty, with ``a_i = exp(-|r_i| / tau_s)``;
- helper potential (``helper_potential``): ``V_u(t) = sum_i u_i(t) eps(t - s_i)``;
- initialisation (eq. "th_init", ``initial_weights``): ``w_ki(q) = u_i(T_d) G(q - s_i)``,
  ``theta_k = V_u(T_d)``, ``G(x) = exp(-x^2 / (2 sigma^2))``;
- update (eqs. "error", "update", "fin_update"; ``update_amplitudes``, ``apply_update``):
  ``e_k = theta_k / V_u(t_ref) - theta_k / V_u(t_hat)``,
  ``w_ki(q) += lambda u_i(t_ref) e_k G(q - s_i)``.

Training loop (``OnlineTrainer``, shared by both heads): the rule is online (each sample is
judged with the weights its predecessors left), but forward passes are batched over the
upcoming samples and firing times are cached per (sample, neuron) until that neuron's
weights change; the heads only supply their rule, vectorised over samples. The updates,
their order and the weights are those of the plain per-sample loop, up to the last bits
of its BLAS products (``tests/agents/test_sefron_speed.py``). Everything stays float64.

Guards (not in the papers, whose data never hit them): a sample with no input strictly
before ``T_d`` cannot initialise a neuron (``V_u(T_d) = 0``, ``can_initialise``); an update
whose ``V_u(t_ref)`` or ``V_u(t_hat)`` is 0 (no input before that time) is skipped
(``e_k = 0``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Annotated, Callable

import numpy as np
from msgspec import Meta

from dpdp.protocol.errors import ConfigError
from dpdp.protocol.fields import Params, from_doc

__all__ = [
    "SILENT",
    "SefronParams",
    "SefronTables",
    "tables",
    "kernel",
    "gaussian",
    "snap_to_grid",
    "steps_to_ms",
    "validate_spike_matrix",
    "active_inputs",
    "weight_read_steps",
    "potentials",
    "fire",
    "first_spike_steps",
    "spike_steps_of",
    "stdp_fractions",
    "helper_potential",
    "can_initialise",
    "initial_weights",
    "update_amplitudes",
    "apply_update",
    "TargetsFn",
    "OnlineTrainer",
]

SILENT = -1
"""Step-index sentinel of a silent input (no spike)."""

_GRID_TOL = 1e-9  # relative tolerance for "is a multiple of dt"
_RANGE_TOL = 1e-9  # ms; spike times may exceed the window by this much (rounding noise)


_Ms = Annotated[float, Meta(gt=0.0, le=1e6)]  # a positive duration, ms


class SefronParams(Params, frozen=True):
    """Constants of the SEFRON layer (docs/design.md §8.1; toolbox defaults).

    Attributes:
        dt: grid step, ms.
        T: presynaptic (input) window, ms; the weight functions live on [0, T] and input
            spikes may lie in [0, T + dt] (module docstring, convention 1).
        T_post: postsynaptic window, ms; also the "did not fire" time.
        T_d: desired firing time of the neuron that should win, ms.
        tau: PSP kernel time constant, ms.
        tau_s: STDP window time constant (both sides), ms.
        sigma: width of the Gaussian spreading a weight change over the input window, ms.
        T_m: margin between winner and loser firing times, ms.
        learning_rate: lambda, dimensionless.
        epochs: passes over the training set (no early stopping).

    ``T``, ``T_post``, ``T_d`` and ``T_m`` must be whole multiples of ``dt``;
    ``0 < T_d < T_post``, ``T <= T_post`` and ``T_d + T_m <= T_post``.
    """

    dt: _Ms = 0.01
    T: _Ms = 3.0
    T_post: _Ms = 4.0
    T_d: _Ms = 2.0
    tau: _Ms = 3.0
    tau_s: _Ms = 1.6
    sigma: _Ms = 0.55
    T_m: _Ms = 0.05
    learning_rate: Annotated[float, Meta(gt=0.0, le=1e6)] = 0.5
    epochs: Annotated[int, Meta(ge=1, le=1_000_000)] = 100

    def __post_init__(self) -> None:
        for name in ("T", "T_post", "T_d", "T_m"):
            ratio = float(getattr(self, name)) / float(self.dt)
            if abs(ratio - round(ratio)) > _GRID_TOL * max(1.0, abs(ratio)):
                raise ConfigError(
                    f"SefronParams.{name}={getattr(self, name)} ms is not a whole multiple of dt={self.dt} ms"
                )
        if not self.T_d < self.T_post:
            raise ConfigError(f"SefronParams needs T_d < T_post, got T_d={self.T_d}, T_post={self.T_post}")
        if not self.T <= self.T_post:
            raise ConfigError(f"SefronParams needs T <= T_post, got T={self.T}, T_post={self.T_post}")
        if self.steps(self.T_d) + self.steps(self.T_m) > self.steps(self.T_post):
            raise ConfigError(f"SefronParams needs T_d + T_m <= T_post, got {self.T_d} + {self.T_m} > {self.T_post}")

    def steps(self, ms: float) -> int:
        """A duration in ms as a whole number of grid steps (for the grid-aligned constants)."""
        return int(round(float(ms) / float(self.dt)))

    @property
    def n_q(self) -> int:
        """Points of the input (weight) grid 0, dt, ..., T."""
        return self.steps(self.T) + 1

    @property
    def n_t(self) -> int:
        """Points of the output grid 0, dt, ..., T_post (firing times take steps 1 .. n_t)."""
        return self.steps(self.T_post) + 1

    @property
    def no_spike_step(self) -> int:
        """The firing time, in steps, of a neuron that did not fire: T_post / dt (convention 3)."""
        return self.n_t - 1

    def to_dict(self) -> dict:
        """Plain-JSON form (for model files)."""
        d = asdict(self)
        return {k: (int(v) if k == "epochs" else float(v)) for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "SefronParams":
        """Strict inverse of ``to_dict``: unknown keys and bad values raise ``ConfigError``."""
        return from_doc(cls, dict(d), "SefronParams")


def kernel(x: np.ndarray | float, tau: float) -> np.ndarray:
    """Spike response kernel eps(x) = (x/tau) exp(1 - x/tau) for x > 0, else 0 (peak 1 at x = tau)."""
    x = np.asarray(x, dtype=np.float64)
    pos = x > 0.0
    xs = np.where(pos, x, 0.0) / tau
    return np.where(pos, xs * np.exp(1.0 - xs), 0.0)


def gaussian(x: np.ndarray | float, sigma: float) -> np.ndarray:
    """G(x) = exp(-x^2 / (2 sigma^2)), the temporal spread of a weight change."""
    x = np.asarray(x, dtype=np.float64)
    return np.exp(-(x * x) / (2.0 * sigma * sigma))


@dataclass(frozen=True, eq=False)
class SefronTables:
    """Lookup tables on the integer grid, built once per parameter set by ``tables``.

    Attributes:
        lag0: index offset of lag 0 in the lag tables (lags ``-lag0 .. lag0``).
        eps_lag: (2 lag0 + 1,) ``eps(r dt)`` at lag ``r`` (index ``r + lag0``).
        stdp_lag: (2 lag0 + 1,) ``exp(-|r| dt / tau_s)`` at lag ``r`` (index ``r + lag0``).
        eps_rows: (n_q + 2, n_t); row s (spike steps 0 .. n_q) is ``eps(t - s)`` over the
            output grid; the last row (index SILENT = -1) is zeros.
        gauss_rows: (n_q + 2, n_q); row s is ``G(q - s)`` over the input grid; zero last row.
    """

    lag0: int
    eps_lag: np.ndarray
    stdp_lag: np.ndarray
    eps_rows: np.ndarray
    gauss_rows: np.ndarray


@lru_cache(maxsize=16)
def tables(params: SefronParams) -> SefronTables:
    """Build (and cache) the lookup tables of ``params``; arrays are read-only."""
    n_q, n_t, dt = params.n_q, params.n_t, float(params.dt)
    lag0 = n_q + n_t + 1  # covers t in 0 .. n_t against s in SILENT .. n_q, both signs
    lag = np.arange(-lag0, lag0 + 1)
    eps_lag = kernel(lag * dt, params.tau)
    stdp_lag = np.exp(-np.abs(lag) * dt / params.tau_s)
    s = np.arange(n_q + 1)
    eps_rows = np.zeros((n_q + 2, n_t))
    eps_rows[: n_q + 1] = eps_lag[np.arange(n_t)[None, :] - s[:, None] + lag0]
    gauss_rows = np.zeros((n_q + 2, n_q))
    gauss_rows[: n_q + 1] = gaussian((np.arange(n_q)[None, :] - s[:, None]) * dt, params.sigma)
    for a in (eps_lag, stdp_lag, eps_rows, gauss_rows):
        a.setflags(write=False)
    return SefronTables(lag0=lag0, eps_lag=eps_lag, stdp_lag=stdp_lag, eps_rows=eps_rows, gauss_rows=gauss_rows)


def snap_to_grid(times_ms: np.ndarray, params: SefronParams) -> np.ndarray:
    """Spike times (ms, NaN = silent) -> int64 step indices, round half up; silent -> SILENT.

    ``step = floor(s / dt + 0.5)``. No range check here (see ``validate_spike_matrix``).
    """
    x = np.asarray(times_ms, dtype=np.float64)
    silent = np.isnan(x)
    steps = np.floor(np.where(silent, 0.0, x) / params.dt + 0.5).astype(np.int64)
    steps[silent] = SILENT
    return steps


def steps_to_ms(steps: np.ndarray, params: SefronParams) -> np.ndarray:
    """Grid step indices -> ms (float64)."""
    return np.asarray(steps, dtype=np.float64) * params.dt


def validate_spike_matrix(X: object, params: SefronParams, n_inputs: int | None = None, name: str = "X") -> np.ndarray:
    """Check a (n_samples, n_inputs) float spike-time matrix; return it as float64.

    Raises ValueError (TypeError for a non-float dtype) naming the problem: not 2-D,
    empty, wrong input count, +-inf, times outside [0, T + dt], a row whose inputs are all
    silent (the offending row indices are listed).
    """
    if not isinstance(X, np.ndarray):
        if hasattr(X, "toarray"):  # scipy.sparse: zero means a spike at 0 ms, not silence
            raise TypeError(f"{name}: sparse input is not supported; give a dense numpy array of spike times in ms")
        raise TypeError(f"{name} must be a numpy array of spike times in ms, got {type(X).__name__}")
    if not np.issubdtype(X.dtype, np.floating):
        raise TypeError(f"{name} must have a float dtype (spike times in ms, NaN = silent), got {X.dtype}")
    if X.ndim != 2:
        raise ValueError(
            f"{name} must be 2-D (n_samples, n_inputs), got shape {X.shape}"
            + ("; Reshape your data with X.reshape(1, -1) for one sample" if X.ndim == 1 else "")
        )
    if X.shape[0] == 0 or X.shape[1] == 0:
        what = "sample" if X.shape[0] == 0 else "feature"
        raise ValueError(f"{name} must be non-empty: 0 {what}(s) (shape={X.shape}) while a minimum of 1 is required.")
    if n_inputs is not None and X.shape[1] != n_inputs:
        raise ValueError(f"{name} has {X.shape[1]} inputs but the model was fitted with {n_inputs}")
    X = X.astype(np.float64, copy=False)
    if np.isinf(X).any():
        r, c = np.argwhere(np.isinf(X))[0]
        raise ValueError(f"{name}[{r}, {c}] is infinite; use NaN for a silent input")
    active = ~np.isnan(X)
    t_max = params.T + params.dt
    bad = active & ((X < -_RANGE_TOL) | (X > t_max + _RANGE_TOL))
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ValueError(
            f"{name}[{r}, {c}] = {float(X[r, c])!r} ms is outside the input window [0, T + dt] = "
            f"[0, {t_max:g}] ms ({int(bad.sum())} such entries)"
        )
    silent_rows = np.flatnonzero(~active.any(axis=1))
    if silent_rows.size:
        shown = ", ".join(str(int(i)) for i in silent_rows[:10])
        more = "" if silent_rows.size <= 10 else f" (+{silent_rows.size - 10} more)"
        raise ValueError(f"{name} row(s) {shown}{more}: every input is silent (all NaN); nothing can fire")
    return X


def active_inputs(S: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per row of snapped steps S (n, n_in): (indices of its active inputs, their steps).

    Silent inputs play no role in any equation, so the training loops work on these.
    """
    out = []
    for row in np.asarray(S):
        act = np.flatnonzero(row != SILENT)
        out.append((act, row[act]))
    return out


# ---------------------------------------------------------------------------------------
# Forward pass: potential and firing time


def weight_read_steps(s: np.ndarray) -> np.ndarray:
    """Convention 2: the weight-grid index read for a spike at step s, ``max(s - 1, 0)``.

    One step early (toolbox); a spike at step 0 (d-PDP defender channel) reads ``w(0)``.
    """
    return np.maximum(np.asarray(s) - 1, 0)


def potentials(
    weights: np.ndarray,
    inputs: np.ndarray,
    steps: np.ndarray,
    params: SefronParams,
    neurons: np.ndarray | None = None,
    eps: np.ndarray | None = None,
) -> np.ndarray:
    """v_k(t) = sum_i w_ki(read(s_i)) eps(t - s_i) over the output grid t = 0 .. T_post.

    Args:
        weights: (n_neurons, n_inputs, n_q).
        inputs: (..., n) input indices (broadcast against ``steps``), e.g. ``arange(n_inputs)``
            for whole rows or a sample's active inputs.
        steps: (..., n) spike steps of those inputs; SILENT ones contribute 0.
        neurons: (n_k,) the neurons to evaluate; None = all (n_k = n_neurons).
        eps: ``tables(params).eps_rows[steps]`` when the caller has it already (the
            training loop precomputes it once per presentation order); same values.
    Returns:
        (..., n_k, n_t) float64.
    """
    inputs, read = np.asarray(inputs), weight_read_steps(steps)
    if neurons is None:
        w = weights[:, inputs, read]  # (n_neurons, ..., n)
        if w.ndim > 2:
            w = np.moveaxis(w, 0, -2)  # (..., n_neurons, n)
    else:
        # the same layout as above, (..., n, n_k) in memory (numpy puts the indexed axes
        # first), so that every caller gets the same BLAS call and the same rounding
        k = np.asarray(neurons)
        w = np.swapaxes(weights[k, inputs[..., None], read[..., None]], -1, -2)  # (..., n_k, n)
    return w @ (tables(params).eps_rows[steps] if eps is None else eps)


def fire(v: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Convention 3: (..., n_neurons, n_t) potentials -> (..., n_neurons) firing steps.

    ``first step c with v(c) > theta`` (strict) ``+ 1``; ``n_t - 1`` (= T_post, "did not
    fire") when there is none. A threshold of +inf never fires (uninitialised neuron).
    """
    cross = v > np.asarray(thresholds)[..., :, None]
    return np.where(cross.any(axis=-1), cross.argmax(axis=-1) + 1, v.shape[-1] - 1)


def _chunk_size(n_inputs: int, n_neurons: int, params: SefronParams, budget_bytes: int = 48 << 20) -> int:
    per_sample = 8 * params.n_t * (2 * n_inputs + 2 * n_neurons) + 8 * n_neurons * n_inputs * 3
    return max(1, min(4096, budget_bytes // per_sample))


def first_spike_steps(weights: np.ndarray, thresholds: np.ndarray, S: np.ndarray, params: SefronParams) -> np.ndarray:
    """Firing steps (B, n_neurons) of snapped spike steps S (B, n_inputs), chunked to bound memory."""
    thresholds = np.asarray(thresholds, dtype=np.float64)
    n_neu, n_in, _ = weights.shape
    inputs = np.arange(n_in)
    out = np.empty((S.shape[0], n_neu), dtype=np.int64)
    chunk = _chunk_size(n_in, n_neu, params)
    for start in range(0, S.shape[0], chunk):
        out[start : start + chunk] = fire(potentials(weights, inputs, S[start : start + chunk], params), thresholds)
    return out


def spike_steps_of(
    weights: np.ndarray, thresholds: np.ndarray, X: object, params: SefronParams, n_inputs: int
) -> np.ndarray:
    """Firing steps (n, n_neurons) of a fitted layer for raw spike times X (ms; validated, snapped)."""
    X = validate_spike_matrix(X, params, n_inputs)
    return first_spike_steps(weights, thresholds, snap_to_grid(X, params), params)


# ---------------------------------------------------------------------------------------
# STDP fractions, helper potential and learning (one sample)


def _fractions_and_helper(t: np.ndarray, s: np.ndarray, params: SefronParams) -> tuple[np.ndarray, np.ndarray]:
    """u_i(t) (m, n) and V_u(t) (m,) for times t (m,) and one sample's spike steps s (n,)."""
    tab = tables(params)
    idx = np.asarray(t, dtype=np.int64)[:, None] - np.asarray(s, dtype=np.int64)[None, :] + tab.lag0
    on = (np.asarray(s) != SILENT)[None, :]
    a = tab.stdp_lag[idx]
    caus = np.where(on & (idx > tab.lag0), a, 0.0)
    acaus = np.where(on & (idx < tab.lag0), a, 0.0)
    sc = caus.sum(axis=1, keepdims=True)
    sa = acaus.sum(axis=1, keepdims=True)
    u = caus / np.where(sc > 0.0, sc, 1.0) - acaus / np.where(sa > 0.0, sa, 1.0)
    return u, np.einsum("mi,mi->m", u, tab.eps_lag[idx])


def _checked_steps(t: np.ndarray, s: np.ndarray, params: SefronParams) -> tuple[np.ndarray, np.ndarray]:
    """(t, s) as int64 1-D arrays; ValueError unless 0 <= t <= n_t and s is SILENT or 0 <= s <= n_q.

    For the public one-sample entry points; the training loops pass steps that
    ``validate_spike_matrix`` and ``fire`` already keep in range.
    """
    out = []
    for name, x, hi, silent_ok in (
        ("postsynaptic times t", t, params.n_t, False),
        ("spike steps s", s, params.n_q, True),
    ):
        x = np.atleast_1d(np.asarray(x))
        if x.ndim != 1 or not np.issubdtype(x.dtype, np.integer):
            raise ValueError(f"{name} must be a 1-D array of integer grid steps, got {x.dtype} shape {x.shape}")
        bad = (x > hi) | ((x < 0) & ~((x == SILENT) & silent_ok))
        if bad.any():
            raise ValueError(
                f"{name} must be grid steps in 0..{hi}{' (or SILENT)' if silent_ok else ''}, got {x[bad].tolist()}"
            )
        out.append(x.astype(np.int64))
    return out[0], out[1]


def stdp_fractions(t: np.ndarray, s: np.ndarray, params: SefronParams) -> np.ndarray:
    """STDP fractions u_i(t) (docs/design.md §8.3): times t (m,) steps, spike steps s (n,) -> (m, n).

    Causal fractions sum to +1 and acausal ones to -1; 0 for r_i = 0, silent inputs and
    empty sides.
    """
    return _fractions_and_helper(*_checked_steps(t, s, params), params)[0]


def helper_potential(t: np.ndarray, s: np.ndarray, params: SefronParams) -> np.ndarray:
    """V_u(t) = sum_i u_i(t) eps(t - s_i) for times t (m,) steps and spike steps s (n,) -> (m,)."""
    return _fractions_and_helper(*_checked_steps(t, s, params), params)[1]


def can_initialise(S: np.ndarray, params: SefronParams) -> np.ndarray:
    """True where a row of spike steps has an input strictly before T_d (so V_u(T_d) > 0).

    (n_in,) -> bool scalar array, (B, n_in) -> (B,).
    """
    S = np.asarray(S)
    return ((S != SILENT) & (S < params.steps(params.T_d))).any(axis=-1)


def initial_weights(s: np.ndarray, params: SefronParams) -> tuple[np.ndarray, float]:
    """Initialisation from one sample's spike steps s (n,) (paper eq. th_init).

    ``w_i(q) = u_i(T_d) G(q - s_i)``, ``theta = V_u(T_d)``. Returns (weights (n, n_q),
    theta); silent inputs get zero rows. Raises ValueError when no input precedes T_d.
    """
    td, s = _checked_steps(params.steps(params.T_d), s, params)
    u, V = _fractions_and_helper(td, s, params)
    if not V[0] > 0.0:
        raise ValueError("cannot initialise a neuron from a sample with no input spike before T_d")
    return u[0][:, None] * tables(params).gauss_rows[s], float(V[0])


def update_amplitudes(
    thresholds: np.ndarray, s: np.ndarray, t_hat: np.ndarray, t_ref: np.ndarray, params: SefronParams
) -> np.ndarray:
    """lambda * Delta_ki = lambda * u_i(t_ref_k) * e_k for neurons k of one sample (eqs. error, update).

    ``e_k = theta_k / V_u(t_ref_k) - theta_k / V_u(t_hat_k)``; 0 when ``t_ref = t_hat`` or a
    ``V_u`` is 0. thresholds, t_hat, t_ref (steps): (n_k,); s: (n,) spike steps.
    Returns (n_k, n), learning rate included.
    """
    theta = np.asarray(thresholds, dtype=np.float64)
    t_hat, t_ref = np.asarray(t_hat, dtype=np.int64), np.asarray(t_ref, dtype=np.int64)
    n = t_hat.shape[0]
    u, V = _fractions_and_helper(np.concatenate([t_ref, t_hat]), s, params)
    v_ref, v_hat = V[:n], V[n:]
    ok = (v_ref > 0.0) & (v_hat > 0.0) & (t_ref != t_hat)
    e = np.where(ok, theta / np.where(ok, v_ref, 1.0) - theta / np.where(ok, v_hat, 1.0), 0.0)
    return (params.learning_rate * e)[:, None] * u[:n]


def apply_update(
    weights: np.ndarray,
    neurons: np.ndarray,
    inputs: np.ndarray,
    s: np.ndarray,
    amplitudes: np.ndarray,
    params: SefronParams,
) -> None:
    """In place (eq. fin_update): ``weights[k, i, q] += amplitudes[a, i] G(q - s_i)`` for k = neurons[a].

    ``inputs`` (n,) and their spike steps ``s`` (n,) as given to ``update_amplitudes``;
    amplitudes (len(neurons), n). One row block per neuron (no per-synapse loop; a loop
    over neurons of (n, n_q) blocks is ~3x faster here than one (k, n, n_q) fancy-indexed
    block, which leaves the caches).
    """
    g = tables(params).gauss_rows[np.asarray(s, dtype=np.int64)]  # (n, n_q)
    for a, k in enumerate(neurons):
        weights[k, inputs] += amplitudes[a][:, None] * g


# ---------------------------------------------------------------------------------------
# Online training: one sample at a time, forward passes batched over samples


TargetsFn = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""targets(rows (b,), t_hat (b, n_neurons)) -> (t_ref (b, n_neurons), n_correct (b,)).

A head's learning rule, vectorised over samples: the desired firing steps of every
neuron for each sample (``t_ref == t_hat`` where a neuron is to be left alone) and the
number of correct outputs of each sample (for the online accuracy)."""


class OnlineTrainer:
    """Online (per-sample) SEFRON training with batched, cached forward passes.

    The learning rule is strictly sequential: sample r is judged with the weights left by
    samples before it. Yet most samples change no weight (on iris after the first epochs,
    one update per epoch of 75 samples), and a forward pass depends only on the weights
    of the neuron it evaluates. So ``epoch`` evaluates the firing times of a *chunk* of
    upcoming samples in one batched product, applies the head's rule to all of them at
    once (``TargetsFn``), and takes the first sample whose rule changes a weight: the
    samples before it are done (their weights were the current ones), that sample is
    updated (``update_amplitudes``, ``apply_update``), and the walk goes on after it.
    Firing times are cached per (sample, neuron) together with the neuron's weight
    version, so a later chunk recomputes only neurons updated since (the others' times
    are exactly what a fresh pass would give). The chunk size is halved after an update and
    doubled after a chunk without one (MLC-SEFRON updates most samples: chunks of one;
    iris after the first epochs: two chunks per epoch).

    The result is the same sequence of updates as the plain per-sample loop: same
    samples, same firing times, same weights (the potentials are the same sums, only
    batched; ``tests/agents/test_sefron_speed.py`` checks it).

    Per fit, once: each sample's active inputs padded to a common width (SILENT padding
    contributes 0, its kernel row is zeros), their weight read steps, and, when it fits
    ``eps_budget_bytes``, the kernel rows ``eps(t - s_i)`` of every sample in presentation
    order (so a chunk's kernel block is a view, not a gather).

    Args:
        S: (n, n_inputs) snapped spike steps (``snap_to_grid``).
        weights: (n_neurons, n_inputs, n_q) float64, updated in place.
        thresholds: (n_neurons,) float64 (+inf: uninitialised, never fires, never updated).
    """

    def __init__(
        self,
        S: np.ndarray,
        weights: np.ndarray,
        thresholds: np.ndarray,
        params: SefronParams,
        max_chunk: int | None = None,
        eps_budget_bytes: int = 32 << 20,
    ) -> None:
        S = np.asarray(S, dtype=np.int64)
        n, n_in = S.shape
        self.params, self.weights, self.thresholds = params, weights, thresholds
        on = S != SILENT
        self.n_active = on.sum(axis=1)
        width = max(1, int(self.n_active.max()))
        # active inputs first, in input order; padding: input 0 at SILENT (contributes 0)
        idx = np.argsort(~on, axis=1, kind="stable")[:, :width]
        steps = np.take_along_axis(S, idx, axis=1)
        self.inputs = np.where(steps != SILENT, idx, 0)
        self.steps = steps
        n_neu = weights.shape[0]
        self.max_chunk = max_chunk or _chunk_size(width, n_neu, params)
        self._keep_eps = n * width * params.n_t * 8 <= eps_budget_bytes
        self._order: np.ndarray | None = None
        self.t_hat = np.zeros((n, n_neu), dtype=np.int64)
        self.stamp = np.full((n, n_neu), -1, dtype=np.int64)  # weight version of each cached time
        self.version = np.zeros(n_neu, dtype=np.int64)
        self._chunk = 1

    def _arrange(self, order: np.ndarray) -> None:
        """Lay the samples' inputs out in presentation order (no-op when the order is unchanged)."""
        if self._order is not None and np.array_equal(order, self._order):
            return
        self._order = order = np.array(order, dtype=np.int64)
        self._inputs_o = self.inputs[order]
        self._steps_o = self.steps[order]
        self._eps_o = tables(self.params).eps_rows[self._steps_o] if self._keep_eps else None

    def _firing_steps(self, a: int, b: int) -> np.ndarray:
        """(b - a, n_neurons) firing steps of the samples at positions a..b-1 under the current weights."""
        rows = self._order[a:b]
        stale = (self.stamp[rows] != self.version).any(axis=0)
        n_stale = int(np.count_nonzero(stale))
        if n_stale == 0:
            return self.t_hat[rows]
        width = int(self.n_active[rows].max())  # drop the padding no sample of the chunk needs
        steps = self._steps_o[a:b, :width]
        eps = self._eps_o[a:b, :width] if self._eps_o is not None else None
        inputs = self._inputs_o[a:b, :width]
        if n_stale == stale.size:  # every neuron (MLC-SEFRON: the rule updates most samples)
            if b - a == 1:  # one sample (the usual MLC-SEFRON chunk): its 2-D product, no batch axis
                v = potentials(self.weights, inputs[0], steps[0], self.params, eps=None if eps is None else eps[0])
                t = fire(v, self.thresholds)[None]
            else:
                t = fire(potentials(self.weights, inputs, steps, self.params, eps=eps), self.thresholds)
            self.t_hat[rows], self.stamp[rows] = t, self.version
            return t
        neurons = np.flatnonzero(stale)
        if neurons.size == 1:
            # two rows at least: numpy computes a one-row product as a vector product,
            # whose rounding may differ from the matrix product of a full pass
            neurons = np.array([neurons[0], (neurons[0] + 1) % stale.size])
        v = potentials(self.weights, inputs, steps, self.params, neurons=neurons, eps=eps)
        cols = rows[:, None], neurons
        self.t_hat[cols] = fire(v, self.thresholds[neurons])
        self.stamp[cols] = self.version[neurons]
        return self.t_hat[rows]

    def update(self, row: int, neurons: np.ndarray, t_hat: np.ndarray, t_ref: np.ndarray) -> None:
        """The SEFRON update of ``neurons`` on sample ``row`` towards ``t_ref`` (eqs. error, update, fin_update)."""
        m = self.n_active[row]
        act, s = self.inputs[row, :m], self.steps[row, :m]
        amp = update_amplitudes(self.thresholds[neurons], s, t_hat, t_ref, self.params)
        apply_update(self.weights, neurons, act, s, amp, self.params)
        self.version[neurons] += 1

    def epoch(self, order: np.ndarray, targets: TargetsFn) -> int:
        """Present the samples in ``order`` once, updating as ``targets`` says; returns the
        number of correct outputs (each sample judged before its own update)."""
        self._arrange(order)
        n, pos, n_correct = self._order.shape[0], 0, 0
        finite = np.isfinite(self.thresholds)
        while pos < n:
            end = min(n, pos + self._chunk)
            rows = self._order[pos:end]
            t_hat = self._firing_steps(pos, end)
            t_ref, correct = targets(rows, t_hat)
            changes = (t_ref != t_hat) & finite
            hit = np.flatnonzero(changes.any(axis=1))
            done = int(hit[0]) + 1 if hit.size else end - pos
            n_correct += int(correct[:done].sum())
            if hit.size:
                j = done - 1
                neurons = np.flatnonzero(changes[j])
                self.update(int(rows[j]), neurons, t_hat[j, neurons], t_ref[j, neurons])
            pos += done
            # chunk size: halved after an update, doubled after a chunk without one
            self._chunk = max(1, self._chunk // 2) if hit.size else min(self.max_chunk, 2 * self._chunk)
        return n_correct
