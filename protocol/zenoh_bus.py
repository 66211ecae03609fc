"""``ZenohBus``: the ``Bus`` over Eclipse Zenoh. THE ONLY MODULE OF THE PROJECT THAT IMPORTS ZENOH.

Rules (docs/design.md §5):

- Nothing is opened at import time; a session exists between ``await ZenohBus.open(cfg)``
  (or ``async with ZenohBus(cfg)``) and ``await bus.close()``. Always close: a process
  with a callback subscriber and an open session never exits.
- Multicast scouting is always off; endpoints are explicit (``tcp/127.0.0.1:<port>`` on
  one machine). Peers gossip with ``autoconnect_strategy`` ``greater-zid`` (one link per
  pair). Shared memory is off. ``transport/link/tx/lease`` defaults to 1000 ms, so a
  frozen peer's liveliness token disappears after about 0.75 s; a killed one in ms.
- A subscriber callback (Zenoh runs it on the subscriber's own Python thread) hands
  ``item = (str(sample.key_expr), sample.payload.to_bytes())`` (liveliness: the key and
  ``sample.kind == PUT``) to the loop with ``loop.call_soon_threadsafe``, unless the
  subscription's direct handler (``Subscription.forward_direct``) takes it there first: a
  defender handles a lock-step peer message on that thread, start to publish, without
  the hop to its loop (``agents.node``, module doc, 2). Nothing in a callback closes the
  session, and it waits on nothing but that defender's lock, held for one message at a
  time.
- ``publish`` puts through one declared ``Publisher`` per key, for remote subscribers only
  (``allowed_destination=Locality.REMOTE``: a session never hears itself, ``protocol.transport``),
  with the configured congestion control: "drop" (Zenoh's
  default; a ``put`` never blocks the loop, a message can be dropped only when a peer's
  queue is full) or "block" (never dropped; a ``put`` may block up to Zenoh's
  ``wait_before_close`` when a peer stalls).

Start defender processes with ``subprocess`` or multiprocessing "spawn", never ``fork``
after a session was opened.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading

import zenoh

from .errors import ConfigError
from .transport import DEFAULT_LEASE_MS, Bus, Subscription, Token, ZenohConfig, validate_key_expr

__all__ = ["build_config", "ZenohBus", "open_router", "run_router", "zenoh_intersects"]

log = logging.getLogger("dpdp.protocol.zenoh_bus")

#: Publishers a bus keeps declared: a declared publisher's put skips the per-put key lookup
#: (about half the cost of a put).
_MAX_PUBLISHERS = 256
#: Batches (64 KB each) of a link's data queue (Zenoh's default is 2).
DATA_QUEUE_BATCHES = 16


def build_config(cfg: ZenohConfig) -> zenoh.Config:
    """The ``zenoh.Config`` for ``cfg`` (values inserted as JSON5 strings). Zenoh's own log
    goes to the process output when ``RUST_LOG`` says so (e.g. ``RUST_LOG=zenoh=warn``)."""
    zenoh.try_init_log_from_env()
    conf = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()

    def put(key: str, value: object) -> None:
        conf.insert_json5(key, json.dumps(value))

    put("mode", cfg.mode)
    put("scouting/multicast/enabled", False)
    if cfg.mode == "peer":
        put("scouting/gossip/autoconnect_strategy", {"peer": {"to_router": "always", "to_peer": "greater-zid"}})
    if cfg.listen:
        put("listen/endpoints", list(cfg.listen))
    if cfg.connect:
        put("connect/endpoints", list(cfg.connect))
    put("transport/link/tx/lease", cfg.lease_ms or DEFAULT_LEASE_MS)
    put("transport/shared_memory/enabled", False)
    # room for a round's burst: a router forwards a round's 99 bids of a team of 100 to each
    # client at once, and Zenoh's default 2 batches per link drop some of them on a loaded
    # machine (docs/benchmarks.md). Lazily allocated: idle links do not pay for it.
    put("transport/link/tx/queue/size/data", DATA_QUEUE_BATCHES)
    return conf


def zenoh_intersects(a: str, b: str) -> bool:
    """Zenoh's own ``KeyExpr.intersects`` (used to cross-check the in-memory matcher)."""
    return zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b))


