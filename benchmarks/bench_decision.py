"""What one decision's labels cost: MLC-SEFRON inference against the local expert.

At a decision a defender classifies its one observation (one row of 2m spike times,
``agents.encoding``): ``MLCSefron.predict`` on a (1, 2m) array, or ``LocalExpert.predict``
on the same row (``agents.local_expert``: the paper's expert solved on that view). Both are
timed on the same rows, the held-out split of a data set from ``dpdp generate`` (real
views a defender meets), one call per row, in CPU time of this process
(``time.process_time``, so other processes on the host do not count). Reported: the
median over ``--repeats`` passes of the mean CPU time per call.

Synaptic operations per inference (the usual energy proxy for spiking hardware), counted
per row and averaged:

- event-driven count (the rule reported): every input spike is delivered once to every
  synapse it feeds. The layer is fully connected, so a row with a active inputs costs
  ``a x 2L`` synaptic events (2L output neurons, one weight read ``w_ki(s_i)`` each; the
  time-varying weight is read once, at the spike's time). Silent inputs cost nothing.
- clock-driven bound: a simulator that integrates every neuron's potential at every output
  grid step (``T_post / dt + 1`` steps, as ``agents.sefron.potentials`` does) multiplies
  each active synapse's weight by its kernel at every step: ``a x 2L x n_t`` MACs. Event
  hardware that stops a neuron at its first spike does fewer; this is the upper bound.

Run from the repository root:

    python -m benchmarks.bench_decision --data data/local/dataset_partial.npz \
        --model experiments/models/mlc_sefron_local_partial.npz
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from dpdp.agents.encoding import EncodingParams  # noqa: E402
from dpdp.agents.local_expert import LocalExpert  # noqa: E402
from dpdp.agents.mlc_sefron import MLCSefron  # noqa: E402
from dpdp.experiments.dataset import load_dataset  # noqa: E402
from dpdp.worldsim.params import WorldParams  # noqa: E402

__all__ = ["synaptic_operations", "cpu_per_call", "main"]


def synaptic_operations(X: np.ndarray, n_neurons: int, n_t: int) -> tuple[float, float]:
    """Mean (event-driven synaptic events, clock-driven MACs) per row of X (module doc)."""
    active = np.isfinite(np.asarray(X, dtype=np.float64)).sum(axis=1)
    return float(active.mean() * n_neurons), float(active.mean() * n_neurons * n_t)


def cpu_per_call(fn, rows: np.ndarray, repeats: int) -> list[float]:
    """Mean CPU seconds per call of ``fn`` on each (1, d) row, for each of ``repeats`` passes."""
    out = []
    for _ in range(repeats):
        t0 = time.process_time()
        for r in range(rows.shape[0]):
            fn(rows[r : r + 1])
        out.append((time.process_time() - t0) / rows.shape[0])
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="a data set of dpdp generate (its test split is used)")
    ap.add_argument("--model", required=True, help="an MLC-SEFRON of the data set's observation mode")
    ap.add_argument("--rows", type=int, default=500, help="held-out rows timed (one call each)")
    ap.add_argument("--repeats", type=int, default=5, help="passes over the rows (median reported)")
    args = ap.parse_args(argv)

    ds = load_dataset(args.data)
    mode, m = ds.meta["observation_mode"], int(ds.meta["zones"])
    model = MLCSefron.load(args.model, {"observation_mode": mode}).warm()
    world = WorldParams.from_dict(ds.meta["config"]["world"])
    enc = EncodingParams(**ds.meta["config"]["encoding"])
    expert = LocalExpert(world.n_segments, m, world.defender_speed, enc)
    rows = ds.X_test[: args.rows]
    print(
        f"{mode} observation: {rows.shape[0]} held-out rows of {rows.shape[1]} inputs, "
        f"{np.isfinite(rows).sum(1).mean():.1f} active inputs per row; model {args.model}"
    )
    expert.predict(rows[:1])
    for name, fn in (("MLC-SEFRON predict", model.predict), ("local expert", expert.predict)):
        per = cpu_per_call(fn, rows, args.repeats)
        print(
            f"{name}: {1e3 * statistics.median(per):.3f} ms CPU per decision (median of {args.repeats} passes; "
            f"passes {', '.join(f'{1e3 * p:.3f}' for p in per)} ms)"
        )
    n_neurons, n_t = model.weights_.shape[0], model.params.n_t
    events, macs = synaptic_operations(rows, n_neurons, n_t)
    print(
        f"synaptic operations per inference: {events:.0f} events (active inputs x {n_neurons} neurons), "
        f"clock-driven bound {macs:.3g} MACs (x {n_t} output steps)"
    )
    agree = float((model.predict(rows) == expert.predict(rows)).all(axis=1).mean())
    print(f"exact-match agreement of the two on these rows: {agree:.3f}")


if __name__ == "__main__":
    main()
