"""Benchmark: what the codec costs per message, warm (a tight loop in one process).

For the messages of a 5-defender decision (a ``bids`` over 12 tasks, its bids new each time, a ``round_done``, a
``shared_observation`` and an ``observation`` of 5 intruders each), the microseconds per
call of: building the message (its constructor validates every field through msgspec),
``codec.encode`` and ``codec.decode`` of its bytes. Medians of ``--runs`` runs of
``--calls`` calls each. Warm figures: a swarm process meets each message on colder caches,
and the in-process runner does all three for every message it routes. Feeds the codec
rows of docs/benchmarks.md, "Messages".

    python benchmarks/bench_codec.py [--calls 3000] [--runs 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dpdp.protocol.codec import decode, encode  # noqa: E402
from dpdp.protocol.messages import Bids, Observation, RoundDone, SharedObservation  # noqa: E402

TASKS, TEAM = 12, 5
INTRUDERS = tuple((100 + j, 3 * j, 1.5 + 0.25 * j) for j in range(5))


def builders() -> dict[str, object]:
    """kind -> a function of k building the k-th message of that kind (fresh values each)."""
    return {
        "bids": lambda k: Bids(
            sender=1,
            episode=0,
            tick=k,
            round=k % 5,
            task_ids=tuple(range(100, 100 + TASKS)),
            y=tuple(4.0 + 1e-6 * k + 0.01 * j for j in range(TASKS)),
            z=tuple((k + j) % (TEAM + 1) - 1 for j in range(TASKS)),
            s_agents=tuple(range(TEAM)),
            s_times=tuple(float(k % 5) for _ in range(TEAM)),
            changed=bool(k % 2),
        ),
        "round_done": lambda k: RoundDone(
            sender=1, episode=0, tick=k, round=k % 5, changed=False, path=(100, 104, 107)
        ),
        "shared_observation": lambda k: SharedObservation(sender=1, episode=0, tick=k, angle=0.5, intruders=INTRUDERS),
        "observation": lambda k: Observation(
            episode=0,
            tick=k,
            time_s=0.1 * k,
            defender_id=1,
            own_angle=0.6,
            own_segment=3,
            defenders=((0, 0), (2, 12), (3, 20), (4, 28)),
            intruders=INTRUDERS,
            auction_ids=tuple(range(100, 100 + TASKS)),
            alive=tuple(range(TEAM)),
        ),
    }


def per_call_us(fn, args: list, runs: int) -> float:
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        for a in args:
            fn(a)
        times.append((time.perf_counter() - t) / len(args) * 1e6)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=3000, help="calls per run (default 3000)")
    ap.add_argument("--runs", type=int, default=7, help="runs; the median is printed (default 7)")
    args = ap.parse_args()
    print(f"warm, us per call, medians of {args.runs} runs of {args.calls} calls:")
    for kind, build in builders().items():
        ks = list(range(args.calls))
        msgs = [build(k) for k in ks]
        data = [encode(m) for m in msgs]
        assert [decode(d) for d in data] == msgs
        b, e, d = (
            per_call_us(build, ks, args.runs),
            per_call_us(encode, msgs, args.runs),
            per_call_us(decode, data, args.runs),
        )
        print(f"  {kind:20s} ({len(data[0])} bytes): build {b:6.2f}, encode {e:6.2f}, decode {d:6.2f}")


if __name__ == "__main__":
    main()
