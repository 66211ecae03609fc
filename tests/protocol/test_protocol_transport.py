"""Key-expression matching and the in-memory bus."""

from __future__ import annotations

import asyncio
import itertools
import random

import pytest

from dpdp.protocol import keys
from dpdp.protocol.codec import decode, encode
from dpdp.protocol.messages import AuctionEnd
from dpdp.protocol.transport import InMemoryHub, key_expr_intersects, validate_key_expr
from dpdp.protocol.zenoh_bus import zenoh_intersects


def run(coro, timeout: float = 5.0):
    return asyncio.run(asyncio.wait_for(coro, timeout))


@pytest.mark.parametrize(
    "a, b, expected",
    [
        ("a/b", "a/b", True),
        ("a/b", "a/c", False),
        ("a/*", "a/b", True),
        ("a/*", "a", False),
        ("a/*", "a/b/c", False),
        ("a/**", "a", True),
        ("a/**", "a/b/c", True),
        ("**", "x/y", True),
        ("a/**/c", "a/c", True),
        ("a/**/c", "a/b/d/c", True),
        ("a/**/c", "a/b/d", False),
        ("*/b", "a/*", True),
        ("a/*/c", "a/**/d", False),
        ("**/z", "a/**", True),
    ],
)
def test_matcher_table(a, b, expected):
    assert key_expr_intersects(a, b) is expected
    assert key_expr_intersects(b, a) is expected
    assert zenoh_intersects(a, b) is expected


def test_matcher_agrees_with_zenoh_on_random_expressions():
    rng = random.Random(5)
    chunks = ["a", "b", "*", "**"]

    def expr() -> str:
        parts = [rng.choice(chunks) for _ in range(rng.randint(1, 4))]
        # zenoh wants canonical form: no '**/**', and '**/*' written '*/**'
        out: list[str] = []
        for p in parts:
            if p == "**" and out and out[-1] == "**":
                continue
            if p == "*" and out and out[-1] == "**":
                out[-1] = "*"
                out.append("**")
                continue
            out.append(p)
        return "/".join(out)

    exprs = sorted({expr() for _ in range(400)})
    assert len(exprs) > 60
    n_true = 0
    for a, b in itertools.product(exprs, repeat=2):
        got = key_expr_intersects(a, b)
        assert got == zenoh_intersects(a, b), (a, b)
        n_true += got
    assert 0 < n_true < len(exprs) ** 2


@pytest.mark.parametrize("bad", ["", "/a", "a/", "a//b", "a*", "a/$*", "a/#", "a?b", "a b"])
def test_invalid_key_exprs(bad):
    with pytest.raises(ValueError):
        validate_key_expr(bad)


def test_pubsub_wildcards_and_order():
    async def body():
        hub = InMemoryHub()
        world, d1, d2 = hub.endpoint(), hub.endpoint(), hub.endpoint()
        r = "t1"
        peers1 = await d1.subscribe(keys.peer_wildcard(r))
        obs1 = await d1.subscribe(keys.obs_key(r, 1))
        everything = await world.subscribe(keys.run_wildcard(r))
        other_run = await world.subscribe(keys.run_wildcard("t2"))
        d2.publish(keys.peer_key(r, 2), b"p2-a")
        d1.publish(keys.peer_key(r, 1), b"p1")  # a bus never hears itself: d1 does not get it back
        d2.publish(keys.peer_key(r, 2), b"p2-b")
        world.publish(keys.obs_key(r, 2), b"o2")
        world.publish(keys.obs_key(r, 1), encode(AuctionEnd(episode=0, tick=1, round=2)))
        got = [peers1.get_nowait() for _ in range(2)]
        assert got == [(keys.peer_key(r, 2), b"p2-a"), (keys.peer_key(r, 2), b"p2-b")]
        assert peers1.queue.empty()
        key, payload = await obs1.get()
        assert key == keys.obs_key(r, 1) and decode(payload) == AuctionEnd(episode=0, tick=1, round=2)
        assert obs1.queue.empty()
        assert everything.queue.qsize() == 3  # d2's and d1's peer bids; not the world's own obs
        assert other_run.queue.empty()
        # async iteration
        seen = []
        async for k, _ in everything:
            seen.append(keys.parse_key(k).channel)
            if len(seen) == 3:
                break
        assert seen == ["peer", "peer", "peer"]
        # closing a subscription stops delivery; closing a bus refuses use
        peers1.close()
        d2.publish(keys.peer_key(r, 2), b"late")
        assert peers1.queue.empty()
        await d1.close()
        with pytest.raises(RuntimeError):
            d1.publish(keys.peer_key(r, 1), b"x")
        with pytest.raises(ValueError):
            d2.publish(keys.peer_wildcard(r), b"x")
        with pytest.raises(TypeError):
            d2.publish(keys.peer_key(r, 2), "str")  # type: ignore[arg-type]
        await world.close()
        await d2.close()

    run(body())


