"""The versioned msgpack envelope: ``{"v": PROTOCOL_VERSION, "k": KIND, "b": body}``.

``encode`` writes the envelope map in the order v, k, b and the body fields in dataclass
order (tuples as arrays, nested parameter dataclasses as maps, floats always float64),
so the same message always gives the same bytes. ``decode`` is strict and lets only
``ProtocolError`` subclasses escape for any input:

- not msgpack, trailing bytes, not a map, missing / extra envelope key -> ``MalformedMessage``
- ``v`` an int other than ``PROTOCOL_VERSION`` -> ``VersionMismatch``
- ``k`` not a known kind -> ``UnknownKind``
- body missing / extra / mistyped / out-of-range field -> ``MalformedMessage`` naming it
  (bool is never an int; an int is accepted for a float; NaN and infinity are refused)

Any change of the bytes of an existing message (field added, renamed, reordered, retyped)
requires bumping ``PROTOCOL_VERSION`` (the key prefix carries it too).
"""

from __future__ import annotations

from typing import Any

import msgpack

from . import schema
from .errors import MalformedMessage, ProtocolError, UnknownKind, VersionMismatch
from .messages import MESSAGE_TYPES, Message

__all__ = [
    "PROTOCOL_VERSION",
    "encode",
    "decode",
    "ProtocolError",
    "VersionMismatch",
    "UnknownKind",
    "MalformedMessage",
]

PROTOCOL_VERSION = 7
_MAX_BYTES = 16 * 1024 * 1024
_ENVELOPE_KEYS = ("v", "k", "b")


def encode(msg: Message) -> bytes:
    """Envelope bytes of ``msg`` (deterministic)."""
    kind = getattr(type(msg), "KIND", None)
    if kind not in MESSAGE_TYPES or MESSAGE_TYPES[kind] is not type(msg):
        raise TypeError(f"not a protocol message: {type(msg).__name__}")
    return msgpack.packb(
        {"v": PROTOCOL_VERSION, "k": kind, "b": schema.wire_map(msg)}, use_bin_type=True
    )


def _unpack(data: bytes) -> Any:
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MalformedMessage("<envelope>", f"expected bytes, got {type(data).__name__}")
    if len(data) > _MAX_BYTES:
        raise MalformedMessage("<envelope>", f"{len(data)} bytes exceed {_MAX_BYTES}")
    try:
        return msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, use_list=True)
    except Exception as e:  # msgpack raises ValueError, TypeError, ExtraData, StackError, ...
        raise MalformedMessage("<envelope>", f"not msgpack: {type(e).__name__}: {e}") from None


def decode(data: bytes) -> Message:
    """The message in ``data``; raises a ``ProtocolError`` subclass on any invalid input."""
    env = _unpack(data)
    if not isinstance(env, dict):
        raise MalformedMessage("<envelope>", f"expected map, got {type(env).__name__}")
    for key in env:
        if key not in _ENVELOPE_KEYS:
            raise MalformedMessage(f"<envelope>.{key}", "unexpected envelope key")
    for key in _ENVELOPE_KEYS:
        if key not in env:
            raise MalformedMessage(f"<envelope>.{key}", "missing envelope key")
    v, k, body = env["v"], env["k"], env["b"]
    if isinstance(v, bool) or not isinstance(v, int):
        raise MalformedMessage("<envelope>.v", f"expected int, got {type(v).__name__}")
    if v != PROTOCOL_VERSION:
        raise VersionMismatch(v, PROTOCOL_VERSION)
    if not isinstance(k, str) or k not in MESSAGE_TYPES:
        raise UnknownKind(k)
    return schema.from_wire(MESSAGE_TYPES[k], body)
