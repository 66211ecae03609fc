"""Message kinds of the wire protocol: one frozen msgspec struct per kind.

Each class is a frozen ``msgspec.Struct`` (``protocol.fields.Frozen``) with a ``KIND``
string (the envelope's ``k``) and typed fields whose bounds are ``msgspec.Meta``;
construction normalizes (numpy scalars -> Python scalars, lists / arrays -> tuples, int ->
float where a float is declared) and validates every field through msgspec, the same
rules as decoding, so an invalid message cannot be built, sent or decoded. Cross-field
rules live in each class's ``__post_init__``.

Conventions: defender ids are ints >= 0; segments are ints >= 0 (``protocol.geometry``:
0..n-1 anticlockwise; the upper bound n_segments is known only from ``EpisodeStart`` and
is checked by the receiver); times are seconds of simulated time; ``tick`` counts world
ticks from 0 within an episode; ``round`` counts CBBA rounds from 0 within a tick; task
ids are intruder ids. Parallel lists (``task_ids``/``y``/``z``) replace int-keyed maps,
which msgpack cannot round-trip with strict map keys. Field order is the wire order.
"""

import math
import operator
from typing import Annotated, ClassVar, Literal, Union

from msgspec import Meta

from .channel import ChannelParams
from .errors import MalformedMessage
from .fields import FLOAT_MAX, Frozen, UInt64

__all__ = [
    "Hello",
    "Welcome",
    "EpisodeStart",
    "Observation",
    "SharedObservation",
    "Bids",
    "RoundDone",
    "AuctionEnd",
    "Capture",
    "EpisodeEnd",
    "Leave",
    "Message",
    "MESSAGE_TYPES",
    "NO_WINNER",
]

_TWO_PI = 2.0 * math.pi
NonNeg = UInt64
DefenderId = Annotated[int, Meta(ge=0, le=1_000_000)]
IntruderId = Annotated[int, Meta(ge=0, le=1_000_000)]
Segment = Annotated[int, Meta(ge=0, le=1_000_000)]
Seconds = Annotated[float, Meta(ge=0.0, le=FLOAT_MAX, description="s of simulated time")]
Digest = Annotated[str, Meta(max_length=128)]
Text = Annotated[str, Meta(max_length=256)]
RunId = Annotated[str, Meta(min_length=1, max_length=64)]
Role = Literal["world", "defender"]
IntruderSeen = tuple[IntruderId, Segment, Seconds]
"""(intruder_id, segment, time_to_arrival_s): the intruder is on the radial line of
``segment`` and reaches the perimeter in ``time_to_arrival_s`` seconds."""

NO_WINNER = -1
"""Value of ``Bids.z`` for a task nobody has won yet."""


def _strictly_increasing(values: tuple[int, ...], name: str) -> None:
    if all(map(operator.lt, values, values[1:])):  # the common case, at C speed
        return
    for i in range(1, len(values)):
        if not values[i - 1] < values[i]:
            raise MalformedMessage(f"{name}[{i}]", "must be strictly increasing (sorted, unique)")


def _unique(values: tuple[int, ...], name: str) -> None:
    if len(set(values)) == len(values):  # the common case, at C speed
        return
    seen: set[int] = set()
    for i, v in enumerate(values):
        if v in seen:
            raise MalformedMessage(f"{name}[{i}]", f"duplicate {v}")
        seen.add(v)


class Hello(Frozen, frozen=True):
    """defender -> world, on ``to_world/<id>``: a defender process has joined.

    defender_id: the id this process plays. observation_mode: "partial" (own zones only)
    or "full". model_digest: digest of the loaded network weights (logged). config_digest:
    digest of the run config the defender started from (the world refuses one that differs
    from its own). pid: OS process id.
    """

    KIND: ClassVar[str] = "hello"
    defender_id: DefenderId
    observation_mode: Literal["partial", "full"]
    model_digest: Digest
    config_digest: Digest
    pid: Annotated[int, Meta(ge=1, le=2**31 - 1)]


class Welcome(Frozen, frozen=True):
    """world -> all, on ``world``: join acknowledgement for ``defender_id``.

    accepted: False when the id is out of range or taken, the observation mode or the run
    config digest differs from the world's, or the defender was lost earlier; reason says why.
    """

    KIND: ClassVar[str] = "welcome"
    defender_id: DefenderId
    accepted: bool
    reason: Text


