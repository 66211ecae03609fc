"""The asyncio plumbing every node process shares (the world's and each defender's).

A node is an edge around a sans-I/O core: it hears samples from a ``Bus``, feeds the
core, and publishes what the core returns. What both nodes need is here, once:

- ``Inbox``: one queue of ``(tag, item)`` for everything a node hears, fed straight
  from each subscription (``Subscription.forward``: a sample is queued here in the Zenoh
  callback's ``call_soon_threadsafe``, no task in between) and by timers
  (``call_later``). A node either awaits it (``get``: the world, whose episode is a
  sequence of waits) or has it serve a handler (``serve``: the defender, whose every
  message is one step of its core), which saves a task wake-up per message. A
  subscription with a ``Listen.direct`` handler offers each sample to it first, on the
  bus's delivery thread; what it takes never reaches the inbox (the defender's lock-step
  peer messages, ``agents.node``, module doc, 2).
- ``run_node``: the lifecycle. Subscribe first, then declare our liveliness token (so
  whoever sees the token also has our subscriptions routed), run the node's body and
  its helper coroutines under one ``asyncio.TaskGroup``, always run the farewell (a
  ``Leave``), cancel the helpers, and re-raise the body's error, if any.
- ``key_or_complain`` / ``alive_or_complain`` / ``decode_or_complain``: a key, a
  liveliness key or bytes to what they name, or a counted, rate-limited complaint
  (``Complaints``): a node that receives garbage logs it, counts it and keeps going.
- ``Guard``: what an authenticated run does to every payload (``protocol.auth``): seal
  what a node publishes, open what it hears before decoding; a payload that fails is a
  counted ``auth/<reason>`` complaint. ``Guard()`` (no keys) passes payloads through.
- ``setup_logging``: one log format for every process.
"""

from __future__ import annotations

import asyncio
import functools
import heapq
import itertools
import logging
import math
import sys
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from . import keys
from .auth import AuthRejected, Opener, Sealer
from .codec import decode
from .errors import ProtocolError
from .messages import Message
from .transport import Bus

__all__ = [
    "Complaints",
    "Guard",
    "Inbox",
    "Listen",
    "run_node",
    "key_or_complain",
    "alive_or_complain",
    "decode_or_complain",
    "setup_logging",
]

T = TypeVar("T")


class Complaints:
    """Counts bad input by reason (the text before the first ':'); logs the first ``burst``
    lines, then at most one line per second, so a flood of garbage cannot flood the log."""

    def __init__(self, logger: logging.Logger, who: str = "", burst: int = 10) -> None:
        self.count = 0
        self.by_reason: dict[str, int] = {}
        self._log = logger
        self._who = f"{who} " if who else ""
        self._burst = burst
        self._last = -math.inf

    def __call__(self, key: str, reason: str) -> None:
        self.count += 1
        kind = reason.split(":")[0]
        self.by_reason[kind] = self.by_reason.get(kind, 0) + 1
        now = time.monotonic()
        if self.count <= self._burst or now - self._last >= 1.0:
            self._last = now
            self._log.warning("%sdropped bad message #%d on %s: %s", self._who, self.count, key, reason[:200])


class Inbox:
    """Everything a node hears that no direct handler took (``Listen.direct``): ``(tag,
    item)`` pairs in arrival order, except that urgent
    ones (``put_urgent``: a defender's world keys) overtake the others waiting. A sans-I/O
    core never depends on arrival order; the world's verdict read first saves the rounds
    a defender would play on meanwhile (agents.defender_core module doc, 3).

    Read it with ``get`` (a task waits for each item) or ``serve(handler)``: then every
    item goes to ``handler((tag, item))`` in the same order, from a loop callback that
    takes all the items which arrived meanwhile (one callback per burst, none per item).
    ``serve`` is the cheaper of the two: ``get`` costs a task wake-up per message
    (docs/benchmarks.md).
    """

    def __init__(self) -> None:
        self.queue: asyncio.PriorityQueue = asyncio.PriorityQueue()
        self._seq = itertools.count()
        self._handler: Callable[[tuple[str, Any]], None] | None = None
        self._heap: list = []  # while serving: (priority, seq, (tag, item))
        self._drain_due = False
        self._loop: asyncio.AbstractEventLoop | None = None

    def put(self, tag: str, item: Any) -> None:
        self._push((1, next(self._seq), (tag, item)))

    def put_urgent(self, tag: str, item: Any) -> None:
        self._push((0, next(self._seq), (tag, item)))

    def _push(self, entry: tuple) -> None:
        if self._handler is None:
            self.queue.put_nowait(entry)
            return
        heapq.heappush(self._heap, entry)
        if not self._drain_due:
            self._drain_due = True
            self._loop.call_soon(self._drain)

    def serve(self, handler: Callable[[tuple[str, Any]], None]) -> None:
        """From now on hand every item to ``handler``, starting with those already queued
        (``get`` then waits forever). Call it in the running loop. ``handler`` runs in a
        loop callback, so it must not raise (the loop would only log the error): a node's
        handler catches and reports its own."""
        self._loop = asyncio.get_running_loop()
        self._handler = handler
        while not self.queue.empty():
            self._push(self.queue.get_nowait())

    def _drain(self) -> None:
        self._drain_due = False
        heap, handler = self._heap, self._handler
        while heap:
            handler(heapq.heappop(heap)[2])

    def put_later(self, delay_s: float, tag: str, item: Any) -> None:
        """Put ``(tag, item)`` after ``delay_s`` seconds (a timer of the running loop)."""
        asyncio.get_running_loop().call_later(delay_s, self.put, tag, item)

    async def get(self, timeout: float | None = None) -> tuple[str, Any]:
        """The next item; ``TimeoutError`` after ``timeout`` s without one (None: wait
        forever), and at once when ``timeout`` <= 0 even with items queued (a deadline that
        has passed stays passed, however busy the inbox: a flood cannot hold off a node's
        timeouts). An item already queued is taken without a task or a timer."""
        if timeout is not None and timeout <= 0:
            raise TimeoutError
        if not self.queue.empty():
            return self.queue.get_nowait()[2]
        if timeout is None:
            return (await self.queue.get())[2]
        async with asyncio.timeout(timeout):
            return (await self.queue.get())[2]

    def drain(self) -> list[tuple[str, Any]]:
        """Every item already queued, without waiting."""
        items = []
        while True:
            try:
                items.append(self.queue.get_nowait()[2])
            except asyncio.QueueEmpty:
                return items


