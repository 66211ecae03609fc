"""``protocol.edge.Inbox``: urgent items first, queued items without waiting, deadlines kept."""

from __future__ import annotations

import asyncio
import time

import pytest

from dpdp.protocol.edge import Inbox


def test_urgent_items_overtake_and_queued_items_come_at_once():
    async def main():
        inbox = Inbox()
        inbox.put("data", 1)
        inbox.put("data", 2)
        inbox.put_urgent("world", 3)
        t = time.monotonic()
        got = [await inbox.get(5.0) for _ in range(3)]
        return got, time.monotonic() - t

    got, waited = asyncio.run(main())
    assert got == [("world", 3), ("data", 1), ("data", 2)]
    assert waited < 0.5


def test_a_passed_deadline_times_out_even_with_items_queued():
    async def main():
        inbox = Inbox()
        inbox.put("data", 1)
        for timeout in (0.0, -1.0):
            with pytest.raises(TimeoutError):
                await inbox.get(timeout)
        return await inbox.get(None)  # the item is still there

    assert asyncio.run(main()) == ("data", 1)


def test_an_empty_inbox_times_out_after_about_the_timeout_and_a_later_item_ends_the_wait():
    async def main():
        inbox = Inbox()
        t = time.monotonic()
        with pytest.raises(TimeoutError):
            await inbox.get(0.05)
        waited = time.monotonic() - t
        inbox.put_later(0.02, "timer", "x")
        return waited, await inbox.get(5.0)

    waited, item = asyncio.run(main())
    assert 0.04 <= waited < 1.0
    assert item == ("timer", "x")


def test_a_served_inbox_hands_each_burst_over_in_one_callback_urgent_items_first():
    """Items queued before ``serve`` and items of one burst (put without the loop running in
    between) reach the handler in the inbox's order, urgent first, from one loop callback
    per burst; an item the handler puts is served in the same pass."""

    async def main():
        inbox = Inbox()
        inbox.put("data", 1)
        got, drains = [], []
        drain = inbox._drain

        def counted():
            drains.append(len(got))
            drain()

        inbox._drain = counted

        def handler(item):
            got.append(item)
            if item == ("data", 2):
                inbox.put("echo", 5)

        inbox.serve(handler)
        assert got == []  # nothing runs before the loop's next turn
        inbox.put("data", 2)
        inbox.put_urgent("world", 3)
        await asyncio.sleep(0)
        first = list(got)
        inbox.put("data", 4)
        await asyncio.sleep(0)
        return first, got, drains

    first, got, drains = asyncio.run(main())
    assert first == [("world", 3), ("data", 1), ("data", 2), ("echo", 5)]
    assert got == first + [("data", 4)]
    # two passes: the first burst (with the echo), then item 4 (in the pass the echo asked for)
    assert drains == [0, 4]


def test_a_served_inbox_takes_timer_items_and_leaves_get_waiting():
    async def main():
        inbox = Inbox()
        got = []
        inbox.serve(got.append)
        inbox.put_later(0.02, "timer", "x")
        with pytest.raises(TimeoutError):
            await inbox.get(0.1)  # served items never reach get
        return got

    assert asyncio.run(main()) == [("timer", "x")]
