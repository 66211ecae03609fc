"""A defender's mind as a sans-I/O state machine: messages in, messages out.

The same ``DefenderCore`` runs inside the in-process runner and inside a defender
process (``agents.node``). It knows only what messages tell it (it never sees the world).

One decision (docs/protocol.md):

1. ``Observation`` (from the world): encode its own view as 2m input spikes
   (agents.encoding), run its MLC-SEFRON on them, and broadcast the intruders it sees
   (``SharedObservation``) to its neighbours.
2. When every expected shared observation is in, merge them into its intruder table and
   set up the auction. The task universe (every intruder id in play) and the alive set
   come from the world's Observation, so every defender's CBBA tables agree. Two
   decision pipelines (``DefenderSettings.pipeline``):

   - ``"priority"`` (default): the network is a prior, not a gate. Every intruder the
     defender knows (its own view plus the shared observations) is a task it may bid
     on; the score is ``agents.cbba_tasks.PriorityScore``, capture-aware (time-ordered
     insertion, feasibility from its own angle exactly as the world flies) plus a bonus
     of ``bonus`` rad times its confidence for the task's zone: the calibrated
     probability of its MLC-SEFRON (``confidence="soft"``) or its 0/1 label (``"hard"``),
     after the neighbour effect (alpha) on those confidences, and an urgency term
     (``urgency`` rad/s times the arrival time) that favours earlier intruders.
   - ``"paper"`` (paper, "Trajectory generation from MLC-SEFRON output"): the labels gate
     the tasks: only intruders in segments with l_eff > 0 (neighbour effect, "no
     intruder, no label"; agents.effective_labels), bid with the paper's cost
     l_eff * arc(S', s_j) (``PaperCostScore``, bid warping).
   - ``"hybrid"``: a prior when heard, a gate when cut off. The defender's local plan is
     what the paper's gate gives it alone: its own bundle over the intruders its 0/1
     labels name (``PaperCostScore``, no competitor); but when the shared observations
     told it of intruders out of its view, its chain in the expert solved on the pooled
     view (itself, the teammates it heard of or sees, every intruder it knows:
     ``agents.local_expert.pooled_chain``; teammates that pooled the same view get
     disjoint chains). It bids as the priority pipeline with a bonus of ``prior`` rad on
     the intruders its labels name, or on its pooled chain (0/1 confidence), and the path it
     reports after each round (``_flown``) is the auction's when it heard every
     neighbour, its local plan when it heard none (no shared observation and no bids
     came through the channel), and on a partial hearing the auction's path with every
     task of its local plan that no defender is known to have won inserted where it fits.
3. CBBA (agents.cbba), rounds paced by the defenders themselves (docs/protocol.md §6.2):
   round r is the bundle phase and ``Bids`` to neighbours, then, once every bid due in
   round r is in, consensus over them (sorted by sender, then by sent round), and
   ``RoundDone(r)`` to the world, with our path after it (the node may keep a
   ``changed`` one to itself: agents.node, 8). Round r + 1 starts, up to ``max_cbba_rounds``, when
   every neighbour's bids of round r have been heard (those the channel model drops
   too: no defender is ever more than one round ahead of another) and the auction
   surely goes on: we changed in its last ``quiet_rounds`` rounds, a neighbour's bids
   say it did, or a neighbour already plays r + 1 (``_goes_on``). Otherwise the world's
   ``AuctionEnd(r)`` comes: the plan is the path after round r (kept per round), which
   the world already has from our ``RoundDone(r)``.
   Nothing waits for the world between rounds, and no round is played that the world
   will not use. Bids of an auction that ended here, read after its end (dropped by the
   channel, or a peer's), are "late" (counted in ``late``, not rejections).

Phases (``DefenderPhase``): IDLE (no episode) -> WAITING (for an Observation) ->
SHARING (waiting for the expected shared observations) -> BIDDING (round r played,
waiting for the bids due in r) -> ROUND_DONE (round r done; waiting for the neighbours'
bids of round r and a sign that the auction goes on, or for AuctionEnd) -> BIDDING
(r + 1) ... -> PLANNED (on AuctionEnd: the plan is fixed) -> WAITING ... Everything about the
decision under way lives in one ``DecisionState`` record, replaced at each Observation.

Lock-step channel model: the receiver decides the fate of every peer message with
``protocol.channel.link_fate`` from (seed, episode, tick, round, sender, receiver):
a dropped message is ignored even if it arrives; a bid sent in round r with a delay of
d rounds is processed in round r + d. Because the expected set of messages is a pure
function, the core waits for exactly those and never depends on arrival order.
Shared observations use round index ``SHARE_ROUND`` and are subject to loss only.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from enum import Enum
from functools import cached_property
from typing import Annotated, Literal, Protocol, Union, runtime_checkable

import msgspec
import numpy as np
from msgspec import Meta

from dpdp.protocol.channel import Fate, link_fate
from dpdp.protocol.fields import Params
from dpdp.protocol.geometry import segment_centre
from dpdp.protocol.keys import KeyInfo
from dpdp.protocol.messages import (
    AuctionEnd,
    Bids,
    EpisodeEnd,
    EpisodeStart,
    Message,
    Observation,
    RoundDone,
    SharedObservation,
)
from dpdp.protocol.rejections import Rejections, origin_problem

from .cbba import (
    NO_WINNER,
    AgentState,
    CBBAMessage,
    bundle_phase,
    consensus_phase,
    initial_state,
    make_message,
    same_decisions,
)
from .cbba_tasks import AgentSpec, PaperCostScore, PriorityScore, Score, TaskTable, insertion
from .effective_labels import effective_labels, zone_labels_to_segments
from .encoding import EncodingParams, encode_observation
from .local_expert import pooled_chain

__all__ = [
    "DEFAULT_ALPHA",
    "DEFAULT_BONUS",
    "DEFAULT_PRIOR",
    "DEFAULT_URGENCY",
    "DefenderCore",
    "DecisionSettings",
    "DefenderSettings",
    "DefenderPhase",
    "DecisionState",
    "Labeller",
    "PeerOut",
    "WorldOut",
    "DefenderOutput",
    "observation_inputs",
    "decision_labels",
    "SHARE_ROUND",
    "MAX_EARLY",
    "MAX_EARLY_PER_SENDER",
    "MAX_AHEAD_S",
]

#: Channel-model round index used for shared observations (CBBA rounds are 0, 1, ...).
SHARE_ROUND = 1_000_000
#: Messages of a future tick kept until that tick's Observation arrives: in all, and per sender
#: on top of one decision's bids (a peer is at most one decision ahead: one shared
#: observation and its bids of up to ``max_cbba_rounds`` rounds).
MAX_EARLY = 10_000
MAX_EARLY_PER_SENDER = 64
#: A message may name a tick at most this many simulated seconds after the latest tick the
#: defender knows of (its decisions); a bound, not a timeout.
MAX_AHEAD_S = 3600.0
#: The kinds a DefenderCore takes, the ones kept when early, and the EpisodeStart fields
#: that stay the same for a whole run.
_CORE_KINDS = (EpisodeStart, Observation, SharedObservation, Bids, AuctionEnd, EpisodeEnd)
_CORE_KIND_SET = frozenset(_CORE_KINDS)
_RUN_CONSTANTS = (
    "run_id",
    "seed",
    "config_digest",
    "n_defenders",
    "tick_s",
    "channel",
    "max_cbba_rounds",
    "timing_mode",
)


@runtime_checkable
class Labeller(Protocol):
    """Anything that maps (n, 2m) spike times to (n, m) zone labels (an MLCSefron):
    ``predict`` gives 0/1 labels, ``predict_proba`` calibrated probabilities in [0, 1]
    (``isinstance`` checks that both methods exist; ``experiments.plugins`` probes them)."""

    def predict(self, X: np.ndarray) -> np.ndarray: ...

    def predict_proba(self, X: np.ndarray) -> np.ndarray: ...


#: Bonus (rad) per unit of confidence and urgency (rad/s) of the priority pipeline, chosen
#: on 200 validation scenarios of seed 2 (``dpdp priority-sweep``; results/priority_sweep.md):
#: the best mean over both modes; urgency decides (0 -> 30 rad/s: +4.3 points), a larger
#: bonus only costs. Re-deciding every 0.5 s instead of 1 s (DEFAULT_REPLAN_S) was 0.07
#: points better there, below the noise of 200 episodes, for twice the decisions.
DEFAULT_BONUS = 0.5
DEFAULT_URGENCY = 30.0
#: Neighbour-effect weight per pipeline: the paper's pipeline's from ``dpdp alpha-sweep
#: --seed 2`` (results/alpha_sweep.md), the priority pipeline's from ``dpdp priority-sweep``.
DEFAULT_ALPHA = {"paper": 1.0, "priority": 0.0, "hybrid": 0.0}
#: Bonus (rad) of a task of the local plan in the hybrid pipeline's auction, chosen on
#: validation seed 2 (docs/results.md): of 3, 10 and 30 the best mean over both modes at
#: loss 0, 0.5 and 0.9, and the only one within a point of the best in every cell. It is
#: one second of urgency: the plan's tasks go before the others of the next second.
DEFAULT_PRIOR = 30.0


class DecisionSettings(Params, frozen=True):
    """How a defender turns its network's output into bids (module doc).

    Attributes:
        pipeline: "priority" (the network's confidence as a bonus on a capture-aware
            score over every known intruder), "paper" (labels gate the tasks, the
            paper's bid cost) or "hybrid" (the labels' local plan as a prior in the
            priority auction when neighbours are heard, flown as it is when none is).
        confidence: priority pipeline: "soft" (calibrated probability) or "hard" (0/1 label).
        bonus: priority pipeline: rad of score per unit of confidence.
        urgency: priority pipeline: rad of score per second of arrival time (earlier first).
        alpha: the neighbour effect's weight in [0, 1] (paper, eq. l_eff), on the labels or
            confidences; None: the pipeline's default (``DEFAULT_ALPHA``).
        prior: hybrid pipeline: rad of score for a task of the local plan.
    """

    pipeline: Literal["priority", "paper", "hybrid"] = "priority"
    confidence: Literal["soft", "hard"] = "soft"
    bonus: Annotated[float, Meta(ge=0.0, le=1e6)] = DEFAULT_BONUS
    urgency: Annotated[float, Meta(ge=0.0, le=1e6)] = DEFAULT_URGENCY
    alpha: Annotated[float, Meta(ge=0.0, le=1.0)] | None = None
    prior: Annotated[float, Meta(ge=0.0, le=1e6)] = DEFAULT_PRIOR

    @property
    def neighbour_alpha(self) -> float:
        """The neighbour effect's weight in use (``alpha`` or the pipeline's default)."""
        return DEFAULT_ALPHA[self.pipeline] if self.alpha is None else self.alpha

    @property
    def needs_calibration(self) -> bool:
        """Soft confidences need a calibrated network (``MLCSefron.calibrate``)."""
        return self.pipeline == "priority" and self.confidence == "soft"


class DefenderSettings(Params, frozen=True):
    """A defender's own choices.

    Attributes:
        zones: m, the zones its network was trained on (15 partial, 36 full).
        decision: how it bids (``DecisionSettings``).
        encoding: the spike encoding its network was trained with.
    """

    zones: Annotated[int, Meta(ge=1)] = 15
    decision: DecisionSettings = msgspec.field(default_factory=DecisionSettings)
    encoding: EncodingParams = msgspec.field(default_factory=EncodingParams)


@dataclass(frozen=True)
class PeerOut:
    """Publish ``msg`` on the sender's peer key (all neighbours hear it)."""

    msg: Message


