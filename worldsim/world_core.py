"""The world of one episode as a sans-I/O state machine (messages in, messages out).

The same ``WorldCore`` runs inside the in-process runner and inside the world process
(``worldsim.node``); neither driver decides anything itself.

Episode flow (lock-step; see docs/protocol.md):

1. ``start()`` emits ``EpisodeStart`` and opens the first decision at tick 0.
2. A decision sends every alive defender its ``Observation`` (what its sensing range of
   m zones covers, plus the auction's task universe and the alive set), then acts as the
   CBBA round barrier: when every alive defender reported ``RoundDone`` for round r, it
   ends the auction (``AuctionEnd``) if nobody changed in the last ``quiet_rounds``
   rounds (1 + the channel's maximum delay in rounds, so a delayed bid can still land)
   or the round cap is reached, else it starts round r+1 (``RoundGo``).
3. When every alive defender sent its ``Plan``, the world flies the plans
   (``worldsim.motion``), one tick of ``tick_s`` simulated seconds per ``step()``, and
   publishes a ``Capture`` for every intruder caught (capture rule of worldsim.motion).
4. A defender that dies (``defender_lost``) drops out: its plan is discarded and, at the
   next tick, a new decision re-auctions everything still in play among the survivors.
   ``replan_every`` > 0 also re-decides every that many ticks.
5. After the last arrival the world publishes ``EpisodeEnd`` with the success % and the
   digest of the episode record (one sha256 digest per tick over positions and captures).

Real-time mode differs in two ways: its driver paces ``step()`` by the wall clock, and
``step()`` keeps running while an auction is under way (defenders keep flying their last
plans; a re-decision that falls due meanwhile waits for the current one to end), so
message latency costs simulated time.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from protocol.channel import ChannelParams
from protocol.geometry import segment_centre, segment_of_angle, segment_zone
from protocol.messages import (AuctionEnd, Capture, EpisodeEnd, EpisodeStart, Message, Observation, Plan,
                               RoundDone, RoundGo)

from .episode import success_percent
from .motion import Trajectory, captors, fly_chain
from protocol.errors import ConfigError
from .scenario import Scenario

__all__ = ["DEFAULT_ALPHA", "EpisodeConfig", "Outgoing", "WorldCore", "EpisodeRecord"]


#: Neighbour-effect weight used by default: the best of ``dpdp alpha-sweep --seed 2``
#: (validation scenarios, both observation modes; results/alpha_sweep.md).
DEFAULT_ALPHA = 1.0


@dataclass(frozen=True)
class EpisodeConfig:
    """Parameters of one episode run by the world.

    Attributes:
        run_id: the run (in every key expression; no '/', '*', '$', '#', '?' or spaces).
        seed: run seed; every seeded stream (channel fates, ...) derives from it.
        episode: episode index within the run.
        sensing_zones: m, zones each defender observes (15 partial, 36 full).
        tick_s: simulated seconds per world tick.
        channel: the seeded channel model applied to defender-to-defender traffic.
        max_cbba_rounds: cap on CBBA rounds per decision.
        alpha: the neighbour-effect weight (paper, eq. l_eff), in [0, 1].
        replan_every: re-decide every this many ticks (0: only at the start and after a loss).
        round_s: simulated seconds one CBBA round takes (message latency plus compute). The
            paper's auctions are instantaneous (0). With round_s > 0 the plans of a decision
            that took R rounds take effect at the first tick boundary at or after
            t_decision + R * round_s; until then defenders keep flying their previous plans
            (holding at first). This is how lock-step runs model latency in seconds.
        timing_mode: "lockstep" or "realtime".
        config_digest: digest of the full run configuration (recorded, sent in EpisodeStart).
    """

    run_id: str = "local"
    seed: int = 0
    episode: int = 0
    sensing_zones: int = 15
    tick_s: float = 0.1
    channel: ChannelParams = field(default_factory=ChannelParams)
    max_cbba_rounds: int = 100
    alpha: float = DEFAULT_ALPHA
    replan_every: int = 0
    round_s: float = 0.0
    timing_mode: str = "lockstep"
    config_digest: str = ""

    def __post_init__(self) -> None:
        if not self.tick_s > 0:
            raise ConfigError(f"tick_s must be > 0 s, got {self.tick_s}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ConfigError(f"alpha must be in [0, 1], got {self.alpha}")
        if self.max_cbba_rounds < 1:
            raise ConfigError(f"max_cbba_rounds must be >= 1, got {self.max_cbba_rounds}")
        if self.timing_mode not in ("lockstep", "realtime"):
            raise ConfigError(f"timing_mode must be 'lockstep' or 'realtime', got {self.timing_mode!r}")
        if not 0.0 <= self.round_s < 1e6:
            raise ConfigError(f"round_s must be >= 0 s, got {self.round_s}")
        if self.replan_every < 0:
            raise ConfigError(f"replan_every must be >= 0, got {self.replan_every}")

    @property
    def quiet_rounds(self) -> int:
        """Rounds without change that end an auction: 1 + the largest delay in rounds."""
        links = [self.channel.default_link] + [lp for _, lp in self.channel.per_link]
        return 1 + max(lp.latency_rounds if lp.latency_kind != "none" else 0 for lp in links)


@dataclass(frozen=True)
class Outgoing:
    """A message to publish: ``to`` is "world" (broadcast) or "obs" (one defender, ``target``)."""

    to: str
    msg: Message
    target: int = -1


@dataclass
class EpisodeRecord:
    """What the episode did: per-tick digests, captures (time, intruder, defender), plans."""

    tick_digests: list[str] = field(default_factory=list)
    captures: list[tuple[float, int, int]] = field(default_factory=list)
    plans: dict[int, tuple[int, ...]] = field(default_factory=dict)
    decisions: list[tuple[int, int]] = field(default_factory=list)  # (tick, rounds played)
    lost: list[tuple[int, int]] = field(default_factory=list)  # (tick, defender)

    def digest(self) -> str:
        h = hashlib.sha256()
        for d in self.tick_digests:
            h.update(d.encode())
        for t, j, i in self.captures:
            h.update(f"{t!r}:{j}:{i};".encode())
        h.update(repr((self.decisions, self.lost, sorted(self.plans.items()))).encode())
        return h.hexdigest()[:32]


class WorldCore:
    """One episode's world. Feed it messages with ``handle``; call ``step`` when ``ready``."""

    def __init__(self, scenario: Scenario, config: EpisodeConfig, defender_ids: list[int] | None = None) -> None:
        if not 1 <= config.sensing_zones <= scenario.n_segments:
            raise ConfigError(f"sensing_zones must be in 1..{scenario.n_segments}, got {config.sensing_zones}")
        self.scenario = scenario
        self.config = config
        n = scenario.n_defenders
        ids = list(range(n)) if defender_ids is None else sorted(defender_ids)
        if ids != list(range(n)):
            raise ConfigError(f"defender ids must be 0..{n - 1}, got {ids}")
        self.alive: list[int] = ids
        self.tick = 0
        self.time = 0.0
        self.n_ticks = max(1, math.ceil((float(scenario.arrival_times.max()) if scenario.n_intruders else 0.0)
                                        / config.tick_s - 1e-9))
        self.resolved = np.zeros(scenario.n_intruders, bool)  # captured or arrived
        self.captor = np.full(scenario.n_intruders, -1, np.int64)
        self.traj: dict[int, Trajectory] = {
            i: fly_chain(float(segment_centre(scenario.defenders[i], scenario.n_segments)), 0.0, [], [],
                         scenario.defender_speed, scenario.n_segments) for i in ids}
        self.record = EpisodeRecord()
        self.phase = "idle"  # idle -> auction -> planning -> flying -> ended
        self.round = 0
        self._done: dict[int, bool] = {}
        self._quiet = 0
        self._plans: dict[int, tuple[int, ...]] = {}
        self._replan_pending = False
        self._last_decision_tick = 0
        self._decision_time = 0.0
        self._pending: dict[int, tuple[int, ...]] | None = None
        self._apply_at = 0.0

    # ------------------------------------------------------------------ queries

    @property
    def ended(self) -> bool:
        return self.phase == "ended"

    @property
    def ready(self) -> bool:
        """True when ``step()`` may advance time: when the world waits for nobody, and in
        real-time mode also while an auction runs (defenders keep flying their last plans)."""
        if self.phase == "flying":
            return True
        return self.config.timing_mode == "realtime" and self.phase in ("auction", "planning")

    def angle(self, i: int, t: float) -> float:
        return float(self.traj[i].angle_at(t))

    def segment(self, i: int, t: float) -> int:
        return int(segment_of_angle(self.angle(i, t), self.scenario.n_segments))

    # ------------------------------------------------------------------ messages

    def start(self) -> list[Outgoing]:
        sc, cfg = self.scenario, self.config
        start = EpisodeStart(
            run_id=cfg.run_id, episode=cfg.episode, seed=cfg.seed, config_digest=cfg.config_digest,
            n_defenders=sc.n_defenders, n_segments=sc.n_segments, defender_speed=sc.defender_speed,
            tick_s=cfg.tick_s, channel=cfg.channel, max_cbba_rounds=cfg.max_cbba_rounds, alpha=cfg.alpha,
            timing_mode=cfg.timing_mode, alive=tuple(self.alive))
        return [Outgoing("world", start)] + self._open_decision()

    def observation(self, i: int) -> Observation:
        """What defender i senses now: its own segment, defenders and live intruders in its zones."""
        sc, m = self.scenario, self.config.sensing_zones
        own = self.segment(i, self.time)
        others = tuple((j, self.segment(j, self.time)) for j in self.alive if j != i)
        seen_d = tuple((j, s) for j, s in others if segment_zone(own, s, m, sc.n_segments) >= 0)
        live = np.flatnonzero(~self.resolved & (sc.arrival_times > self.time))
        zones = segment_zone(own, sc.intruder_segments[live], m, sc.n_segments) if live.size else np.zeros(0)
        seen_i = tuple((int(j), int(sc.intruder_segments[j]), float(sc.arrival_times[j] - self.time))
                       for j, z in zip(live.tolist(), np.atleast_1d(zones).tolist()) if z >= 0)
        return Observation(episode=self.config.episode, tick=self.tick, time_s=self.time, defender_id=i,
                           own_segment=own, defenders=seen_d, intruders=seen_i,
                           auction_ids=tuple(int(j) for j in live), alive=tuple(self.alive))

    def _open_decision(self) -> list[Outgoing]:
        if not self.alive:
            self.phase = "flying"
            return []
        self.phase = "auction"
        self.round = 0
        self._quiet = 0
        self._done = {}
        self._plans = {}
        self._replan_pending = False
        self._pending = None
        self._last_decision_tick = self.tick
        self._decision_time = self.time
        return [Outgoing("obs", self.observation(i), i) for i in self.alive]

    def _current(self, msg) -> bool:
        return (msg.episode == self.config.episode and msg.tick == self._last_decision_tick
                and msg.sender in self.alive)

    def handle(self, msg: Message) -> list[Outgoing]:
        """Process a defender's message; stale or unexpected ones are ignored (returns [])."""
        if isinstance(msg, RoundDone) and self.phase == "auction" and self._current(msg) and msg.round == self.round:
            self._done[msg.sender] = msg.changed
            return self._maybe_next_round()
        if isinstance(msg, Plan) and self.phase == "planning" and self._current(msg):
            self._plans[msg.sender] = tuple(msg.intruder_ids)
            return self._maybe_fly()
        return []

    def _maybe_next_round(self) -> list[Outgoing]:
        if any(i not in self._done for i in self.alive):
            return []
        changed = any(self._done[i] for i in self.alive)
        self._quiet = 0 if changed else self._quiet + 1
        ep, tick = self.config.episode, self._last_decision_tick
        if self._quiet >= self.config.quiet_rounds or self.round + 1 >= self.config.max_cbba_rounds:
            self.phase = "planning"
            self.record.decisions.append((tick, self.round + 1))
            return [Outgoing("world", AuctionEnd(episode=ep, tick=tick, round=self.round))]
        self.round += 1
        self._done = {}
        return [Outgoing("world", RoundGo(episode=ep, tick=tick, round=self.round))]

    def _maybe_fly(self) -> list[Outgoing]:
        if any(i not in self._plans for i in self.alive):
            return []
        self.phase = "flying"
        rounds = self.record.decisions[-1][1] if self.record.decisions else 0
        self._apply_at = self._decision_time + rounds * self.config.round_s
        self._pending = dict(self._plans)
        if self._apply_at <= self.time + 1e-12:
            self._apply_plans()
        return []

    def _apply_plans(self) -> None:
        sc = self.scenario
        plans, self._pending = self._pending, None
        taken: set[int] = set()
        for i in self.alive:  # sorted; a task claimed twice goes to the lower id
            chain = [j for j in plans[i] if 0 <= j < sc.n_intruders and not self.resolved[j] and j not in taken]
            taken.update(chain)
            chain.sort(key=lambda j: (sc.arrival_times[j], j))
            self.record.plans[i] = tuple(chain)
            idx = np.asarray(chain, dtype=np.int64)
            self.traj[i] = fly_chain(self.angle(i, self.time), self.time, sc.intruder_segments[idx],
                                     sc.arrival_times[idx], sc.defender_speed, sc.n_segments)

    def defender_lost(self, i: int) -> list[Outgoing]:
        """Defender i died: it stops, its plan is void, survivors re-decide at the next tick."""
        if i not in self.alive or self.ended:
            return []
        self.alive.remove(i)
        self.traj[i] = fly_chain(self.angle(i, self.time), self.time, [], [], self.scenario.defender_speed,
                                 self.scenario.n_segments)
        self.record.lost.append((self.tick, i))
        self.record.plans.pop(i, None)
        if self._pending is not None:
            self._pending.pop(i, None)
        if self.phase in ("auction", "planning"):
            self.phase = "flying"  # abandon this decision; re-decide after one tick
        self._replan_pending = True
        return []

    # ------------------------------------------------------------------ time

    def step(self) -> list[Outgoing]:
        """Advance one tick: captures in (t, t + tick_s], then a new decision or the end."""
        if not self.ready:
            raise RuntimeError(f"world not ready to step (phase {self.phase})")
        sc, cfg = self.scenario, self.config
        t0, t1 = self.time, (self.tick + 1) * cfg.tick_s
        out: list[Outgoing] = []
        due = np.flatnonzero(~self.resolved & (sc.arrival_times > t0) & (sc.arrival_times <= t1))
        due = due[np.lexsort((due, sc.arrival_times[due]))]
        alive = np.array(self.alive, dtype=np.int64)
        angles = np.array([self.traj[i].angle_at(sc.arrival_times[due]) for i in self.alive]).reshape(alive.size, due.size)
        who = captors(angles, sc.intruder_segments[due], sc.n_segments)
        self.resolved[due] = True
        for j, row in zip(due.tolist(), who.tolist()):
            if row >= 0:
                tj, i = float(sc.arrival_times[j]), int(alive[row])
                self.captor[j] = i
                self.record.captures.append((tj, j, i))
                out.append(Outgoing("world", Capture(episode=cfg.episode, tick=self.tick, time_s=tj,
                                                     intruder_id=j, defender_id=i)))
        self.tick += 1
        self.time = t1
        if self._pending is not None and self._apply_at <= t1 + 1e-12:
            self._apply_plans()
        angles = np.array([self.angle(i, t1) for i in sorted(self.traj)], dtype=np.float64)
        h = hashlib.sha256(angles.tobytes() + self.captor.tobytes() + np.array(self.alive, np.int64).tobytes())
        self.record.tick_digests.append(h.hexdigest()[:16])
        if self.tick >= self.n_ticks or (sc.n_intruders and self.resolved.all()):
            return out + self._end()
        periodic = cfg.replan_every > 0 and self.tick - self._last_decision_tick >= cfg.replan_every
        if (self._replan_pending or periodic) and self.phase == "flying":
            out += self._open_decision()
        return out

    def _end(self) -> list[Outgoing]:
        self.phase = "ended"
        total = self.scenario.n_intruders
        captured = int((self.captor >= 0).sum())
        return [Outgoing("world", EpisodeEnd(episode=self.config.episode, captured=captured, total=total,
                                             success_percent=success_percent(captured, total),
                                             record_digest=self.record.digest()))]

    @property
    def success(self) -> float:
        return success_percent(int((self.captor >= 0).sum()), self.scenario.n_intruders)
