"""The world process edge: drives ``WorldCore`` episodes over a ``Bus`` (docs/protocol.md §6).

Everything the world decides is decided by ``worldsim.world_core.WorldCore``; this module
only moves bytes, keeps the clocks and writes files:

1. Join (§6.1): subscribe to ``to_world/*`` and to the defenders' liveliness tokens
   (history), then declare ``alive/world/0``. Every ``Hello`` is answered with a
   ``Welcome`` (re-sent for every re-sent Hello); a Hello whose ``observation_mode`` is
   not the world's (sensing_zones 15 -> "partial", 36 -> "full") or whose id is out of
   range or held by another live process is refused (``accepted=False``). Episodes start
   when every defender 0..n-1 has been welcomed **and** its liveliness token is seen (a
   defender declares its token after its subscriptions, so its subscriptions are routed).
2. Episodes: publish the core's outputs (``Broadcast`` -> ``world``, ``ToWatchers`` ->
   ``captures``, ``ToDefender`` -> ``obs/<defender>``), feed every valid defender message to ``WorldCore.handle``, call
   ``step()`` when ``ready`` (lock-step: at once; real-time: tick k+1 ends at wall time
   ``t0 + (k+1) * tick_s / time_scale``, or later if the core is still waiting), and call
   ``defender_lost(i)`` when defender i's token disappears. A lost defender that says
   ``Hello`` again (a healed partition, a restarted process: any pid), or whose token
   comes back, is readmitted: the ``Welcome``, then (``defender_rejoined(i)``) the
   catch-up ``EpisodeStart`` on its obs key; it is alive from the core's next decision
   (between episodes, in the next one). A member that says Hello again more than
   ``REHELLO_GRACE_S`` after its welcome has lost us (a one-sided cut, a catch-up it
   never got): it is lost and readmitted at once; one already readmitted is sent its
   catch-up again.
3. Crash faults (``EpisodeConfig.kills``, decided by the core): on the core's
   ``KillRequest`` the world emits a ``kill_request`` event (the launcher SIGKILLs that
   process) and, in lock-step mode, waits until the token disappears before it steps, so
   a lock-step run with kills replays the in-process run.
4. Garbage on any subscribed key (undecodable bytes, an unknown key) is logged
   (rate-limited), counted (``garbage``) and dropped. A decoded message is checked against
   the key it came on (``protocol.rejections.origin_problem``: a kind defenders send, a
   sender equal to the key's id) and, for RoundDone, against the episode by
   ``WorldCore.handle``; what fails is dropped and counted by reason (``rejected``).
   Lock-step: no valid defender message for ``round_deadline_s`` in an auction declares
   lost, as after a crash, those it waits on (``WorldCore.silent_members``): the
   decision is abandoned and re-decided among the others, and the run goes on. No valid
   defender message for ``progress_timeout_s`` while the core waits (only a round
   deadline as long or longer leaves the world unable to go on) aborts the run with
   ``EpisodeTimeout`` naming what it waited for; the records of every episode played,
   the aborted one too (``aborted``: why), are written first. Before either, in lock-step
   mode, after ``resend_after_s`` (1 s; then 2, 4, ... 16 s) without an accepted message
   in an auction the world publishes the decision's observations again (a put Zenoh
   dropped; the defenders resend theirs the same way, agents.node, 7). Once it has ended
   the auction it waits for nobody (protocol v5), so its AuctionEnd is never repeated: a
   defender that missed it takes the next Observation as the end.
5. Each episode's record (``world_core.episode_doc``: the scenario, success, captures and
   misses, per-tick digests and positions, every decision, lost and rejoined; plus
   ``team_events`` (every loss and readmission: episode, tick, time, wall time), detection times,
   ``garbage`` / ``rejected`` counts by reason since the previous episode ended, and
   ``auction_wall_s``: [tick, rounds, wall s] of every auction, from its first Observation
   published to its AuctionEnd, a measurement only; the defenders time each round, and
   ``agents.node.NodeStats.round_ends`` says how)
   is written as JSON to ``out_dir``; at the end the world publishes
   ``Leave(role="world")`` (defenders exit on it, or on the world's token disappearing).

The process entry point (flags, config file, Zenoh session) is
``experiments.processes.world_main``; this module never parses a command line.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from pathlib import Path
from typing import Annotated, Callable, Sequence

from msgspec import Meta

from dpdp.protocol import keys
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
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.fields import Params
from dpdp.protocol.geometry import MODE_OF_ZONES
from dpdp.protocol.messages import AuctionEnd, Hello, Leave, Message, Observation, Welcome
from dpdp.protocol.rejections import Rejections, origin_problem
from dpdp.protocol.transport import Bus

from .scenario import Scenario
from .world_core import (
    EpisodeConfig,
    KillRequest,
    ToDefender,
    ToWatchers,
    WorldCore,
    WorldOutput,
    WorldPhase,
    episode_config,
    episode_doc,
)

__all__ = ["WorldSettings", "EpisodeTimeout", "JoinTimeout", "WorldObserver", "run_world", "episode_record"]

log = logging.getLogger("dpdp.worldsim.node")

_Seconds = Annotated[float, Meta(gt=0.0, lt=1e7)]


#: A member's Hello within this many wall s of its Welcome is a copy sent before the
#: Welcome arrived, not a sign that it lost us.
REHELLO_GRACE_S = 2.0


class EpisodeTimeout(RuntimeError):
    """No valid defender message for ``progress_timeout_s`` while the world waited."""


class JoinTimeout(RuntimeError):
    """Not every defender joined within ``join_timeout_s``."""


class WorldSettings(Params, frozen=True):
    """Wall-clock behaviour of the world process (never changes what the algorithm decides).

    Attributes:
        time_scale: real-time mode: simulated seconds per wall second (> 0; 1 = real time).
        join_timeout_s: wall seconds to wait for every defender to join.
        progress_timeout_s: wall seconds without a valid defender message, while the core
            waits for defenders, after which the run is aborted (``EpisodeTimeout``).
        kill_wait_s: lock-step: wall seconds to wait for a requested kill to be seen; then
            the defender is declared lost anyway (and a warning is logged).
        round_deadline_s: lock-step: wall seconds without a valid defender message in an
            auction after which the defenders it waits on are declared lost (module doc, 4).
        resend_after_s: lock-step: in the middle of a decision, send the decision's
            observations (and the auction's end, once sent) again after this many wall s
            without hearing anything (``_resend``).
        out_dir: where episode records are written (None: nowhere).
    """

    time_scale: Annotated[float, Meta(gt=0.0, le=1e6)] = 1.0
    join_timeout_s: _Seconds = 60.0
    progress_timeout_s: _Seconds = 30.0
    kill_wait_s: _Seconds = 10.0
    round_deadline_s: _Seconds = 10.0
    resend_after_s: _Seconds = 1.0
    out_dir: str | None = None


def episode_record(core: WorldCore, run_id: str, wall_s: float, extra: dict | None = None) -> dict:
    """The JSON-able record of a finished (or aborted) episode: ``episode_doc(core)`` (the
    part both drivers write alike), the wall time and the world process's ``extra``
    measurements."""
    out = episode_doc(core)
    out["run_id"] = run_id
    out["wall_s"] = wall_s
    out.update(extra or {})
    return out


class WorldObserver:
    """What a recording of the world's truth is told, on the world's loop (no-ops here)."""

    def stepped(self, core: WorldCore) -> None:
        """The episode started, or the core stepped (its record grew)."""

    def ended(self, core: WorldCore) -> None:
        """The episode ended."""


class _World:
    def __init__(
        self,
        bus: Bus,
        run_id: str,
        n: int,
        mode: str,
        config_digest: str,
        settings: WorldSettings,
        events: Callable[[dict], None] | None,
        guard: Guard,
        observer: WorldObserver | None = None,
    ) -> None:
        self.bus, self.run_id, self.n, self.mode, self.s = bus, run_id, n, mode, settings
        self.observer = observer
        self.guard = guard
        self.config_digest = config_digest
        self.events = events or (lambda ev: None)
        self.inbox = Inbox()
        self.bad = Complaints(log)
        self.rejected = Rejections()  # decoded messages dropped by the node's checks (the cores count their own)
        self._rejected_before: dict[str, int] = {}  # the node's counts in the records so far
        self._core_counted: dict[str, int] = {}  # the last core's counts in its record
        self.welcomed: dict[int, int] = {}  # id -> pid
        self.present: set[int] = set()
        self.dead: set[int] = set()
        self.lost_at: dict[int, float] = {}
        self.unheard: set[int] = set()  # readmitted defenders no message of which was accepted since
        self.welcome_at: dict[int, float] = {}  # defender -> when it was last welcomed (in)
        self.confirmed: set[int] = set()  # ids whose pid a Hello confirmed (a token alone readmits too)
        # losses and rejoins since the last episode record: event, defender, episode, tick, time_s, mono
        self.team_events: list[dict] = []
        self.core: WorldCore | None = None
        self.last_progress = time.monotonic()
        self.handled = 0
        self._counted: tuple[int, dict, int, float] = (0, {}, 0, -float("inf"))  # at the end of the last episode
        # wall timing of auctions (measurement only): [tick, rounds, wall s] per auction ended,
        # from the decision's first Observation published to its AuctionEnd
        self.auction_wall: list[list] = []
        self._auction_open: tuple[int, float] | None = None
        self._decision_sent: list[tuple[str, Message]] = []  # the decision's observations
        self.resent = 0
        self.aborted: dict | None = None  # the record of an episode the progress timeout ended
        # resend when nothing was accepted for _resend_wait s since _resend_since; the wait doubles
        # after each resend (16x at most) and starts over with the next accepted message
        self._resend_wait, self._resend_since = settings.resend_after_s, time.monotonic()

    # ------------------------------------------------------------------ I/O
    async def publish(self, outs: list[WorldOutput]) -> None:
        for o in outs:
            if isinstance(o, KillRequest):
                await self._kill(o.defender, self.core.config.timing_mode == "realtime")
                continue
            if isinstance(o.msg, Observation) and (self._auction_open is None or self._auction_open[0] != o.msg.tick):
                self._auction_open = (o.msg.tick, time.monotonic())
            elif (
                isinstance(o.msg, AuctionEnd) and self._auction_open is not None and self._auction_open[0] == o.msg.tick
            ):
                self.auction_wall.append([o.msg.tick, o.msg.round + 1, time.monotonic() - self._auction_open[1]])
                self._auction_open = None
            key = (
                keys.obs_key(self.run_id, o.defender)
                if isinstance(o, ToDefender)
                else keys.captures_key(self.run_id)
                if isinstance(o, ToWatchers)
                else keys.world_key(self.run_id)
            )
            if isinstance(o.msg, Observation):  # what a resend repeats (_resend)
                if any(m.tick != o.msg.tick for _, m in self._decision_sent):
                    self._decision_sent = []
                self._decision_sent.append((key, o.msg))
            await self.send(key, o.msg)

    async def send(self, key: str, msg: Message) -> None:
        self.bus.publish(key, self.guard.seal(key, encode(msg)))

    async def dispatch(self, item) -> None:
        tag, (key, value) = item
        if tag == "live":
            await self._on_live(key, value)
        else:
            await self._on_data(key, value)

    async def _on_live(self, key: str, alive: bool) -> None:
        parsed = alive_or_complain(key, self.bad)
        if parsed is None:
            return
        role, i = parsed
        if role != "defender":
            return
        if alive:
            self.present.add(i)
            if i in self.dead and i in self.welcomed and self.core is not None and not self.core.ended:
                await self._readmit(i, self.welcomed[i], confirmed=False)  # its token is back
            return
        self.present.discard(i)
        if i in self.welcomed:
            self.lost_at[i] = time.monotonic()  # its latest loss (each record keeps those of its episode)
            if self.core is None:
                del self.welcomed[i]  # may join again before the episodes start
                log.info("defender %d left before the episodes started", i)
                return
            await self._lose(i, "token gone")

    async def _on_data(self, key: str, payload: bytes) -> None:
        info = key_or_complain(key, self.bad)
        if info is None:
            return
        if info.channel != "to_world" or info.ident is None:
            self.bad(key, f"key: not a to_world key: {key!r}")
            return
        payload = self.guard.open_or_complain(key, payload, self.bad)
        if payload is None:
            return
        msg = decode_or_complain(key, payload, self.bad)
        if msg is None:
            return
        problem = origin_problem(msg, info)
        if problem is not None:
            self.rejected.add(problem)
            return
        sender = info.ident
        if isinstance(msg, Hello):
            await self._on_hello(msg)
            return
        if isinstance(msg, Leave):
            log.info("defender %d leaves: %s", msg.sender, msg.reason)
            return
        if sender not in self.welcomed:
            self.rejected.add("unknown_defender")  # has not joined
            return
        if self.core is None:
            self.rejected.add("out_of_turn")  # before the episodes start
            return
        before = self.core.rejections.total
        outs = self.core.handle(msg, info)  # never raises: what fails a check is counted in core.rejections
        if self.core.rejections.total == before:  # only an accepted message is progress
            self.handled += 1
            self.last_progress = time.monotonic()
            self.unheard.discard(sender)
        await self.publish(outs)

    def _rejected_since_last(self, core: WorldCore) -> dict[str, int]:
        """Rejections by reason since the last episode ended: the node's (cumulative, so
        a difference) plus those of this episode's core."""
        node = self.rejected.by_reason()
        before, self._rejected_before = self._rejected_before, node
        out = {k: v - before.get(k, 0) for k, v in node.items() if v > before.get(k, 0)}
        self._core_counted = core.rejections.by_reason()
        for k, v in self._core_counted.items():
            out[k] = out.get(k, 0) + v
        return dict(sorted(out.items()))

    def _team_event(self, event: str, i: int, why: str = "") -> None:
        c = self.core
        ev = {
            "event": event,
            "defender": i,
            "episode": c.config.episode,
            "tick": c.tick,
            "time_s": c.time,
            "mono": time.monotonic(),
        }
        if why:
            ev["why"] = why
        self.team_events.append(ev)
        self.events(dict(ev, event=f"defender_{event}"))

    async def _lose(self, i: int, why: str) -> None:
        """Defender i is lost (its token went, or a requested kill was not seen in time)."""
        if i in self.dead:
            return
        self.dead.add(i)
        self.lost_at[i] = time.monotonic()  # its latest loss (each record keeps those of its episode)
        log.info("defender %d lost (%s) at tick %d", i, why, self.core.tick)
        self._team_event("lost", i, why)
        self.last_progress = time.monotonic()
        await self.publish(self.core.defender_lost(i))

    async def _readmit(self, i: int, pid: int, confirmed: bool = True) -> None:
        """Lost defender i is back (a healed partition, a restarted process): welcome it,
        then send its catch-up; it takes part from the core's next decision on
        (``WorldCore.defender_rejoined``). ``confirmed``: its Hello came (else its token)."""
        self.dead.discard(i)
        self.welcomed[i] = pid
        (self.confirmed.add if confirmed else self.confirmed.discard)(i)
        self.unheard.add(i)
        self.welcome_at[i] = time.monotonic()
        log.info(
            "defender %d rejoined (%s, pid %d) at tick %d",
            i,
            "hello" if confirmed else "token back",
            pid,
            self.core.tick,
        )
        self._team_event("rejoined", i)
        self.last_progress = time.monotonic()
        await self.send(keys.world_key(self.run_id), Welcome(defender_id=i, accepted=True, reason=""))
        await self.publish(self.core.defender_rejoined(i))

    async def _on_hello(self, msg: Hello) -> None:
        i = msg.defender_id
        reason = ""
        if i >= self.n:
            reason = f"defender id {i} out of range 0..{self.n - 1}"
        elif msg.observation_mode != self.mode:
            reason = f"observation mode {msg.observation_mode!r}, the world runs {self.mode!r}"
        elif msg.config_digest != self.config_digest:
            reason = f"run config digest {msg.config_digest!r}, the world's is {self.config_digest!r}"
        elif (
            i in self.welcomed
            and i not in self.dead
            and self.welcomed[i] != msg.pid
            and i in self.present
            and i in self.confirmed
        ):
            reason = f"defender id {i} is taken by pid {self.welcomed[i]}"
        c = self.core
        if reason:
            log.warning("refused Hello of defender %d (pid %d): %s", i, msg.pid, reason)
        elif i in self.dead and c is not None:
            await self._readmit(i, msg.pid)
            return
        elif i not in self.welcomed:
            self.welcomed[i] = msg.pid
            self.confirmed.add(i)
            log.info("defender %d joined (pid %d, model %s)", i, msg.pid, msg.model_digest)
            self.events({"event": "welcomed", "defender": i, "pid": msg.pid, "mono": time.monotonic()})
        else:  # a member says Hello again (module doc, 2)
            self.welcomed[i] = msg.pid
            self.confirmed.add(i)
            if c is not None and not c.ended and i in c.returning:
                await self.send(keys.world_key(self.run_id), Welcome(defender_id=i, accepted=True, reason=""))
                await self.publish(c.catch_up(i))  # the first copy may be lost
                return
            if (
                c is not None
                and not c.ended
                and i in c.alive
                and time.monotonic() - self.welcome_at.get(i, -float("inf")) > REHELLO_GRACE_S
            ):
                await self._lose(i, "said Hello again: it lost us")
                await self._readmit(i, msg.pid)
                return
        if not reason:
            self.welcome_at[i] = time.monotonic()
        await self.send(keys.world_key(self.run_id), Welcome(defender_id=i, accepted=not reason, reason=reason))

    # ------------------------------------------------------------------ phases
    async def join(self) -> None:
        deadline = time.monotonic() + self.s.join_timeout_s
        while not all(i in self.welcomed and i in self.present for i in range(self.n)):
            try:
                item = await self.inbox.get(deadline - time.monotonic())
            except TimeoutError:
                missing = [i for i in range(self.n) if not (i in self.welcomed and i in self.present)]
                raise JoinTimeout(
                    f"defenders {missing} did not join within {self.s.join_timeout_s} s "
                    f"(welcomed {sorted(self.welcomed)}, tokens seen {sorted(self.present)})"
                ) from None
            await self.dispatch(item)
        self.events(
            {"event": "joined", "pids": {str(i): p for i, p in sorted(self.welcomed.items())}, "mono": time.monotonic()}
        )

    async def _wait_one(self) -> None:
        """Wait for and dispatch one inbox item; EpisodeTimeout after the progress timeout."""
        c = self.core
        now = time.monotonic()
        remaining = self.last_progress + self.s.progress_timeout_s - now
        resend = c.config.timing_mode == "lockstep" and c.phase is WorldPhase.AUCTION
        if self.last_progress > self._resend_since:  # an accepted message since: start over
            self._resend_since, self._resend_wait = self.last_progress, self.s.resend_after_s
        deadline = self.last_progress + self.s.round_deadline_s if resend else float("inf")
        try:
            item = await self.inbox.get(
                min(remaining, max(0.0, deadline - now), max(0.0, self._resend_since + self._resend_wait - now))
                if resend
                else remaining
            )
        except TimeoutError:
            now = time.monotonic()
            if now >= deadline and now < self.last_progress + self.s.progress_timeout_s:
                silent = c.silent_members(self.unheard)
                log.warning(
                    "no valid message for %g s at tick %d (waiting for %s); declaring %s lost",
                    self.s.round_deadline_s,
                    c.tick,
                    c.waiting_for(),
                    silent,
                )
                for i in silent:
                    await self._lose(i, f"no answer within the round deadline of {self.s.round_deadline_s:g} s")
                return
            if resend and now < self.last_progress + self.s.progress_timeout_s:
                await self._resend()
                self._resend_since = time.monotonic()
                self._resend_wait = min(2 * self._resend_wait, 16 * self.s.resend_after_s)  # back off
                return
            raise EpisodeTimeout(
                f"episode {c.config.episode}: no progress for {self.s.progress_timeout_s} s at "
                f"tick {c.tick} (phase {c.phase.value}); waiting for {c.waiting_for()}"
            ) from None
        await self.dispatch(item)

    async def _resend(self) -> None:
        """Nothing heard for ``resend_after_s`` while the decision waits: a message may have
        been lost on the way (Zenoh drops a put whose peer queue stays full, as a hundred
        processes on two cores can make it): publish the decision's observations of the
        defenders still alive again. A defender that had them
        counts a ``duplicate``; the defenders resend theirs the same way (agents.node)."""
        d = self.core.decision
        again = [(k, m) for k, m in self._decision_sent if m.defender_id in self.core.alive]
        self.resent += 1
        log.warning(
            "nothing accepted for %g s at tick %d (waiting for %s); sending the decision's %d messages again",
            self._resend_wait,
            d.tick,
            self.core.waiting_for(),
            len(again),
        )
        for key, msg in again:
            await self.send(key, msg)

    async def _kill(self, i: int, realtime: bool) -> None:
        c = self.core
        log.info("kill point of defender %d reached at tick %d (t = %.3f s)", i, c.tick, c.time)
        self.events(
            {
                "event": "kill_request",
                "defender": i,
                "episode": c.config.episode,
                "tick": c.tick,
                "time_s": c.time,
                "pid": self.welcomed.get(i),
                "mono": time.monotonic(),
            }
        )
        if realtime:
            return
        deadline = time.monotonic() + self.s.kill_wait_s
        while i in c.alive:
            for item in self.inbox.drain():
                await self.dispatch(item)
            if i not in c.alive:
                break
            try:
                await self.dispatch(await self.inbox.get(deadline - time.monotonic()))
            except TimeoutError:
                log.warning(
                    "defender %d still alive %.1f s after its kill request; declaring it lost", i, self.s.kill_wait_s
                )
                await self._lose(i, "kill not seen")

    async def episode(self, scenario: Scenario, config: EpisodeConfig) -> dict:
        if self.core is not None:  # what the last episode's core rejected after its record: the next record's
            for k, v in self.core.rejections.by_reason().items():
                if v > self._core_counted.get(k, 0):
                    self.rejected.add(k, v - self._core_counted.get(k, 0))
        core = WorldCore(scenario, config)
        for i in sorted(self.dead):
            core.defender_lost(i)
        self.core = core
        self.auction_wall, self._auction_open = [], None
        realtime = config.timing_mode == "realtime"
        wall_tick = config.tick_s / self.s.time_scale
        t0 = time.monotonic()
        self.last_progress = t0
        self.events({"event": "episode_start", "episode": config.episode, "mono": t0})
        await self.publish(core.start())
        if self.observer is not None:
            self.observer.stepped(core)
        try:
            await self._play(core, realtime, wall_tick, t0)
        except EpisodeTimeout as exc:  # the world cannot go on: the record says how far it came
            self.aborted = self._record(core, time.monotonic() - t0, aborted=str(exc))
            raise
        wall = time.monotonic() - t0
        if self.observer is not None:
            self.observer.ended(core)
        return self._record(core, wall)

    async def _play(self, core: WorldCore, realtime: bool, wall_tick: float, t0: float) -> None:
        steps = 0
        while not core.ended:
            for item in self.inbox.drain():
                await self.dispatch(item)
            if core.ended:
                break
            if not core.ready:
                await self._wait_one()
                continue
            if realtime:
                due = t0 + (core.tick + 1) * wall_tick
                while core.ready and time.monotonic() < due:
                    try:
                        await self.dispatch(await self.inbox.get(due - time.monotonic()))
                    except TimeoutError:
                        break
                if not core.ready or core.ended:
                    continue
            await self.publish(core.step())
            if self.observer is not None:
                self.observer.stepped(core)
            self.last_progress = time.monotonic()
            steps += 1
            if steps % 16 == 0:
                await asyncio.sleep(0)  # let the subscribers' callbacks reach the inbox

    def _record(self, core: WorldCore, wall: float, aborted: str = "") -> dict:
        """The episode's record (module doc, 5); ``aborted``: why it stopped before its end."""
        config = core.config
        # counts since the previous episode ended (episode 0: since the run started, join included)
        count0, garbage0, handled0, since = self._counted
        lost_at = {str(i): t for i, t in sorted(self.lost_at.items()) if t >= since}
        garbage = {k: v - garbage0.get(k, 0) for k, v in sorted(self.bad.by_reason.items()) if v > garbage0.get(k, 0)}
        self._counted = (self.bad.count, dict(self.bad.by_reason), self.handled, time.monotonic())
        rejected = self._rejected_since_last(core)
        team_events, self.team_events = self.team_events, []
        rec = episode_record(
            core,
            self.run_id,
            wall,
            {
                "lost_at_mono": lost_at,
                "team_events": team_events,
                "garbage": self.bad.count - count0,
                "garbage_by_reason": garbage,
                "rejected": sum(rejected.values()),
                "rejected_by_reason": rejected,
                "messages_handled": self.handled - handled0,
                "auction_wall_s": self.auction_wall,
            },
        )
        if aborted:
            rec["aborted"] = aborted
        self.events(
            {
                "event": "episode_end",
                "episode": config.episode,
                "success": core.success,
                "mono": time.monotonic(),
                **({"aborted": aborted} if aborted else {}),
            }
        )
        log.info(
            "episode %d: success %.1f %% (%d/%d) in %.3f s",
            config.episode,
            core.success,
            rec["captured"],
            rec["total"],
            wall,
        )
        return rec