@dataclass(frozen=True)
class WorldOut:
    """Send ``msg`` to the world."""

    msg: Message


DefenderOutput = Union[PeerOut, WorldOut]


class DefenderPhase(Enum):
    IDLE = "idle"
    WAITING = "waiting"
    SHARING = "sharing"
    BIDDING = "bidding"
    ROUND_DONE = "round_done"
    PLANNED = "planned"


@dataclass
class DecisionState:
    """Everything about the decision of one Observation.

    ``labels``: the network's zone values (0/1 labels, or confidences in the priority
    pipeline with ``confidence="soft"``); ``expect_shared`` / ``shared``: the neighbours
    whose shared observation survives the channel, and those received; ``fates``: cached
    channel fates by (slot, sender). Once the auction starts: ``table``, ``agent``,
    ``score``, the CBBA ``cbba`` state, the ``round`` being played, ``inbox`` (bids by the
    round they are due in, keyed by (sender, sent round)), ``expected`` (the (sender, sent
    round) pairs due per round), ``pending_bids`` (bids that arrived before the auction started), ``received`` (the
    (sender, sent round) pairs taken, so a second copy is a duplicate), ``paths`` (the
    CBBA path after each round's consensus: the plan if the auction ends there),
    ``end_round`` (the round the world ended the auction after, once it did), ``heard``
    (the latest round each neighbour sent bids of, whether the channel drops them or not),
    ``changed_heard`` (the rounds some neighbour's bids said its bundle changed in),
    ``quiet`` (our rounds in a row without change) and, in the hybrid pipeline,
    ``local_plan`` (the path its labels, or its pooled view, give it alone: module doc).
    """

    obs: Observation
    labels: np.ndarray
    expect_shared: frozenset[int] = frozenset()
    shared: dict[int, SharedObservation] = field(default_factory=dict)
    fates: dict[tuple[int, int], Fate] = field(default_factory=dict)
    table: TaskTable | None = None
    agent: AgentSpec | None = None
    score: Score | None = None
    cbba: AgentState | None = None
    round: int = -1
    changed_in_bundle: bool = False
    consensus_changed: bool = True
    inbox: dict[int, dict[tuple[int, int], Bids]] = field(default_factory=dict)
    expected: dict[int, set[tuple[int, int]]] = field(default_factory=dict)
    pending_bids: list[Bids] = field(default_factory=list)
    received: set[tuple[int, int]] = field(default_factory=set)
    paths: dict[int, tuple[int, ...]] = field(default_factory=dict)
    end_round: int | None = None
    heard: dict[int, int] = field(default_factory=dict)
    changed_heard: set[int] = field(default_factory=set)
    quiet: int = 0
    local_plan: tuple[int, ...] = ()

    @cached_property
    def neighbours(self) -> tuple[int, ...]:
        """The other defenders of the decision (the alive set without us)."""
        return tuple(j for j in self.obs.alive if j != self.obs.defender_id)

    @cached_property
    def universe(self) -> frozenset[int]:
        """The decision's task ids (``Observation.auction_ids``)."""
        return frozenset(self.obs.auction_ids)

    @cached_property
    def winners(self) -> frozenset[int]:
        """What a bid's winner may be: an alive defender of the decision, or ``NO_WINNER``."""
        return frozenset((*self.obs.alive, NO_WINNER))


