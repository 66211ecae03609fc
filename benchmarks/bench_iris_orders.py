"""MC-SEFRON iris accuracy over seeded random presentation orders (docs/design.md §8.6).

The toolbox's shipped file order is one favourable draw (98.67 / 97.33 % train / test,
pinned in tests/agents/test_sefron_iris.py); this prints what other orders give, so a
reported figure does not rest on one order. Two kinds of order, ``--orders`` seeds each
(seed k: ``np.random.default_rng(k)``):

- fixed: one permutation of the training rows, used for the initialisation pass and every
  epoch (the toolbox's commented-out ``order = randperm(train_size)``);
- reshuffled: a fresh permutation every epoch (``MCSefron(shuffle_seed=k)``).

Accuracy is measured after the last epoch on the whole train / test file (misses count as
errors), as the toolbox does. Data: the toolbox's iris_train_1.csv / iris_test_1.csv in
``--dir`` (default ``$DPDP_IRIS_DIR`` or tests/data/mc_sefron_iris, kept in this repository).

    .venv/bin/python benchmarks/bench_iris_orders.py              # 20 orders, 100 epochs (~15 s)
    .venv/bin/python benchmarks/bench_iris_orders.py --orders 100
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path

import numpy as np

from dpdp.agents.mc_sefron import MCSefron
from dpdp.agents.population import PopulationEncoder
from dpdp.agents.sefron import SefronParams

__all__ = ["load_split", "accuracy_after_training", "main"]

DEFAULT_DIR = Path(os.environ.get("DPDP_IRIS_DIR", Path(__file__).resolve().parents[1] / "tests" / "data" / "mc_sefron_iris"))


def load_split(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(spike times (n, 24) ms, classes (n,)) of one toolbox iris file, toolbox encoder."""
    table = np.loadtxt(path, delimiter=",")
    return PopulationEncoder().encode(table[:, :-1]), table[:, -1].astype(np.int64)


def accuracy_after_training(train, test, params: SefronParams, order: np.ndarray | None,
                            shuffle_seed: int | None) -> tuple[float, float]:
    """(train %, test %) after ``params.epochs`` epochs on ``train`` presented in ``order``."""
    (Xtr, ytr), (Xte, yte) = train, test
    if order is not None:
        Xtr, ytr = Xtr[order], ytr[order]
    model = MCSefron(params, shuffle_seed=shuffle_seed).fit(Xtr, ytr)
    return 100.0 * float((model.predict(Xtr) == ytr).mean()), 100.0 * float((model.predict(Xte) == yte).mean())


def _summary(name: str, accs: np.ndarray) -> str:
    tr, te = accs[:, 0], accs[:, 1]
    return (f"{name:<28} test mean {te.mean():6.2f} std {te.std(ddof=1):5.2f} min {te.min():6.2f} max {te.max():6.2f}"
            f" | train mean {tr.mean():6.2f} std {tr.std(ddof=1):5.2f} min {tr.min():6.2f} max {tr.max():6.2f}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", type=Path, default=DEFAULT_DIR, help="folder with the toolbox's iris csv files")
    ap.add_argument("--orders", type=int, default=20, help="seeded orders per kind (seeds 0 .. orders-1)")
    ap.add_argument("--epochs", type=int, default=100)
    args = ap.parse_args(argv)
    missing = [f for f in ("iris_train_1.csv", "iris_test_1.csv") if not (args.dir / f).is_file()]
    if missing:
        ap.exit(2, f"bench_iris_orders: {', '.join(missing)} not in {args.dir}; put the toolbox's iris files from "
                   "github.com/Abeegithan/MC-SEFRON there, or pass --dir / set DPDP_IRIS_DIR\n")

    train = load_split(args.dir / "iris_train_1.csv")
    test = load_split(args.dir / "iris_test_1.csv")
    params = dataclasses.replace(SefronParams(), epochs=args.epochs)
    n = train[0].shape[0]
    print(f"MC-SEFRON, toolbox iris files in {args.dir}, {args.epochs} epochs, toolbox constants; "
          f"{args.orders} seeded orders per kind (seeds 0..{args.orders - 1}); accuracy in %")
    tr, te = accuracy_after_training(train, test, params, None, None)
    print(f"{'file order (published)':<28} test {te:6.2f} | train {tr:6.2f}")
    fixed = np.array([accuracy_after_training(train, test, params, np.random.default_rng(k).permutation(n), None)
                      for k in range(args.orders)])
    print(_summary("fixed random order", fixed))
    reshuffled = np.array([accuracy_after_training(train, test, params, None, k) for k in range(args.orders)])
    print(_summary("reshuffled every epoch", reshuffled))


if __name__ == "__main__":
    main()
