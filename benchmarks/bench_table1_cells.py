"""CPU time per scenario of each cell of Table I (``dpdp table1``): which cells cost most.

The cells are ``experiments.studies.table1``'s own, taken where it hands them to
``StudySettings.means_all_captured`` (so nothing of the study runs); each cell then plays
evaluation scenarios 0..n-1 of seed ``--seed`` in this process (``experiments.evaluation._one``,
what a worker runs for each scenario) after one warm-up scenario, and the CPU ms per
scenario (``time.process_time``) is printed per cell with its share of the sum.

    python benchmarks/bench_table1_cells.py --episodes 20
"""

from __future__ import annotations

import argparse
import time

from dpdp.experiments.evaluation import _one, _resolved
from dpdp.experiments.studies import Cell, StudySettings, table1


class _Taken(Exception):
    pass


class _Capture(StudySettings):
    def means_all_captured(self, cells):
        raise _Taken(cells)


def table1_cells(seed: int) -> dict:
    """Table I's cells (key -> Cell) for seed ``seed``."""
    try:
        table1(_Capture(episodes=1, seed=seed, progress=False))
    except _Taken as taken:
        return {k: c if isinstance(c, Cell) else Cell(c) for k, c in taken.args[0].items()}
    raise RuntimeError("table1 did not reach means_all_captured")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20, help="scenarios per cell (default 20)")
    ap.add_argument("--seed", type=int, default=1, help="scenario seed (default 1)")
    args = ap.parse_args()
    s = StudySettings(episodes=1, seed=args.seed, progress=False)
    ms = {}
    for key, cell in table1_cells(args.seed).items():
        spec, world = _resolved(cell.spec), s.team(cell.n_defenders)
        seed = args.seed if cell.seed is None else cell.seed
        _one(spec, world, seed, args.episodes)  # warm-up: model load, first-call caches
        t = time.process_time()
        for k in range(args.episodes):
            _one(spec, world, seed, k)
        ms[key] = 1e3 * (time.process_time() - t) / args.episodes
    total = sum(ms.values())
    print(f"Table I cells, CPU ms per scenario (seed {args.seed}, {args.episodes} scenarios each)")
    for key, v in sorted(ms.items(), key=lambda kv: -kv[1]):
        name = key if isinstance(key, str) else " ".join(key)
        print(f"  {name:<24} {v:8.1f}  {100 * v / total:5.1f} %")
    print(f"  {'all cells':<24} {total:8.1f}")


if __name__ == "__main__":
    main()