@dataclass(frozen=True)
class Listen:
    """One subscription of a node: samples of ``key_expr`` reach the inbox tagged ``tag``
    (liveliness: ``(key, alive)`` items; data: ``(key, payload)`` items); ``urgent`` ones
    overtake the others waiting (``Inbox.put_urgent``). ``direct``: offered every sample
    first, in the bus's delivery thread (``Subscription.forward_direct``); what it takes
    never reaches the inbox."""

    tag: str
    key_expr: str
    liveliness: bool = False
    urgent: bool = False
    direct: Callable[[tuple[str, Any]], bool] | None = None


async def run_node(
    bus: Bus,
    listens: Sequence[Listen],
    token_key: str,
    body: Callable[[Inbox], Awaitable[T]],
    helpers: Sequence[Callable[[Inbox], Awaitable[Any]]] = (),
    farewell: Callable[[BaseException | None], Awaitable[None]] | None = None,
) -> T:
    """Run one node over ``bus`` (see module doc) and return what ``body`` returns.

    ``farewell(error)`` runs after the body in every case (also on errors and
    cancellation); a failing farewell is logged, never masks the body's error.
    """
    inbox = Inbox()
    subs = [
        (ln, await (bus.liveliness_events(ln.key_expr) if ln.liveliness else bus.subscribe(ln.key_expr)))
        for ln in listens
    ]
    await bus.declare_liveliness(token_key)
    error: BaseException | None = None
    result: T | None = None
    try:
        for ln, sub in subs:
            sub.forward(functools.partial(inbox.put_urgent if ln.urgent else inbox.put, ln.tag))
            if ln.direct is not None:
                sub.forward_direct(ln.direct)
        async with asyncio.TaskGroup() as tg:
            tasks = [tg.create_task(h(inbox)) for h in helpers]
            try:
                result = await body(inbox)
            except BaseException as exc:  # noqa: BLE001 - re-raised below, after the farewell
                error = exc
            finally:
                if farewell is not None:
                    try:
                        await farewell(error)
                    except Exception as exc:  # noqa: BLE001 - the bus may already be gone
                        logging.getLogger("dpdp.protocol.edge").warning("farewell failed: %s", exc)
                for t in tasks:
                    t.cancel()
    except BaseExceptionGroup as group:  # a helper failed (and cancelled the body): raise its error
        raise group.exceptions[0] from None
    if error is not None:
        raise error
    return result


def key_or_complain(key: str, complaints: Complaints) -> keys.KeyInfo | None:
    """What a data key names (``keys.parse_key``), or None after a ``key: ...`` complaint."""
    try:
        return keys.parse_key(key)
    except ValueError as exc:
        complaints(key, f"key: {exc}")
        return None


def alive_or_complain(key: str, complaints: Complaints) -> tuple[str, int] | None:
    """(role, id) of a liveliness key (``keys.parse_alive``), or None after a complaint."""
    try:
        return keys.parse_alive(key)
    except ValueError as exc:
        complaints(key, f"liveliness: {exc}")
        return None


def decode_or_complain(key: str, payload: bytes, complaints: Complaints) -> Message | None:
    """The message in ``payload``, or None after a ``decode: ...`` complaint."""
    try:
        return decode(payload)
    except ProtocolError as exc:
        complaints(key, f"decode: {type(exc).__name__}: {exc}")
        return None


@dataclass(frozen=True)
class Guard:
    """Seals a node's payloads and opens what it hears (module doc). Both or neither:
    ``Guard()`` is an unauthenticated run (tests, in-memory buses)."""

    sealer: Sealer | None = None
    opener: Opener | None = None

    def __post_init__(self) -> None:
        if (self.sealer is None) != (self.opener is None):
            raise ValueError("a Guard needs both a sealer and an opener, or neither")

    @property
    def on(self) -> bool:
        return self.sealer is not None

    def seal(self, key: str, payload: bytes) -> bytes:
        return payload if self.sealer is None else self.sealer.seal(key, payload)

    def open_or_complain(self, key: str, payload: bytes, complaints: Complaints) -> bytes | None:
        """The payload inside ``payload``'s seal, or None after an ``auth/<reason>`` complaint."""
        if self.opener is None:
            return payload
        try:
            return self.opener.unseal(key, payload)
        except AuthRejected as exc:
            complaints(key, f"auth/{exc}")
            return None


def setup_logging(who: str, level: str = "INFO") -> None:
    """Log lines ``<time> <who> <LEVEL> <message>`` to stderr (one format for every process)."""
    logging.basicConfig(
        level=level, stream=sys.stderr, format=f"%(asctime)s {who} %(levelname)s %(message)s", force=True
    )
