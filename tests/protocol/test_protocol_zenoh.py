"""ZenohBus over loopback: two sessions in one process, and a SIGKILLed / frozen subprocess.

Every test has a hard timeout (asyncio.wait_for) and ends its processes in ``finally``.
Multicast scouting is off (ZenohBus forces it), every port is a fresh free port.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from dpdp.protocol import keys
from dpdp.protocol.codec import decode, encode
from dpdp.protocol.messages import Bids
from dpdp.protocol.transport import ZenohConfig
from dpdp.protocol.zenoh_bus import ZenohBus, build_config

REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(coro, timeout: float):
    return asyncio.run(asyncio.wait_for(coro, timeout))


async def _until(sub, pred, timeout: float):
    """Next item of ``sub`` satisfying ``pred`` within ``timeout`` seconds."""

    async def loop():
        while True:
            item = await sub.get()
            if pred(item):
                return item

    return await asyncio.wait_for(loop(), timeout)


async def _until_routed(bus, key: str, sub) -> None:
    """Publish b"hello" on ``key`` until ``sub`` (another session's) hears one: the route exists."""
    for _ in range(50):
        bus.publish(key, b"hello")
        try:
            await asyncio.wait_for(sub.get(), 0.1)
            return
        except asyncio.TimeoutError:
            continue
    raise AssertionError("the other session heard nothing")


def test_config_forces_multicast_off_and_lease():
    import json

    conf = build_config(ZenohConfig(listen=("tcp/127.0.0.1:0",), lease_ms=1500))
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 1500
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("mode")) == "peer"
    strat = json.loads(conf.get_json("scouting/gossip/autoconnect_strategy"))
    assert strat["peer"]["to_peer"] == "greater-zid"
    assert json.loads(conf.get_json("transport/link/tx/queue/size/data")) == 16  # a round's burst fits
    assert json.loads(build_config(ZenohConfig()).get_json("transport/link/tx/lease")) == 1000  # 0: the default
    with pytest.raises(ValueError):
        ZenohConfig(lease_ms=10)


def test_two_sessions_exchange_and_liveliness():
    run_id = f"zt-{os.getpid()}"
    ep = f"tcp/127.0.0.1:{free_port()}"
    bid = Bids(
        sender=2,
        episode=0,
        tick=3,
        round=1,
        task_ids=(5,),
        y=(0.5,),
        z=(2,),
        s_agents=(2,),
        s_times=(1.0,),
        changed=True,
    )

    async def body():
        world = await ZenohBus.open(ZenohConfig(listen=(ep,)))
        try:
            async with ZenohBus(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(ep,))) as agent:
                peers = await world.subscribe(keys.peer_wildcard(run_id))
                alive = await world.liveliness_events(keys.alive_wildcard(run_id, "defender"))
                token = await agent.declare_liveliness(keys.alive_key(run_id, "defender", 2))
                assert await _until(alive, lambda e: True, 5.0) == (keys.alive_key(run_id, "defender", 2), True)
                # routes may need a moment after connect: resend until one arrives
                got = None
                for _ in range(50):
                    agent.publish(keys.peer_key(run_id, 2), encode(bid))
                    try:
                        got = await asyncio.wait_for(peers.get(), 0.1)
                        break
                    except asyncio.TimeoutError:
                        continue
                assert got is not None
                assert got[0] == keys.peer_key(run_id, 2)
                assert decode(got[1]) == bid
                token.undeclare()
                assert await _until(alive, lambda e: True, 2.0) == (keys.alive_key(run_id, "defender", 2), False)
                await agent.declare_liveliness(keys.alive_key(run_id, "defender", 3))
                assert await _until(alive, lambda e: True, 2.0) == (keys.alive_key(run_id, "defender", 3), True)
            # the agent's session is closed: its remaining token disappears
            assert await _until(alive, lambda e: True, 2.0) == (keys.alive_key(run_id, "defender", 3), False)
        finally:
            await world.close()

    run(body(), 20.0)


