"""CPU time per decision of the local expert and of MLC-SEFRON inference (issue 30, item 5).

One decision of one defender: its encoded observation (``agents.encoding``) in, its zone
labels out. The observations are those of every defender at t = 0 of evaluation
scenarios 0..n-1 of seed 1 (the world's own encoding road), in each observation mode.
It prints, per mode, the median over ``--repeats`` passes of the CPU seconds
(``time.process_time``) per observation of: the local expert's ``predict``
(``agents.local_expert``), the shipped MLC-SEFRON's ``predict`` (0/1 labels) and its
``predict_proba`` (calibrated probabilities), one observation per call as a defender
makes them.

Run from the repository root:

    python -m benchmarks.bench_local_expert --scenarios 200 --repeats 5
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from dpdp.agents.encoding import EncodingParams, encode_observation  # noqa: E402
from dpdp.agents.local_expert import LocalExpert  # noqa: E402
from dpdp.experiments.artifacts import encoding_of, load_model_for  # noqa: E402
from dpdp.protocol.geometry import OBSERVATION_ZONES  # noqa: E402
from dpdp.worldsim.params import WorldParams  # noqa: E402
from dpdp.worldsim.scenario import episode_scenario  # noqa: E402

__all__ = ["observations", "per_call_s", "main"]


def observations(m: int, n_scenarios: int, params: EncodingParams, seed: int = 1) -> np.ndarray:
    """(d, 2m) encoded views of every defender at t = 0 of scenarios 0..n-1 of ``seed``."""
    world = WorldParams()
    rows = []
    for k in range(n_scenarios):
        sc = episode_scenario(world, seed, k)
        for i in range(sc.n_defenders):
            others = [int(s) for j, s in enumerate(sc.defenders) if j != i]
            rows.append(encode_observation(sc.n_segments, m, int(sc.defenders[i]), others, sc.intruder_segments,
                                           sc.arrival_times, params))
    return np.stack(rows)


def per_call_s(fn, X: np.ndarray, repeats: int) -> float:
    """Median over ``repeats`` passes of the CPU seconds per call of ``fn`` on one row of X."""
    times = []
    for _ in range(repeats):
        t = time.process_time()
        for r in range(X.shape[0]):
            fn(X[r:r + 1])
        times.append((time.process_time() - t) / X.shape[0])
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", type=int, default=200)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    world = WorldParams()
    out = {}
    for mode, m in OBSERVATION_ZONES.items():
        net = load_model_for(mode, calibrated=True)
        net.warm()
        X = observations(m, args.scenarios, encoding_of(net))
        local = LocalExpert(world.n_segments, m, world.defender_speed, encoding_of(net))
        out[mode] = {"observations": int(X.shape[0]),
                     "local_expert_ms": 1e3 * per_call_s(local.predict, X, args.repeats),
                     "mlc_sefron_predict_ms": 1e3 * per_call_s(net.predict, X, args.repeats),
                     "mlc_sefron_predict_proba_ms": 1e3 * per_call_s(net.predict_proba, X, args.repeats)}
        print(mode, json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in out[mode].items()}),
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