def observation_inputs(obs: Observation, n_segments: int, settings: DefenderSettings) -> np.ndarray:
    """The 2m input spike times (ms, NaN = silent) of an Observation: what the defender's
    network is given (``agents.encoding.encode_observation`` of its view, m = ``settings.zones``)."""
    return encode_observation(
        n_segments,
        settings.zones,
        obs.own_segment,
        [s for _, s in obs.defenders],
        [s for _, s, _ in obs.intruders],
        [t for _, _, t in obs.intruders],
        settings.encoding,
    )


def decision_labels(
    model: Labeller, observations: list[Observation], n_segments: int, settings: DefenderSettings
) -> list[np.ndarray]:
    """The network's zone values of several Observations in one call of ``model`` (row k:
    ``observations[k]``'s, what ``DefenderCore`` computes for it alone, for a network whose
    rows are independent, as an MLC-SEFRON's are): the in-process runner's one prediction
    per decision, given to each core with ``DefenderCore.take_labels``."""
    x = np.stack([observation_inputs(o, n_segments, settings) for o in observations])
    if settings.decision.needs_calibration:
        out = np.asarray(model.predict_proba(x), dtype=np.float64)
    else:
        out = np.asarray(model.predict(x), dtype=np.uint8)
    return [row.copy() for row in out]


