"""What receiving one message costs a node process in CPU, by the way its inbox is read.

A publisher process puts 350-byte payloads (a 5-defender ``Bids`` envelope is about that)
at a steady pace, one every ``--gap`` s (a defender hears a message every few hundred us
in a round); a receiver process (this one: a ``ZenohBus`` in peer mode, the swarm's
settings) takes them in one of three ways:

- ``get``: a task awaits ``protocol.edge.Inbox.get(timeout)`` for every item, as the world
  does (and the defender did until it served its inbox);
- ``serve``: ``Inbox.serve(handler)``, the handler called from the loop callback that
  queued the burst, as the defender does with what does not take the direct way;
- ``direct``: ``Subscription.forward_direct(handler)``, the handler called on Zenoh's
  callback thread under a lock, no hop to the loop, as a defender of a lock-step team of
  at most ``agents.node.DIRECT_MAX_TEAM`` does with its peer messages.

All do the same trivial work per item (count it). The figure is the receiver's CPU time
(user + system, every thread: Zenoh's, the subscriber callback's, the loop's) over the
publishing window, divided by the messages received; the median of ``--repeats`` runs of
each way, alternated (these machines drift). With congestion control "drop" (the swarm's) a
loaded host can lose a few puts at the publisher; the figure is per message received and
the fewest received in a way's runs is printed beside it.

    python benchmarks/bench_inbox.py [--messages 3000] [--gap 0.0004] [--repeats 5]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import resource
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from dpdp.experiments.swarm import free_port  # noqa: E402
from dpdp.protocol.edge import Inbox  # noqa: E402
from dpdp.protocol.transport import ZenohConfig  # noqa: E402
from dpdp.protocol.zenoh_bus import ZenohBus  # noqa: E402


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


async def _publisher(endpoint: str, prefix: str, messages: int, gap: float) -> None:
    async with ZenohBus(ZenohConfig(connect=(endpoint,))) as bus:
        live = await bus.liveliness_events(f"{prefix}/alive")
        await live.get()  # the receiver's subscription is routed
        await asyncio.sleep(0.3)
        payload, due = bytes(350), time.perf_counter()
        for _ in range(messages):
            bus.publish(f"{prefix}/data", payload)
            due += gap
            while time.perf_counter() < due:  # a steady pace; sleeping would be too coarse
                pass
        bus.publish(f"{prefix}/stop", b"")
        await asyncio.sleep(0.3)


async def _receive(way: str, messages: int, gap: float) -> tuple[float, int]:
    """(CPU us per message received ``way``, messages received)."""
    prefix, endpoint = f"bench-inbox-{os.getpid()}-{way}", f"tcp/127.0.0.1:{free_port()}"
    async with ZenohBus(ZenohConfig(listen=(endpoint,))) as bus:
        inbox = Inbox()
        subs = [await bus.subscribe(key) for key in (f"{prefix}/data", f"{prefix}/stop")]
        for sub in subs:
            sub.forward(lambda item: inbox.put("data", item))
        count, first = [0], [None]
        stopped = asyncio.get_running_loop().create_future()

        def take(item) -> None:
            _tag, (key, _payload) = item
            if key.endswith("/stop"):
                if not stopped.done():
                    stopped.set_result(_cpu_s())
                return
            if count[0] == 0:
                first[0] = _cpu_s()
            count[0] += 1

        loop, lock = asyncio.get_running_loop(), threading.Lock()

        def direct(item) -> bool:  # on Zenoh's callback thread
            with lock:
                key, _payload = item
                if key.endswith("/stop"):
                    end = _cpu_s()
                    loop.call_soon_threadsafe(lambda: stopped.done() or stopped.set_result(end))
                    return True
                if count[0] == 0:
                    first[0] = _cpu_s()
                count[0] += 1
            return True

        async def waiter() -> None:
            while not stopped.done():
                try:
                    take(await inbox.get(5.0))
                except TimeoutError:
                    continue

        await bus.declare_liveliness(f"{prefix}/alive")
        pub = subprocess.Popen([sys.executable, __file__, "--publish", endpoint, prefix, str(messages), str(gap)])
        task = None
        if way == "serve":
            inbox.serve(take)
        elif way == "direct":
            for sub in subs:
                sub.forward_direct(direct)
        else:
            task = asyncio.create_task(waiter())
        try:
            end = await asyncio.wait_for(stopped, 60 + messages * gap * 4)
        finally:
            if task is not None:
                task.cancel()
            pub.wait(30)
        if count[0] < 2:
            raise RuntimeError(f"{way}: received {count[0]} of {messages}: nothing to time")
        return 1e6 * (end - first[0]) / (count[0] - 1), count[0]


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--publish":
        endpoint, prefix, messages, gap = sys.argv[2], sys.argv[3], int(sys.argv[4]), float(sys.argv[5])
        asyncio.run(_publisher(endpoint, prefix, messages, gap))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=3000)
    ap.add_argument("--gap", type=float, default=0.0004, help="s between two puts")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    res: dict[str, list[float]] = {"get": [], "serve": [], "direct": []}
    fewest = dict.fromkeys(res, args.messages)
    for _ in range(args.repeats):
        for way in res:
            us, received = asyncio.run(_receive(way, args.messages, args.gap))
            res[way].append(us)
            fewest[way] = min(fewest[way], received)
    print(f"receiver CPU per message ({args.messages} messages of 350 bytes, one every {args.gap * 1e6:.0f} us, "
          f"peer mode, loopback; median of {args.repeats}):")
    for way, xs in res.items():
        print(f"  {way:5s} {statistics.median(xs):6.1f} us  (runs: {', '.join(f'{x:.1f}' for x in xs)}; "
              f"fewest received {fewest[way]} of {args.messages})")
    med = {way: statistics.median(xs) for way, xs in res.items()}
    print(f"  serve saves {med['get'] - med['serve']:.1f} us per message over get, direct "
          f"{med['serve'] - med['direct']:.1f} us over serve")


if __name__ == "__main__":
    main()
