"""What one publish costs the publishing process: ``ZenohBus.publish`` timed in the caller.

A publisher (this process, peer mode, the swarm's settings) and K subscriber processes
(peer mode, each connected to it, each counting what it receives) on loopback. The
publisher puts a 350-byte payload (a 5-defender ``Bids`` envelope is about that) N times,
either back to back or with a pause between puts (as a defender does: one or two puts
per CBBA round, milliseconds apart), and prints the median and p90 time the call took,
and how many of the puts every subscriber received.

A spaced put costs its caller much more than one of a burst. Our reading (not traced): a
put with the link idle wakes Zenoh's transmit thread, which then writes to every
subscriber's socket, and on two cores it often runs at once, inside the caller's time.

    python benchmarks/bench_put.py [--subscribers 4] [--puts 400] [--gaps 0,0.002]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from dpdp.experiments.swarm import free_port  # noqa: E402
from dpdp.protocol.edge import Inbox, Listen, run_node  # noqa: E402
from dpdp.protocol.transport import ZenohConfig  # noqa: E402
from dpdp.protocol.zenoh_bus import ZenohBus  # noqa: E402


async def _subscriber(endpoint: str, prefix: str, me: int) -> None:
    """Count puts on ``<prefix>/data`` until ``<prefix>/stop``; report the count."""
    async with ZenohBus(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(endpoint,))) as bus:
        async def body(inbox: Inbox) -> None:
            n = 0
            while True:
                _tag, (key, _payload) = await inbox.get()
                if key.endswith("/stop"):
                    bus.publish(f"{prefix}/count/{me}", n.to_bytes(8, "little"))
                    await asyncio.sleep(0.2)
                    return
                n += 1

        await run_node(bus, [Listen("data", f"{prefix}/data"), Listen("data", f"{prefix}/stop")],
                       f"{prefix}/alive/{me}", body)


async def _measure(k: int, puts: int, gaps: list[float]) -> None:
    prefix = f"bench-put-{os.getpid()}"
    ep = f"tcp/127.0.0.1:{free_port()}"
    payload = bytes(350)
    async with ZenohBus(ZenohConfig(listen=(ep,))) as bus:
        live = await bus.liveliness_events(f"{prefix}/alive/*")
        counts = await bus.subscribe(f"{prefix}/count/*")
        kids = [subprocess.Popen([sys.executable, __file__, "--subscriber", ep, prefix, str(i)], cwd=str(REPO),
                                 stdin=subprocess.DEVNULL, process_group=0) for i in range(k)]
        try:
            seen: set[str] = set()
            while len(seen) < k:
                seen.add((await asyncio.wait_for(live.get(), 60))[0])
            await asyncio.sleep(1.0)  # let gossip finish the mesh
            key = f"{prefix}/data"
            bus.publish(key, payload)  # declares the publisher
            sent = 1
            for gap in gaps:
                took = []
                for _ in range(puts):
                    t = time.perf_counter()
                    bus.publish(key, payload)
                    took.append(time.perf_counter() - t)
                    if gap:
                        await asyncio.sleep(gap)
                sent += puts
                took.sort()
                print(f"  pause {gap * 1000:g} ms between puts: publish median {statistics.median(took) * 1e6:.1f} us, "
                      f"p90 {took[int(0.9 * len(took))] * 1e6:.1f} us ({puts} puts)")
                await asyncio.sleep(0.5)
            bus.publish(f"{prefix}/stop", b"")
            got = []
            for _ in range(k):
                got.append(int.from_bytes((await asyncio.wait_for(counts.get(), 30))[1], "little"))
            print(f"  received by each of the {k} subscribers: {sorted(got)} of {sent}")
        finally:
            for c in kids:
                try:
                    c.wait(10)
                except subprocess.TimeoutExpired:
                    c.kill()
                    c.wait(5)


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--subscriber":
        asyncio.run(_subscriber(sys.argv[2], sys.argv[3], int(sys.argv[4])))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subscribers", type=int, default=4, help="subscriber processes (default 4: a defender's neighbours)")
    ap.add_argument("--puts", type=int, default=400, help="puts per pause setting (default 400)")
    ap.add_argument("--gaps", default="0,0.002", help="pauses between puts, s, comma-separated (default 0,0.002)")
    args = ap.parse_args()
    gaps = [float(g) for g in args.gaps.split(",")]
    print(f"{os.cpu_count()} cores; 1 publisher, {args.subscribers} subscriber processes, peer mode, loopback, 350-byte puts")
    asyncio.run(_measure(args.subscribers, args.puts, gaps))


if __name__ == "__main__":
    main()
