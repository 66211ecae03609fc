"""Does a router drop a round's burst towards one client? (why ``protocol.zenoh_bus`` sets
``transport/link/tx/queue/size/data``)

A router, one subscriber client that takes 50 us per message (our Python handling of a
message is 40-100 us), and 99 publisher clients that each put one 3.6 KB payload at
once (the bids of a team of 100: y, z and s for 100 tasks and agents plus 100 MAC tags),
20 bursts half a second apart. Prints delivered / sent for each queue size. Run it on a
loaded machine to see the drops (``--load K`` adds K busy-looping processes):

    python benchmarks/bench_burst.py --load 8

Measured on this 2-core machine: idle, 1980 / 1980 with Zenoh's default 2 batches and with
16 (one run); with 8 busy loops, 1454 and 1859 / 1980 with 2 (27 % and 6 % dropped, two
runs), 1980 / 1980 with 16 in both.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time

import zenoh

N_PUBLISHERS, SIZE, BURSTS = 99, 3600, 20


def _config(mode: str, queue: int, listen=(), connect=()) -> zenoh.Config:
    c = zenoh.Config()
    for key, value in {"mode": mode, "scouting/multicast/enabled": False, "transport/shared_memory/enabled": False,
                       "transport/link/tx/queue/size/data": queue}.items():
        c.insert_json5(key, json.dumps(value))
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return c


def delivered(queue: int, endpoint: str) -> int:
    """Samples the slow subscriber got of N_PUBLISHERS x BURSTS puts through one router."""
    router = zenoh.open(_config("router", queue, listen=[endpoint]))
    sub = zenoh.open(_config("client", queue, connect=[endpoint]))
    pubs = [zenoh.open(_config("client", queue, connect=[endpoint])) for _ in range(N_PUBLISHERS)]
    got, lock = [0], threading.Lock()

    def on_sample(_sample) -> None:
        time.sleep(50e-6)
        with lock:
            got[0] += 1

    try:
        sub.declare_subscriber("burst/*", on_sample)
        publishers = [s.declare_publisher(f"burst/{i}") for i, s in enumerate(pubs)]
        time.sleep(2.0)  # routes in place
        payload = b"x" * SIZE
        for _ in range(BURSTS):
            for p in publishers:
                p.put(payload)
            time.sleep(0.5)
        time.sleep(2.0)
        return got[0]
    finally:
        for s in (*pubs, sub, router):
            s.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--load", type=int, default=0, help="busy-looping processes beside it (default 0)")
    ap.add_argument("--queues", default="2,16", help="data queue sizes to try (batches; default 2,16)")
    args = ap.parse_args()
    from dpdp.experiments.swarm import free_port

    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    try:
        for q in (int(x) for x in args.queues.split(",")):
            n = delivered(q, f"tcp/127.0.0.1:{free_port()}")
            print(f"data queue {q} batches, {args.load} busy processes beside: delivered {n} / "
                  f"{N_PUBLISHERS * BURSTS}", flush=True)
    finally:
        for h in hogs:
            h.kill()
            h.wait()


if __name__ == "__main__":
    main()
