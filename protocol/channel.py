"""The seeded channel model: whether a message on a link is dropped and how late it is.

Loss and latency are decided by the *receiver* side as a pure function of
(run seed, episode, tick, round, sender, receiver), so the world, every defender and the
in-process runner compute the same fate for the same message, whatever the arrival order
or process. Over Zenoh/TCP nothing is lost by the network; this model is the only source
of simulated loss and latency.

Rule (for the link's ``LinkParams`` p, with u0, u1, u2 = ``rng.random(3)`` from
``seeds.stream(seed, Stream.CHANNEL, episode, tick, round, sender, receiver)``):

- ``dropped     = u0 < p.loss``                       (P[dropped] = p.loss)
- ``delay_rounds``: "none" -> 0; "fixed" -> k; "uniform" -> floor(u1 * (k + 1)), i.e. uniform
  on {0, ..., k}; with k = ``p.latency_rounds`` (lock-step mode, whole CBBA rounds)
- ``delay_ms``: "none" -> 0; "fixed" -> ``p.latency_ms``; "uniform" -> lo + u2 * (hi - lo)
  with [lo, hi] = [``p.latency_ms``, ``p.latency_ms_max``] (real-time mode, milliseconds)

A partition (``ChannelParams.partition``: the defenders cut off from the rest, during ticks
``partition_from_tick`` <= tick < ``partition_to_tick``, None: to the end) drops every message
between the group and the others, both ways, without drawing: the other links' fates do
not change. A link whose parameters are loss 0 and latency "none" gets
``Fate(False, 0, 0.0)`` without drawing (the result is the same; it only saves time). Real-time tick/round indices are
whatever the sender stamps on the message (tick, CBBA round or 0).
"""

import re
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Annotated, Literal

from msgspec import Meta

from .errors import MalformedMessage
from .fields import Frozen
from .seeds import Stream, stream

__all__ = ["LatencyKind", "LinkParams", "ChannelParams", "Fate", "link_name", "link_fate", "NO_FATE", "CUT"]

LatencyKind = Literal["none", "fixed", "uniform"]
_Prob = Annotated[float, Meta(ge=0.0, le=1.0, description="probability")]
_Rounds = Annotated[int, Meta(ge=0, le=1000, description="CBBA rounds")]
_Ms = Annotated[float, Meta(ge=0.0, le=3_600_000.0, description="ms of wall time")]
_LINK_RE = re.compile(r"^(0|[1-9][0-9]{0,8})->(0|[1-9][0-9]{0,8})$")


def link_name(sender: int, receiver: int) -> str:
    """The per-link override key: ``"<sender>->receiver>"``, e.g. ``"3->0"``."""
    return f"{int(sender)}->{int(receiver)}"


def _check_latency(obj: "LinkParams | ChannelParams", prefix: str = "") -> None:
    if obj.latency_kind == "uniform" and obj.latency_ms_max < obj.latency_ms:
        raise MalformedMessage(f"{prefix}latency_ms_max", "must be >= latency_ms for uniform latency")


class LinkParams(Frozen, frozen=True):
    """Channel parameters of one directed link.

    loss: drop probability, in [0, 1].
    latency_kind: "none" | "fixed" | "uniform".
    latency_rounds: lock-step delay k, whole CBBA rounds (fixed: k; uniform: 0..k).
    latency_ms: real-time delay, ms (fixed value, or lower bound of uniform).
    latency_ms_max: real-time upper bound of uniform delay, ms (>= latency_ms).
    """

    loss: _Prob = 0.0
    latency_kind: LatencyKind = "none"
    latency_rounds: _Rounds = 0
    latency_ms: _Ms = 0.0
    latency_ms_max: _Ms = 0.0

    def __post_init__(self) -> None:
        _check_latency(self)

    @property
    def is_perfect(self) -> bool:
        """True when nothing is ever dropped or delayed."""
        return self.loss == 0.0 and self.latency_kind == "none"