class ZenohBus(Bus):
    """``Bus`` over one Zenoh session; use ``async with ZenohBus(cfg) as bus:``."""

    def __init__(self, cfg: ZenohConfig) -> None:
        self.cfg = cfg
        self._session: zenoh.Session | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._entities: list = []  # zenoh subscribers / tokens, undeclared at close
        self._subs: list[Subscription] = []
        self._closed = False
        self._cc = zenoh.CongestionControl.BLOCK if cfg.congestion == "block" else zenoh.CongestionControl.DROP
        self._publishers: dict[str, zenoh.Publisher] = {}  # one per key published on (routing cached)

    @classmethod
    async def open(cls, cfg: ZenohConfig) -> "ZenohBus":
        """A bus with its session open."""
        bus = cls(cfg)
        await bus.start()
        return bus

    async def start(self) -> None:
        """Open the session (in a worker thread: opening may wait on connect endpoints)."""
        if self._session is not None or self._closed:
            raise RuntimeError("ZenohBus already started or closed")
        self._loop = asyncio.get_running_loop()
        conf = build_config(self.cfg)
        try:
            self._session = await asyncio.to_thread(zenoh.open, conf)
        except zenoh.ZError as exc:  # e.g. an endpoint it cannot listen on: the user's to fix
            raise ConfigError(f"zenoh: cannot open a session: {' '.join(str(exc).split())}") from None

    async def __aenter__(self) -> "ZenohBus":
        if self._session is None:
            await self.start()
        return self

    @property
    def session(self) -> zenoh.Session:
        if self._session is None or self._closed:
            raise RuntimeError("ZenohBus is not open")
        return self._session

    def zid(self) -> str:
        """This session's Zenoh id."""
        return str(self.session.zid())

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            validate_key_expr(key, concrete=True)
            if len(self._publishers) >= _MAX_PUBLISHERS:  # a node publishes on a few keys; bound it anyway
                self._publishers.pop(next(iter(self._publishers))).undeclare()
            pub = self._publishers[key] = self.session.declare_publisher(
                key, congestion_control=self._cc, express=self.cfg.express, allowed_destination=zenoh.Locality.REMOTE
            )
        pub.put(bytes(payload))

    async def subscribe(self, key_expr: str) -> Subscription[tuple[str, bytes]]:
        validate_key_expr(key_expr)
        sub: Subscription[tuple[str, bytes]] = Subscription(key_expr)
        loop, put = self._loop, sub._deliver

        def on_sample(sample: zenoh.Sample) -> None:
            item = (str(sample.key_expr), sample.payload.to_bytes())
            direct = sub._direct
            if direct is not None and not sub.closed:
                try:
                    if direct(item):
                        return
                except Exception:  # noqa: BLE001 - a direct handler must not raise; keep the thread
                    log.exception("direct handler of %s failed; sample dropped", key_expr)
                    return
            loop.call_soon_threadsafe(put, item)

        zsub = self.session.declare_subscriber(key_expr, on_sample)
        self._track(sub, zsub)
        return sub

    async def declare_liveliness(self, key: str) -> Token:
        validate_key_expr(key, concrete=True)
        ztoken = self.session.liveliness().declare_token(key)
        self._entities.append(ztoken)
        return Token(key, ztoken.undeclare)

    async def liveliness_events(self, key_expr: str) -> Subscription[tuple[str, bool]]:
        validate_key_expr(key_expr)
        sub: Subscription[tuple[str, bool]] = Subscription(key_expr)
        loop, put, PUT = self._loop, sub._deliver, zenoh.SampleKind.PUT

        def on_sample(sample: zenoh.Sample) -> None:
            loop.call_soon_threadsafe(put, (str(sample.key_expr), sample.kind == PUT))

        zsub = self.session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        self._track(sub, zsub)
        return sub

    def _track(self, sub: Subscription, zsub) -> None:
        self._entities.append(zsub)
        self._subs.append(sub)
        sub._on_close.append(zsub.undeclare)

    async def close(self) -> None:
        """Close the session (undeclares everything; peers see our tokens go at once)."""
        if self._closed:
            return
        self._closed = True
        for sub in self._subs:
            sub.closed = True  # no undeclare one by one: closing the session does it
        session, self._session = self._session, None
        self._entities.clear()
        self._publishers.clear()
        if session is not None:
            session.close()


def open_router(
    listen: tuple[str, ...] | list[str],
    connect: tuple[str, ...] | list[str] = (),
    *,
    lease_ms: int = 1000,
    config_file: str | None = None,
) -> zenoh.Session:
    """Open a router-mode session (a working zenohd replacement). Caller must ``close()`` it."""
    cfg = ZenohConfig(
        mode="router", listen=tuple(listen), connect=tuple(connect), lease_ms=lease_ms, config_file=config_file
    )
    return zenoh.open(build_config(cfg))


def run_router(
    listen: tuple[str, ...] | list[str],
    connect: tuple[str, ...] | list[str] = (),
    *,
    lease_ms: int = 1000,
    stop: threading.Event | None = None,
    config_file: str | None = None,
) -> None:
    """Run a router until ``stop`` is set (or KeyboardInterrupt); always closes the session."""
    stop = stop or threading.Event()
    session = open_router(listen, connect, lease_ms=lease_ms, config_file=config_file)
    try:
        while not stop.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
