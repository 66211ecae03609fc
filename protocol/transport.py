"""The transport seam: an abstract async ``Bus`` and an in-memory implementation for tests.

A ``Bus`` moves opaque payloads (codec bytes) between key expressions and reports
liveliness, nothing more: no decoding, no retries, no channel model. Two implementations:

- ``InMemoryBus``: endpoints of one ``InMemoryHub`` inside one asyncio loop. Delivery is
  immediate (``publish`` puts the sample into every matching subscription of the other
  endpoints, in subscription order). Closing an endpoint withdraws its liveliness tokens,
  so it can stand in for a crash. ``InMemoryHub.cut(src, dst)`` stands in for a network
  partition, one direction at a time: ``dst`` no longer hears ``src`` (its publications
  are dropped on the way, its tokens look gone to ``dst``) until ``heal(src, dst)``.
- ``protocol.zenoh_bus.ZenohBus``: the same API over Zenoh (the only module importing zenoh),
  opened from a ``ZenohConfig`` (defined here, so configurations can name it without
  importing zenoh).

A bus never hands a publication to its own subscriptions: every process is one bus, and
none of them wants its own messages back (a defender subscribed to every peer's bids
would otherwise receive, unseal and drop each of its own). Liveliness is not so filtered:
a bus's liveliness subscription reports its own tokens as well.

Key expressions follow Zenoh: ``/``-separated non-empty chunks; ``*`` matches exactly one
chunk, ``**`` zero or more chunks; ``$``, ``#``, ``?`` and sub-chunk wildcards are not
used by this project and are refused. Published keys and liveliness keys are concrete.
"""

from __future__ import annotations

import abc
import asyncio
from collections.abc import AsyncIterator
from functools import lru_cache
from typing import Annotated, Generic, Literal, TypeVar

from msgspec import Meta

from .errors import ConfigError
from .fields import Params

__all__ = [
    "Bus",
    "ZenohConfig",
    "DEFAULT_LEASE_MS",
    "Subscription",
    "Token",
    "InMemoryHub",
    "InMemoryBus",
    "validate_key_expr",
    "key_expr_intersects",
]

T = TypeVar("T")


def validate_key_expr(expr: str, *, concrete: bool = False) -> str:
    """Return ``expr`` if it is a valid key expression (``concrete``: no wildcards)."""
    if not isinstance(expr, str) or not expr:
        raise ValueError(f"invalid key expression {expr!r}")
    for chunk in expr.split("/"):
        if not chunk:
            raise ValueError(f"empty chunk in key expression {expr!r}")
        if any(c in chunk for c in "$#? "):
            raise ValueError(f"forbidden character in key expression {expr!r}")
        if "*" in chunk and chunk not in ("*", "**"):
            raise ValueError(f"sub-chunk wildcard in key expression {expr!r}")
        if concrete and chunk in ("*", "**"):
            raise ValueError(f"wildcard in concrete key {expr!r}")
    return expr


