"""Receiver-side semantic checks shared by both cores: who may send what on which key, and
a per-reason count of the messages a receiver dropped.

The decoder (``protocol.codec``, on msgspec) guarantees types and shapes:
every field is present, typed, finite and inside its static range. What it cannot know
is the episode a receiver is in (``n_segments``, the team, the alive set, the auction,
the current episode / tick / round) or the key a message arrived on. Those checks belong
to the receiver's core (``agents.defender_core.DefenderCore``, ``worldsim.world_core.WorldCore``);
a message that fails one is counted here under a short, stable reason and dropped
(docs/protocol.md §9 lists every check).

``origin_problem(msg, origin)`` is the key rule: ``origin`` is the parsed key the message
arrived on (``protocol.keys.KeyInfo``; the edge knows it, the in-process runner passes
None because it routes messages itself).
"""

from __future__ import annotations

from collections.abc import Mapping

from .keys import KeyInfo
from .messages import (
    AuctionEnd,
    Bids,
    Capture,
    EpisodeEnd,
    EpisodeStart,
    Hello,
    Leave,
    Message,
    Observation,
    RoundDone,
    SharedObservation,
    Welcome,
)

__all__ = ["REASONS", "Rejections", "origin_problem", "KEY_OF_KIND"]

#: Every reason a receiver may count, with what it means (docs/protocol.md §9).
REASONS: Mapping[str, str] = {
    "wrong_key": "the kind is not carried on this key (e.g. a world kind from a defender's key)",
    "sender_key_mismatch": "the claimed sender is not the process whose key the message came on",
    "wrong_addressee": "an observation for another defender, or one whose alive set omits the receiver",
    "wrong_run": "episode_start of another run id",
    "config_mismatch": "episode_start whose config digest or run constants differ from the run's",
    "stale_episode": "an episode before the current one (or a replayed episode_start)",
    "future_episode": "an episode more than one ahead of the current one",
    "stale_tick": "a tick before the decision under way (or a replayed observation)",
    "future_tick": "a tick that cannot come yet (world kinds of a later tick, or beyond the bound)",
    "stale_round": "a CBBA round already played",
    "future_round": "a CBBA round that cannot come yet, or beyond max_cbba_rounds",
    "out_of_turn": "a valid message the receiver's phase does not expect",
    "duplicate": "a second message of one sender for the same (episode, tick, round, kind)",
    "segment_out_of_range": "a segment >= n_segments",
    "unknown_defender": "a defender id outside the team, not alive in this decision, or the receiver itself",
    "unknown_intruder": "an intruder id outside the auction's task universe",
    "task_mismatch": "bids whose task_ids / s_agents differ from the auction's",
    "future_timestamp": "bids with a CBBA time stamp later than the round they were sent in",
    "time_mismatch": "an observation whose time_s is not tick * tick_s",
    "early_overflow": "the buffer of messages for a later tick is full",
    "internal_error": "the core raised on the message (a bug; counted, the message dropped)",
}

#: Which key carries each kind, and the role that publishes on it.
KEY_OF_KIND: Mapping[type, tuple[str, str]] = {
    Hello: ("to_world", "defender"),
    RoundDone: ("to_world", "defender"),
    SharedObservation: ("peer", "defender"),
    Bids: ("peer", "defender"),
    Observation: ("obs", "world"),
    Welcome: ("world", "world"),
    EpisodeStart: ("world", "world"),
    AuctionEnd: ("world", "world"),
    EpisodeEnd: ("world", "world"),
    Capture: ("captures", "world"),
}


class Rejections:
    """Messages a receiver dropped, counted by reason (a reason of ``REASONS``).

    ``add(reason)`` counts one and returns ``[]`` (the receiver's output for a dropped
    message), so a check reads ``return self.rejections.add("duplicate")``.
    """

    def __init__(self) -> None:
        self._by_reason: dict[str, int] = {}
        self.last_error = ""  # repr of the last internal error, for diagnosis

    def add(self, reason: str, count: int = 1) -> list:
        if reason not in REASONS:
            raise ValueError(f"unknown rejection reason {reason!r}")
        self._by_reason[reason] = self._by_reason.get(reason, 0) + count
        return []

    @property
    def total(self) -> int:
        return sum(self._by_reason.values())

    def by_reason(self) -> dict[str, int]:
        """Counts by reason, sorted by reason (JSON-ready)."""
        return dict(sorted(self._by_reason.items()))

    def __getitem__(self, reason: str) -> int:
        return self._by_reason.get(reason, 0)

    def __repr__(self) -> str:
        return f"Rejections({self.by_reason()})"


def _claimed_sender(msg: Message) -> int | None:
    if isinstance(msg, Hello):
        return msg.defender_id
    return getattr(msg, "sender", None)


def origin_problem(msg: Message, origin: KeyInfo | None) -> str | None:
    """Why ``msg`` may not arrive on key ``origin`` (a reason), or None when it may.

    World kinds only on the world's keys (``world``; captures on ``captures``,
    observations on ``obs/<d>``, and an ``EpisodeStart`` there too: the catch-up of a
    defender that returns mid-episode),
    defender kinds only on the sending defender's own key (``to_world/<d>`` or
    ``peer/<d>``) with ``sender`` (Hello: ``defender_id``) equal to d; a Leave's role
    must match the key's (world: ``world`` key, sender 0; defender: its own key).
    """
    if origin is None:
        return None
    if isinstance(msg, Leave):
        if msg.role == "world":
            if origin.channel != "world":
                return "wrong_key"
            return None if msg.sender == 0 else "sender_key_mismatch"
        if origin.channel not in ("to_world", "peer"):
            return "wrong_key"
        return None if msg.sender == origin.ident else "sender_key_mismatch"
    if isinstance(msg, EpisodeStart) and origin.channel == "obs":
        return None
    channel, _ = KEY_OF_KIND.get(type(msg), (None, None))
    if channel != origin.channel:
        return "wrong_key"
    if channel in ("to_world", "peer") and _claimed_sender(msg) != origin.ident:
        return "sender_key_mismatch"
    if channel == "obs" and msg.defender_id != origin.ident:
        return "wrong_addressee"
    return None
