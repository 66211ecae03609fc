"""The world of one episode as a sans-I/O state machine (messages in, messages out).

The same ``WorldCore`` runs inside the in-process runner and inside the world process
(``worldsim.node``); neither driver decides anything itself.

Episode flow (lock-step; see docs/protocol.md):

Outputs are typed: ``Broadcast(msg)`` (to everyone, on the world key), ``ToDefender(i,
msg)`` (one defender's observation), ``ToWatchers(msg)`` (a capture, on the captures key:
no process of the run hears it, since nothing a defender decides depends on it; a
watcher of the run does) and ``KillRequest(i)`` (a crash fault of the config is due: the
driver kills that defender, then reports ``defender_lost(i)``).
Phases (``WorldPhase``): IDLE -> AUCTION -> FLYING -> (AUCTION ...) -> ENDED;
the state of the decision under way is one ``Decision`` record.

1. ``start()`` emits ``EpisodeStart`` and opens the first decision at tick 0.
2. A decision sends every alive defender its ``Observation`` (what its sensing range of
   m zones covers, plus the auction's task universe and the alive set), then judges the
   CBBA rounds the defenders pace themselves. It ends the auction after round r
   (``AuctionEnd``) once every alive defender reported ``RoundDone`` with ``changed``
   false for each of the last ``quiet_rounds`` rounds up to r (1 + the channel's
   maximum delay in rounds, so a delayed bid can still land), or reported round r at
   all when r is the last round the cap allows. A defender reports such rounds, and a
   round it changed in only now and then (protocol version 4: such a round is no news
   to the world, which waits for the rounds after it; agents.node module doc, 8); a
   report with ``changed`` true only says that round cannot end the auction. The earliest
   round that meets the rule ends it: nobody plays on after such a round, so no later
   one can meet it first. RoundDones of rounds after the end, or of a decision a loss
   abandoned, are late (``late``, not rejections).
3. The plans are the ``path`` of each alive defender's RoundDone of the round the auction
   ended after (protocol version 5: no ``Plan`` message, no wait after ``AuctionEnd``); the
   world flies them (``worldsim.motion``) at once, one tick of ``tick_s`` simulated
   seconds per ``step()``, and publishes a ``Capture`` for every intruder caught (capture
   rule of worldsim.motion) to the run's watchers (protocol version 5: the defenders,
   which only checked them, no longer receive them).
4. A defender that dies (``defender_lost``) drops out: its plan is discarded and, at the
   next tick, a new decision re-auctions everything still in play among the survivors.
   One that comes back (``defender_rejoined``: a healed partition, a restarted process)
   is sent the episode's ``EpisodeStart`` on its own key at once and takes part from the
   next decision on; until then it hovers where it was lost.
   Decisions over time: with ``replan_s`` > 0 the world re-decides at the first tick
   boundary at least ``replan_s`` after the last decision, and with ``replan_on_sight``
   whenever some defender sees a live intruder it was never shown before (partial
   observation: defenders move, zones come into view); neither opens while the last
   decision's plans are still waiting to take effect (``round_s``). Crash faults
   (``EpisodeConfig.kills``) are decided here: the first ``step()`` at or after a kill
   time returns a ``KillRequest`` instead of advancing time.
5. After the last arrival the world publishes ``EpisodeEnd`` with the success % and the
   digest of the episode record (one sha256 digest per tick over positions and captures).

Real-time mode differs in two ways: its driver paces ``step()`` by the wall clock, and
``step()`` keeps running while an auction is under way (defenders keep flying their last
plans; a re-decision that falls due meanwhile waits for the current one to end), so
message latency costs simulated time.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from bisect import bisect_right
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from functools import cached_property
from typing import Annotated, Literal, Union

import msgspec
import numpy as np
from msgspec import Meta

from dpdp.protocol.channel import ChannelParams
from dpdp.protocol.errors import ConfigError
from dpdp.protocol.fields import FLOAT_MAX, Finite, Params, UInt64, from_doc, to_builtins
from dpdp.protocol.geometry import segment_centre, segment_of_angle
from dpdp.protocol.keys import KeyInfo
from dpdp.protocol.messages import AuctionEnd, Capture, EpisodeEnd, EpisodeStart, Message, Observation, RoundDone
from dpdp.protocol.rejections import Rejections, origin_problem

from .episode import success_percent
from .motion import Trajectory, captors, fly_chain
from .observation import live_intruders, observe, seen_intruders
from .scenario import Scenario, ScenarioDoc

__all__ = [
    "DEFAULT_REPLAN_S",
    "DEFAULT_TICK_S",
    "DEFAULT_REPLAN_ON_SIGHT",
    "EpisodeConfig",
    "episode_config",
    "WorldPhase",
    "Decision",
    "Broadcast",
    "ToWatchers",
    "ToDefender",
    "KillRequest",
    "WorldOutput",
    "WorldCore",
    "EpisodeRecord",
    "DecisionEntry",
    "POSITION_DECIMALS",
    "episode_doc",
]


#: Decisions over time used by default: every second; re-deciding also on first sightings
#: did not help on validation scenarios of seed 2 (``dpdp priority-sweep``,
#: results/priority_sweep.md), so it is off by default.
#: Simulated seconds per world tick.
DEFAULT_TICK_S = 0.1
DEFAULT_REPLAN_S = 1.0
DEFAULT_REPLAN_ON_SIGHT = False

_Kill = tuple[Annotated[int, Meta(ge=0)], Annotated[float, Meta(ge=0.0, le=FLOAT_MAX)]]


class EpisodeConfig(Params, frozen=True):
    """Parameters of one episode run by the world.

    Attributes:
        run_id: the run (in every key expression; no '/', '*', '$', '#', '?' or spaces).
        seed: run seed; every seeded stream (channel fates, ...) derives from it.
        episode: episode index within the run.
        sensing_zones: m, zones each defender observes (15 partial, 36 full).
        tick_s: simulated seconds per world tick.
        channel: the seeded channel model applied to defender-to-defender traffic.
        max_cbba_rounds: cap on CBBA rounds per decision.
        replan_s: re-decide every this many simulated seconds (0: only at the start and
            after a loss); decisions fall on tick boundaries.
        replan_on_sight: also re-decide when a defender sees an intruder for the first time.
        round_s: simulated seconds one CBBA round takes (message latency plus compute). The
            paper's auctions are instantaneous (0). With round_s > 0 the plans of a decision
            that took R rounds take effect at the first tick boundary at or after
            t_decision + R * round_s; until then defenders keep flying their previous plans
            (holding at first). This is how lock-step runs model latency in seconds.
        timing_mode: "lockstep" or "realtime".
        kills: crash faults ((defender, time_s), ...): the defender dies at the first tick
            boundary at or after time_s (s of simulated time) where the world is flying.
        absent: defenders dead from the start (killed in an earlier episode of the run;
            ``episode_config``).
        config_digest: digest of the full run configuration (recorded, sent in EpisodeStart).
    """

    run_id: Annotated[str, Meta(min_length=1, max_length=64)] = "local"
    seed: UInt64 = 0
    episode: Annotated[int, Meta(ge=0)] = 0
    sensing_zones: Annotated[int, Meta(ge=1)] = 15
    tick_s: Annotated[float, Meta(gt=0.0, le=FLOAT_MAX)] = DEFAULT_TICK_S
    channel: ChannelParams = msgspec.field(default_factory=ChannelParams)
    max_cbba_rounds: Annotated[int, Meta(ge=1, le=100_000)] = 100
    replan_s: Annotated[float, Meta(ge=0.0, lt=1e6)] = DEFAULT_REPLAN_S
    replan_on_sight: bool = DEFAULT_REPLAN_ON_SIGHT
    round_s: Annotated[float, Meta(ge=0.0, lt=1e6)] = 0.0
    timing_mode: Literal["lockstep", "realtime"] = "lockstep"
    kills: tuple[_Kill, ...] = ()
    absent: tuple[Annotated[int, Meta(ge=0)], ...] = ()
    config_digest: Annotated[str, Meta(max_length=128)] = ""

    @property
    def quiet_rounds(self) -> int:
        """Rounds without change that end an auction: 1 + the largest delay in rounds
        (``ChannelParams.quiet_rounds``)."""
        return self.channel.quiet_rounds


def episode_config(template: EpisodeConfig, episode: int) -> EpisodeConfig:
    """Episode ``episode`` of a run configured by ``template``: the crash faults happen in
    episode 0, and the defenders killed there stay dead (``absent``) in every later one,
    as the processes of a swarm do. The one rule for both drivers."""
    if episode == 0:
        return dataclasses.replace(template, episode=0)
    dead = sorted({i for i, _ in template.kills} | set(template.absent))
    return dataclasses.replace(template, episode=episode, kills=(), absent=tuple(dead))


@dataclass(frozen=True)
class Broadcast:
    """Publish ``msg`` to every process of the run (the world key)."""

    msg: Message


@dataclass(frozen=True)
class ToWatchers:
    """Publish ``msg`` (a Capture) for whoever watches the run (the captures key); no
    defender subscribes to it, and the in-process runner delivers it to nobody."""

    msg: Message


@dataclass(frozen=True)
class ToDefender:
    """Send ``msg`` (an Observation) to defender ``defender`` only."""

    defender: int
    msg: Message


@dataclass(frozen=True)
class KillRequest:
    """A crash fault of the config is due: kill ``defender`` now (at ``time_s``, ``tick``),
    then report it with ``defender_lost``."""

    defender: int
    tick: int
    time_s: float


WorldOutput = Union[Broadcast, ToWatchers, ToDefender, KillRequest]


class WorldPhase(Enum):
    IDLE = "idle"  # before start()
    AUCTION = "auction"  # observations sent, CBBA rounds under way
    FLYING = "flying"  # time may advance
    ENDED = "ended"


@dataclass
class Decision:
    """The decision under way: opened at ``tick`` (``time_s``) among ``alive``.

    ``auction_ids``: the intruders in play (the task universe every Observation names);
    ``round``: the round the auction ended after (0 until it ends); ``done``: RoundDone
    ``changed`` flags by round, by defender; ``paths``: their ``path`` fields, the same way
    (the plans are those of the round the auction ended after).
    """

    tick: int
    time_s: float
    alive: tuple[int, ...]
    auction_ids: tuple[int, ...] = ()
    round: int = 0
    done: dict[int, dict[int, bool]] = field(default_factory=dict)
    paths: dict[int, dict[int, tuple[int, ...]]] = field(default_factory=dict)

    @cached_property
    def universe(self) -> frozenset[int]:
        """``auction_ids`` as a set (a RoundDone's path must lie in it)."""
        return frozenset(self.auction_ids)

    def waiting_for(self, phase: WorldPhase, alive: list[int]) -> str:
        """Who the world waits for, in words (for timeouts)."""
        if phase is WorldPhase.AUCTION:
            if not self.done:
                return f"round_done of a quiet round from {list(alive)} (none reported yet)"
            r = max(self.done)
            quiet = [i for i in alive if self.done[r].get(i) is False]
            return (
                f"round_done of a quiet round: the latest reported, {r}, is quiet for {quiet}, "
                f"not (yet) for {[i for i in alive if i not in quiet]}"
            )
        return f"phase {phase.value}"


#: Defenders' angles in the record are rounded to this many decimals (1e-6 rad).
POSITION_DECIMALS = 6


@dataclass
class DecisionEntry:
    """One decision as it happened: opened at ``tick`` (``time_s`` s) among ``alive``;
    ``rounds`` CBBA rounds played (0: abandoned before its auction ended, after a loss);
    ``applied_tick``: the tick at whose start its plans took effect (-1: never);
    ``plans``: the chains flown from then on (after duplicate and stale tasks were removed),
    one per defender of ``alive`` that was still alive then, by defender id."""

    tick: int
    time_s: float
    alive: tuple[int, ...]
    rounds: int = 0
    applied_tick: int = -1
    plans: dict[int, tuple[int, ...]] = field(default_factory=dict)

    def to_doc(self) -> dict:
        return {
            "tick": self.tick,
            "time_s": self.time_s,
            "alive": list(self.alive),
            "rounds": self.rounds,
            "applied_tick": self.applied_tick,
            "plans": {str(i): list(p) for i, p in sorted(self.plans.items())},
        }


@dataclass
class EpisodeRecord:
    """What the episode did, enough on its own to replay it as a picture.

    ``tick_digests``: one sha256 digest per tick (angles, captors, alive set after the tick);
    ``captures``: (arrival time s, intruder, defender); ``misses``: (arrival time s, intruder)
    of every intruder that reached the perimeter uncaptured; ``plans``: the chains in effect
    at the end; ``decisions``: (tick, rounds played) per auction that ended; ``lost``:
    (tick, defender) per defender lost (tick 0 for defenders absent from the start);
    ``rejoined``: (tick, defender) per lost defender that came back (it takes part from the
    next decision on); ``alive_at_end``: the defenders alive when the episode ended (those
    that came back included). ``scenario``: the scenario as its file
    format (``Scenario.to_dict``); ``tick_s``: s per tick; ``positions[k]``: every defender's
    unwrapped angle (rad, rounded to ``POSITION_DECIMALS``) at t = k * tick_s, k = 0..ticks;
    ``decision_log``: every decision opened (``DecisionEntry``).

    ``digest()`` covers the tick digests, captures, decisions, losses, rejoins and final
    plans (the positions enter through the tick digests); it is what the drivers compare.
    """

    tick_digests: list[str] = field(default_factory=list)
    captures: list[tuple[float, int, int]] = field(default_factory=list)
    plans: dict[int, tuple[int, ...]] = field(default_factory=dict)
    decisions: list[tuple[int, int]] = field(default_factory=list)  # (tick, rounds played)
    lost: list[tuple[int, int]] = field(default_factory=list)  # (tick, defender)
    scenario: dict = field(default_factory=dict)
    tick_s: float = 0.1
    positions: list[tuple[float, ...]] = field(default_factory=list)
    misses: list[tuple[float, int]] = field(default_factory=list)
    decision_log: list[DecisionEntry] = field(default_factory=list)
    rejoined: list[tuple[int, int]] = field(default_factory=list)  # (tick, defender)
    alive_at_end: tuple[int, ...] = ()

    def digest(self) -> str:
        h = hashlib.sha256()
        for d in self.tick_digests:
            h.update(d.encode())
        for t, j, i in self.captures:
            h.update(f"{t!r}:{j}:{i};".encode())
        h.update(repr((self.decisions, self.lost, sorted(self.plans.items()))).encode())
        if self.rejoined:  # (absent from the digests of runs without rejoins, as before rejoins existed)
            h.update(repr(self.rejoined).encode())
        return h.hexdigest()[:32]

    def to_doc(self) -> dict:
        """The record as JSON-able lists and maps (the keys of an episode file)."""
        return {
            "scenario": self.scenario,
            "tick_s": self.tick_s,
            "tick_digests": list(self.tick_digests),
            "captures": [[t, j, i] for t, j, i in self.captures],
            "misses": [[t, j] for t, j in self.misses],
            "plans": {str(i): list(p) for i, p in sorted(self.plans.items())},
            "decisions": [list(d) for d in self.decisions],
            "decision_log": [d.to_doc() for d in self.decision_log],
            "lost": [list(x) for x in self.lost],
            "rejoined": [list(x) for x in self.rejoined],
            "alive_at_end": list(self.alive_at_end),
            "positions": [list(p) for p in self.positions],
        }

    @classmethod
    def from_doc(cls, doc: dict, where: str = "record") -> "EpisodeRecord":
        """The record of an episode file's keys (``to_doc``; other keys are ignored).

        Raises ``ConfigError`` naming the key for a missing key (a record written before
        records held the scenario and positions), a mistyped value, an intruder or defender
        id out of range, or positions that do not match the team or the ticks.
        """
        if not isinstance(doc, dict):
            raise ConfigError(f"{where}: expected an object, got {type(doc).__name__}")
        missing = [k for k in _RecordDoc.KEYS if k not in doc]
        if missing:
            raise ConfigError(f"{where}: missing key(s) {missing} (written by an older version? re-run it)")
        plans = doc["plans"]
        body = {k: doc[k] for k in _RecordDoc.KEYS if k != "plans"}
        for k, default in _RecordDoc.OPTIONAL.items():  # absent from files written before rejoins existed
            body[k] = doc.get(k, default)
        body["decision_log"] = (
            [
                dict(d, plans=_plan_pairs(d.get("plans"), f"{where}.decision_log[{n}].plans"))
                if isinstance(d, dict)
                else d
                for n, d in enumerate(doc["decision_log"])
            ]
            if isinstance(doc["decision_log"], list)
            else doc["decision_log"]
        )
        body["plans"] = _plan_pairs(plans, f"{where}.plans")
        r = from_doc(_RecordDoc, body, where)
        sc = r.scenario
        n, m = len(sc.defenders), len(sc.intruders)
        bad = (
            [f"captures[{k}]" for k, (_, j, i) in enumerate(r.captures) if not (0 <= j < m and 0 <= i < n)]
            + [f"misses[{k}]" for k, (_, j) in enumerate(r.misses) if not 0 <= j < m]
            + [f"lost[{k}]" for k, (_, i) in enumerate(r.lost) if not 0 <= i < n]
            + [f"rejoined[{k}]" for k, (_, i) in enumerate(r.rejoined) if not 0 <= i < n]
            + [f"alive_at_end[{k}]" for k, i in enumerate(r.alive_at_end) if not 0 <= i < n]
            + [f"positions[{k}]" for k, p in enumerate(r.positions) if len(p) != n]
        )
        if bad:
            raise ConfigError(f"{where}.{bad[0]}: id or length out of range for {n} defenders and {m} intruders")
        if len(r.positions) != len(r.tick_digests) + 1:
            raise ConfigError(
                f"{where}.positions: {len(r.positions)} rows for {len(r.tick_digests)} ticks (expected ticks + 1)"
            )
        return cls(
            tick_digests=list(r.tick_digests),
            captures=[tuple(c) for c in r.captures],
            plans={i: tuple(p) for i, p in r.plans},
            decisions=[tuple(d) for d in r.decisions],
            lost=[tuple(x) for x in r.lost],
            scenario=to_builtins(sc),
            tick_s=r.tick_s,
            positions=[tuple(p) for p in r.positions],
            misses=[tuple(x) for x in r.misses],
            decision_log=[
                DecisionEntry(d.tick, d.time_s, d.alive, d.rounds, d.applied_tick, dict(d.plans))
                for d in r.decision_log
            ],
            rejoined=[tuple(x) for x in r.rejoined],
            alive_at_end=tuple(r.alive_at_end),
        )


def _plan_pairs(plans, where: str):
    """{"<defender>": [intruder, ...]} -> [[defender, [intruder, ...]], ...] (the form ``_RecordDoc`` validates)."""
    if not isinstance(plans, dict):
        raise ConfigError(f"{where}: expected an object of defender id -> intruder ids")
    try:
        return sorted([int(k), v] for k, v in plans.items())
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: keys must be defender ids, got {sorted(map(str, plans))}") from None


_Id = Annotated[int, Meta(ge=0)]
_Time = Annotated[float, Meta(ge=0.0, le=FLOAT_MAX)]
_Plans = tuple[tuple[_Id, tuple[_Id, ...]], ...]


class _DecisionDoc(Params, frozen=True):
    tick: _Id
    time_s: _Time
    alive: tuple[_Id, ...]
    rounds: _Id
    applied_tick: Annotated[int, Meta(ge=-1)]
    plans: _Plans


class _RecordDoc(Params, frozen=True):
    """The fields of ``EpisodeRecord.to_doc`` (plans as [defender, chain] pairs)."""

    KEYS = (
        "scenario",
        "tick_s",
        "tick_digests",
        "captures",
        "misses",
        "plans",
        "decisions",
        "decision_log",
        "lost",
        "positions",
    )
    scenario: ScenarioDoc
    tick_s: Annotated[float, Meta(gt=0.0, le=FLOAT_MAX)]
    tick_digests: tuple[str, ...]
    captures: tuple[tuple[_Time, _Id, _Id], ...]
    misses: tuple[tuple[_Time, _Id], ...]
    plans: _Plans
    decisions: tuple[tuple[_Id, _Id], ...]
    decision_log: tuple[_DecisionDoc, ...]
    lost: tuple[tuple[_Id, _Id], ...]
    positions: tuple[tuple[Finite, ...], ...]
    rejoined: tuple[tuple[_Id, _Id], ...] = ()
    alive_at_end: tuple[_Id, ...] = ()
    OPTIONAL = {"rejoined": [], "alive_at_end": []}


def episode_doc(core: WorldCore) -> dict:
    """The driver-independent part of an episode file: run, config, outcome and the record
    (``EpisodeRecord.to_doc``). Both drivers write this (the world process adds wall-clock
    measurements), so the same lock-step run gives the same document."""
    rec = core.record
    return {
        "run_id": core.config.run_id,
        "episode": core.config.episode,
        "seed": core.config.seed,
        "config": dataclasses.asdict(core.config),
        "n_defenders": core.scenario.n_defenders,
        "success": core.success,
        "captured": int((core.captor >= 0).sum()),
        "total": core.scenario.n_intruders,
        "ended": core.ended,
        "record_digest": rec.digest(),
        **rec.to_doc(),
    }


class WorldCore:
    """One episode's world. Feed it messages with ``handle``; call ``step`` when ``ready``."""

    def __init__(self, scenario: Scenario, config: EpisodeConfig) -> None:
        if not 1 <= config.sensing_zones <= scenario.n_segments:
            raise ConfigError(f"sensing_zones must be in 1..{scenario.n_segments}, got {config.sensing_zones}")
        self.scenario = scenario
        self.config = config
        n = scenario.n_defenders
        ids = list(range(n))
        for i in [k for k, _ in config.kills] + list(config.absent):
            if i >= n:
                raise ConfigError(f"kills / absent: no defender {i} in a team of {n}")
        self.alive: list[int] = [i for i in ids if i not in config.absent]
        self.tick = 0
        self.time = 0.0
        self.n_ticks = max(
            1, math.ceil((float(scenario.arrival_times.max()) if scenario.n_intruders else 0.0) / config.tick_s - 1e-9)
        )
        self.resolved = np.zeros(scenario.n_intruders, bool)  # captured or arrived
        self._all_resolved = False  # resolved.all(), kept by step (an empty scenario never asks)
        # the arrival times in order (NaN never arrives): a tick with none skips the capture check
        self._arrivals = sorted(t for t in scenario.arrival_times.tolist() if t == t)
        self.captor = np.full(scenario.n_intruders, -1, np.int64)
        self.traj: dict[int, Trajectory] = {
            i: fly_chain(
                float(segment_centre(scenario.defenders[i], scenario.n_segments)),
                0.0,
                [],
                [],
                scenario.defender_speed,
                scenario.n_segments,
            )
            for i in ids
        }
        self.record = EpisodeRecord(scenario=scenario.to_dict(), tick_s=config.tick_s)
        self.record.lost.extend((0, i) for i in sorted(set(config.absent)))
        self._record_positions()
        self.phase = WorldPhase.IDLE
        self.decision: Decision | None = None
        self._kills = sorted((float(t), int(i)) for i, t in config.kills)  # not yet requested
        self.shown: dict[int, set[int]] = {i: set() for i in ids}  # intruders each defender was shown
        self._replan_pending = False
        self._pending: dict[int, tuple[int, ...]] | None = None  # agreed plans not yet in effect
        self._apply_at = 0.0
        self.rejections = Rejections()  # defender messages dropped by a check, by reason
        self.late = 0  # RoundDones of rounds played after their auction ended (not rejections)
        self._ended: dict[int, int] = {}  # tick -> the round its auction ended after
        self._returning: set[int] = set()  # lost defenders back, taking part from the next decision
        self._start: EpisodeStart | None = None

    # ------------------------------------------------------------------ queries

    @property
    def ended(self) -> bool:
        return self.phase is WorldPhase.ENDED

    @property
    def ready(self) -> bool:
        """True when ``step()`` may advance time: when the world waits for nobody, and in
        real-time mode also while an auction runs (defenders keep flying their last plans)."""
        if self.phase is WorldPhase.FLYING:
            return True
        return self.config.timing_mode == "realtime" and self.phase is WorldPhase.AUCTION

    @property
    def round(self) -> int:
        """The CBBA round of the decision under way (0 before the first decision)."""
        return self.decision.round if self.decision is not None else 0

    def waiting_for(self) -> str:
        """Who the world waits for, in words (for timeouts)."""
        if self.decision is None:
            return f"phase {self.phase.value}"
        return self.decision.waiting_for(self.phase, self.alive)

    def angle(self, i: int, t: float) -> float:
        return self.traj[i].angle_at1(float(t))

    def segment(self, i: int, t: float) -> int:
        return int(segment_of_angle(self.angle(i, t), self.scenario.n_segments))

    # ------------------------------------------------------------------ messages

    def start(self) -> list[WorldOutput]:
        if self.phase is not WorldPhase.IDLE:
            raise RuntimeError("start() called twice")
        sc, cfg = self.scenario, self.config
        start = EpisodeStart(
            run_id=cfg.run_id,
            episode=cfg.episode,
            seed=cfg.seed,
            config_digest=cfg.config_digest,
            n_defenders=sc.n_defenders,
            n_segments=sc.n_segments,
            defender_speed=sc.defender_speed,
            tick_s=cfg.tick_s,
            channel=cfg.channel,
            max_cbba_rounds=cfg.max_cbba_rounds,
            timing_mode=cfg.timing_mode,
            alive=tuple(self.alive),
        )
        self._start = start
        return [Broadcast(start)] + self._open_decision()

    def _record_positions(self, angles: Sequence[float] | None = None) -> None:
        """Append every defender's angle now (``angles``: those, by defender id, when known)."""
        if angles is None:
            angles = [self.angle(i, self.time) for i in sorted(self.traj)]
        self.record.positions.append(tuple(round(a, POSITION_DECIMALS) for a in angles))

    def angles(self) -> dict[int, float]:
        """Every defender's angle now, rad (unwrapped)."""
        return {i: self.angle(i, self.time) for i in sorted(self.traj)}

    def observation(
        self, i: int, angles: Mapping[int, float] | None = None, live: np.ndarray | None = None
    ) -> Observation:
        """What defender i senses now (``worldsim.observation.observe``; ``angles``: ``angles()``,
        ``live``: the live intruders, when the caller has them)."""
        return observe(
            self.scenario,
            self.config.sensing_zones,
            self.time,
            self.angles() if angles is None else angles,
            self.alive,
            self.resolved,
            i,
            self.config.episode,
            self.tick,
            live,
        )

    def snapshot(self) -> tuple[Scenario, list[int], np.ndarray]:
        """The episode from now on as a scenario for a central solver: the alive defenders at
        their angles, the live intruders with arrival times counted from now. Returns it,
        the alive defender ids (its defender rows) and the live intruder ids (its intruders)."""
        sc = self.scenario
        live = live_intruders(sc, self.time, self.resolved)
        alive = list(self.alive)
        angles = np.array([self.angle(i, self.time) for i in alive], dtype=np.float64)
        state = Scenario(
            sc.n_segments,
            sc.defender_speed,
            segment_of_angle(angles, sc.n_segments).astype(np.int64),
            sc.intruder_segments[live],
            sc.arrival_times[live] - self.time,
            start_angles=angles,
        )
        return state, alive, live

    def _first_sightings(self) -> bool:
        """True when some alive defender sees a live intruder it was never shown."""
        live = live_intruders(self.scenario, self.time, self.resolved)
        m = self.config.sensing_zones
        return any(
            not set(seen_intruders(self.scenario, self.angle(i, self.time), m, live).tolist()) <= self.shown[i]
            for i in self.alive
        )

    def _open_decision(self) -> list[WorldOutput]:
        self._replan_pending = False
        if self._returning:
            self.alive = sorted(set(self.alive) | self._returning)
            self._returning.clear()
        if not self.alive:
            self.phase = WorldPhase.FLYING
            return []
        self.phase = WorldPhase.AUCTION
        self._pending = None
        live = live_intruders(self.scenario, self.time, self.resolved)
        self.decision = Decision(
            tick=self.tick, time_s=self.time, alive=tuple(self.alive), auction_ids=tuple(live.tolist())
        )
        self.record.decision_log.append(DecisionEntry(self.tick, self.time, tuple(self.alive)))
        out: list[WorldOutput] = []
        angles = self.angles()
        for i in self.alive:
            obs = self.observation(i, angles, live)
            self.shown[i].update([seen[0] for seen in obs.intruders])
            out.append(ToDefender(i, obs))
        return out

    def handle(self, msg: Message, origin: KeyInfo | None = None) -> list[WorldOutput]:
        """Process a defender's message (``origin``: the key it came on, None when the driver
        routes messages itself). Every field is checked against the episode first
        (docs/protocol.md §9); a message that fails is dropped and counted in
        ``rejections``; nothing a defender sends raises out of here."""
        try:
            return self._handle(msg, origin)
        except Exception as exc:  # noqa: BLE001 - last resort: every check should have caught it
            self.rejections.last_error = f"{type(msg).__name__}: {type(exc).__name__}: {exc}"
            return self.rejections.add("internal_error")

    def _problem(self, msg: RoundDone) -> str | None:
        """A RoundDone of this episode, from a live team member, of the decision under way
        (its tick; a round after the end of an earlier one is late)."""
        d = self.decision
        if msg.episode < self.config.episode:
            return "stale_episode"
        if msg.episode > self.config.episode:
            return "future_episode"
        if msg.sender >= self.scenario.n_defenders or msg.sender not in self.alive:
            return "unknown_defender"
        if d is None:
            return "out_of_turn"
        if msg.tick < d.tick:
            return "late" if msg.round > self._ended.get(msg.tick, 1 << 62) else "stale_tick"
        if msg.tick > d.tick:
            return "future_tick"
        return None

    def _handle(self, msg: Message, origin: KeyInfo | None) -> list[WorldOutput]:
        reject = self.rejections.add
        problem = origin_problem(msg, origin)
        if problem is not None:
            return reject(problem)
        if not isinstance(msg, RoundDone):
            return reject("wrong_key")  # Hello / Leave are the node's; the rest are not the world's to hear
        problem = self._problem(msg)
        if problem == "late":
            self.late += 1
            return []
        if problem is not None:
            return reject(problem)
        d = self.decision
        if msg.round >= self.config.max_cbba_rounds:
            return reject("future_round")
        if d.tick in self._ended and msg.round > self._ended[d.tick]:
            self.late += 1  # played on before it heard the end
            return []
        if msg.sender in d.done.get(msg.round, {}):
            return reject("duplicate")
        if self.phase is not WorldPhase.AUCTION:
            return reject("out_of_turn")  # the decision was abandoned (a loss)
        if not d.universe.issuperset(msg.path):
            return reject("unknown_intruder")
        d.done.setdefault(msg.round, {})[msg.sender] = msg.changed
        d.paths.setdefault(msg.round, {})[msg.sender] = tuple(msg.path)
        return self._maybe_end_auction()

    def _maybe_end_auction(self) -> list[WorldOutput]:
        """End the auction after the earliest round the reports allow (module doc, 2): the
        last ``quiet_rounds`` rounds up to it quiet for every alive defender, or it is the
        cap's last round and every alive defender reported it. Either way every alive
        defender reported that round, so its paths are the plans, flown at once (3)."""
        d, q, cap = self.decision, self.config.quiet_rounds, self.config.max_cbba_rounds
        if not self.alive:
            return []

        def quiet(k: int) -> bool:
            flags = d.done.get(k, {})
            return all(flags.get(i) is False for i in self.alive)

        for r in sorted(d.done):
            capped = r + 1 >= cap and all(i in d.done[r] for i in self.alive)
            if capped or (r + 1 >= q and all(quiet(k) for k in range(r - q + 1, r + 1))):
                d.round = r
                self._ended[d.tick] = r
                self.record.decisions.append((d.tick, r + 1))
                self.record.decision_log[-1].rounds = r + 1
                self._fly({i: d.paths[r][i] for i in self.alive}, rounds=r + 1)
                return [Broadcast(AuctionEnd(episode=self.config.episode, tick=d.tick, round=r))]
        return []

    def _fly(self, plans: dict[int, tuple[int, ...]], rounds: int) -> None:
        """The decision's plans take effect after its ``rounds`` rounds of ``round_s`` (at
        once with the default 0)."""
        self.phase = WorldPhase.FLYING
        self._apply_at = self.decision.time_s + rounds * self.config.round_s
        self._pending = plans
        if self._apply_at <= self.time + 1e-12:
            self._apply_plans()

    def _apply_plans(self) -> None:
        sc = self.scenario
        plans, self._pending = self._pending, None
        entry = self.record.decision_log[-1]
        entry.applied_tick = self.tick
        taken: set[int] = set()
        for i in self.alive:  # sorted; a task claimed twice goes to the lower id
            chain = [j for j in plans[i] if 0 <= j < sc.n_intruders and not self.resolved[j] and j not in taken]
            taken.update(chain)
            chain.sort(key=lambda j: (sc.arrival_times[j], j))
            self.record.plans[i] = tuple(chain)
            entry.plans[i] = tuple(chain)
            idx = np.asarray(chain, dtype=np.int64)
            self.traj[i] = fly_chain(
                self.angle(i, self.time),
                self.time,
                sc.intruder_segments[idx],
                sc.arrival_times[idx],
                sc.defender_speed,
                sc.n_segments,
            )

    def defender_lost(self, i: int) -> list[WorldOutput]:
        """Defender i died: it stops, its plan is void, survivors re-decide at the next tick."""
        if i in self._returning and not self.ended:  # back, and lost again before it took part
            self._returning.discard(i)
            self.record.lost.append((self.tick, i))
            return []
        if i not in self.alive or self.ended:
            return []
        self.alive.remove(i)
        self.traj[i] = fly_chain(
            self.angle(i, self.time), self.time, [], [], self.scenario.defender_speed, self.scenario.n_segments
        )
        self.record.lost.append((self.tick, i))
        self.record.plans.pop(i, None)
        if self._pending is not None:
            self._pending.pop(i, None)
        if self.phase is WorldPhase.AUCTION:
            self.phase = WorldPhase.FLYING  # abandon this decision; re-decide after one tick
            if self.decision.tick not in self._ended:
                self._ended[self.decision.tick] = -1  # the rounds still reported are late
        self._replan_pending = True
        return []

    def defender_rejoined(self, i: int) -> list[WorldOutput]:
        """Lost defender i is back (a healed partition, a restarted process): it is sent this
        episode's ``EpisodeStart`` on its own key (the alive set: the defenders alive now and
        it) and takes part from the next decision on, which opens at the next tick, or when
        the decision under way has ended. Nothing for a defender that is alive, unknown, or
        back already, or once the episode has ended."""
        if (
            self.ended
            or self._start is None
            or not 0 <= i < self.scenario.n_defenders
            or i in self.alive
            or i in self._returning
        ):
            return []
        self._returning.add(i)
        self.record.rejoined.append((self.tick, i))
        self._replan_pending = True
        return [ToDefender(i, dataclasses.replace(self._start, alive=tuple(sorted({*self.alive, i}))))]

    def catch_up(self, i: int) -> list[WorldOutput]:
        """The catch-up ``EpisodeStart`` again for defender i, back and not yet in a
        decision (its Hello came again: the first copy may be lost); nothing otherwise."""
        if self.ended or self._start is None or i not in self._returning:
            return []
        return [ToDefender(i, dataclasses.replace(self._start, alive=tuple(sorted({*self.alive, i}))))]

    def silent_members(self, unheard: Collection[int] = ()) -> list[int]:
        """Whom an auction that stopped moving waits on, as far as the world can tell (it
        hears no peer message): the alive defenders that reported fewer rounds of it than
        the others; else those readmitted that were not heard since (``unheard``); else
        every alive defender (nothing tells them apart: all are let go, and those still
        playing come back by saying Hello again). Pure; the node declares them lost at its
        round deadline."""
        d = self.decision
        if self.phase is not WorldPhase.AUCTION or d is None or not self.alive:
            return []
        count = {i: sum(1 for r in d.done.values() if i in r) for i in self.alive}
        fewest = min(count.values())
        if fewest < max(count.values()):
            return [i for i in self.alive if count[i] == fewest]
        fresh = [i for i in self.alive if i in unheard]
        return fresh or list(self.alive)

    @property
    def returning(self) -> frozenset[int]:
        """Defenders readmitted that take part from the next decision."""
        return frozenset(self._returning)

    # ------------------------------------------------------------------ time

    def step(self) -> list[WorldOutput]:
        """Advance one tick: captures in (t, t + tick_s], then a new decision or the end.

        If a crash fault of the config is due (kill time <= now), returns its
        ``KillRequest`` instead and does not advance; the driver kills the defender.
        """
        if not self.ready:
            raise RuntimeError(f"world not ready to step (phase {self.phase.value})")
        due_kills = []
        while self._kills and self._kills[0][0] <= self.time + 1e-12:
            _, i = self._kills.pop(0)
            if i in self.alive:
                due_kills.append(KillRequest(i, self.tick, self.time))
        if due_kills:
            return due_kills
        sc, cfg = self.scenario, self.config
        t0, t1 = self.time, (self.tick + 1) * cfg.tick_s
        out: list[WorldOutput] = []
        captures: list[tuple[int, int]] = []
        k = bisect_right(self._arrivals, t0)
        if k < len(self._arrivals) and self._arrivals[k] <= t1:  # else no arrival in (t0, t1]: nothing to capture
            due = np.flatnonzero(~self.resolved & (sc.arrival_times > t0) & (sc.arrival_times <= t1))
            due = due[np.lexsort((due, sc.arrival_times[due]))]
            alive = np.array(self.alive, dtype=np.int64)
            angles = np.array([self.traj[i].angle_at(sc.arrival_times[due]) for i in self.alive]).reshape(
                alive.size, due.size
            )
            who = captors(angles, sc.intruder_segments[due], sc.n_segments)
            self.resolved[due] = True
            self._all_resolved = bool(self.resolved.all())  # resolved changes only here
            captures = list(zip(due.tolist(), who.tolist()))
        for j, row in captures:
            if row < 0:
                self.record.misses.append((float(sc.arrival_times[j]), j))
            else:
                tj, i = float(sc.arrival_times[j]), int(alive[row])
                self.captor[j] = i
                self.record.captures.append((tj, j, i))
                out.append(
                    ToWatchers(Capture(episode=cfg.episode, tick=self.tick, time_s=tj, intruder_id=j, defender_id=i))
                )
        self.tick += 1
        self.time = t1
        if self._pending is not None and self._apply_at <= t1 + 1e-12:
            self._apply_plans()
        now = [self.angle(i, t1) for i in sorted(self.traj)]
        h = hashlib.sha256(
            np.array(now, dtype=np.float64).tobytes() + self.captor.tobytes() + np.array(self.alive, np.int64).tobytes()
        )
        self.record.tick_digests.append(h.hexdigest()[:16])
        self._record_positions(now)
        if self.tick >= self.n_ticks or (sc.n_intruders and self._all_resolved):
            return out + self._end()
        if self.phase is WorldPhase.FLYING:
            # a periodic or sighting decision waits until the agreed plans are in effect (with
            # round_s > 0 they take effect late); a loss re-decides at once
            settled = self._pending is None
            last = self.decision.time_s if self.decision is not None else 0.0
            periodic = settled and cfg.replan_s > 0 and self.time >= last + cfg.replan_s - 1e-9
            sighted = settled and cfg.replan_on_sight and self._first_sightings()
            if self._replan_pending or periodic or sighted:
                out += self._open_decision()
        return out

    def _end(self) -> list[WorldOutput]:
        self.phase = WorldPhase.ENDED
        self.record.alive_at_end = tuple(sorted({*self.alive, *self._returning}))
        total = self.scenario.n_intruders
        captured = int((self.captor >= 0).sum())
        return [
            Broadcast(
                EpisodeEnd(
                    episode=self.config.episode,
                    captured=captured,
                    total=total,
                    success_percent=success_percent(captured, total),
                    record_digest=self.record.digest(),
                )
            )
        ]

    @property
    def success(self) -> float:
        return success_percent(int((self.captor >= 0).sum()), self.scenario.n_intruders)