CHILD = """
import asyncio, sys
from dpdp.protocol.transport import ZenohConfig
from dpdp.protocol.zenoh_bus import ZenohBus
async def main():
    cfg = ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(sys.argv[1],), lease_ms=1000)
    async with ZenohBus(cfg) as bus:
        await bus.declare_liveliness(sys.argv[2])
        await asyncio.sleep(60)
asyncio.run(main())
"""


def _spawn_child(ep: str, key: str, log: Path) -> subprocess.Popen:
    with open(log, "wb") as err:
        return subprocess.Popen(
            [sys.executable, "-c", CHILD, ep, key],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=err,
            start_new_session=True,
        )


def _end(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=5)


@pytest.mark.parametrize("sig, lo, hi", [(signal.SIGKILL, 0.0, 1.0), (signal.SIGSTOP, 0.3, 2.0)])
def test_subprocess_death_seen_by_liveliness(tmp_path, sig, lo, hi):
    """SIGKILL: token DELETE within 1 s (measured: ms). SIGSTOP (frozen, socket open): after
    about 0.75 x lease = 0.75 s; the 10 s default lease would fail the upper bound."""
    run_id = f"zk-{os.getpid()}-{int(sig)}"
    ep = f"tcp/127.0.0.1:{free_port()}"
    key = keys.alive_key(run_id, "defender", 7)
    timings: dict[str, float] = {}

    async def body(proc: subprocess.Popen):
        async with ZenohBus(ZenohConfig(listen=(ep,), lease_ms=1000)) as world:
            alive = await world.liveliness_events(keys.alive_wildcard(run_id))
            assert await _until(alive, lambda e: e[0] == key, 10.0) == (key, True)
            t0 = time.monotonic()
            os.kill(proc.pid, sig)
            assert await _until(alive, lambda e: e[0] == key, hi) == (key, False)
            timings["detect_s"] = time.monotonic() - t0

    proc = _spawn_child(ep, key, tmp_path / "child.err")
    try:
        run(body(proc), 15.0)
    except Exception:
        print((tmp_path / "child.err").read_text(errors="replace"))
        raise
    finally:
        _end(proc)
    print(f"{sig.name}: liveliness DELETE after {timings['detect_s'] * 1000:.1f} ms")
    assert lo <= timings["detect_s"] < hi


def test_user_config_file_merged_but_multicast_forced_off(tmp_path):
    import json

    f = tmp_path / "user.json5"
    f.write_text("{queries_default_timeout: 1234, scouting: {multicast: {enabled: true}}}")
    conf = build_config(ZenohConfig(config_file=str(f), lease_ms=2000))
    assert json.loads(conf.get_json("queries_default_timeout")) == 1234
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 2000


def test_clients_through_python_router():
    from dpdp.protocol.zenoh_bus import open_router

    run_id = f"zr-{os.getpid()}"
    ep = f"tcp/127.0.0.1:{free_port()}"

    async def body():
        client = ZenohConfig(mode="client", connect=(ep,))
        async with ZenohBus(client) as a, ZenohBus(client) as b:
            sub = await b.subscribe(keys.world_key(run_id))
            alive = await b.liveliness_events(keys.alive_wildcard(run_id))
            await a.declare_liveliness(keys.alive_key(run_id, "world", 0))
            assert await _until(alive, lambda e: True, 5.0) == (keys.alive_key(run_id, "world", 0), True)
            for _ in range(50):
                a.publish(keys.world_key(run_id), b"\x01")
                try:
                    assert await asyncio.wait_for(sub.get(), 0.1) == (keys.world_key(run_id), b"\x01")
                    break
                except asyncio.TimeoutError:
                    continue
            else:
                raise AssertionError("nothing arrived through the router")

    router = open_router([ep])
    try:
        run(body(), 15.0)
    finally:
        router.close()


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_a_session_never_hears_its_own_publications(mode):
    """Both sessions subscribe to every peer key; what ``a`` publishes reaches ``b`` only
    (publishers are for remote subscribers, protocol.transport), directly or through a router."""
    from dpdp.protocol.zenoh_bus import open_router

    run_id = f"zs-{os.getpid()}-{mode}"
    ep = f"tcp/127.0.0.1:{free_port()}"

    async def body():
        if mode == "peer":
            cfg_a, cfg_b = ZenohConfig(listen=(ep,)), ZenohConfig(connect=(ep,))
        else:
            cfg_a = cfg_b = ZenohConfig(mode="client", connect=(ep,))
        async with ZenohBus(cfg_a) as a, ZenohBus(cfg_b) as b:
            mine, theirs = await a.subscribe(keys.peer_wildcard(run_id)), await b.subscribe(keys.peer_wildcard(run_id))
            await _until_routed(a, keys.peer_key(run_id, 1), theirs)
            for i in range(20):
                a.publish(keys.peer_key(run_id, 1), bytes([i]))
            assert [await asyncio.wait_for(theirs.get(), 2.0) for _ in range(20)][-1] == (
                keys.peer_key(run_id, 1),
                bytes([19]),
            )
            b.publish(keys.peer_key(run_id, 2), b"from b")
            assert await asyncio.wait_for(mine.get(), 2.0) == (keys.peer_key(run_id, 2), b"from b")
            await asyncio.sleep(0.1)
            assert mine.queue.empty() and theirs.queue.empty()  # nobody got its own back

    router = open_router([ep]) if mode == "client" else None
    try:
        run(body(), 15.0)
    finally:
        if router is not None:
            router.close()


