"""Every error a user or a peer can cause, under one base.

``DpdpError`` is the base of everything the project raises for bad input, so a command
line catches one type and prints one line (exit status 2), and a node catches one type,
counts it and keeps going:

- ``ConfigError``: a configuration, scenario, data set or model file, or a command-line
  option, is invalid; the message names the field (``world.defender_speed: ...``).
- ``ProtocolError`` and its subclasses: bytes are not a valid message of this protocol
  version; ``codec.decode`` lets no other exception type escape.

Both kinds of field check come from the one validation engine, msgspec (``protocol.fields``).
"""

from __future__ import annotations

__all__ = ["DpdpError", "ConfigError", "ProtocolError", "VersionMismatch", "UnknownKind", "MalformedMessage"]


class DpdpError(ValueError):
    """Base class of every error caused by bad input (files, options, messages)."""


class ConfigError(DpdpError):
    """A configuration or scenario file, data set, model file or option is invalid; the
    message names the field or file."""


class ProtocolError(DpdpError):
    """Base class: the input is not a valid message of this protocol version."""


class VersionMismatch(ProtocolError):
    """The envelope's ``v`` is an integer other than ``PROTOCOL_VERSION``."""

    def __init__(self, got: int, expected: int) -> None:
        super().__init__(f"protocol version {got} received, {expected} expected")
        self.got = got
        self.expected = expected


class UnknownKind(ProtocolError):
    """The envelope's ``k`` names no message kind of this protocol version."""

    def __init__(self, kind: object) -> None:
        super().__init__(f"unknown message kind {kind!r}")
        self.kind = kind


class MalformedMessage(ProtocolError):
    """A field is missing, extra, mistyped or out of range; ``field`` names it.

    ``field`` is a path: ``"intruders[2][1]"``, ``"channel.loss"``, or ``"<envelope>"``
    / ``"<envelope>.k"`` for the envelope itself. The validation engine raises it for
    every field error of a message; a configuration struct raises a ``ConfigError`` instead.
    """

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason
