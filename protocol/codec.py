"""The versioned msgpack envelope: ``{"k": KIND, "v": PROTOCOL_VERSION, "b": body}``.

The envelope is a tagged union on ``k`` (one envelope struct per kind, its ``b`` the
message), encoded and decoded by one msgspec ``Encoder`` / ``Decoder`` pair per process.
``encode`` writes the envelope map in the order k, v, b and the body fields in struct
order (tuples as arrays, nested parameter structs as maps, floats always float64), so the
same message always gives the same bytes. ``decode`` is strict and lets only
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

from typing import Any, Union

import msgspec

from .errors import MalformedMessage, ProtocolError, UnknownKind, VersionMismatch
from .fields import field_error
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

PROTOCOL_VERSION = 8
_MAX_BYTES = 16 * 1024 * 1024
_ENVELOPE_KEYS = ("k", "v", "b")

_ENVELOPES: dict[type, type] = {
    cls: msgspec.defstruct(
        f"{cls.__name__}Envelope",
        [("v", int), ("b", cls)],
        tag_field="k",
        tag=kind,
        frozen=True,
        forbid_unknown_fields=True,
    )
    for kind, cls in MESSAGE_TYPES.items()
}
_ENCODER = msgspec.msgpack.Encoder()
_DECODER = msgspec.msgpack.Decoder(Union[tuple(_ENVELOPES.values())])  # type: ignore[misc]


def encode(msg: Message) -> bytes:
    """Envelope bytes of ``msg`` (deterministic)."""
    envelope = _ENVELOPES.get(type(msg))
    if envelope is None:
        raise TypeError(f"not a protocol message: {type(msg).__name__}")
    return _ENCODER.encode(envelope(PROTOCOL_VERSION, msg))


def decode(data: bytes) -> Message:
    """The message in ``data``; raises a ``ProtocolError`` subclass on any invalid input."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MalformedMessage("<envelope>", f"expected bytes, got {type(data).__name__}")
    if len(data) > _MAX_BYTES:
        raise MalformedMessage("<envelope>", f"{len(data)} bytes exceed {_MAX_BYTES}")
    try:
        env = _DECODER.decode(data)
    except (msgspec.MsgspecError, RecursionError, ValueError, TypeError, OverflowError) as exc:
        raise _diagnosis(data, exc) from None
    if env.v != PROTOCOL_VERSION:
        raise VersionMismatch(env.v, PROTOCOL_VERSION)
    return env.b


def _diagnosis(data: bytes, exc: Exception) -> ProtocolError:
    """What is wrong with ``data``, which the typed decoder refused with ``exc``: the
    envelope is checked first, in the order of the module docstring, then the body."""
    try:
        env: Any = msgspec.msgpack.decode(data)
    except Exception as e:  # malformed or truncated bytes, trailing bytes, nesting too deep
        return MalformedMessage("<envelope>", f"not msgpack: {type(e).__name__}: {e}")
    if not isinstance(env, dict):
        return MalformedMessage("<envelope>", f"expected map, got {type(env).__name__}")
    for key in env:
        if not isinstance(key, str):
            return MalformedMessage("<envelope>", f"map key {key!r} is not a string")
        if key not in _ENVELOPE_KEYS:
            return MalformedMessage(f"<envelope>.{key}", "unexpected envelope key")
    for key in _ENVELOPE_KEYS:
        if key not in env:
            return MalformedMessage(f"<envelope>.{key}", "missing envelope key")
    v, k = env["v"], env["k"]
    if isinstance(v, bool) or not isinstance(v, int):
        return MalformedMessage("<envelope>.v", f"expected int, got {type(v).__name__}")
    if v != PROTOCOL_VERSION:
        return VersionMismatch(v, PROTOCOL_VERSION)
    if not isinstance(k, str) or k not in MESSAGE_TYPES:
        return UnknownKind(k)
    if isinstance(exc, msgspec.ValidationError):
        return field_error(exc, strip="b", root=env["b"])
    return MalformedMessage("<body>", f"{type(exc).__name__}: {exc}")