@lru_cache(maxsize=4096)
def _intersects(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    if not a:
        return all(c == "**" for c in b)
    if not b:
        return all(c == "**" for c in a)
    if a[0] == "**":
        return _intersects(a[1:], b) or _intersects(a, b[1:])
    if b[0] == "**":
        return _intersects(a, b[1:]) or _intersects(a[1:], b)
    if a[0] == b[0] or a[0] == "*" or b[0] == "*":
        return _intersects(a[1:], b[1:])
    return False


def key_expr_intersects(a: str, b: str) -> bool:
    """True when some concrete key matches both ``a`` and ``b`` (Zenoh's ``intersects``)."""
    validate_key_expr(a)
    validate_key_expr(b)
    return _intersects(tuple(a.split("/")), tuple(b.split("/")))


class Subscription(Generic[T]):
    """A stream of samples: ``await sub.get()``, ``async for x in sub``, ``sub.get_nowait()``.

    Samples are ``(key, payload_bytes)`` for data subscriptions and ``(key, alive)`` for
    liveliness subscriptions. The queue is unbounded. ``close()`` stops new samples (the
    ones already queued can still be read).
    """

    def __init__(self, key_expr: str) -> None:
        self.key_expr = key_expr
        self.queue: asyncio.Queue[T] = asyncio.Queue()
        self.closed = False
        self._on_close: list = []
        self._sink = None
        self._direct = None

    async def get(self) -> T:
        """Next sample (waits)."""
        return await self.queue.get()

    def get_nowait(self) -> T:
        """Next sample or ``asyncio.QueueEmpty``."""
        return self.queue.get_nowait()

    def __aiter__(self) -> AsyncIterator[T]:
        return self

    async def __anext__(self) -> T:
        return await self.queue.get()

    def forward(self, sink) -> None:
        """Hand every sample to ``sink(item)`` (called in the event loop) instead of the queue,
        starting with those already queued: one hop less per message than a task reading
        the queue (``protocol.edge.run_node``)."""
        while not self.queue.empty():
            sink(self.queue.get_nowait())
        self._sink = sink

    def forward_direct(self, handler) -> None:
        """Offer every later sample to ``handler(item) -> bool`` first, in the bus's own
        delivery thread, before any hop to the event loop: True, the handler took it; False,
        it goes the usual way (the sink or the queue, in the loop). Only a bus that delivers
        from a thread of its own calls it (``ZenohBus``: the subscriber's callback thread);
        one that delivers inside the loop (``InMemoryBus``) never does. The handler runs
        outside the loop: it must be thread-safe, touch no asyncio object and not raise."""
        self._direct = handler

    def _deliver(self, item: T) -> None:
        if not self.closed:
            if self._sink is not None:
                self._sink(item)
            else:
                self.queue.put_nowait(item)

    def close(self) -> None:
        """Stop delivery and release the underlying subscriber."""
        if self.closed:
            return
        self.closed = True
        for fn in self._on_close:
            fn()
        self._on_close.clear()


class Token:
    """A declared liveliness token; ``undeclare()`` withdraws it (idempotent)."""

    def __init__(self, key: str, undeclare_fn) -> None:
        self.key = key
        self._undeclare = undeclare_fn
        self.alive = True

    def undeclare(self) -> None:
        if self.alive:
            self.alive = False
            self._undeclare()


class Bus(abc.ABC):
    """Async transport API shared by every driver. Use as ``async with bus:``."""

    @abc.abstractmethod
    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` on the concrete ``key`` to the other buses' subscriptions (never
        this bus's own). Synchronous: it hands the payload over and returns (Zenoh's put
        never waits with congestion control "drop"), so a node can publish from inside a
        loop callback (``protocol.edge.Inbox.serve``)."""

    @abc.abstractmethod
    async def subscribe(self, key_expr: str) -> Subscription[tuple[str, bytes]]:
        """Samples ``(key, payload)`` of every later publication matching ``key_expr``."""

    @abc.abstractmethod
    async def declare_liveliness(self, key: str) -> Token:
        """Declare a liveliness token on the concrete ``key`` (withdrawn at close or crash)."""

    @abc.abstractmethod
    async def liveliness_events(self, key_expr: str) -> Subscription[tuple[str, bool]]:
        """``(key, True)`` for tokens alive now (history) and appearing later, ``(key, False)``
        when one disappears."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Release everything; idempotent."""

    async def __aenter__(self):
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()


class InMemoryHub:
    """The shared medium of several ``InMemoryBus`` endpoints in one asyncio loop."""

    def __init__(self) -> None:
        self._subs: list[Subscription] = []
        self._live_subs: list[Subscription] = []
        self._owner: dict[Subscription, "InMemoryBus"] = {}  # subscription -> its endpoint
        self._holders: dict[str, list["InMemoryBus"]] = {}  # key -> endpoints holding a token on it
        self._seen: dict[Subscription, set[str]] = {}  # liveliness subscription -> keys it sees alive
        self._cut: set[tuple[int, int]] = set()  # (id(src), id(dst)): dst does not hear src

    def endpoint(self) -> "InMemoryBus":
        """A new bus endpoint attached to this hub."""
        return InMemoryBus(self)

    # ------------------------------------------------------------------ partitions
    def hears(self, dst: "InMemoryBus", src: "InMemoryBus") -> bool:
        """Whether ``dst`` hears ``src`` (always itself)."""
        return src is dst or (id(src), id(dst)) not in self._cut

    def cut(self, src: "InMemoryBus", dst: "InMemoryBus") -> None:
        """From now on ``dst`` does not hear ``src``: publications and tokens (one direction)."""
        if src is not dst:
            self._cut.add((id(src), id(dst)))
            self._refresh_live()

    def heal(self, src: "InMemoryBus", dst: "InMemoryBus") -> None:
        """Undo ``cut(src, dst)``."""
        self._cut.discard((id(src), id(dst)))
        self._refresh_live()

    # ------------------------------------------------------------------ delivery
    def _publish(self, key: str, payload: bytes, publisher: "InMemoryBus") -> None:
        parts = tuple(key.split("/"))
        for sub in list(self._subs):
            dst = self._owner[sub]
            if (
                dst is not publisher
                and self.hears(dst, publisher)
                and _intersects(tuple(sub.key_expr.split("/")), parts)
            ):
                self._deliver(sub, dst, (key, payload))

    def _deliver(self, sub: Subscription, dst: "InMemoryBus", item: tuple[str, bytes]) -> None:
        """Hand ``item`` to ``sub`` of endpoint ``dst`` (a test may override it to hold or reorder)."""
        sub._deliver(item)

    def _visible(self, sub: Subscription) -> set[str]:
        dst = self._owner[sub]
        parts = tuple(sub.key_expr.split("/"))
        return {
            k
            for k, holders in self._holders.items()
            if any(self.hears(dst, h) for h in holders) and _intersects(parts, tuple(k.split("/")))
        }

    def _refresh_live(self) -> None:
        """Tell every liveliness subscription what appeared or went since it last heard."""
        for sub in list(self._live_subs):
            now, before = self._visible(sub), self._seen.get(sub, set())
            self._seen[sub] = now
            for k in sorted(before - now):
                sub._deliver((k, False))
            for k in sorted(now - before):
                sub._deliver((k, True))

    def _token_up(self, key: str, bus: "InMemoryBus") -> None:
        self._holders.setdefault(key, []).append(bus)
        self._refresh_live()

    def _token_down(self, key: str, bus: "InMemoryBus") -> None:
        holders = self._holders[key]
        holders.remove(bus)
        if not holders:
            del self._holders[key]
        self._refresh_live()

    def alive_keys(self) -> list[str]:
        """Keys with at least one live token, sorted."""
        return sorted(self._holders)


class InMemoryBus(Bus):
    """One endpoint of an ``InMemoryHub`` (see module doc)."""

    def __init__(self, hub: InMemoryHub) -> None:
        self._hub = hub
        self._subs: list[Subscription] = []
        self._tokens: list[Token] = []
        self._closed = False

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("bus is closed")

    def publish(self, key: str, payload: bytes) -> None:
        self._check_open()
        validate_key_expr(key, concrete=True)
        if not isinstance(payload, (bytes, bytearray)):
            raise TypeError("payload must be bytes")
        self._hub._publish(key, bytes(payload), self)

    def _add(self, sub: Subscription, registry: list[Subscription]) -> None:
        registry.append(sub)
        self._subs.append(sub)
        self._hub._owner[sub] = self

        def gone() -> None:
            registry.remove(sub)
            self._hub._owner.pop(sub, None)
            self._hub._seen.pop(sub, None)

        sub._on_close.append(gone)

    async def subscribe(self, key_expr: str) -> Subscription[tuple[str, bytes]]:
        self._check_open()
        sub: Subscription[tuple[str, bytes]] = Subscription(validate_key_expr(key_expr))
        self._add(sub, self._hub._subs)
        return sub

    async def declare_liveliness(self, key: str) -> Token:
        self._check_open()
        validate_key_expr(key, concrete=True)
        token = Token(key, lambda: self._hub._token_down(key, self))
        self._hub._token_up(key, self)
        self._tokens.append(token)
        return token

    async def liveliness_events(self, key_expr: str) -> Subscription[tuple[str, bool]]:
        self._check_open()
        sub: Subscription[tuple[str, bool]] = Subscription(validate_key_expr(key_expr))
        self._add(sub, self._hub._live_subs)
        seen = self._hub._seen[sub] = self._hub._visible(sub)
        for key in sorted(seen):  # the tokens alive now, as Zenoh's history does
            sub._deliver((key, True))
        return sub

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for sub in list(self._subs):
            sub.close()
        for token in self._tokens:
            token.undeclare()
        self._subs.clear()
        self._tokens.clear()


#: The link lease of a session opened on its own (ms): a frozen peer is seen after ~0.75 s.
DEFAULT_LEASE_MS = 1000

_ENDPOINT_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "serial"})


class ZenohConfig(Params, frozen=True):
    """How to open one Zenoh session.

    mode: "peer" | "client" | "router".
    listen / connect: endpoints such as "tcp/127.0.0.1:7447" ("tcp/127.0.0.1:0": any free port).
    lease_ms: ``transport/link/tx/lease``, ms; a silent peer is declared dead after ~0.75x this.
        0 (the default): ``DEFAULT_LEASE_MS`` for a session opened on its own; the
        processes of a run use ``RunConfig.lease_ms``, which grows with the team.
    congestion: "drop" | "block" (see ``protocol.zenoh_bus``).
    express: send each ``put`` at once instead of batching (lower latency).
    config_file: optional Zenoh JSON5 config loaded first; the settings above override it
    (and multicast scouting is forced off whatever it says).
    """

    mode: Literal["peer", "client", "router"] = "peer"
    listen: tuple[Annotated[str, Meta(min_length=1, max_length=256)], ...] = ()
    connect: tuple[Annotated[str, Meta(min_length=1, max_length=256)], ...] = ()
    lease_ms: Annotated[int, Meta(ge=0, le=600_000)] = 0
    congestion: Literal["drop", "block"] = "drop"
    express: bool = False
    config_file: str | None = None

    def __post_init__(self) -> None:
        if 0 < self.lease_ms < 100:
            raise ConfigError(
                f"lease_ms: {self.lease_ms} ms is too short for a link lease; use 100 ms or more, or 0 for the default"
            )
        for name in ("listen", "connect"):
            for i, endpoint in enumerate(getattr(self, name)):
                proto, sep, address = endpoint.partition("/")
                if not sep or not address or proto not in _ENDPOINT_PROTOCOLS:
                    raise ConfigError(
                        f"{name}[{i}]: {endpoint!r} is not an endpoint <protocol>/<address> with a "
                        f"protocol of {sorted(_ENDPOINT_PROTOCOLS)}"
                    )
