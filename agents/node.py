"""The defender process edge: one ``DefenderCore`` over a ``Bus`` (docs/protocol.md §6).

Everything a defender decides is decided by ``agents.defender_core.DefenderCore``; this
module only moves bytes:

1. Subscribe to ``world``, ``obs/<id>``, ``peer/*`` and every liveliness token, then
   declare ``alive/defender/<id>`` (so whoever sees the token also has our subscriptions),
   then publish ``Hello`` every ``hello_period_s`` until the ``Welcome`` with our id
   (``accepted=False``: raise ``Refused`` with the world's reason).
2. The inbox serves a handler (``protocol.edge.Inbox.serve``): every message is handled,
   start to publish, in the loop callback that took it from the subscriptions, with no
   task woken per message; a watchdog task keeps the join deadline and the resends (7).
   A peer message of a lock-step episode of a team of at most ``DIRECT_MAX_TEAM`` does not
   even reach the loop: the subscription's direct handler
   (``protocol.transport.Subscription.forward_direct``) handles it on the Zenoh
   subscriber's callback thread, which saves the wake-up of the loop per message
   (real-time peer messages wait on loop timers, a larger team's bursts must not back up
   into Zenoh, and everything else needs the loop, so they take the usual way). One
   re-entrant lock (``_Defender.lock``) serializes all that touches the core or
   publishes: both handlers, the watchdog's resends, Hello and the farewell. The core
   never depends on arrival order, so which thread handles a message changes nothing it
   decides.
   Every decoded message is fed to ``DefenderCore.handle`` with the key it came on (our
   own peer key is skipped); the core checks it against the key (``world``: the world's
   kinds; ``obs/<id>``: an Observation addressed to us; ``peer/<j>``: SharedObservation /
   Bids with ``sender == j``) and the episode, and counts what it drops by reason
   (``DefenderCore.rejections``, logged at exit). Its outputs go to ``peer/<id>``
   (``PeerOut``) and ``to_world/<id>`` (``WorldOut``). Undecodable bytes and unknown keys
   are logged (rate-limited), counted (``invalid``) and dropped. An ``EpisodeStart`` is
   vetted by the core (``vet_start``: our run, the next episode, after the last one ended)
   before the mesh gate holds its episode.
3. Mesh gate: Zenoh peers do not relay for each other, so our first peer message of an
   episode would be lost if we published before the direct link to a neighbour exists.
   World messages of an episode are therefore held until the liveliness token of every
   other defender in ``EpisodeStart.alive`` has been seen (a token seen means its
   subscriptions are known here) or has gone; after ``mesh_timeout_s`` they are released
   anyway, with a warning.
4. Real-time mode (``EpisodeStart.timing_mode == "realtime"``): each incoming peer message
   is handed to the core ``link_fate(...).delay_ms`` ms after it arrived (``loop.call_later``);
   drops are decided inside the core. Lock-step mode needs nothing extra.
5. Exit on the world's ``Leave``, or when the world's token has been gone for
   ``rejoin_grace_s`` (after a ``Leave`` of our own); the caller closes the bus. The
   world leaves after the EpisodeEnd of its last episode (or on an error, and then its
   token goes too), so a world ``Leave`` is honoured only when the core has seen the
   current episode end; any other is counted (``out_of_turn``) and dropped.
6. Partitions heal: when the world's token comes back within the grace period (a healed
   link, a world that lost us), we say ``Hello`` again; so we do, too, when an episode
   starts without us, or a lock-step decision has not moved for ``rehello_after_s``
   (the world may have lost us without our seeing its token go: a one-sided cut). The
   world readmits a lost defender that returns (its Hello, or its token back) with a
   ``Welcome`` and the current episode's ``EpisodeStart`` on its ``obs`` key (the
   catch-up), and counts it in from its next decision (``WorldCore.defender_rejoined``).
   These three (welcome, catch-up, the first Observation) travel on two keys and may
   arrive in any order (docs/protocol.md §6.4): until the welcome, every world message is kept (``limbo``) and replayed in arrival
   order once it comes; a catch-up, and the first start after a welcome back, go to
   ``DefenderCore.catch_up``, which starts that episode whatever episode we were in
   (one we play already changes nothing); an Observation of an episode more than one
   ahead of ours is kept (``parked``, the latest ``PARKED_MAX``) until a start lets the
   core judge it. A restarted process (same id, same keys) joins the same way.

7. Lost messages: Zenoh drops a put whose peer queue stays full (congestion control
   "drop"; a hundred processes on two cores can make it). In lock-step mode a decision
   that has not moved for ``resend_after_s`` (1 s; then 2, 4, ... 16 s until it moves:
   a new phase, round or tick, or a neighbour's shared observation or bids taken; copies,
   such as others' resends, do not count) publishes our last messages of it again
   (the shared observation and the last two rounds' bids: no neighbour is more than one
   round behind; and every RoundDone of the decision: the world may lag any number of
   rounds); a receiver that had them counts a ``duplicate``. The world does the same
   with its observations.

8. Reports: the world ends an auction on rounds nobody changed in (docs/protocol.md §6.2,
   protocol version 4), so a ``RoundDone`` of a round we changed in (``changed``, not the
   cap's last round) is news to nobody and is not published (``stats.unreported``)
   unless we have told the world nothing for ``report_after_s`` (0.5 s): in a long round
   (a team of 100 on 2 cores takes about 1 s per round, and round 0, which every
   defender changes in, several) those reports keep the world's progress and resend
   clocks from taking a healthy auction for a stalled one. A run's results never depend
   on them.

The process entry point (flags, config file, model file, Zenoh session) is
``experiments.processes.defender_main``; this module never parses a command line.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from dpdp.protocol import keys
from dpdp.protocol.channel import link_fate
from dpdp.protocol.codec import encode
from dpdp.protocol.edge import (
    Complaints,
    Guard,
    Inbox,
    Listen,
    alive_or_complain,
    decode_or_complain,
    key_or_complain,
    run_node,
)
from dpdp.protocol.geometry import MODE_OF_ZONES
from dpdp.protocol.keys import KeyInfo
from dpdp.protocol.messages import (
    Bids,
    EpisodeEnd,
    EpisodeStart,
    Hello,
    Leave,
    Observation,
    RoundDone,
    SharedObservation,
    Welcome,
)
from dpdp.protocol.rejections import origin_problem
from dpdp.protocol.transport import Bus

from .defender_core import SHARE_ROUND, DefenderCore, DefenderPhase, DefenderSettings, Labeller, PeerOut, WorldOut

__all__ = ["NodeSettings", "NodeStats", "Refused", "JoinTimeout", "DefenderObserver", "run_defender"]

log = logging.getLogger("dpdp.agents.node")

#: The phases of a decision under way (a resend may unblock them) and how many of our last
#: peer messages of it a resend repeats (the shared observation and two rounds of bids: no
#: neighbour is more than one round behind us).
_DECIDING = (DefenderPhase.SHARING, DefenderPhase.BIDDING, DefenderPhase.ROUND_DONE)
RESEND_LAST = 3
#: A resend waits twice as long as the last one, up to this many times ``resend_after_s``
#: (a big team on two cores may be silent for seconds without anything lost).
RESEND_BACKOFF_MAX = 16
#: ``NodeStats.round_ends`` keeps this many entries (about 5 per decision).
ROUND_ENDS_KEPT = 100_000
#: Teams up to this size have their lock-step peer messages handled on Zenoh's callback
#: thread (module doc, 2). Zenoh feeds that thread through a FIFO of 256 samples and stalls
#: the session's receive thread while it is full (docs/design.md §5); a round of
#: a larger team brings N - 1 bids at once (twice as many in round 0), more than the FIFO
#: holds while the thread is busy handling them, and a stalled receiver makes the router
#: drop messages to it (resends measured in docs/benchmarks.md).
DIRECT_MAX_TEAM = 40
#: World messages kept while we wait for a welcome back, and Observations of a later episode
#: kept until its start (module doc, 6): the latest this many of each.
LIMBO_MAX = 4096
PARKED_MAX = 256


class Refused(RuntimeError):
    """The world answered our Hello with ``accepted=False``."""


class JoinTimeout(RuntimeError):
    """No Welcome within ``join_timeout_s``."""


@dataclass(frozen=True)
class NodeSettings:
    """Wall-clock behaviour of a defender process (never changes what it decides).

    Attributes:
        hello_period_s: Hello is re-sent this often (s) until the Welcome arrives.
        join_timeout_s: give up (``JoinTimeout``) without a Welcome after this many s.
        mesh_timeout_s: release held world messages after this many s even if some
            neighbour's token has not been seen (see module doc, mesh gate).
        rejoin_grace_s: how long to wait for a world whose token went before giving up
            (see module doc, partitions heal).
        resend_after_s: in the middle of a decision, send our last messages again after
            this many s without hearing anything (module doc, 7).
        report_after_s: a RoundDone of a round we changed in is published only when we
            have told the world nothing for this many s (module doc, 8).
        rehello_after_s: a lock-step decision that has not moved for this many s makes us
            say Hello again (the world may have lost us; module doc, 6).
        model_digest: sent in Hello (digest of the model file).
        config_digest: sent in Hello (digest of the run config this process started from).
    """

    hello_period_s: float = 0.5
    join_timeout_s: float = 60.0
    rejoin_grace_s: float = 30.0
    mesh_timeout_s: float = 10.0
    resend_after_s: float = 1.0
    report_after_s: float = 0.5
    rehello_after_s: float = 10.0
    model_digest: str = ""
    config_digest: str = ""


@dataclass
class NodeStats:
    """Counters of one defender process. ``invalid``: dropped as undecodable or on a key that
    is not ours; ``rejected`` / ``rejected_by_reason``: dropped by a check of the core
    (``protocol.rejections.REASONS``; ``ignored`` is the same total, kept for older
    readers); ``dropped``: channel-model losses; ``direct``: peer samples taken on Zenoh's
    callback thread instead of the loop (module doc, 2), garbage included.

    ``round_ends`` (a measurement, in the stats file but not the log line): [episode, tick,
    round, time.monotonic()] when this defender took the Observation of a decision (round
    -1) and when it finished the consensus of each round; the last ``ROUND_ENDS_KEPT``.
    On one machine the clocks of all processes agree, so the time a round ends for the
    team is the latest of its defenders' (``benchmarks/bench_swarm.py``)."""

    handled: int = 0
    direct: int = 0
    invalid: int = 0
    invalid_by_reason: dict[str, int] = field(default_factory=dict)
    rejected: int = 0
    rejected_by_reason: dict[str, int] = field(default_factory=dict)
    ignored: int = 0
    dropped: int = 0
    delayed: int = 0
    sent: int = 0
    resent: int = 0
    unreported: int = 0
    episodes: int = 0
    rejoins: int = 0
    rehellos: int = 0
    exit_reason: str = ""
    round_ends: deque = field(default_factory=lambda: deque(maxlen=ROUND_ENDS_KEPT))

    def to_dict(self, timings: bool = True) -> dict:
        out = {
            k: getattr(self, k)
            for k in (
                "handled",
                "direct",
                "invalid",
                "invalid_by_reason",
                "rejected",
                "rejected_by_reason",
                "ignored",
                "dropped",
                "delayed",
                "sent",
                "resent",
                "unreported",
                "episodes",
                "rejoins",
                "rehellos",
                "exit_reason",
            )
        }
        if timings:
            out["round_ends"] = list(self.round_ends)
        return out