def test_liveliness_history_and_events():
    async def body():
        hub = InMemoryHub()
        async with hub.endpoint() as world:
            a, b = hub.endpoint(), hub.endpoint()
            await a.declare_liveliness(keys.alive_key("r", "defender", 0))
            events = await world.liveliness_events(keys.alive_wildcard("r", "defender"))
            assert events.get_nowait() == (keys.alive_key("r", "defender", 0), True)  # history
            tok_b = await b.declare_liveliness(keys.alive_key("r", "defender", 1))
            await b.declare_liveliness(keys.alive_key("other", "defender", 1))
            assert events.get_nowait() == (keys.alive_key("r", "defender", 1), True)
            tok_b.undeclare()
            tok_b.undeclare()  # idempotent
            assert events.get_nowait() == (keys.alive_key("r", "defender", 1), False)
            await a.close()  # a crash or a close withdraws the token
            assert events.get_nowait() == (keys.alive_key("r", "defender", 0), False)
            assert events.queue.empty()
            assert hub.alive_keys() == [keys.alive_key("other", "defender", 1)]
            await b.close()
            assert hub.alive_keys() == []

    run(body())


def test_a_cut_drops_publications_and_tokens_one_way_until_healed():
    async def main():
        hub = InMemoryHub()
        a, b, c = hub.endpoint(), hub.endpoint(), hub.endpoint()
        sub_b, sub_c = await b.subscribe("t/**"), await c.subscribe("t/**")
        live_a, live_b = await a.liveliness_events("alive/**"), await b.liveliness_events("alive/**")
        await a.declare_liveliness("alive/a")
        await b.declare_liveliness("alive/b")
        hub.cut(a, b)  # b stops hearing a; a still hears b, c hears both
        a.publish("t/1", b"x")
        b.publish("t/2", b"y")
        assert sub_b.queue.empty() and sub_c.get_nowait() == ("t/1", b"x") and sub_c.get_nowait() == ("t/2", b"y")
        seen_a = [live_a.get_nowait() for _ in range(live_a.queue.qsize())]
        seen_b = [live_b.get_nowait() for _ in range(live_b.queue.qsize())]
        assert seen_a == [("alive/a", True), ("alive/b", True)]  # its own token, then b's: nothing went
        assert seen_b == [("alive/a", True), ("alive/b", True), ("alive/a", False)]  # a's token went for b
        hub.cut(a, b)  # twice: no change
        hub.heal(a, b)
        assert live_b.get_nowait() == ("alive/a", True) and live_b.queue.empty() and live_a.queue.empty()
        a.publish("t/3", b"z")
        assert sub_b.get_nowait() == ("t/3", b"z")
        late = await b.liveliness_events("alive/*")
        hub.cut(c, b)  # c holds no token: nothing to report
        assert late.get_nowait() == ("alive/a", True) and late.get_nowait() == ("alive/b", True) and late.queue.empty()
        await a.close()  # a's token goes for everyone that saw it
        assert live_b.get_nowait() == ("alive/a", False) and late.get_nowait() == ("alive/a", False)
        await b.close()
        await c.close()

    run(main())
