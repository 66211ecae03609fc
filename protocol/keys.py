"""Every Zenoh key expression of the project, built and parsed here.

Layout (``<P>`` = ``dpdp/v<PROTOCOL_VERSION>/<run_id>``):

=====================================  ==========================  =======================
key                                    publisher -> subscriber     messages
=====================================  ==========================  =======================
``<P>/world``                          world -> all defenders      EpisodeStart, Welcome,
                                                                   AuctionEnd, EpisodeEnd,
                                                                   Leave
``<P>/captures``                       world -> watchers (no       Capture
                                       process of the run)
``<P>/obs/<defender_id>``              world -> that defender      Observation
``<P>/to_world/<defender_id>``         defender -> world           Hello, RoundDone, Leave
``<P>/peer/<sender>``                  defender -> every defender  SharedObservation, Bids,
                                       (subscribe ``<P>/peer/*``)  Leave
``<P>/alive/<role>/<id>``              liveliness token            (no payload)
=====================================  ==========================  =======================

Ids are decimal ints >= 0 without leading zeros; ``role`` is "world" or "defender" (the
world's id is 0). A run id is 1..64 characters from ``[A-Za-z0-9_.-]`` (so never ``/``,
``*``, ``$``, ``#``, ``?`` or spaces): one chunk, hence two different run ids never
match each other's keys, even with ``**``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from .codec import PROTOCOL_VERSION

__all__ = [
    "ROOT",
    "ROLES",
    "KeyInfo",
    "validate_run_id",
    "prefix",
    "run_wildcard",
    "world_key",
    "captures_key",
    "obs_key",
    "obs_wildcard",
    "to_world_key",
    "to_world_wildcard",
    "peer_key",
    "peer_wildcard",
    "alive_key",
    "alive_wildcard",
    "parse_key",
    "parse_alive",
]

ROOT = "dpdp"
ROLES = ("world", "defender")
Channel = Literal["world", "captures", "obs", "to_world", "peer", "alive"]
_RUN_ID_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_ID_RE = re.compile(r"^(0|[1-9][0-9]{0,17})$")


def validate_run_id(run_id: str) -> str:
    """Return ``run_id`` if it is 1..64 chars of ``[A-Za-z0-9_.-]``, else raise ValueError."""
    if not isinstance(run_id, str) or not _RUN_ID_RE.fullmatch(run_id):
        raise ValueError(f"invalid run id {run_id!r}: use 1..64 characters of [A-Za-z0-9_.-]")
    return run_id


def _id(x: int) -> str:
    if isinstance(x, bool) or not isinstance(x, int) or x < 0:
        raise ValueError(f"id must be an int >= 0, got {x!r}")
    return str(int(x))


def _role(role: str) -> str:
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    return role


def prefix(run_id: str) -> str:
    """``dpdp/v<version>/<run_id>``."""
    return f"{ROOT}/v{PROTOCOL_VERSION}/{validate_run_id(run_id)}"


def run_wildcard(run_id: str) -> str:
    """Everything of one run: ``<P>/**``."""
    return f"{prefix(run_id)}/**"


def world_key(run_id: str) -> str:
    """World broadcasts: ``<P>/world``."""
    return f"{prefix(run_id)}/world"


def captures_key(run_id: str) -> str:
    """The world's captures, for whoever watches the run (no defender needs them):
    ``<P>/captures``."""
    return f"{prefix(run_id)}/captures"


def obs_key(run_id: str, defender_id: int) -> str:
    """World -> one defender: ``<P>/obs/<defender_id>``."""
    return f"{prefix(run_id)}/obs/{_id(defender_id)}"


def obs_wildcard(run_id: str) -> str:
    """All observation keys: ``<P>/obs/*``."""
    return f"{prefix(run_id)}/obs/*"


def to_world_key(run_id: str, defender_id: int) -> str:
    """Defender -> world: ``<P>/to_world/<defender_id>``."""
    return f"{prefix(run_id)}/to_world/{_id(defender_id)}"


def to_world_wildcard(run_id: str) -> str:
    """What the world subscribes to: ``<P>/to_world/*``."""
    return f"{prefix(run_id)}/to_world/*"


def peer_key(run_id: str, sender: int) -> str:
    """Defender -> defenders: ``<P>/peer/<sender>``."""
    return f"{prefix(run_id)}/peer/{_id(sender)}"


def peer_wildcard(run_id: str) -> str:
    """What a defender subscribes to: ``<P>/peer/*`` (its bus never hands it its own)."""
    return f"{prefix(run_id)}/peer/*"


def alive_key(run_id: str, role: str, ident: int) -> str:
    """Liveliness token of one process: ``<P>/alive/<role>/<id>``."""
    return f"{prefix(run_id)}/alive/{_role(role)}/{_id(ident)}"


def alive_wildcard(run_id: str, role: str | None = None) -> str:
    """``<P>/alive/<role>/*``, or ``<P>/alive/*/*`` for every role."""
    return f"{prefix(run_id)}/alive/{_role(role) if role is not None else '*'}/*"


@dataclass(frozen=True)
class KeyInfo:
    """A parsed concrete key.

    channel: "world" | "captures" | "obs" | "to_world" | "peer" | "alive".
    role / ident: the process the key belongs to: the publisher for world, captures,
    to_world, peer and alive keys; for obs keys role is "defender" and ident the
    addressee. ident is None for the world's world and captures keys (the world is id 0
    only in liveliness).
    """

    run_id: str
    channel: Channel
    role: str
    ident: int | None


#: Keys parsed before (a node hears a handful of keys over and over); bounded, so the keys
#: of a flood cannot grow it.
_PARSED: dict[str, KeyInfo] = {}
_PARSED_MAX = 4096


def parse_key(key: str) -> KeyInfo:
    """Inverse of the builders above for concrete keys; ValueError for anything else."""
    info = _PARSED.get(key) if type(key) is str else None
    if info is None:
        info = _parse_key(key)
        if len(_PARSED) >= _PARSED_MAX:
            _PARSED.clear()
        _PARSED[key] = info
    return info


def _parse_key(key: str) -> KeyInfo:
    parts = key.split("/") if isinstance(key, str) else []
    if len(parts) < 4 or parts[0] != ROOT or parts[1] != f"v{PROTOCOL_VERSION}":
        raise ValueError(f"not a dpdp v{PROTOCOL_VERSION} key: {key!r}")
    run_id, rest = parts[2], parts[3:]
    validate_run_id(run_id)
    head = rest[0]
    if head in ("world", "captures") and len(rest) == 1:
        return KeyInfo(run_id, head, "world", None)
    if head in ("obs", "to_world", "peer") and len(rest) == 2 and _ID_RE.fullmatch(rest[1]):
        return KeyInfo(run_id, head, "defender", int(rest[1]))
    if head == "alive" and len(rest) == 3 and rest[1] in ROLES and _ID_RE.fullmatch(rest[2]):
        return KeyInfo(run_id, "alive", rest[1], int(rest[2]))
    raise ValueError(f"unknown dpdp key: {key!r}")


def parse_alive(key: str) -> tuple[str, int]:
    """(role, id) of a liveliness key; ValueError if ``key`` is not one."""
    info = parse_key(key)
    if info.channel != "alive" or info.ident is None:
        raise ValueError(f"not a liveliness key: {key!r}")
    return info.role, info.ident