class DefenderObserver:
    """What a recording of the defender's belief is told (every method a no-op here).

    Both are called under the node's lock, ``handled`` maybe on Zenoh's callback thread
    (module doc, 2): an observer only reads the core's current decision and hands it on.
    """

    def handled(self, core: DefenderCore, msg, outs: list) -> None:
        """The core took ``msg`` and answered ``outs`` (before the node sends them)."""

    def resent(self, core: DefenderCore, waited_s: float, messages: int) -> None:
        """The decision waited ``waited_s`` on a lost message: ``messages`` were sent again."""


@dataclass(frozen=True)
class _CatchUp:
    """A start the core takes as a readmission (``DefenderCore.catch_up``)."""

    start: EpisodeStart
    KIND = "episode_start"


class _Defender:
    def __init__(
        self,
        bus: Bus,
        run_id: str,
        me: int,
        model: Labeller,
        settings: DefenderSettings,
        node: NodeSettings,
        guard: Guard,
        observer: DefenderObserver | None = None,
    ) -> None:
        self.bus, self.run_id, self.me, self.node = bus, run_id, me, node
        self.observer = observer
        self.guard = guard
        self.core = DefenderCore(me, model, settings, run_id=run_id, config_digest=node.config_digest)
        self.mode = MODE_OF_ZONES.get(settings.zones)
        if self.mode is None:
            raise ValueError(f"zones must be one of {sorted(MODE_OF_ZONES)}, got {settings.zones}")
        self.inbox = Inbox()
        self.stats = NodeStats()
        self.welcomed = asyncio.Event()
        self.peers_seen: set[int] = set()
        self.peers_gone: set[int] = set()
        self.start: EpisodeStart | None = None  # the last EpisodeStart accepted
        self.held: list | None = None  # world messages held by the mesh gate
        self.complaints = Complaints(log, f"defender {self.me}", burst=5)
        self.done: str | None = None
        self.need_hello = asyncio.Event()  # set: say Hello until welcomed (at the start, and after a partition)
        self.need_hello.set()
        self.ever_welcomed = False
        self.world_gone: int | None = None  # generation of the world's absence, None while its token is here
        self.rejoining = False  # welcomed back: the next EpisodeStart is a catch-up (module doc, 6)
        self.limbo: deque = deque(maxlen=LIMBO_MAX)  # (info, msg) of the world while we await a welcome back
        self.parked: deque = deque(maxlen=PARKED_MAX)  # (info, Observation) of an episode over one ahead
        self._moved = time.monotonic()  # when the decision last moved (``main_loop``)
        self._rehelloed = -1.0  # the stall (its ``_moved``) we said Hello again for
        self.recent_peer: list = []  # (key, msg): our last peer messages of the decision under way
        self.recent_world: list = []  # (key, msg): our messages to the world in it (RoundDones)
        self._timed: tuple = (None, -2)  # (episode, tick) of the decision timed, its last round noted
        self._told_world = time.monotonic()  # when we last published to the world (see _news_to_nobody)
        self.lock = threading.RLock()  # the core, the stats and every publish (module doc, 2)
        self._handler = None  # main_loop's item handler, once it serves the inbox

    def bad(self, key: str, reason: str) -> None:
        self.complaints(key, reason)
        self._sync_invalid()

    def _sync_invalid(self) -> None:
        if self.stats.invalid != self.complaints.count:  # twice per message: copy only what changed
            self.stats.invalid = self.complaints.count
            self.stats.invalid_by_reason = dict(self.complaints.by_reason)

    # ------------------------------------------------------------------ output
    def feed(self, msg, origin: KeyInfo | None) -> None:
        self.stats.handled += 1
        try:
            outs = self.core.catch_up(msg.start) if isinstance(msg, _CatchUp) else self.core.handle(msg, origin)
        except Exception as exc:  # noqa: BLE001 - a valid-looking message the core cannot use: count, go on
            self.bad(type(msg).KIND, f"core: {type(exc).__name__}: {exc}")
            return
        if self.observer is not None:
            self.observer.handled(self.core, msg, outs)
        for o in outs:
            if isinstance(o, PeerOut):
                key = keys.peer_key(self.run_id, self.me)
                if isinstance(o.msg, SharedObservation):
                    self.recent_peer, self.recent_world = [], []  # a new decision
                self.recent_peer = (self.recent_peer + [(key, o.msg)])[-RESEND_LAST:]
            elif isinstance(o, WorldOut):
                if self._news_to_nobody(o.msg):
                    self.stats.unreported += 1
                    continue
                key = keys.to_world_key(self.run_id, self.me)
                self.recent_world.append((key, o.msg))
                self._told_world = time.monotonic()
            else:  # pragma: no cover - the core returns only these two
                raise TypeError(f"unexpected core output {o!r}")
            self.send(key, o.msg)
            self.stats.sent += 1

    def _news_to_nobody(self, msg) -> bool:
        """A RoundDone of a round we changed in (not the cap's last) tells the world only to
        wait, which it does anyway (it ends auctions on quiet rounds, docs/protocol.md
        §6.2): it is kept to ourselves, unless we have told the world nothing for
        ``report_after_s`` (module doc, 8)."""
        return (
            isinstance(msg, RoundDone)
            and msg.changed
            and msg.round + 1 < self.start.max_cbba_rounds
            and time.monotonic() - self._told_world < self.node.report_after_s
        )

    def _waiting_in_decision(self) -> bool:
        """A lock-step decision under way waits for others (a lost message would stall it)."""
        s, c = self.start, self.core
        return (
            self.ever_welcomed
            and s is not None
            and s.timing_mode == "lockstep"
            and self.held is None
            and (c.phase in _DECIDING or (c.phase is DefenderPhase.PLANNED and not c.episode_ended))
        )

    def _stalled(self) -> bool:
        """A lock-step episode under way whose decision (or first Observation) should have
        moved on by now if the world still counted us in (module doc, 6)."""
        s, c = self.start, self.core
        return (
            self.ever_welcomed
            and s is not None
            and s.timing_mode == "lockstep"
            and self.held is None
            and not c.episode_ended
            and c.phase is not DefenderPhase.IDLE
        )

    def resend(self) -> None:
        """The decision has not moved for ``resend_after_s`` (then twice as long, ...): publish our last
        messages of it again (module doc, 7). A copy the receiver already had is one of its
        ``duplicate`` rejections; a lost one unblocks the decision."""
        self.stats.resent += 1
        log.warning(
            "defender %d: no progress for %g s or more in phase %s; sending our last %d messages again",
            self.me,
            self.node.resend_after_s,
            self.core.phase.value,
            len(self.recent_peer) + len(self.recent_world),
        )
        if self.observer is not None:
            self.observer.resent(self.core, self._wait, len(self.recent_peer) + len(self.recent_world))
        try:
            for key, msg in self.recent_peer + self.recent_world:
                self.send(key, msg)
        except RuntimeError as exc:  # the bus closed under us: the node is ending
            log.info("defender %d: resend stopped: %s", self.me, exc)

    def send(self, key: str, msg) -> None:
        with self.lock:  # the sealer's counter and the bus are shared with the direct handler
            self.bus.publish(key, self.guard.seal(key, encode(msg)))

    def direct(self, item: tuple[str, bytes]) -> bool:
        """A sample of ``peer/*``, on Zenoh's callback thread (module doc, 2): handled here,
        under the lock, once a lock-step episode is under way; False (the loop handles it)
        before the node serves its inbox or its first EpisodeStart, in real time and in a
        team over ``DIRECT_MAX_TEAM``."""
        handler = self._handler
        if handler is None:
            return False
        with self.lock:
            s = self.start
            if s is None or s.timing_mode != "lockstep" or s.n_defenders > DIRECT_MAX_TEAM:
                return False
            self.stats.direct += 1
            handler(("data", item))
        return True

    def from_world(self, msg, origin: KeyInfo) -> None:
        if self.held is not None:
            self.held.append((msg, origin))
        else:
            self.feed(msg, origin)

    # ------------------------------------------------------------------ mesh gate
    def _gate_open(self) -> bool:
        need = [j for j in self.start.alive if j != self.me]
        return all(j in self.peers_seen or j in self.peers_gone for j in need)

    def _try_release(self, force: bool = False) -> None:
        if self.held is None or not (force or self._gate_open()):
            return
        if force:
            missing = [j for j in self.start.alive if j != self.me and j not in self.peers_seen]
            log.warning(
                "defender %d: no token of neighbours %s after %.1f s; going on",
                self.me,
                missing,
                self.node.mesh_timeout_s,
            )
        held, self.held = self.held, None
        for msg, origin in held:
            self.feed(msg, origin)

    def _flush_held(self) -> None:
        """Feed what the mesh gate holds (a catch-up replaces its episode)."""
        held, self.held = self.held, None
        for msg, origin in held or ():
            self.feed(msg, origin)

    # ------------------------------------------------------------------ input
    def dispatch(self, item) -> None:
        tag, value = item
        if tag == "live":
            self._on_live(*value)
        elif tag == "delayed":
            self.feed(*value)
        elif tag == "gate_timeout":
            if self.start is not None and self.start.episode == value:
                self._try_release(force=True)
        elif tag == "world_grace":
            if self.world_gone == value:
                self.done = self.done or f"world token gone for {self.node.rejoin_grace_s:g} s"
        else:
            self._on_data(*value)

    def _on_live(self, key: str, alive: bool) -> None:
        parsed = alive_or_complain(key, self.complaints)
        self._sync_invalid()
        if parsed is None:
            return
        role, i = parsed
        if role == "world":
            if not alive and self.world_gone is None:
                self.world_gone = generation = time.monotonic_ns()
                log.warning(
                    "defender %d: the world's token is gone; waiting up to %g s for it",
                    self.me,
                    self.node.rejoin_grace_s,
                )
                self.inbox.put_later(self.node.rejoin_grace_s, "world_grace", generation)
            elif alive and self.world_gone is not None:
                self.world_gone = None
                if self.ever_welcomed:  # the world is back: join it again
                    log.info("defender %d: the world is back; saying Hello again", self.me)
                    self.welcomed.clear()
                    self.need_hello.set()
            return
        if i == self.me:
            return
        (self.peers_seen if alive else self.peers_gone).add(i)
        if alive:
            self.peers_gone.discard(i)
        self._try_release()

    def _on_data(self, key: str, payload: bytes) -> None:
        info = key_or_complain(key, self.complaints)
        self._sync_invalid()
        if info is None:
            return
        if info.channel == "peer" and info.ident == self.me:  # a bus never hears itself: another
            self.bad(key, "key: a peer message on our own key")  # process speaks as us
            return
        payload = self.guard.open_or_complain(key, payload, self.complaints)
        msg = None if payload is None else decode_or_complain(key, payload, self.complaints)
        self._sync_invalid()
        if msg is None:
            return
        if info.channel in ("world", "obs"):
            if self.ever_welcomed and not self.welcomed.is_set() and not isinstance(msg, (Welcome, Leave)):
                self.limbo.append((info, msg))  # replayed once we are welcomed back (module doc, 6)
                return
            self._from_world_key(info, msg)
        elif info.channel == "peer":
            if isinstance(msg, Leave) and msg.role == "defender" and msg.sender == info.ident:
                return
            self._on_peer(msg, info)
        else:
            self.bad(key, f"key: not subscribed to {info.channel}")

    def _from_world_key(self, info: KeyInfo, msg) -> None:
        if (
            isinstance(msg, Observation)
            and info.channel == "obs"
            and self.start is not None
            and msg.episode > self.start.episode + 1
        ):
            if len(self.parked) == self.parked.maxlen:
                self._reject("future_episode")  # the oldest one kept gives way
            self.parked.append((info, msg))  # judged once a start lets the core (module doc, 6)
            return
        if info.channel == "world":
            self._on_world(info, msg)
        elif isinstance(msg, EpisodeStart) and info.ident == self.me:
            self._on_world(info, msg)  # a returning defender's catch-up (module doc, 6)
        else:
            self.from_world(msg, info)  # the core checks kind, addressee and episode

    def _replay(self, items) -> None:
        for info, msg in items:
            self._from_world_key(info, msg)

    def _reject(self, reason: str) -> None:
        self.core.rejections.add(reason)

    def _on_world(self, info: KeyInfo, msg) -> None:
        if isinstance(msg, (Welcome, Leave)):  # the node's kinds; the rest is the core's to check
            problem = origin_problem(msg, info)
            if problem is not None:
                self._reject(problem)
                return
        if isinstance(msg, Welcome):
            if msg.defender_id == self.me and not self.welcomed.is_set():
                if not msg.accepted:
                    raise Refused(f"the world refused defender {self.me}: {msg.reason}")
                self.welcomed.set()
                self.rejoining = self.ever_welcomed
                self.ever_welcomed = True
                log.info("defender %d welcomed%s", self.me, " back" if self.rejoining else "")
                if self.rejoining:
                    self.stats.rejoins += 1
                    limbo, self.limbo = list(self.limbo), deque(maxlen=LIMBO_MAX)
                    self._replay(limbo)  # in arrival order: a catch-up among them starts us over
            return
        if isinstance(msg, Leave):
            if not self.core.episode_ended:
                self._reject("out_of_turn")  # mid-episode: a world that fails also loses its token
                return
            self.done = f"world left: {msg.reason}"
            return
        if isinstance(msg, EpisodeStart):
            if info.channel == "obs" or self.rejoining:
                self._catch_up(info, msg)
                return
            reason = self._vet_held(msg)
            if reason is None and self.held is not None:  # the last episode's gate: release it first
                self._try_release(force=True)
            if reason is None:
                reason = self.core.vet_start(msg)
            if reason is not None:
                self._reject(reason)
                return
            self._hold_start(msg, msg, info)
            if self.me not in msg.alive:  # the world counts us out: it lost us (module doc, 6)
                self._say_hello_again("the episode starts without us")
            return
        self.from_world(msg, info)

    def _say_hello_again(self, why: str) -> None:
        if self.welcomed.is_set():
            self.stats.rehellos += 1
            log.warning("defender %d: %s; saying Hello again (the world may have lost us)", self.me, why)
            self.welcomed.clear()
            self.need_hello.set()

    def _hold_start(self, msg: EpisodeStart, item, info: KeyInfo) -> None:
        """``msg`` starts our next episode: hold it (``item``: what to feed) behind the mesh
        gate, then what was parked for later episodes."""
        self.start = msg
        self.stats.episodes += 1
        self.held = [(item, info)]
        if not self._gate_open():
            self.inbox.put_later(self.node.mesh_timeout_s, "gate_timeout", msg.episode)
        self._try_release()
        parked, self.parked = list(self.parked), deque(maxlen=PARKED_MAX)
        self._replay(parked)

    def _catch_up(self, info: KeyInfo, msg: EpisodeStart) -> None:
        """The world's readmission (its catch-up, or the first start after a welcome back):
        ``DefenderCore.catch_up`` starts that episode whatever episode we were in (module
        doc, 6)."""
        self._flush_held()
        reason = self.core.vet_catch_up(msg)
        if reason == "duplicate":  # we play that episode already: its next Observation names us
            self.rejoining = False
            return
        if reason is not None:
            self._reject(reason)
            return
        self.rejoining = False
        log.info("defender %d catches up with episode %d", self.me, msg.episode)
        self._hold_start(msg, _CatchUp(msg), info)

    def _vet_held(self, msg: EpisodeStart) -> str | None:
        """While the mesh gate still holds the current episode the core lags behind, so the
        held messages judge a new EpisodeStart: one of an episode not after ours is a
        replay, and the next one can only follow the held EpisodeEnd of ours. None: let
        the core judge (``DefenderCore.vet_start``) once the held messages are fed."""
        if self.held is None or self.start is None:
            return None
        if msg.episode < self.start.episode:
            return "stale_episode"
        if msg.episode == self.start.episode:
            return "duplicate"
        if not any(isinstance(m, EpisodeEnd) and m.episode == self.start.episode for m, _ in self.held):
            return "out_of_turn"
        return None

    def _on_peer(self, msg, info: KeyInfo) -> None:
        s = self.start
        if (
            s is not None
            and s.timing_mode == "realtime"
            and isinstance(msg, (SharedObservation, Bids))
            and msg.sender == info.ident
            and msg.episode == s.episode
        ):
            slot = msg.round if isinstance(msg, Bids) else SHARE_ROUND
            fate = link_fate(s.channel, s.seed, s.episode, msg.tick, slot, msg.sender, self.me)
            if fate.delay_ms > 0 and not fate.dropped:
                self.stats.delayed += 1
                self.inbox.put_later(fate.delay_ms / 1000.0, "delayed", (msg, info))
                return
        self.feed(msg, info)

    # ------------------------------------------------------------------ tasks
    async def hello_loop(self, inbox: Inbox) -> None:
        hello = Hello(
            defender_id=self.me,
            observation_mode=self.mode,
            model_digest=self.node.model_digest,
            config_digest=self.node.config_digest,
            pid=os.getpid(),
        )
        while True:
            await self.need_hello.wait()
            while not self.welcomed.is_set():
                self.send(keys.to_world_key(self.run_id, self.me), hello)
                try:
                    await asyncio.wait_for(self.welcomed.wait(), self.node.hello_period_s)
                except TimeoutError:
                    pass
            self.need_hello.clear()

    async def main_loop(self, inbox: Inbox) -> str:
        """Serve the inbox (``Inbox.serve``: each item handled in the loop callback that
        took it, no task wake-up per message) and the direct handler (``direct``: lock-step
        peer messages on Zenoh's thread) until ``done``; the watchdog meanwhile keeps the
        join deadline and resends a stalled decision (module doc, 7)."""
        self.inbox = inbox
        loop = asyncio.get_running_loop()
        finished: asyncio.Future[str] = loop.create_future()
        # resend when the decision has not moved for ``wait`` s (messages that move nothing, like
        # others' resends, do not count); ``wait`` doubles after each resend, back on progress
        self._wait, self._since, state = self.node.resend_after_s, time.monotonic(), None
        ended = False  # the handler has settled ``finished`` (through the loop: it may run off it)

        def settle(result: str | None, exc: BaseException | None) -> None:
            if not finished.done():
                if exc is not None:
                    finished.set_exception(exc)
                else:
                    finished.set_result(result)

        def handle(item) -> None:
            """One item, in the loop or on Zenoh's callback thread (``direct``), under the lock."""
            nonlocal state, ended
            with self.lock:
                if ended or finished.done():
                    return
                try:
                    self.dispatch(item)
                except Exception as exc:  # noqa: BLE001 - Refused and the like end the node, raised by main_loop
                    ended = True
                    loop.call_soon_threadsafe(settle, None, exc)
                    return
                d = self.core.decision
                # moved: a new phase, round or tick, or a new shared observation or bids taken (a
                # round of a team of 100 takes seconds: its messages keep coming meanwhile)
                now_state = (
                    self.core.phase,
                    None if d is None else (d.obs.tick, d.round, len(d.shared), len(d.received)),
                )
                if now_state != state:
                    state, self._since, self._wait = now_state, time.monotonic(), self.node.resend_after_s
                    self._moved = self._since
                    if d is not None:
                        self._time_rounds(d)
                if self.done is not None:
                    ended = True
                    loop.call_soon_threadsafe(settle, self.done, None)

        def watchdog_ended(task: asyncio.Task) -> None:
            if not task.cancelled() and task.exception() is not None and not finished.done():
                finished.set_exception(task.exception())

        inbox.serve(handle)
        self._handler = handle
        watchdog = asyncio.create_task(self._watchdog(finished))
        watchdog.add_done_callback(watchdog_ended)
        try:
            return await finished
        finally:
            watchdog.cancel()

    def _time_rounds(self, d) -> None:
        """Note in ``stats.round_ends`` the decision's Observation and every round whose
        consensus is done (``DecisionState.paths``) not noted yet."""
        if self.start is None:
            return
        key = (self.start.episode, d.obs.tick)
        last = self._timed[1] if self._timed[0] == key else -2
        now = time.monotonic()
        for r in range(last + 1, len(d.paths)):
            self.stats.round_ends.append([key[0], key[1], r, now])
        self._timed = (key, max(last, len(d.paths) - 1))

    async def _watchdog(self, finished: asyncio.Future) -> None:
        """Sleep until the next deadline: the join timeout (``JoinTimeout``) before the first
        Welcome; in a lock-step decision that waits for others, a resend when it has not
        moved for ``_wait`` s (then twice as long). Otherwise look again after
        ``resend_after_s`` (a decision that starts meanwhile has not waited longer)."""
        deadline = time.monotonic() + self.node.join_timeout_s
        while not finished.done():
            now = time.monotonic()
            stalled = self._stalled() and self._rehelloed != self._moved
            rehello = self._moved + self.node.rehello_after_s if stalled else float("inf")
            if now >= rehello:
                with self.lock:
                    self._rehelloed = self._moved
                    self._say_hello_again(f"no progress for {self.node.rehello_after_s:g} s")
                continue
            if self._waiting_in_decision():
                due = min(self._since + self._wait, rehello)
                if now >= self._since + self._wait:
                    with self.lock:  # the direct handler may be moving the decision meanwhile
                        self.resend()
                        self._since = time.monotonic()
                        self._wait = min(2 * self._wait, RESEND_BACKOFF_MAX * self.node.resend_after_s)
                    continue
                await asyncio.sleep(due - now)
            elif not self.ever_welcomed:
                if now >= deadline:
                    finished.set_exception(
                        JoinTimeout(f"defender {self.me}: no Welcome within {self.node.join_timeout_s} s")
                    )
                    return
                await asyncio.sleep(min(deadline - now, self.node.resend_after_s))
            else:
                await asyncio.sleep(min(self.node.resend_after_s, rehello - now))


