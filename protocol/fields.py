"""Typed, bounded, frozen fields on msgspec: the base of every message and parameter struct.

A class derives from ``Frozen`` (a frozen ``msgspec.Struct`` that refuses unknown fields)
or ``Params`` (the same, for parameters and configuration: its errors are
``ConfigError``) and declares its fields as ``typing.Annotated[T, msgspec.Meta(...)]``,
units in the ``Meta``'s description or the docstring; msgspec is the one validation
engine. Rules of the annotations used here: a bool is never an int; an int is accepted for
a float and becomes a float; NaN fails every bound and infinity every bound on its side,
so a float field closes an open side with ``FLOAT_MAX`` (``Finite``: any finite float);
msgspec's int bounds fit int64, so a count up to 2**64 - 1 is ``UInt64``. Cross-field
rules live in the class's ``__post_init__``, which raises ``MalformedMessage`` (or
``ConfigError``) naming the field; msgspec runs it after every decode and conversion. A
class may define a static ``_prepare(values) -> values`` that rewrites the keyword values
of a Python construction first (``ChannelParams``: a dict of links becomes sorted pairs).

Three ways in, one engine:

- Python construction (``Observation(tick=3, ...)``, positional or keyword): every field
  goes through ``msgspec.convert``, so an invalid struct cannot be built. Numpy scalars and
  arrays become Python scalars and lists first, lists become tuples.
- ``protocol.codec.decode``: msgspec's msgpack decoder builds the struct directly.
- ``from_doc``: a decoded JSON / TOML table; missing keys take their defaults.

A failure is a ``MalformedMessage`` whose ``field`` is the path (``"intruders[2][1]"``,
``"channel.loss"``); a class whose ``ERROR`` is ``ConfigError`` raises that instead, with
the same text. The structs also answer ``dataclasses.fields``, ``dataclasses.replace``
(validated like a construction) and ``dataclasses.asdict``.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import re
import sys
from typing import Annotated, Any, ClassVar

import msgspec
from msgspec import Meta

from .errors import ConfigError, DpdpError, MalformedMessage

__all__ = [
    "Frozen",
    "Params",
    "FINITE",
    "FLOAT_MAX",
    "U64",
    "Finite",
    "UInt64",
    "field_error",
    "from_doc",
    "to_builtins",
]

FLOAT_MAX = sys.float_info.max
U64 = 2**64 - 1
"""The largest int msgpack carries."""

FINITE = Meta(ge=-FLOAT_MAX, le=FLOAT_MAX)
"""The bounds of a float field without bounds of its own: every finite float (NaN and
infinities fail any bound)."""
Finite = Annotated[float, FINITE]
UInt64 = Annotated[int, Meta(ge=0)]
"""An int in 0..2**64 - 1 (a seed, a counter). msgspec's bounds fit int64, so the upper
one is checked at construction; no larger int reaches a decoder (msgpack carries none)."""


class _Validated(msgspec.StructMeta):
    """Python construction of a ``Frozen`` class goes through ``msgspec.convert`` (decoding
    does not call the class: msgspec builds the instance itself)."""

    def __new__(mcls, name, bases, namespace, **kwargs):
        cls = super().__new__(mcls, name, bases, namespace, **kwargs)
        # dataclasses.fields / replace / asdict see the struct's fields (keyword-only, same defaults)
        names, defaults = cls.__struct_fields__, cls.__struct_defaults__
        specs = []
        for i, f in enumerate(names):
            k = i - (len(names) - len(defaults))
            d = defaults[k] if k >= 0 else dataclasses.MISSING
            spec = (
                dataclasses.field(kw_only=True, default_factory=d.factory)
                if hasattr(d, "factory")
                else dataclasses.field(kw_only=True, default=d)
            )
            specs.append((f, Any, spec))
        cls.__dataclass_fields__ = dataclasses.make_dataclass(name, specs).__dataclass_fields__
        hints = {}
        for klass in reversed(cls.__mro__):
            hints.update(getattr(klass, "__annotations__", {}))
        u64 = tuple(f for f in cls.__struct_fields__ if hints.get(f) is UInt64 or hints.get(f) == "UInt64")
        cls._u64 = u64
        cls._u64_values = (
            None
            if not u64
            else operator.attrgetter(*u64)
            if len(u64) > 1
            else (lambda obj, name=u64[0]: (getattr(obj, name),))
        )
        prepare = namespace.get("_prepare")
        cls._prepare_values = prepare.__func__ if isinstance(prepare, staticmethod) else None
        return cls

    def __call__(cls, *args, **kwargs):
        if args:
            names = cls.__struct_fields__
            if len(args) > len(names):
                raise TypeError(f"{cls.__name__} takes at most {len(names)} positional arguments")
            values = dict(zip(names, args))
            for k in kwargs:
                if k in values:
                    raise TypeError(f"{cls.__name__} got multiple values for argument {k!r}")
            values.update(kwargs)
        else:
            values = kwargs
        if cls._prepare_values is not None:
            values = cls._prepare_values(values)
        try:
            obj = msgspec.convert(values, cls)
        except msgspec.ValidationError as exc:
            obj = _convert_again(cls, values, exc)
        if cls._u64_values is not None and max(cls._u64_values(obj)) > U64:
            name = next(n for n in cls._u64 if getattr(obj, n) > U64)
            err = MalformedMessage(name, f"must be <= {U64} (64 bits), got {getattr(obj, name)}")
            raise (ConfigError(str(err)) if issubclass(cls.ERROR, ConfigError) else err)
        return obj


def _convert_again(cls: type, values: Any, exc: msgspec.ValidationError) -> Any:
    """``cls`` from ``values`` that msgspec refused with ``exc``: once more with numpy
    scalars and arrays as Python values, else the error naming the field."""
    plain = _plain(values)
    if plain is not None:
        try:
            return msgspec.convert(plain, cls)
        except msgspec.ValidationError as again:
            exc = again
    config = issubclass(cls.ERROR, ConfigError)
    err = field_error(exc, root=plain if plain is not None else values, config=config)
    if isinstance(err, MalformedMessage) and config:
        field = err.field if err.field not in ("", "<body>") else cls.__name__
        raise ConfigError(f"{field}: {err.reason}") from None
    raise err from None


def _plain(value: Any) -> Any:
    """``value`` with numpy scalars and arrays (anything with ``tolist``) as Python values and
    tuples as lists, or None when there is nothing to convert."""
    changed = False

    def walk(v):
        nonlocal changed
        t = type(v)
        if t is int or t is float or t is str or t is bool or v is None:
            return v
        if t is tuple or t is list:
            return [walk(x) for x in v]
        if t is dict:
            return {k: walk(x) for k, x in v.items()}
        tolist = getattr(v, "tolist", None)
        if tolist is not None and not isinstance(v, msgspec.Struct):
            changed = True
            return tolist()
        return v

    out = walk(value)
    return out if changed else None


class Frozen(msgspec.Struct, metaclass=_Validated, frozen=True, forbid_unknown_fields=True):
    """Base of the validated frozen structs (module docstring)."""

    ERROR: ClassVar[type[DpdpError]] = MalformedMessage

    @classmethod
    def built(cls, **values: Any) -> Any:
        """An instance from keyword ``values`` that are already Python values of the fields'
        types and bounds (a core's own message, made from its validated state), without
        ``msgspec.convert``: ``__post_init__`` still runs, and every decoder checks the
        encoded message in full, so only the process that built it skips the type checks."""
        return msgspec.StructMeta.__call__(cls, **values)


class Params(Frozen, frozen=True):
    """Base of the parameter and configuration structs: a bad field is a ``ConfigError``."""

    ERROR = ConfigError


_AT = re.compile(r"^(.*) - at `\$(.*)`$", re.S)
_MISSING = re.compile(r"^Object missing required field `(.+)`$")
_UNKNOWN = re.compile(r"^Object contains unknown field `(.+)`$")
_BOUND = re.compile(r"^Expected `(\w+)` (>=|<=|>|<) (\S+)$")
_LENGTH = re.compile(r"^Expected `(\w+)` of length (>=|<=) (\d+)$")
_TYPE = re.compile(r"^Expected `(\w+)`, got `([\w.]+)`$")
_NAMES = {
    "int": "an integer",
    "float": "a number",
    "bool": "true/false",
    "str": "a string",
    "array": "a list",
    "object": "an object (table)",
    "null": "nothing",
}


def _join(path: str, field: str) -> str:
    if not path:
        return field
    return path + field if field.startswith("[") else f"{path}.{field}"


def _reason(text: str) -> str:
    """msgspec's words for a failed field rule, in the project's: "must be >= 0", "expected
    a number, got str"."""
    m = _BOUND.match(text)
    if m:
        kind, op, bound = m.groups()
        if kind == "float" and bound.lstrip("-") == repr(FLOAT_MAX):
            return "must be finite (NaN and infinities are refused)"
        x = float(bound)
        return f"must be {op} {int(x) if x.is_integer() else bound}"
    m = _LENGTH.match(text)
    if m:
        kind, op, n = m.groups()
        if kind == "array" and op == ">=" and n == "1":
            return "expected a non-empty list"
        return f"{'string length' if kind == 'str' else 'length'} must be {op} {n}"
    m = _TYPE.match(text)
    if m:
        want, got = m.groups()
        return f"expected {_NAMES.get(want, want)}, got {got}"
    return text


_STEP = re.compile(r"\.?([A-Za-z_]\w*)|\[(\d+)\]")


def _value_at(root: Any, path: str) -> Any:
    """The value at ``path`` ("intruders[0].segment") under ``root`` (maps, lists, structs),
    or ``_NOTHING``."""
    v = root
    for name, index in _STEP.findall(path):
        try:
            if name:
                v = v[name] if isinstance(v, dict) else getattr(v, name)
            else:
                v = v[int(index)]
        except (KeyError, IndexError, TypeError, AttributeError):
            return _NOTHING
    return v


_NOTHING = object()


def field_error(exc: msgspec.ValidationError, strip: str = "", root: Any = _NOTHING, config: bool = False) -> DpdpError:
    """The error of a msgspec validation error: a ``MalformedMessage`` whose field is the path
    without ``$.`` and without the leading ``strip`` (e.g. ``"b"``, the body of an envelope);
    a cross-field rule's ``MalformedMessage`` keeps its own field under the path, its other
    errors (``ConfigError``) their text under the path. ``root``, the value converted or
    decoded, lets a refused bound say what it got. An unknown key is named as the field of a
    message, and under the table that holds it in a ``config`` document."""
    text = str(exc)
    m = _AT.match(text)
    msg, path = (m.group(1), m.group(2)) if m else (text, "")
    path = path.lstrip(".")
    if strip:
        if path == strip:
            path = ""
        elif path.startswith(strip + ".") or path.startswith(strip + "["):
            path = path[len(strip) :].lstrip(".")
    cause = exc.__cause__
    if isinstance(cause, MalformedMessage):
        return MalformedMessage(_join(path, cause.field), cause.reason)
    if isinstance(cause, DpdpError):
        return type(cause)(f"{path}.{cause}" if path else str(cause))
    if cause is not None:
        return MalformedMessage(path or "<body>", str(cause))
    m = _MISSING.match(msg)
    if m:
        return MalformedMessage(_join(path, m.group(1)), f"missing key {m.group(1)!r}")
    m = _UNKNOWN.match(msg)
    if m:
        if config:
            return MalformedMessage(path, f"unknown key {m.group(1)!r}")
        return MalformedMessage(_join(path, m.group(1)), "unknown key")
    reason = _reason(msg)
    if _BOUND.match(msg) and root is not _NOTHING:
        got = _value_at(root, path)
        if type(got) is float and not math.isfinite(got):
            reason = "NaN not allowed" if math.isnan(got) else "infinity not allowed"
        elif got is not _NOTHING:
            reason += f", got {got!r}"
    return MalformedMessage(path or "<body>", reason)


def from_doc(cls: type, data: Any, where: str = "") -> Any:
    """``cls`` built from a decoded JSON / TOML table: missing keys take their defaults,
    an unknown key or a bad value raises ``ConfigError`` naming the field under ``where``."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'document'}: expected an object (table), got {type(data).__name__}")
    try:
        return msgspec.convert(data, cls)
    except msgspec.ValidationError as exc:
        err = field_error(exc, root=data, config=True)
    if not isinstance(err, MalformedMessage):
        raise ConfigError(f"{where}.{err}" if where else str(err)) from None
    field = err.field if err.field != "<body>" else ""
    raise ConfigError(f"{_join(where, field) or 'document'}: {err.reason}") from None


def to_builtins(value: Any) -> Any:
    """The plain form of ``value`` (structs as maps in field order, tuples as lists), as a
    JSON or msgpack library reads it back."""
    return _lists(msgspec.to_builtins(value))


def _lists(v: Any) -> Any:
    if type(v) is tuple or type(v) is list:
        return [_lists(x) for x in v]
    if type(v) is dict:
        return {k: _lists(x) for k, x in v.items()}
    return v