class EpisodeStart(Frozen, frozen=True):
    """world -> all, on ``world``: parameters of the episode about to run.

    run_id: the run (also in every key). episode: index from 0. seed: the run seed (all
    seed streams derive from it, ``protocol.seeds``). config_digest: digest of the run
    config. n_defenders, n_segments: counts. defender_speed: rad/s along the perimeter.
    tick_s: simulated seconds per tick (> 0). channel: the channel model
    (``protocol.channel``). max_cbba_rounds: cap on CBBA rounds per tick (>= 1).
    timing_mode: "lockstep" (logical
    ticks and rounds, the channel model decided by the receiver) or "realtime"
    (wall-clock paced, latency in ms).
    alive: ids of defenders taking part, strictly increasing, each < n_defenders.
    """

    KIND: ClassVar[str] = "episode_start"
    run_id: RunId
    episode: NonNeg
    seed: NonNeg
    config_digest: Digest
    n_defenders: Annotated[int, Meta(ge=1, le=1_000_000)]
    n_segments: Annotated[int, Meta(ge=1, le=1_000_000)]
    defender_speed: Annotated[float, Meta(gt=0.0, le=FLOAT_MAX, description="rad/s along the perimeter")]
    tick_s: Annotated[float, Meta(gt=0.0, le=FLOAT_MAX, description="s of simulated time per tick")]
    channel: ChannelParams
    max_cbba_rounds: Annotated[int, Meta(ge=1, le=100_000)]
    timing_mode: Literal["lockstep", "realtime"]
    alive: tuple[DefenderId, ...]

    def __post_init__(self) -> None:
        _strictly_increasing(self.alive, "alive")
        for i, d in enumerate(self.alive):
            if d >= self.n_defenders:
                raise MalformedMessage(f"alive[{i}]", f"{d} >= n_defenders {self.n_defenders}")


class Observation(Frozen, frozen=True):
    """world -> one defender, on ``obs/<defender_id>``: what it sees when a decision opens.

    time_s: simulated time, s. own_angle: the defender's angle on the perimeter, rad in
    [0, 2 pi), anticlockwise (a defender mid-flight is between segment centres; its legs
    start here). own_segment: the segment holding own_angle. defenders: (id,
    segment) of the other defenders it observes, ids strictly increasing. intruders:
    (intruder_id, segment, time_to_arrival_s) of the intruders it observes, ids unique,
    each in auction_ids. auction_ids: ids of every intruder still in play, strictly
    increasing (the CBBA task universe, identical in every defender's observation of the
    decision). alive: ids of the defenders taking part in this decision, strictly
    increasing (the senders every defender waits for).
    """

    KIND: ClassVar[str] = "observation"
    episode: NonNeg
    tick: NonNeg
    time_s: Seconds
    defender_id: DefenderId
    own_angle: Annotated[float, Meta(ge=0.0, lt=_TWO_PI, description="rad, anticlockwise")]
    own_segment: Segment
    defenders: tuple[tuple[DefenderId, Segment], ...]
    intruders: tuple[IntruderSeen, ...]
    auction_ids: tuple[IntruderId, ...]
    alive: tuple[DefenderId, ...]

    def __post_init__(self) -> None:
        _strictly_increasing(self.auction_ids, "auction_ids")
        _strictly_increasing(self.alive, "alive")
        _strictly_increasing(tuple([d[0] for d in self.defenders]), "defenders")
        ids = tuple([seen[0] for seen in self.intruders])
        _unique(ids, "intruders")
        universe = set(self.auction_ids)
        if universe.issuperset(ids):  # the common case, at C speed
            return
        for k, i in enumerate(ids):
            if i not in universe:
                raise MalformedMessage(f"intruders[{k}][0]", f"intruder {i} not in auction_ids")


class SharedObservation(Frozen, frozen=True):
    """defender -> neighbours, on ``peer/<sender>``: where the sender is and the intruders it sees.

    angle: the sender's ``own_angle`` of the same decision, rad in [0, 2 pi).
    intruders: (intruder_id, segment, time_to_arrival_s), ids unique.
    """

    KIND: ClassVar[str] = "shared_observation"
    sender: DefenderId
    episode: NonNeg
    tick: NonNeg
    angle: Annotated[float, Meta(ge=0.0, lt=_TWO_PI, description="rad, anticlockwise")]
    intruders: tuple[IntruderSeen, ...]

    def __post_init__(self) -> None:
        _unique(tuple(i for i, _, _ in self.intruders), "intruders")