async def run_world(
    bus: Bus,
    run_id: str,
    scenarios: Sequence[Scenario],
    config: EpisodeConfig,
    n_defenders: int,
    settings: WorldSettings = WorldSettings(),
    events: Callable[[dict], None] | None = None,
    guard: Guard = Guard(),
    observer: WorldObserver | None = None,
) -> list[dict]:
    """Run ``scenarios`` as episodes 0, 1, ... (``config`` with ``episode`` replaced) and return
    their records (see ``episode_record``); writes them to ``settings.out_dir`` if set.

    ``events`` receives progress events (``joined``, ``episode_start``, ``kill_request``,
    ``episode_end``; each a dict with ``mono`` = ``time.monotonic()``). Always publishes
    ``Leave(role="world")`` at the end, also on errors; the caller closes the bus.
    ``guard`` seals every payload published and opens every payload heard (an
    authenticated run, ``protocol.auth``; the default passes payloads through).
    ``observer`` (a recording, ``WorldObserver``) is told of every step.
    """
    keys.validate_run_id(run_id)
    if config.sensing_zones not in MODE_OF_ZONES:
        raise ConfigError(f"sensing_zones must be one of {sorted(MODE_OF_ZONES)}, got {config.sensing_zones}")
    for sc in scenarios:
        if sc.n_defenders != n_defenders:
            raise ConfigError(f"scenario has {sc.n_defenders} defenders, the run expects {n_defenders}")
    out_dir = Path(settings.out_dir) if settings.out_dir else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    w = _World(
        bus,
        run_id,
        n_defenders,
        MODE_OF_ZONES[config.sensing_zones],
        config.config_digest,
        settings,
        events,
        guard,
        observer,
    )
    records: list[dict] = []

    async def body(inbox: Inbox) -> list[dict]:
        w.inbox = inbox
        await w.join()
        for e, sc in enumerate(scenarios):
            rec = None
            try:
                rec = await w.episode(sc, episode_config(config, e))
            except EpisodeTimeout:
                rec = w.aborted  # written too: every record the world has (module doc, 4)
                raise
            finally:
                if rec is not None:
                    records.append(rec)
                    if out_dir is not None:
                        (out_dir / f"episode_{e:04d}.json").write_text(json.dumps(rec, indent=1))
        return records

    async def farewell(error: BaseException | None) -> None:
        reason = "done" if error is None else f"error: {type(error).__name__}: {error}"[:256]
        await w.send(keys.world_key(run_id), Leave(role="world", sender=0, reason=reason))

    try:
        return await run_node(
            bus,
            [
                Listen("data", keys.to_world_wildcard(run_id)),
                Listen("live", keys.alive_wildcard(run_id, "defender"), liveliness=True),
            ],
            keys.alive_key(run_id, "world", 0),
            body,
            farewell=farewell,
        )
    finally:
        if out_dir is not None:
            (out_dir / "results.json").write_text(json.dumps(records, indent=1))
