"""Benchmark of the d-PDP core: expert and exact optimum per scenario, data set generation.

Prints medians of several runs (these machines are noisy). Target: the paper's
50,000-sample data set (10,000 scenarios at t = 0, both observation modes) in at most
10 s on 2 cores. Also times the default data set of ``dpdp generate`` (3,000 expert
rollouts re-deciding every second, ~120,000 samples per mode), once. Feeds the rows of
docs/benchmarks.md, "World and data set".

    python benchmarks/bench_world.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from dpdp.experiments.dataset import DatasetConfig, generate_dataset
from dpdp.worldsim.expert import expert_plans
from dpdp.worldsim.optimal import optimal_plans
from dpdp.worldsim.params import WorldParams
from dpdp.worldsim.scenario import episode_scenario


def per_scenario_ms(policy, scenarios) -> float:
    times = []
    for sc in scenarios:
        t = time.perf_counter()
        policy(sc)
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    n_sc = 200 if args.quick else 1000
    n_gen = 1000 if args.quick else 10_000
    scenarios = [episode_scenario(WorldParams(), 99, k) for k in range(n_sc)]
    exp = [per_scenario_ms(expert_plans, scenarios) for _ in range(args.repeats)]
    opt = [per_scenario_ms(optimal_plans, scenarios) for _ in range(args.repeats)]
    print(f"expert per scenario:  median {statistics.median(exp):.3f} ms  (runs {', '.join(f'{x:.3f}' for x in exp)})")
    print(f"optimum per scenario: median {statistics.median(opt):.3f} ms  (runs {', '.join(f'{x:.3f}' for x in opt)})")
    workers = min(2, os.cpu_count() or 1)
    gen = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        generate_dataset(
            DatasetConfig(n_scenarios=n_gen, n_train=min(10_000, n_gen * 5), replan_s=0.0, replan_on_sight=False),
            ("partial", "full"),
            workers=workers,
        )
        gen.append(time.perf_counter() - t)
    print(
        f"paper's data set (t = 0), {n_gen} scenarios x 5 defenders, both modes, {workers} workers: "
        f"median {statistics.median(gen):.2f} s  (runs {', '.join(f'{x:.2f}' for x in gen)}; target <= 10 s "
        f"for 10,000)"
    )
    config = DatasetConfig(n_scenarios=300, n_train=10_000) if args.quick else DatasetConfig()
    t = time.perf_counter()
    ds = generate_dataset(config, ("partial", "full"), workers=workers)["partial"]
    print(
        f"default data set (rollouts every {config.replan_s} s), {config.n_scenarios} scenarios, both modes, "
        f"{workers} workers: {time.perf_counter() - t:.2f} s for {ds.X_train.shape[0] + ds.X_test.shape[0]} "
        "samples per mode (one run)"
    )


if __name__ == "__main__":
    main()