class Bids(Frozen, frozen=True):
    """defender -> neighbours, on ``peer/<sender>``: CBBA state after round ``round``.

    task_ids: task (intruder) ids, strictly increasing. y: winning bid per task
    (dimensionless score, finite). z: winning defender per task, or ``NO_WINNER`` (-1).
    s_agents / s_times: for each agent id (strictly increasing) the time stamp of the
    latest information the sender has from it (lock-step: the round index; real-time:
    seconds). changed: the sender's bundle or winners changed in this round.

    The five lists travel as msgpack arrays.
    """

    KIND: ClassVar[str] = "bids"
    sender: DefenderId
    episode: NonNeg
    tick: NonNeg
    round: NonNeg
    task_ids: tuple[IntruderId, ...]
    y: tuple[Annotated[float, Meta(ge=-FLOAT_MAX, le=FLOAT_MAX, description="bid score, dimensionless")], ...]
    z: tuple[Annotated[int, Meta(ge=NO_WINNER, le=1_000_000)], ...]
    s_agents: tuple[DefenderId, ...]
    s_times: tuple[
        Annotated[float, Meta(ge=0.0, le=FLOAT_MAX, description="round index (lock-step) or s (real time)")], ...
    ]
    changed: bool

    def __post_init__(self) -> None:
        _strictly_increasing(self.task_ids, "task_ids")
        _strictly_increasing(self.s_agents, "s_agents")
        if len(self.y) != len(self.task_ids):
            raise MalformedMessage("y", f"length {len(self.y)} != len(task_ids) {len(self.task_ids)}")
        if len(self.z) != len(self.task_ids):
            raise MalformedMessage("z", f"length {len(self.z)} != len(task_ids) {len(self.task_ids)}")
        if len(self.s_times) != len(self.s_agents):
            raise MalformedMessage("s_times", f"length {len(self.s_times)} != len(s_agents) {len(self.s_agents)}")


class RoundDone(Frozen, frozen=True):
    """defender -> world, on ``to_world/<sender>``: the sender finished CBBA round ``round``
    (and is already playing the next one: defenders pace the rounds themselves).

    changed: its state changed in that round (the world ends the auction when no alive
    defender changed).
    path: its path after that round's consensus: the intruders it would intercept, in
    order, unique (may be empty). When the auction ends after this round, this is the
    sender's plan (protocol version 5; until version 4 a ``plan`` message followed the
    ``auction_end``).
    """

    KIND: ClassVar[str] = "round_done"
    sender: DefenderId
    episode: NonNeg
    tick: NonNeg
    round: NonNeg
    changed: bool
    path: tuple[IntruderId, ...]

    def __post_init__(self) -> None:
        _unique(self.path, "path")


class AuctionEnd(Frozen, frozen=True):
    """world -> all, on ``world``: the auction of (episode, tick) ended after round ``round``
    (every alive defender reported it): each one's plan is the ``path`` of its RoundDone of
    that round, whatever rounds it played since, and the world flies the plans at once."""

    KIND: ClassVar[str] = "auction_end"
    episode: NonNeg
    tick: NonNeg
    round: NonNeg


class Capture(Frozen, frozen=True):
    """world -> watchers, on ``captures`` (no process of the run subscribes to it):
    ``defender_id`` captured ``intruder_id`` at ``time_s`` (s) during ``tick``."""

    KIND: ClassVar[str] = "capture"
    episode: NonNeg
    tick: NonNeg
    time_s: Seconds
    intruder_id: IntruderId
    defender_id: DefenderId


class EpisodeEnd(Frozen, frozen=True):
    """world -> all, on ``world``: the episode is over.

    captured / total: intruders captured / spawned. success_percent: 100 * captured /
    total (100 when total is 0: nothing got through), in [0, 100]. record_digest: digest of the episode record.
    """

    KIND: ClassVar[str] = "episode_end"
    episode: NonNeg
    captured: NonNeg
    total: NonNeg
    success_percent: Annotated[float, Meta(ge=0.0, le=100.0, description="percent")]
    record_digest: Digest

    def __post_init__(self) -> None:
        if self.captured > self.total:
            raise MalformedMessage("captured", f"{self.captured} > total {self.total}")


class Leave(Frozen, frozen=True):
    """either direction: the sender leaves the run. role: "world" | "defender"; sender:
    its id (the world is 0); reason: free text ("done", "shutdown", "error: ...")."""

    KIND: ClassVar[str] = "leave"
    role: Role
    sender: NonNeg
    reason: Text


Message = Union[
    Hello,
    Welcome,
    EpisodeStart,
    Observation,
    SharedObservation,
    Bids,
    RoundDone,
    AuctionEnd,
    Capture,
    EpisodeEnd,
    Leave,
]

MESSAGE_TYPES: dict[str, type] = {
    cls.KIND: cls
    for cls in (
        Hello,
        Welcome,
        EpisodeStart,
        Observation,
        SharedObservation,
        Bids,
        RoundDone,
        AuctionEnd,
        Capture,
        EpisodeEnd,
        Leave,
    )
}
"""KIND -> class; the set of kinds of this protocol version."""
