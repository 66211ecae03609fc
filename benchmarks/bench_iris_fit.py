"""The MC-SEFRON fit on the toolbox's iris split: its wall time, and its accuracy over orders.

Feeds docs/benchmarks.md, "Learning" (the iris fit's row) and, with ``--orders``,
docs/results.md, "The classifier against the authors' toolbox". The setting of ``tests/agents/test_sefron_iris.py``: the toolbox's iris_train_1.csv (75
rows, 24 population-coded inputs, 3 classes), file order, toolbox constants, 100 epochs.
The Octave toolbox takes 10.5 s for this fit; the target is >= 100x faster (<= 0.105 s)
on one core. Prints the median of ``--runs`` fits, its ratio to 10.5 s, the accuracies
(which must stay the published 98.67 / 97.33 %) and the one-sample prediction latency.

``--ablate`` also measures what each ingredient buys:

- the trainer's look-ahead (``sefron.OnlineTrainer`` evaluating chunks of upcoming
  samples in one batched product) against chunks of one sample (``max_chunk=1``; the
  per-(sample, neuron) cache of unchanged neurons' firing times still works there);
- float32 against float64 for the two kernels that dominate training (the batched
  forward product of an iris chunk, one MLC-SEFRON update block); float32 is *not*
  used: float64 meets the targets with the results of the per-sample loop.

``--orders K`` instead prints the accuracy over K seeded random presentation orders of
each kind (seed k: ``np.random.default_rng(k)``), since the toolbox's shipped file order is
one favourable draw: a fixed permutation of the training rows used for the initialisation
pass and every epoch (the toolbox's commented-out ``order = randperm(train_size)``), and
a fresh permutation every epoch (``MCSefron(shuffle_seed=k)``). Accuracy is measured after
the last epoch on the whole train / test file, misses counting as errors, as the toolbox
does.

Run from the repository root (so that this checkout's packages are imported):

    python -m benchmarks.bench_iris_fit             # 7 fits
    python -m benchmarks.bench_iris_fit --ablate
    python -m benchmarks.bench_iris_fit --orders 20 # about 15 s
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core, as the target states

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import timeit  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's packages, also as a script

from dpdp.agents import sefron as sf  # noqa: E402
from dpdp.agents.mc_sefron import MCSefron  # noqa: E402
from dpdp.agents.population import PopulationEncoder  # noqa: E402
from dpdp.agents.sefron import SefronParams  # noqa: E402

__all__ = ["TOOLBOX_SECONDS", "load_split", "iris_fit_times", "accuracy_after_training", "main"]

TOOLBOX_SECONDS = 10.5  # the Octave toolbox's fit of this split (docs/benchmarks.md, Learning)
DEFAULT_DIR = Path(
    os.environ.get("DPDP_IRIS_DIR", Path(__file__).resolve().parents[1] / "tests" / "data" / "mc_sefron_iris")
)


def load_split(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(spike times (n, 24) ms, classes (n,)) of one toolbox iris file, toolbox encoder."""
    table = np.loadtxt(path, delimiter=",")
    return PopulationEncoder().encode(table[:, :-1]), table[:, -1].astype(np.int64)


def iris_fit_times(
    runs: int, folder: Path = DEFAULT_DIR, epochs: int = 100, cpu: list[float] | None = None
) -> tuple[list[float], MCSefron]:
    """Wall times (s) of ``runs`` fits of the toolbox split, and the last fitted model.

    ``cpu``: if given, the process CPU times of the fits are appended to it (on a shared,
    loaded machine they show what one core of its own would take)."""
    X, y = load_split(folder / "iris_train_1.csv")
    params = SefronParams(epochs=epochs)
    MCSefron(SefronParams(epochs=1)).fit(X, y)  # warm the lookup tables and imports
    times, model = [], None
    for _ in range(runs):
        c0, t0 = time.process_time(), time.perf_counter()
        model = MCSefron(params).fit(X, y)
        times.append(time.perf_counter() - t0)
        if cpu is not None:
            cpu.append(time.process_time() - c0)
    return times, model


def accuracy_after_training(
    train, test, params: SefronParams, order: np.ndarray | None, shuffle_seed: int | None
) -> tuple[float, float]:
    """(train %, test %) after ``params.epochs`` epochs on ``train`` presented in ``order``."""
    (Xtr, ytr), (Xte, yte) = train, test
    if order is not None:
        Xtr, ytr = Xtr[order], ytr[order]
    model = MCSefron(params, shuffle_seed=shuffle_seed).fit(Xtr, ytr)
    return 100.0 * float((model.predict(Xtr) == ytr).mean()), 100.0 * float((model.predict(Xte) == yte).mean())


def _summary(name: str, accs: np.ndarray) -> str:
    tr, te = accs[:, 0], accs[:, 1]
    return (
        f"{name:<28} test mean {te.mean():6.2f} std {te.std(ddof=1):5.2f} min {te.min():6.2f} max {te.max():6.2f}"
        f" | train mean {tr.mean():6.2f} std {tr.std(ddof=1):5.2f} min {tr.min():6.2f} max {tr.max():6.2f}"
    )