class ChannelParams(Frozen, frozen=True, dict=True):
    """Channel parameters of a run: defaults for every link plus per-link overrides.

    The first five fields are the default ``LinkParams`` (same meaning and units).
    per_link: overrides keyed by ``link_name(sender, receiver)``; pass a dict, it is stored
    as a tuple of (key, LinkParams) pairs sorted by key (hashable, deterministic on the wire).
    partition: defender ids cut off from the others (sorted, unique; empty: none).
    partition_from_tick, partition_to_tick: the ticks of the cut, from (inclusive) to
        (exclusive; None: the end of the episode), in world ticks.
    """

    loss: _Prob = 0.0
    latency_kind: LatencyKind = "none"
    latency_rounds: _Rounds = 0
    latency_ms: _Ms = 0.0
    latency_ms_max: _Ms = 0.0
    per_link: tuple[tuple[Annotated[str, Meta(max_length=21)], LinkParams], ...] = ()
    partition: tuple[Annotated[int, Meta(ge=0, le=999_999_999)], ...] = ()
    partition_from_tick: Annotated[int, Meta(ge=0)] = 0
    partition_to_tick: Annotated[int, Meta(ge=0)] | None = None

    @staticmethod
    def _prepare(values: dict) -> dict:
        per_link = values.get("per_link")
        if isinstance(per_link, Mapping):
            values = {**values, "per_link": tuple(sorted(per_link.items()))}
        return values

    def __post_init__(self) -> None:
        _check_latency(self)
        names = [k for k, _ in self.per_link]
        for i, name in enumerate(names):
            if not _LINK_RE.fullmatch(name):
                raise MalformedMessage(f"per_link[{i}][0]", f"{name!r} is not '<sender>-><receiver>'")
        if names != sorted(set(names)):
            raise MalformedMessage("per_link", "keys must be unique and sorted")
        if list(self.partition) != sorted(set(self.partition)):
            raise MalformedMessage("partition", "defender ids must be unique and sorted")
        if self.partition_to_tick is not None and self.partition_to_tick < self.partition_from_tick:
            raise MalformedMessage("partition_to_tick", "must be >= partition_from_tick")

    @cached_property
    def default_link(self) -> LinkParams:
        """The parameters of every link without an override."""
        return LinkParams(self.loss, self.latency_kind, self.latency_rounds, self.latency_ms, self.latency_ms_max)

    @cached_property
    def _overrides(self) -> dict[str, LinkParams]:
        return dict(self.per_link)

    def for_link(self, sender: int, receiver: int) -> LinkParams:
        """Parameters of the directed link sender -> receiver."""
        if not self.per_link:
            return self.default_link
        return self._overrides.get(link_name(sender, receiver), self.default_link)

    def cut(self, tick: int, sender: int, receiver: int) -> bool:
        """True when the partition separates sender and receiver at ``tick`` (module doc)."""
        if not self.partition or tick < self.partition_from_tick:
            return False
        if self.partition_to_tick is not None and tick >= self.partition_to_tick:
            return False
        return (sender in self.partition) != (receiver in self.partition)

    @cached_property
    def max_delay_rounds(self) -> int:
        """The largest lock-step delay of any link, in CBBA rounds (``link_fate``: a fixed
        link delays by ``latency_rounds``, a uniform one by at most that, none by 0)."""
        links = [self.default_link] + [lp for _, lp in self.per_link]
        return max(lp.latency_rounds if lp.latency_kind != "none" else 0 for lp in links)

    @cached_property
    def quiet_rounds(self) -> int:
        """CBBA rounds without change that end an auction (docs/protocol.md §6.2): 1 + the
        largest delay in rounds of any link (``max_delay_rounds``), so a delayed bid can
        still land."""
        return 1 + self.max_delay_rounds


@dataclass(frozen=True)
class Fate:
    """What happens to one message on one link.

    dropped: the receiver discards it.
    delay_rounds: lock-step mode: processed this many CBBA rounds after it was sent.
    delay_ms: real-time mode: delivered this many milliseconds after it arrived.
    """

    dropped: bool
    delay_rounds: int
    delay_ms: float


NO_FATE = Fate(False, 0, 0.0)
#: The fate of a message across a partition.
CUT = Fate(True, 0, 0.0)


def link_fate(
    params: ChannelParams, seed: int, episode: int, tick: int, round: int, sender: int, receiver: int
) -> Fate:
    """Fate of the message of (episode, tick, round) on link sender -> receiver (see module doc).

    ``round`` is the channel *slot* of the message within the tick: the lock-step flow
    (docs/protocol.md) uses slot r for the Bids of CBBA round r and slot 1_000_000
    (``agents.defender_core.SHARE_ROUND``) for SharedObservation, so the two phases never
    share a draw (``EpisodeStart.max_cbba_rounds`` is at most 100_000).
    """
    if params.cut(tick, sender, receiver):
        return CUT
    lp = params.for_link(sender, receiver)
    if lp.is_perfect:
        return NO_FATE
    u0, u1, u2 = stream(seed, Stream.CHANNEL, episode, tick, round, sender, receiver).random(3).tolist()
    dropped = u0 < lp.loss
    k = lp.latency_rounds
    if lp.latency_kind == "none":
        rounds, ms = 0, 0.0
    elif lp.latency_kind == "fixed":
        rounds, ms = k, lp.latency_ms
    else:
        rounds = min(int(u1 * (k + 1)), k)
        ms = lp.latency_ms + u2 * (lp.latency_ms_max - lp.latency_ms)
    return Fate(dropped, rounds, float(ms))