@contextlib.asynccontextmanager
async def _routed_pair(run_id: str):
    """Two sessions, ``a`` publishing with congestion control "block" and ``b`` subscribed
    to ``peer/*``, the route up and the hellos that proved it drained: yields (a, b's
    subscription)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    async with ZenohBus(ZenohConfig(listen=(ep,), congestion="block")) as a, ZenohBus(ZenohConfig(connect=(ep,))) as b:
        sub = await b.subscribe(keys.peer_wildcard(run_id))
        await _until_routed(a, keys.peer_key(run_id, 1), sub)
        await asyncio.sleep(0.2)
        while not sub.queue.empty():
            sub.get_nowait()  # the hellos still on their way
        yield a, sub


def test_a_burst_arrives_whole_and_in_order():
    """3000 puts sent back to back, the reader's loop running while they arrive, come out
    of the subscription each once and in the order sent (a guard for any change to how
    ``ZenohBus`` hands samples to the loop; a per-burst hand-over was tried and reverted)."""
    run_id = f"zb-{os.getpid()}"
    n = 3000

    async def body():
        async with _routed_pair(run_id) as (a, sub):
            for i in range(n):
                a.publish(keys.peer_key(run_id, 1), i.to_bytes(4, "little"))
                if i % 500 == 0:
                    await asyncio.sleep(0)  # let the reader's loop run while samples arrive
            got = [int.from_bytes((await asyncio.wait_for(sub.get(), 5.0))[1], "little") for _ in range(n)]
            assert got == list(range(n))
            await asyncio.sleep(0.1)
            assert sub.queue.empty()

    run(body(), 30.0)


def test_a_direct_handler_takes_samples_on_zenohs_thread_before_the_loop():
    """``Subscription.forward_direct``: every sample is offered to the handler first, on a
    thread that is not the loop's, in the order sent; what it takes (True) never reaches
    the queue, the rest does, in order; a handler that raises loses that sample only."""
    run_id = f"zd-{os.getpid()}"
    n = 200

    async def body():
        async with _routed_pair(run_id) as (a, sub):
            offered, threads = [], set()

            def handler(item):
                i = int.from_bytes(item[1], "little")
                offered.append(i)
                threads.add(threading.get_ident())
                if i == 7:
                    raise RuntimeError("a bug in the handler")
                return i % 3 == 0  # takes the multiples of 3

            sub.forward_direct(handler)
            for i in range(n):
                a.publish(keys.peer_key(run_id, 1), i.to_bytes(4, "little"))
            rest = [i for i in range(n) if i % 3 and i != 7]
            got = [int.from_bytes((await asyncio.wait_for(sub.get(), 5.0))[1], "little") for _ in rest]
            assert got == rest
            assert offered == list(range(n))
            assert threading.get_ident() not in threads and len(threads) == 1
            await asyncio.sleep(0.1)
            assert sub.queue.empty()

    run(body(), 30.0)