class DefenderCore:
    """One defender. ``handle(msg, origin)`` returns the messages to send.

    Every field of every message is checked against what the defender knows before it
    touches any state (docs/protocol.md §9): the key it came on (``origin``, when the
    driver knows it), the run, the episode, the decision's tick, round, alive set and
    task universe, ``n_segments``. A message that fails is dropped and counted in
    ``rejections`` under one reason (``protocol.rejections.REASONS``); nothing a peer sends
    raises out of ``handle``. Losses decided by the channel model are counted in
    ``dropped``, and bids of rounds a peer played on after the auction ended (speculation,
    module doc) in ``late``; neither is a rejection.

    ``run_id`` / ``config_digest``: when given, an ``EpisodeStart`` must carry them.
    """

    def __init__(
        self,
        defender_id: int,
        model: Labeller,
        settings: DefenderSettings = DefenderSettings(),
        run_id: str | None = None,
        config_digest: str | None = None,
    ) -> None:
        self.id = int(defender_id)
        self.model = model
        self.settings = settings
        self.run_id = run_id
        self.config_digest = config_digest
        self.phase = DefenderPhase.IDLE
        self.start: EpisodeStart | None = None
        self.decision: DecisionState | None = None
        self.episode_ended = False  # the EpisodeEnd of ``start.episode`` was accepted
        self.rejections = Rejections()
        self.dropped = 0
        self.late = 0
        self.plan: tuple[int, ...] = ()
        self._early: list[Message] = []  # messages of a later tick or episode, in arrival order
        self._team: set[int] = set()  # the defenders of the episode (EpisodeStart.alive and readmitted ones)
        self._tick_seen = 0  # the latest world tick known in this episode (its decisions)
        # (episode, tick) -> the round its auction ended after; -1: a later Observation came
        # first (the world had moved on: its AuctionEnd, published just before, is still on its way)
        self._ended: dict[tuple[int, int], int] = {}
        self._given: tuple[Observation, np.ndarray] | None = None  # take_labels
        self._ahead = 0  # _ahead_ticks of the episode under way

    # ------------------------------------------------------------------ queries

    @property
    def ignored(self) -> int:
        """Messages dropped by a check (``rejections.total``)."""
        return self.rejections.total

    @property
    def labels(self) -> np.ndarray | None:
        """The zone labels of the decision under way (None before the first Observation)."""
        return None if self.decision is None else self.decision.labels

    @property
    def neighbours(self) -> tuple[int, ...]:
        return () if self.decision is None else self.decision.neighbours

    def _fate(self, rnd: int, sender: int) -> Fate:
        d = self.decision
        key = (rnd, sender)
        fate = d.fates.get(key)
        if fate is None:  # every round asks again about all earlier rounds
            s = self.start
            fate = d.fates[key] = link_fate(s.channel, s.seed, s.episode, d.obs.tick, rnd, sender, self.id)
        return fate

    def vet_start(self, msg: EpisodeStart) -> str | None:
        """Why ``msg`` cannot start the next episode (a rejection reason), or None.

        It must name our run (``run_id``, ``config_digest`` when the core was given them),
        and after a first episode: be the very next episode, come after the EpisodeEnd of
        the current one, and keep every run constant (seed, run id, config digest, team
        size, tick, channel, round cap, timing mode). Pure: the node asks before it holds
        the episode's messages behind its mesh gate.
        """
        if self.run_id is not None and msg.run_id != self.run_id:
            return "wrong_run"
        if self.config_digest is not None and msg.config_digest != self.config_digest:
            return "config_mismatch"
        prev = self.start
        if prev is None:
            return None
        if msg.episode < prev.episode:
            return "stale_episode"
        if msg.episode == prev.episode:
            return "duplicate"
        if msg.episode > prev.episode + 1:
            return "future_episode"
        if not self.episode_ended:
            return "out_of_turn"
        if any(getattr(msg, f) != getattr(prev, f) for f in _RUN_CONSTANTS):
            return "config_mismatch"
        return None

    def vet_catch_up(self, msg: EpisodeStart) -> str | None:
        """Why the world's readmission into ``msg.episode`` cannot start here, or None.

        A catch-up start (the world readmits us, ``WorldCore.defender_rejoined``) may come
        in any episode at or after ours: the partition may have hidden any number of
        episode ends. So unlike ``vet_start`` it needs neither the very next episode nor
        our EpisodeEnd; it must name our run and keep the run constants. "duplicate": we
        play that episode already (nothing to start: its next Observation names us).
        """
        if self.run_id is not None and msg.run_id != self.run_id:
            return "wrong_run"
        if self.config_digest is not None and msg.config_digest != self.config_digest:
            return "config_mismatch"
        prev = self.start
        if prev is None:
            return None
        if msg.episode < prev.episode:
            return "stale_episode"
        if msg.episode == prev.episode:
            return "duplicate"
        if any(getattr(msg, f) != getattr(prev, f) for f in _RUN_CONSTANTS):
            return "config_mismatch"
        return None

    def catch_up(self, msg: EpisodeStart) -> list[DefenderOutput]:
        """Start episode ``msg.episode`` on the world's word after a readmission
        (``vet_catch_up``), abandoning the episode under way; the messages kept early for
        it are replayed, as after any start. A ``duplicate`` changes nothing."""
        reason = self.vet_catch_up(msg)
        if reason == "duplicate":
            return []
        if reason is not None:
            return self.rejections.add(reason)
        return self._begin(msg)

    def take_labels(self, obs: Observation, labels: np.ndarray) -> None:
        """The network's values for ``obs``, computed by the driver (``decision_labels``):
        used in place of our own prediction if ``obs`` itself is the next Observation we
        accept (another one discards them)."""
        self._given = (obs, labels)

    # ------------------------------------------------------------------ messages

    def handle(self, msg: Message, origin: KeyInfo | None = None) -> list[DefenderOutput]:
        """The messages to send in answer to ``msg``; ``origin``: the key it arrived on
        (None: the driver routes messages itself, as the in-process runner does)."""
        try:
            return self._handle(msg, origin)
        except Exception as exc:  # noqa: BLE001 - last resort: every check above should have caught it
            self.rejections.last_error = f"{type(msg).__name__}: {type(exc).__name__}: {exc}"
            return self.rejections.add("internal_error")

    def _handle(self, msg: Message, origin: KeyInfo | None) -> list[DefenderOutput]:
        reject = self.rejections.add
        problem = origin_problem(msg, origin)
        if problem is not None:
            return reject(problem)
        kind = type(msg)  # the message's kind among _CORE_KINDS (compared by identity below)
        if kind not in _CORE_KIND_SET:
            kind = next((k for k in _CORE_KINDS if isinstance(msg, k)), None)
            if kind is None:
                return reject(
                    "wrong_key"
                )  # Hello / RoundDone: the world's; Capture: watchers'; Welcome / Leave: node's
        if kind is EpisodeStart:
            if origin is not None and origin.channel == "obs" and origin.ident != self.id:
                return reject("wrong_addressee")  # a catch-up start (returning defender) for another defender
            return self._on_start(msg)
        early_kind = kind is Bids or kind is SharedObservation or kind is Observation
        s = self.start
        if s is None:
            return self._keep_early(msg) if early_kind else reject("out_of_turn")
        if msg.episode < s.episode:
            return self._late_or(msg, "stale_episode")
        if msg.episode > s.episode + 1:
            return reject("future_episode")
        if msg.episode == s.episode + 1:  # its EpisodeStart has not reached us yet
            return self._keep_early(msg) if early_kind else reject("future_episode")
        if kind is EpisodeEnd:
            if self.episode_ended:
                return reject("duplicate")
            self.episode_ended = True
            return []
        if kind is Observation:
            return self._on_observation(msg)
        if msg.tick > self._tick_seen + self._ahead:
            return reject("future_tick")
        peer = kind is Bids or kind is SharedObservation
        d = self.decision
        if peer:
            later = d is None or msg.tick > d.obs.tick  # of a decision to come: its observation may
            # readmit the sender (WorldCore.defender_rejoined), so only the run's team size bounds it
            if msg.sender == self.id or msg.sender >= s.n_defenders or (msg.sender not in self._team and not later):
                return reject("unknown_defender")
            if kind is Bids and msg.round >= s.max_cbba_rounds:
                return reject("future_round")
        if d is None or msg.tick > d.obs.tick:
            if peer:
                return self._keep_early(msg)  # a peer got its Observation first; replay after ours
            return reject("future_tick" if d is not None else "out_of_turn")
        if msg.tick < d.obs.tick:
            return self._late_or(msg, "stale_tick")
        if kind is SharedObservation:
            return self._on_shared(msg)
        if kind is Bids:
            return self._on_bids(msg)
        return self._on_auction_end(msg)

    def _late_or(self, msg: Message, reason: str) -> list[DefenderOutput]:
        """Bids of an auction that ended here (an earlier decision, or the last one of the
        previous episode) are late: a peer played on before it heard the end (module doc,
        3), or the channel dropped them and they were read after it. So is the AuctionEnd
        of a decision a later Observation overtook (the world publishes the AuctionEnd and
        at once the next decision's Observations, on two keys a node may read in either
        order). Anything else is rejected for ``reason``."""
        ended = self._ended.get((msg.episode, getattr(msg, "tick", None)))
        if ended is not None and (
            (isinstance(msg, Bids) and msg.round < self.start.max_cbba_rounds)
            or (isinstance(msg, AuctionEnd) and ended == -1)
        ):
            self.late += 1
            return []
        return self.rejections.add(reason)

    def _ahead_ticks(self) -> int:
        """How many ticks past the latest known one a message may name (``MAX_AHEAD_S``)."""
        return self._ahead

    def _on_start(self, msg: EpisodeStart) -> list[DefenderOutput]:
        reason = self.vet_start(msg)
        if reason is not None:
            return self.rejections.add(reason)
        return self._begin(msg)

    def _begin(self, msg: EpisodeStart) -> list[DefenderOutput]:
        self.start = msg
        self._ahead = int(min(MAX_AHEAD_S / msg.tick_s, 1e12))  # _ahead_ticks, fixed for the episode
        self._team = set(msg.alive)  # the episode's defenders: the start's, and every readmitted one
        self.plan = ()
        self.decision = None
        self.episode_ended = False
        self._tick_seen = 0
        self._ended = {k: r for k, r in self._ended.items() if k[0] == msg.episode - 1}
        self.phase = DefenderPhase.WAITING
        early = [e for e in self._early if e.episode == msg.episode]
        for _ in range(sum(1 for e in self._early if e.episode < msg.episode)):
            self.rejections.add("stale_episode")  # kept for an episode that never started here
        self._early = [e for e in self._early if e.episode > msg.episode]
        out: list[DefenderOutput] = []
        for e in early:
            out += self.handle(e)
        return out

    def _keep_early(self, msg: Message) -> list[DefenderOutput]:
        """Keep a message of a later tick (or episode) until its Observation arrives (then
        it is checked like any other): ``MAX_EARLY_PER_SENDER`` per sender, ``MAX_EARLY``
        in all, ticks and rounds within the episode's bounds."""
        s = self.start
        if s is not None:
            base = self._tick_seen if msg.episode == s.episode else 0
            if msg.tick > base + self._ahead_ticks():
                return self.rejections.add("future_tick")
            if isinstance(msg, Bids) and msg.round >= s.max_cbba_rounds:
                return self.rejections.add("future_round")
        if isinstance(msg, Bids) and msg.round > 0 and (self.decision is None or msg.tick > self.decision.obs.tick):
            return self.rejections.add("future_round")  # round 1 needs our round-0 bids (module doc, 3)
        sender = getattr(msg, "sender", -1)
        if (
            len(self._early) >= MAX_EARLY
            or sum(1 for e in self._early if getattr(e, "sender", -1) == sender) >= MAX_EARLY_PER_SENDER
        ):
            return self.rejections.add("early_overflow")
        self._early.append(msg)
        return []

    def _observation_problem(self, obs: Observation) -> str | None:
        """What the decoder cannot know about an Observation: it is ours and of a new tick,
        its time fits its tick, and it names only segments of this circle and defenders
        of this team that take part in the decision, us among them."""
        s, d = self.start, self.decision
        if obs.defender_id != self.id or self.id not in obs.alive:
            return "wrong_addressee"
        if d is not None and obs.tick < d.obs.tick:
            return "stale_tick"
        if d is not None and obs.tick == d.obs.tick:
            return "duplicate"
        if obs.tick > self._tick_seen + self._ahead_ticks():
            return "future_tick"
        if abs(obs.time_s - obs.tick * s.tick_s) > 1e-9 * max(1.0, obs.time_s):
            return "time_mismatch"
        # any defender of the run: one lost (or absent at the start) may be readmitted
        # (WorldCore.defender_rejoined), so a decision's alive set need not be the start's
        if any(j >= s.n_defenders for j in obs.alive) or any(
            j == self.id or j not in obs.alive for j, _ in obs.defenders
        ):
            return "unknown_defender"
        n = s.n_segments
        if (
            obs.own_segment >= n
            or any(seg >= n for _, seg in obs.defenders)
            or any(seg >= n for _, seg, _ in obs.intruders)
        ):
            return "segment_out_of_range"
        return None

    def _on_observation(self, obs: Observation) -> list[DefenderOutput]:
        problem = self._observation_problem(obs)
        if problem is not None:
            return self.rejections.add(problem)
        n = self.start.n_segments
        self._team.update(obs.alive)  # a defender readmitted by the world takes part from this decision
        self._tick_seen = max(self._tick_seen, obs.tick)
        if self.decision is not None and self.decision.end_round is None:  # the world moved on: it is over
            self._ended.setdefault((obs.episode, self.decision.obs.tick), -1)
        mine = [e for e in self._early if e.episode == obs.episode]
        early = [e for e in mine if e.tick == obs.tick]
        for _ in range(sum(1 for e in mine if e.tick < obs.tick)):
            self.rejections.add("stale_tick")  # kept for a decision that never came here
        self._early = [e for e in self._early if e.episode > obs.episode or e.tick > obs.tick]
        given, self._given = self._given, None
        if given is not None and given[0] is obs:
            labels = given[1]
        else:
            (labels,) = decision_labels(self.model, [obs], n, self.settings)
        self.decision = d = DecisionState(obs=obs, labels=labels)
        self.phase = DefenderPhase.SHARING
        out: list[DefenderOutput] = [
            PeerOut(
                SharedObservation.built(
                    sender=self.id, episode=obs.episode, tick=obs.tick, angle=obs.own_angle, intruders=obs.intruders
                )
            )
        ]
        d.expect_shared = frozenset(j for j in d.neighbours if not self._fate(SHARE_ROUND, j).dropped)
        out += self._maybe_start_auction()
        for e in early:
            out += self.handle(e)
        return out

    def _on_shared(self, msg: SharedObservation) -> list[DefenderOutput]:
        d = self.decision
        n = self.start.n_segments
        if msg.sender not in d.neighbours:
            return self.rejections.add("unknown_defender")
        if msg.intruders and max([seen[1] for seen in msg.intruders]) >= n:
            return self.rejections.add("segment_out_of_range")
        if not d.universe.issuperset([seen[0] for seen in msg.intruders]):
            return self.rejections.add("unknown_intruder")
        if msg.sender not in d.expect_shared:
            self.dropped += 1  # the channel model lost it
            return []
        if msg.sender in d.shared:
            return self.rejections.add("duplicate")
        d.shared[msg.sender] = msg
        return self._maybe_start_auction()

    def _maybe_start_auction(self) -> list[DefenderOutput]:
        d = self.decision
        if d.cbba is not None or not d.shared.keys() >= d.expect_shared:
            return []
        obs, n = d.obs, self.start.n_segments
        known: dict[int, tuple[int, float]] = {}
        for seen in [obs.intruders] + [d.shared[j].intruders for j in sorted(d.shared)]:
            for tid, seg, tta in seen:
                known.setdefault(int(tid), (int(seg), float(tta)))
        present = np.zeros(n, bool)
        for seg, _ in known.values():
            present[seg] = True
        seg_labels = zone_labels_to_segments(d.labels, obs.own_segment, n)
        l_eff = effective_labels(seg_labels, present, self.settings.decision.neighbour_alpha)
        tasks = []
        for tid in obs.auction_ids:
            seg, tta = known.get(int(tid), (0, 0.0))  # unknown details: never bid on (not allowed)
            tasks.append((int(tid), seg, tta))
        in_play = set(obs.auction_ids)
        biddable = [t for t in sorted(known) if t in in_play and known[t][1] > 0]
        st = self.settings.decision
        if st.pipeline == "paper":
            allowed = tuple(t for t in biddable if l_eff[known[t][0]] > 0)
            d.score = PaperCostScore({self.id: {t: float(l_eff[known[t][0]]) for t in allowed}}, n)
        else:
            allowed = tuple(biddable)  # the hybrid's score follows once its local plan is known
            if st.pipeline == "priority":
                d.score = PriorityScore(
                    {self.id: {t: float(l_eff[known[t][0]]) for t in allowed}}, n, st.bonus, st.urgency
                )
        d.table = TaskTable.from_rows(tasks)
        d.agent = AgentSpec(self.id, obs.own_segment, self.start.defender_speed, allowed, start_angle=obs.own_angle)
        d.cbba = initial_state(self.id, d.table.key, obs.alive)
        if st.pipeline == "hybrid":
            if len(known) > len(obs.intruders):  # told of intruders out of its view
                d.local_plan = favoured = self._pooled_plan(known, biddable)
            else:
                favoured = tuple(t for t in biddable if l_eff[known[t][0]] > 0)
                alone = bundle_phase(
                    d.cbba,
                    dataclasses.replace(d.agent, allowed=favoured),
                    d.table,
                    PaperCostScore({self.id: {t: 1.0 for t in favoured}}, n),
                )
                d.local_plan = tuple(alone.path)
            d.score = PriorityScore({self.id: {t: 1.0 for t in favoured}}, n, st.prior, st.urgency)
        out = self._play_round(0)
        pending, d.pending_bids = d.pending_bids, []
        for b in pending:
            out += self._on_bids(b)
        return out + self._advance()

    def _pooled_plan(self, known: dict[int, tuple[int, float]], biddable: list[int]) -> tuple[int, ...]:
        """Its chain in the expert solved on what it knows (``agents.local_expert.pooled_chain``):
        itself, every teammate whose shared observation came (at the angle it gave) or that it
        sees (at its segment's centre), and every known intruder it may bid on."""
        d, n = self.decision, self.start.n_segments
        angles = {j: float(segment_centre(seg, n)) for j, seg in d.obs.defenders}
        angles.update({j: d.shared[j].angle for j in d.shared})
        angles[self.id] = d.obs.own_angle
        return pooled_chain(self.id, angles, {t: known[t] for t in biddable}, n, self.start.defender_speed)

    def _play_round(self, rnd: int) -> list[DefenderOutput]:
        """Round ``rnd``'s bundle phase: the bids to broadcast (consensus comes in ``_advance``).

        After a consensus that changed nothing the state is the last bundle phase's output,
        and the bundle phase is idempotent (``agents.cbba.bundle_phase``; a property test
        in tests/agents/test_cbba.py): it is not run again."""
        d = self.decision
        d.round = rnd
        if rnd == 0 or d.consensus_changed:
            before = d.cbba
            d.cbba = bundle_phase(d.cbba, d.agent, d.table, d.score)
            d.changed_in_bundle = not same_decisions(before, d.cbba)
        else:
            d.changed_in_bundle = False
        m = make_message(d.cbba)
        bids = Bids.built(
            sender=self.id,
            episode=self.start.episode,
            tick=d.obs.tick,
            round=rnd,
            task_ids=d.cbba.task_ids,
            y=m.y,
            z=m.z,
            s_agents=d.cbba.agent_ids,
            s_times=m.s,
            changed=d.changed_in_bundle,
        )
        # which peer bids are due at this round: sent at r' <= rnd with r' + delay == rnd (so
        # r' >= rnd - the channel's largest delay)
        due = set()
        first = max(0, rnd - self.start.channel.max_delay_rounds)
        for j in d.neighbours:
            for r_sent in range(first, rnd + 1):
                f = self._fate(r_sent, j)
                if not f.dropped and r_sent + f.delay_rounds == rnd:
                    due.add((j, r_sent))
        d.expected[rnd] = due
        self.phase = DefenderPhase.BIDDING
        return [PeerOut(bids)]

    def _bids_problem(self, msg: Bids) -> str | None:
        """Bids fit the auction: a neighbour's, of a round that can come now, over the
        auction's tasks and agents, naming only alive winners, stamped no later than sent."""
        d = self.decision
        if msg.sender not in d.neighbours:
            return "unknown_defender"
        if msg.round > d.round + 1:
            return "future_round"  # a peer is at most one round ahead (module doc, 3)
        if msg.task_ids != d.obs.auction_ids or msg.s_agents != d.obs.alive:
            return "task_mismatch"
        if not d.winners.issuperset(msg.z):
            return "unknown_defender"
        if msg.s_times and max(msg.s_times) > msg.round:
            return "future_timestamp"  # lock-step stamps: the round of the consensus that set them
        return None

    def _on_bids(self, msg: Bids) -> list[DefenderOutput]:
        d = self.decision
        problem = self._bids_problem(msg)
        if problem is not None:
            return self.rejections.add(problem)
        if d.cbba is None:  # our auction starts once the shared observations are in
            if any(b.sender == msg.sender and b.round == msg.round for b in d.pending_bids):
                return self.rejections.add("duplicate")
            d.pending_bids.append(msg)
            return []
        d.heard[msg.sender] = max(d.heard.get(msg.sender, -1), msg.round)  # it has finished round - 1
        if msg.changed:
            d.changed_heard.add(msg.round)  # so the auction goes on after that round (_goes_on)
        f = self._fate(msg.round, msg.sender)
        if f.dropped:
            self.dropped += 1
            return self._advance()
        due = msg.round + f.delay_rounds
        if (msg.sender, msg.round) in d.received:
            return self.rejections.add("duplicate")
        if d.end_round is not None and due > d.end_round:
            self.late += 1  # the peer played on before it heard the end (module doc, 3)
            return []
        if due < d.round or (due == d.round and self.phase is not DefenderPhase.BIDDING):
            return self.rejections.add("stale_round")  # its round's consensus is over
        d.received.add((msg.sender, msg.round))
        d.inbox.setdefault(due, {})[(msg.sender, msg.round)] = msg
        return self._advance()

    def _advance(self) -> list[DefenderOutput]:
        """Play on as far as the messages in allow (module doc, 3): finish the round whose due
        bids are all in (consensus, ``RoundDone``), start the next one when ``_may_play_on``."""
        out: list[DefenderOutput] = []
        d = self.decision
        while True:
            if self.phase is DefenderPhase.BIDDING and self._round_complete():
                out += self._consensus()
            elif self.phase is DefenderPhase.ROUND_DONE and self._may_play_on():
                out += self._play_round(d.round + 1)
            else:
                return out

    def _round_complete(self) -> bool:
        d = self.decision
        return d.inbox.get(d.round, {}).keys() >= d.expected[d.round]

    def _may_play_on(self) -> bool:
        """Round r done: play r + 1 once every neighbour's bids of round r were heard (whether
        or not the channel model drops them: so no defender is ever more than one round
        ahead of another) and the auction surely goes on (``_goes_on``); never after the
        world's end or at the round cap."""
        d, s = self.decision, self.start
        if d.end_round is not None or d.round + 1 >= s.max_cbba_rounds:
            return False
        return all(d.heard.get(j, -1) >= d.round for j in d.neighbours) and self._goes_on()

    def _goes_on(self) -> bool:
        """True when the world cannot end the auction after round r (it ends when no
        defender changed in the last q = ``quiet_rounds`` rounds, docs/protocol.md §6.2):
        we changed in one of them; or a neighbour's bids of one of them say its bundle
        changed; or a neighbour already plays round r + 1 (it knew). When none holds we
        wait: either the world ends the auction, or the defender that changed (it knows)
        plays r + 1 and its bids tell us. So nobody plays a round the world will not want
        (no speculation), and no round waits for a message from the world."""
        d, q = self.decision, self.start.channel.quiet_rounds
        if d.quiet < q:
            return True
        if any(k in d.changed_heard for k in range(d.round - q + 1, d.round + 1)):
            return True
        return any(d.heard.get(j, -1) > d.round for j in d.neighbours)

    def _consensus(self) -> list[DefenderOutput]:
        d = self.decision
        rnd = d.round
        self.phase = DefenderPhase.ROUND_DONE
        before = d.cbba
        # one consensus call per sent round keeps "at most one message per neighbour" per call
        groups: dict[int, list[CBBAMessage]] = {}
        for (s, r), b in d.inbox.pop(rnd, {}).items():
            groups.setdefault(r, []).append(CBBAMessage(sender=s, y=b.y, z=b.z, s=b.s_times))
        state = d.cbba
        for r_sent in sorted(groups):
            state = consensus_phase(state, groups[r_sent], now=float(rnd + 1))  # it sorts by sender
        if not groups:
            state = consensus_phase(state, [], now=float(rnd + 1))
        d.cbba = state
        d.paths[rnd] = self._flown(state)
        d.consensus_changed = not same_decisions(before, state)
        changed = d.changed_in_bundle or d.consensus_changed
        d.quiet = 0 if changed else d.quiet + 1
        return [
            WorldOut(
                RoundDone.built(
                    sender=self.id,
                    episode=self.start.episode,
                    tick=d.obs.tick,
                    round=rnd,
                    changed=changed,
                    path=d.paths[rnd],
                )
            )
        ]

    def _flown(self, state: AgentState) -> tuple[int, ...]:
        """The path reported after a consensus: CBBA's, but in the hybrid pipeline the local
        plan when no neighbour was heard, and on a partial hearing CBBA's path with every
        local-plan task nobody is known to have won inserted where it keeps the path
        feasible, earliest first (module doc, 2)."""
        d = self.decision
        if self.settings.decision.pipeline != "hybrid" or not d.neighbours:
            return tuple(state.path)
        heard = set(d.shared) | {s for s, _ in d.received}
        if len(heard) == len(d.neighbours):
            return tuple(state.path)
        if not heard:
            return d.local_plan
        table, n = d.table, self.start.n_segments
        won = dict(zip(state.task_ids, state.z))
        path = [table.row[t] for t in state.path]
        for t in d.local_plan:
            if won[t] != NO_WINNER:
                continue
            ok, idx, _ = insertion(d.agent, path, table, table.row[t], n)
            if ok:
                path.insert(idx, table.row[t])
        return tuple(table.key[p] for p in path)

    def _on_auction_end(self, msg: AuctionEnd) -> list[DefenderOutput]:
        """The world ended the auction after round ``msg.round`` (it has every RoundDone of
        it, ours too, and flies the path each one named): our plan is our path after that
        round's consensus, however many rounds we played on since. Nothing to send."""
        d = self.decision
        if msg.round >= self.start.max_cbba_rounds or msg.round > d.round:
            problem = "future_round"
        elif self.phase is DefenderPhase.PLANNED:
            problem = "duplicate" if msg.round == d.end_round else "out_of_turn"
        elif msg.round not in d.paths:
            problem = "out_of_turn"  # a round we have not finished cannot have ended
        else:
            d.end_round = msg.round
            self.plan = d.paths[msg.round]
            self.phase = DefenderPhase.PLANNED
            self._ended[(self.start.episode, d.obs.tick)] = msg.round
            d.inbox.clear()
            return []
        return self.rejections.add(problem)
