"""Benchmark of the SEFRON heads: training, prediction, memory and the iris fit.

Feeds the MLC-SEFRON rows of docs/benchmarks.md, "Learning" (the iris fit's row is
``bench_iris_fit``'s). Prints the median over several runs of: seconds per MLC-SEFRON training epoch on 10,000
samples of 72 inputs / 36 labels (``--data``: the first 10,000 training samples of a
full-observation data set from ``dpdp generate``; else synthetic ones shaped like it: 36
defender channels, ~5 spiking at 0 ms; 36 intruder channels, ~31 spiking uniformly in
[0, 3] ms), single-observation prediction latency (median over many calls), peak traced
memory of training (tracemalloc), and the MC-SEFRON iris fit of ``bench_iris_fit``
(toolbox split, 100 epochs, median of 5 fits, ratio to the Octave toolbox's 10.5 s).

Run from the repository root (so that this checkout's packages are imported):

    python -m benchmarks.bench_sefron --data data/dataset_full.npz  # targets: <= 5 s/epoch, <= 1 ms, >= 100x
    python -m benchmarks.bench_sefron --quick                       # short run
"""

from __future__ import annotations

import os

# One core, as the target states (the matrices are small; BLAS threads only add overhead).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from dpdp.agents.mlc_sefron import MLCSefron  # noqa: E402
from dpdp.agents.sefron import SefronParams  # noqa: E402
from dpdp.protocol.geometry import central_zone  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # also when run as a script
from bench_iris_fit import TOOLBOX_SECONDS, iris_fit_times  # noqa: E402

__all__ = ["synthetic_full_observation", "main"]


def synthetic_full_observation(n: int, rng: np.random.Generator, m: int = 36, n_def: int = 5, n_intr: int = 31):
    """(X (n, 2m) spike times, Y (n, m) labels) shaped like the d-PDP full observation.

    Defender channel z spikes at 0 when a defender is in zone z (the central zone always);
    intruder channel m + z spikes uniformly in [0, 3] ms. Label z = 1 when zone z holds an
    intruder and the central defender is (one of) the nearest defenders to z on the circle.
    """
    centre = central_zone(m)
    X = np.full((n, 2 * m), np.nan)
    Y = np.zeros((n, m), dtype=np.uint8)
    zones = np.arange(m)
    for r in range(n):
        others = rng.choice(np.delete(zones, centre), size=n_def - 1, replace=False)
        defs = np.sort(np.append(others, centre))
        intr = rng.choice(m, size=n_intr, replace=False)
        X[r, defs] = 0.0
        X[r, m + intr] = rng.uniform(0.0, 3.0, size=n_intr)
        d = np.abs(zones[:, None] - defs[None, :])
        d = np.minimum(d, m - d)
        nearest = d.min(axis=1)
        mine = d[:, np.searchsorted(defs, centre)] == nearest
        Y[r, intr] = mine[intr]
    return X, Y


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2,000 samples, 2 epochs, 2 runs")
    ap.add_argument("--runs", type=int, default=None, help="repetitions (median reported)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--rule", choices=["paper", "toolbox"], default="toolbox", help="update rule (default: the one dpdp train uses)"
    )
    ap.add_argument("--margin", type=float, default=0.2, help="T_m, ms (dpdp train's default)")
    ap.add_argument("--data", help="a full-observation data set from dpdp generate instead of synthetic samples")
    ap.add_argument("--no-iris", action="store_true", help="skip the MC-SEFRON iris fit timing")
    args = ap.parse_args(argv)

    n = 2000 if args.quick else 10_000
    epochs = 2 if args.quick else 3
    runs = args.runs if args.runs is not None else (2 if args.quick else 3)
    rng = np.random.default_rng(args.seed)
    if args.data:
        from dpdp.experiments.dataset import load_dataset

        ds = load_dataset(args.data)
        X, Y = ds.X_train[:n], ds.Y_train[:n]
    else:
        X, Y = synthetic_full_observation(n, rng)
    params = SefronParams(epochs=epochs, T_m=args.margin)
    print(f"rule {args.rule}, T_m {args.margin} ms, data {'from ' + args.data if args.data else 'synthetic'}")
    print(
        f"data: {n} samples, {X.shape[1]} inputs, {Y.shape[1]} labels, "
        f"{np.isfinite(X).sum(1).mean():.1f} active inputs/sample, label density {Y.mean():.3f}"
    )

    per_epoch: list[float] = []
    cpu_per_epoch: list[float] = []
    acc_last = 0.0
    model = None
    for _ in range(runs):
        ticks: list[tuple[float, float]] = []

        def progress(epoch: int, n_epochs: int, acc: float) -> None:
            ticks.append((time.perf_counter(), time.process_time()))

        model = MLCSefron(params, update_rule=args.rule)
        t0 = (time.perf_counter(), time.process_time())
        model.fit(X, Y, progress=progress)
        stamps = [t0] + ticks
        per_epoch.extend(b[0] - a[0] for a, b in zip(stamps[:-1], stamps[1:]))
        cpu_per_epoch.extend(b[1] - a[1] for a, b in zip(stamps[:-1], stamps[1:]))
        acc_last = model.history_[-1]
    print(
        f"train: median {statistics.median(per_epoch):.3f} s/epoch over {len(per_epoch)} epochs "
        f"(CPU time {statistics.median(cpu_per_epoch):.3f} s; {n} samples; online label accuracy after "
        f"{epochs} epochs {acc_last:.4f}); target <= 5 s for 10,000"
    )

    assert model is not None
    n_calls = 300 if args.quick else 2000
    lat = []
    for i in range(n_calls):
        xi = X[i % n : i % n + 1]
        t0 = time.perf_counter()
        model.predict(xi)
        lat.append(time.perf_counter() - t0)
    print(f"predict (1 observation): median {1e3 * statistics.median(lat):.3f} ms over {n_calls} calls; target <= 1 ms")

    t0 = time.perf_counter()
    model.predict(X)
    print(f"predict (batch of {n}): {time.perf_counter() - t0:.3f} s")

    tracemalloc.start()
    MLCSefron(dataclasses.replace(params, epochs=1), update_rule=args.rule).fit(X, Y)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(f"peak traced memory of one training epoch: {peak / 2**20:.1f} MiB (tracemalloc)")

    if not args.no_iris:
        cpu: list[float] = []
        times, _ = iris_fit_times(5, cpu=cpu)
        med = statistics.median(times)
        print(
            f"MC-SEFRON iris fit (toolbox split, 100 epochs): median {med:.4f} s over {len(times)} fits "
            f"(CPU time {statistics.median(cpu):.4f} s), "
            f"{TOOLBOX_SECONDS / med:.0f}x faster than the toolbox's {TOOLBOX_SECONDS} s; target >= 100x "
            f"(<= {TOOLBOX_SECONDS / 100:.3f} s)"
        )


if __name__ == "__main__":
    main()
