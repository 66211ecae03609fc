"""Benchmark: what receiving one peer message costs on cold caches against warm ones.

A defender of the swarm sleeps between messages while five other processes use the two
cores, so it meets each message with its caches refilled by others. This measures that
effect on the receive path alone, in one process, under control: for each of ``--trials``
sealed ``bids`` frames of a 5-defender team (12 tasks, fresh bids each, as a converged
round sends them), it first overwrites a buffer of ``--evict-mb`` MB (the data caches and,
on an inclusive last-level cache, the interpreter's code with them), then times
``Opener.unseal`` + ``codec.decode`` of that frame (cold), then of the next frame at once
(warm). Prints the medians in microseconds of CPU time of this thread
(``time.thread_time_ns``), cold and warm, and their ratio, for the unseal, the decode and
both; ``--evict-mb 0`` shows the warm figure twice (no eviction).

    python benchmarks/bench_cold.py [--trials 400] [--evict-mb 64]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dpdp.protocol import keys  # noqa: E402
from dpdp.protocol.auth import Keyring, Member, Opener, Roster, Sealer, new_private_key, public_bytes  # noqa: E402
from dpdp.protocol.codec import decode, encode  # noqa: E402
from dpdp.protocol.messages import Bids  # noqa: E402

RUN, TEAM, TASKS = "bench-cold", 5, 12


def frames(n: int, seed: int = 1) -> tuple[Opener, str, list[bytes]]:
    """An opener for defender 0 and ``n`` frames sealed by defender 1 on its peer key: bids
    over the same tasks and agents, fresh values each (the ids' bins repeat, as in a run)."""
    members = [Member("world", 0)] + [Member("defender", i) for i in range(TEAM)]
    private = {m: new_private_key() for m in members}
    roster = Roster(RUN, public_bytes(private[members[0]]), tuple(public_bytes(private[m]) for m in members[1:]))
    sealer = Sealer(Keyring.derive(members[2], private[members[2]], roster), start_seq=1)
    opener = Opener(Keyring.derive(members[1], private[members[1]], roster))
    key = keys.peer_key(RUN, 1)
    rng = np.random.default_rng(seed)
    task_ids = tuple(range(100, 100 + TASKS))
    out = []
    for k in range(n):
        y = tuple(float(v) for v in rng.uniform(4.0, 6.0, TASKS))
        z = tuple(int(v) for v in rng.integers(-1, TEAM, TASKS))
        bids = Bids(sender=1, episode=0, tick=k, round=k % 5, task_ids=task_ids, y=y, z=z,
                    s_agents=tuple(range(TEAM)), s_times=tuple(float(k % 5) for _ in range(TEAM)), changed=bool(k % 2))
        out.append(sealer.seal(key, encode(bids)))
    return opener, key, out


def receive(opener: Opener, key: str, frame: bytes) -> tuple[int, int]:
    """CPU ns of this thread for the unseal and the decode of one frame."""
    t0 = time.thread_time_ns()
    payload = opener.unseal(key, frame)
    t1 = time.thread_time_ns()
    decode(payload)
    return t1 - t0, time.thread_time_ns() - t1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=400, help="cold / warm pairs (default 400)")
    ap.add_argument("--evict-mb", type=int, default=64, help="MB overwritten before each cold receive (default 64)")
    args = ap.parse_args()
    opener, key, fs = frames(2 * args.trials + 50)
    for f in fs[:50]:  # first calls build the tables and memos a running defender already has
        receive(opener, key, f)
    buf = np.zeros(max(args.evict_mb, 0) * (1 << 20) // 8)
    cold, warm = [], []
    for k in range(args.trials):
        if buf.size:
            buf += 1.0
        cold.append(receive(opener, key, fs[50 + 2 * k]))
        warm.append(receive(opener, key, fs[51 + 2 * k]))

    def med(xs: list[tuple[int, int]], part: int | None) -> float:
        return statistics.median((x[0] + x[1]) if part is None else x[part] for x in xs) / 1000

    print(f"receive path of a 5-defender bids ({len(fs[0])} bytes sealed), {args.trials} pairs, "
          f"{args.evict_mb} MB overwritten before each cold one; CPU us of this thread, medians:")
    for name, part in (("unseal", 0), ("decode", 1), ("both", None)):
        c, w = med(cold, part), med(warm, part)
        print(f"  {name:7s} cold {c:7.1f} us, warm {w:6.1f} us: {c / w:.1f}x")


if __name__ == "__main__":
    main()