async def run_defender(
    bus: Bus,
    run_id: str,
    defender_id: int,
    model: Labeller,
    settings: DefenderSettings = DefenderSettings(),
    node: NodeSettings = NodeSettings(),
    guard: Guard = Guard(),
    observer: DefenderObserver | None = None,
) -> NodeStats:
    """Play defender ``defender_id`` of run ``run_id`` until the world leaves (see module doc).

    ``guard`` seals every payload published and opens every payload heard (an
    authenticated run, ``protocol.auth``; the default passes payloads through).
    ``observer`` (a recording, ``DefenderObserver``) is told what the core took and sent.

    Returns the counters; raises ``Refused`` / ``JoinTimeout``. The caller closes the bus.
    """
    keys.validate_run_id(run_id)
    d = _Defender(bus, run_id, int(defender_id), model, settings, node, guard, observer)

    async def body(inbox: Inbox) -> str:
        d.stats.exit_reason = await d.main_loop(inbox)
        return d.stats.exit_reason

    async def farewell(error: BaseException | None) -> None:
        if error is not None:
            d.stats.exit_reason = f"error: {type(error).__name__}: {error}"
        reason = "done" if d.stats.exit_reason.startswith("world left") else d.stats.exit_reason
        d.send(keys.to_world_key(run_id, d.me), Leave(role="defender", sender=d.me, reason=reason[:256]))

    try:
        await run_node(
            bus,
            [
                Listen("data", keys.world_key(run_id), urgent=True),
                Listen("data", keys.obs_key(run_id, d.me), urgent=True),
                Listen("data", keys.peer_wildcard(run_id), direct=d.direct),
                Listen("live", keys.alive_wildcard(run_id), liveliness=True),
            ],
            keys.alive_key(run_id, "defender", d.me),
            body,
            helpers=[d.hello_loop],
            farewell=farewell,
        )
    finally:
        d.stats.ignored, d.stats.dropped = d.core.ignored, d.core.dropped
        d.stats.rejected, d.stats.rejected_by_reason = d.core.rejections.total, d.core.rejections.by_reason()
        log.info("defender %d exits (%s): %s", d.me, d.stats.exit_reason, json.dumps(d.stats.to_dict(timings=False)))
    return d.stats