def orders_study(folder: Path, n_orders: int, epochs: int = 100) -> None:
    """Print the accuracy of the file order and over ``n_orders`` seeded orders of each kind."""
    train = load_split(folder / "iris_train_1.csv")
    test = load_split(folder / "iris_test_1.csv")
    params = SefronParams(epochs=epochs)
    n = train[0].shape[0]
    print(
        f"MC-SEFRON, toolbox iris files, {epochs} epochs, toolbox constants; {n_orders} seeded orders per "
        f"kind (seeds 0..{n_orders - 1}); accuracy in %"
    )
    tr, te = accuracy_after_training(train, test, params, None, None)
    print(f"{'file order (published)':<28} test {te:6.2f} | train {tr:6.2f}")
    fixed = np.array(
        [
            accuracy_after_training(train, test, params, np.random.default_rng(k).permutation(n), None)
            for k in range(n_orders)
        ]
    )
    print(_summary("fixed random order", fixed))
    reshuffled = np.array([accuracy_after_training(train, test, params, None, k) for k in range(n_orders)])
    print(_summary("reshuffled every epoch", reshuffled))


def _chunks_of_one(runs: int, folder: Path) -> list[float]:
    """Fit times with the trainer's look-ahead switched off (max_chunk=1)."""
    original = sf.OnlineTrainer

    class OneByOne(original):
        def __init__(self, *args, **kwargs):
            kwargs["max_chunk"] = 1
            super().__init__(*args, **kwargs)

    sf.OnlineTrainer = OneByOne
    try:
        return iris_fit_times(runs, folder)[0]
    finally:
        sf.OnlineTrainer = original


def _kernel_seconds(fn, number: int = 50) -> float:
    return min(timeit.repeat(fn, number=number, repeat=5)) / number


def _float32_kernels() -> list[str]:
    """Best-of-5 timings of the two dominant training kernels in float64 and float32."""
    rng = np.random.default_rng(0)
    lines = []
    for dtype in (np.float64, np.float32):
        w = rng.normal(size=(75, 3, 24)).astype(dtype)  # an iris chunk: 75 samples, 3 neurons
        eps = rng.normal(size=(75, 24, 401)).astype(dtype)
        W = rng.normal(size=(72, 72, 301)).astype(dtype)  # an MLC update: 12 neurons x 22 inputs
        neurons, inputs = np.arange(0, 72, 6), np.sort(rng.choice(72, 22, replace=False))
        amp, g = rng.normal(size=(12, 22)).astype(dtype), rng.normal(size=(22, 301)).astype(dtype)

        def update():
            for a, k in enumerate(neurons):
                W[k, inputs] += amp[a][:, None] * g

        lines.append(
            f"  {np.dtype(dtype).name}: iris chunk forward product {1e6 * _kernel_seconds(lambda: w @ eps):7.1f} us, "
            f"MLC update block {1e6 * _kernel_seconds(update):7.1f} us"
        )
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=7, help="fits to time (median reported; >= 5)")
    ap.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="folder with the toolbox's iris csv files")
    ap.add_argument("--ablate", action="store_true", help="also time chunks of one and float32 kernels")
    ap.add_argument(
        "--orders",
        type=int,
        default=0,
        help="instead of timing, the accuracy over this many seeded orders of each kind",
    )
    args = ap.parse_args(argv)
    missing = [f for f in ("iris_train_1.csv", "iris_test_1.csv") if not (args.dir / f).is_file()]
    if missing:
        ap.exit(
            2,
            f"bench_iris_fit: {', '.join(missing)} not in {args.dir}; put the toolbox's iris files from "
            "github.com/Abeegithan/MC-SEFRON there, or pass --dir / set DPDP_IRIS_DIR\n",
        )
    if args.orders:
        orders_study(args.dir, args.orders)
        return

    cpu: list[float] = []
    times, model = iris_fit_times(args.runs, args.dir, cpu=cpu)
    med = statistics.median(times)
    Xtr, ytr = load_split(args.dir / "iris_train_1.csv")
    Xte, yte = load_split(args.dir / "iris_test_1.csv")
    acc_tr = 100.0 * float((model.predict(Xtr) == ytr).mean())
    acc_te = 100.0 * float((model.predict(Xte) == yte).mean())
    print(
        f"iris fit (toolbox split, 75 samples, 100 epochs): median {med:.4f} s over {len(times)} fits "
        f"[{', '.join(f'{t:.4f}' for t in times)}]; CPU time median {statistics.median(cpu):.4f} s"
    )
    print(
        f"  {TOOLBOX_SECONDS / med:.0f}x faster than the Octave toolbox's {TOOLBOX_SECONDS} s; "
        f"target >= 100x (<= {TOOLBOX_SECONDS / 100:.3f} s)"
    )
    print(f"  train / test accuracy {acc_tr:.2f} / {acc_te:.2f} % (published 98.67 / 97.33 %)")
    lat = []
    for i in range(500):
        xi = Xte[i % 75 : i % 75 + 1]
        t0 = time.perf_counter()
        model.predict(xi)
        lat.append(time.perf_counter() - t0)
    print(f"  predict (1 sample): median {1e3 * statistics.median(lat):.3f} ms over {len(lat)} calls; target <= 1 ms")

    if args.ablate:
        one = statistics.median(_chunks_of_one(args.runs, args.dir))
        print(
            f"ablation: no look-ahead (max_chunk=1, chunks of one sample; cache on): median {one:.4f} s "
            f"-> batched forward passes are {one / med:.2f}x faster"
        )
        print("ablation: float32 vs float64 kernels (best of 5; float32 not used):")
        for line in _float32_kernels():
            print(line)


if __name__ == "__main__":
    main()
