"""The one place where message and parameter fields are type- and range-checked.

Field types are ordinary annotations on frozen dataclasses, refined with
``typing.Annotated[..., Bounds(...)]`` / ``MaxLen(...)``. Supported annotations:
``bool``, ``int``, ``float``, ``str``, ``Literal["a", "b"]``, ``X | None``,
``tuple[X, ...]``, ``tuple[A, B, C]`` and nested schema dataclasses. A ``tuple[X, ...]``
of ints or floats marked ``Annotated[..., Packed()]`` travels as one msgpack bin (class
``Packed``); it is a list in the other two modes. ``Increasing()`` on a ``tuple[X, ...]``
asks for strictly increasing items (a set of ids, sorted).

It serves messages and configuration alike, in three modes that share the same rules:

- ``"python"`` (constructor path, ``validate``): numpy scalars become Python scalars,
  lists / numpy arrays become tuples, ints are accepted for floats.
- ``"wire"`` (decode path, ``from_wire``): only what msgpack yields is accepted (no
  numpy); nested dataclasses arrive as maps with exactly their field names.
- ``"doc"`` (configuration files, ``from_doc``): what JSON / TOML yield; a missing key
  takes the field's default, an unknown key is an error, nested dataclasses are tables.

Rules in both: ``bool`` is never an ``int``; floats must be finite unless the field's
``Bounds`` allow NaN / infinity; ints must fit msgpack (-2**63 .. 2**64-1); strings are
at most ``MaxLen`` characters (default 1024). Violations raise ``MalformedMessage``
naming the field path; configuration entry points (``from_doc``, ``validate(obj,
error=ConfigError)``) turn it into a ``ConfigError`` with the same text, so the command
line and a node each catch one base type (``protocol.errors.DpdpError``).

``from_wire`` builds instances without calling ``__init__`` / ``__post_init__`` (the
values are already canonical) and then runs ``_check``: a schema class's ``__post_init__``
must therefore only normalize and validate, never compute extra state (use
``functools.cached_property`` for derived values). A top-level map goes through a decoder
generated once per class (``_fast_wire``: the common case inline, anything else checked
field by field), and ``codec.encode`` packs a map generated the same way (``wire_map``).
"""

from __future__ import annotations

import dataclasses
import math
import operator
import struct
import types
import typing
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Union

import numpy as np

from .errors import ConfigError, DpdpError, MalformedMessage

__all__ = ["Bounds", "MaxLen", "Packed", "Increasing", "validate", "from_wire", "from_doc", "to_wire", "wire_map",
           "normalize"]

_INT_MIN = -(2**63)
_INT_MAX = 2**64 - 1
_DEFAULT_MAX_STR = 1024
_MAX_SEQ = 1_000_000
_JUST_INT, _JUST_FLOAT = frozenset({int}), frozenset({float})


@dataclass(frozen=True)
class Bounds:
    """Inclusive (ge, le) or exclusive (gt, lt) numeric bounds; NaN / inf opt-in."""

    ge: float | None = None
    le: float | None = None
    gt: float | None = None
    lt: float | None = None
    allow_nan: bool = False
    allow_inf: bool = False


@dataclass(frozen=True)
class MaxLen:
    """Maximum length of a string or tuple; ``min`` is the minimum length."""

    max: int
    min: int = 0


@dataclass(frozen=True)
class Packed:
    """Marks a ``tuple[int, ...]`` / ``tuple[float, ...]`` field that travels packed: one
    msgpack bin of its items back to back, little-endian, each an int32 (``"<i"``: the
    items' bounds must fit 32 bits) or an IEEE-754 float64 (``"<d"``).

    Decoding such a list costs one ``struct`` unpack and the list's checks at C speed
    instead of msgpack's item-by-item objects, and each packed field keeps the last
    ``_PACKED_MEMO`` byte strings it checked with their tuples: the bids of a converged team
    repeat each other's lists, so most lists of a round are one dictionary look-up. The
    same bytes always give the same tuple, so the look-up changes no result (the figures:
    docs/benchmarks.md, Messages).
    """


@dataclass(frozen=True)
class Increasing:
    """Marks a ``tuple[X, ...]`` field whose items must be strictly increasing (a set,
    sorted: ``MalformedMessage`` ``"<field>[i]"`` names the first item not above the one
    before it). Checked with the items, so on a ``Packed`` field it rides the memo: a bin
    seen before is not scanned again (the two sets of a ``bids``, its task ids and its
    agents, are the same from one message of a decision to the next)."""


_PACKED_MEMO = 256
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


def _packed_code(item: Any) -> str:
    """The ``struct`` code of one packed item of annotation ``item``: ``"i"`` or ``"d"``."""
    base, bounds = item, None
    if typing.get_origin(item) is Annotated:
        base, *extras = typing.get_args(item)
        bounds = next((e for e in extras if isinstance(e, Bounds)), None)
    if base is float:
        return "d"
    if base is int:
        lo, hi = _int_range(bounds)
        if _INT32_MIN <= lo and hi <= _INT32_MAX:
            return "i"
        raise TypeError(f"a packed int field needs bounds within 32 bits, got {bounds!r}")  # schema bug
    raise TypeError(f"only ints and floats pack, not {item!r}")  # schema bug


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    h = _HINTS.get(cls)
    if h is None:
        h = typing.get_type_hints(cls, include_extras=True)
        _HINTS[cls] = {f.name: h[f.name] for f in dataclasses.fields(cls)}
        h = _HINTS[cls]
    return h


_FIELD_FNS: dict[tuple[type, str], tuple[tuple[str, Any], ...]] = {}


def _field_fns(cls: type, mode: str) -> tuple[tuple[str, Any], ...]:
    """(field name, compiled checker) of every field of ``cls`` in ``mode`` (cached per class)."""
    fns = _FIELD_FNS.get((cls, mode))
    if fns is None:
        fns = _FIELD_FNS[(cls, mode)] = tuple((name, _compiled(tp, mode)) for name, tp in _hints(cls).items())
    return fns


def _fail(path: str, reason: str) -> typing.NoReturn:
    raise MalformedMessage(path or "<body>", reason)


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(x)


def _got(value: Any) -> str:
    """A short description of a bad value (never the repr of a large container)."""
    if isinstance(value, (str, bytes, bytearray, list, tuple, dict)) and len(value) > 40:
        return f"{type(value).__name__} of length {len(value)}"
    if isinstance(value, (list, tuple, dict)):
        return type(value).__name__
    return f"{type(value).__name__} {value!r}"


def _check_bounds(x: float, b: Bounds | None, path: str) -> None:
    if isinstance(x, float):
        if math.isnan(x):
            if b is None or not b.allow_nan:
                _fail(path, "NaN not allowed")
            return
        if math.isinf(x) and (b is None or not b.allow_inf):
            _fail(path, "infinity not allowed")
    if b is None:
        return
    if b.ge is not None and not x >= b.ge:
        _fail(path, f"must be >= {_num(b.ge)}, got {x!r}")
    if b.le is not None and not x <= b.le:
        _fail(path, f"must be <= {_num(b.le)}, got {x!r}")
    if b.gt is not None and not x > b.gt:
        _fail(path, f"must be > {_num(b.gt)}, got {x!r}")
    if b.lt is not None and not x < b.lt:
        _fail(path, f"must be < {_num(b.lt)}, got {x!r}")


def _int_range(b: Bounds | None) -> tuple[int | float, int | float]:
    """The closed range an int must lie in: 64 bits and ``b``'s bounds (for the fast checks)."""
    lo, hi = _INT_MIN, _INT_MAX
    if b is not None:
        for v, strict in ((b.ge, False), (b.gt, True)):
            if v is not None:
                lo = max(lo, math.floor(v) + 1 if strict or v != math.floor(v) else v)
        for v, strict in ((b.le, False), (b.lt, True)):
            if v is not None:
                hi = min(hi, math.ceil(v) - 1 if strict or v != math.ceil(v) else v)
    return lo, hi


def _float_range(b: Bounds | None):
    """Two predicates: x is not below ``b``'s lower bound / not above its upper one."""
    if b is None:
        return (lambda x: True), (lambda x: True)
    ge, gt, le, lt = b.ge, b.gt, b.le, b.lt

    def low_ok(x: float) -> bool:
        return (ge is None or x >= ge) and (gt is None or x > gt)

    def high_ok(x: float) -> bool:
        return (le is None or x <= le) and (lt is None or x < lt)
    return low_ok, high_ok


_MODES = ("python", "wire", "doc")


def normalize(tp: Any, value: Any, path: str, mode: str = "python") -> Any:
    """Return ``value`` converted to the canonical Python form of ``tp`` or raise."""
    return _compiled(tp, mode)(value, path)


_COMPILED: dict[tuple[Any, str], Any] = {}


def _compiled(tp: Any, mode: str):
    key = (tp, mode)
    fn = _COMPILED.get(key)
    if fn is None:
        if mode not in _MODES:
            raise ValueError(f"unknown schema mode {mode!r}")
        fn = _COMPILED[key] = _compile(tp, mode)
    return fn


def _compile(tp: Any, mode: str):  # noqa: C901 - one branch per supported annotation
    """A checker ``fn(value, path) -> canonical value`` for annotation ``tp``."""
    wire = mode != "python"  # wire and doc accept only plain (msgpack / JSON / TOML) values
    bounds: Bounds | None = None
    maxlen: MaxLen | None = None
    packed = increasing = False
    if typing.get_origin(tp) is Annotated:
        args = typing.get_args(tp)
        tp = args[0]
        for extra in args[1:]:
            if isinstance(extra, Bounds):
                bounds = extra
            elif isinstance(extra, MaxLen):
                maxlen = extra
            elif isinstance(extra, Packed):
                packed = True
            elif isinstance(extra, Increasing):
                increasing = True
    origin = typing.get_origin(tp)
    if increasing and not (origin is tuple and typing.get_args(tp)[1:] == (Ellipsis,)):
        raise TypeError(f"Increasing marks a tuple[X, ...], not {tp!r}")  # schema bug, not input

    if tp is bool:
        def check_bool(value, path):
            if isinstance(value, bool):
                return value
            if not wire and isinstance(value, np.bool_):
                return bool(value)
            _fail(path, f"expected true/false, got {_got(value)}")
        return check_bool
    if tp is int:
        int_types = int if wire else (int, np.integer)

        def check_int(value, path):
            if type(value) is int and lo <= value <= hi:  # the common case, one test
                return value
            if isinstance(value, bool) or not isinstance(value, int_types):
                _fail(path, f"expected an integer, got {_got(value)}")
            v = int(value)
            if not _INT_MIN <= v <= _INT_MAX:
                _fail(path, "integer does not fit 64 bits")
            if bounds is not None:
                _check_bounds(v, bounds, path)
            return v
        lo, hi = _int_range(bounds)
        # msgpack yields no int outside 64 bits: on the wire only the field's own bounds need a pass
        need_lo, need_hi = not (mode == "wire" and lo == _INT_MIN), not (mode == "wire" and hi == _INT_MAX)

        def many_ints(seq, typed=False):  # the common case at once; None: check item by item (for the error)
            if not seq or ((typed or set(map(type, seq)) == _JUST_INT) and (not need_lo or lo <= min(seq))
                           and (not need_hi or max(seq) <= hi)):
                return tuple(seq)
            return None
        check_int.many = many_ints
        return check_int
    if tp is float:
        num_types = (int, float) if wire else (int, float, np.integer, np.floating)

        def check_float(value, path):
            if type(value) is float and not special and math.isfinite(value) and lo(value) and hi(value):
                return value  # the common case
            if isinstance(value, bool) or not isinstance(value, num_types):
                _fail(path, f"expected a number, got {_got(value)}")
            if isinstance(value, int) and not _INT_MIN <= value <= _INT_MAX:
                _fail(path, "integer does not fit 64 bits")
            v = float(value)
            _check_bounds(v, bounds, path)
            return v
        lo, hi = _float_range(bounds)
        special = bounds is not None and (bounds.allow_nan or bounds.allow_inf)

        has_lo = bounds is not None and (bounds.ge is not None or bounds.gt is not None)
        has_hi = bounds is not None and (bounds.le is not None or bounds.lt is not None)

        def many_floats(seq, typed=False):  # all floats, finite, within bounds; None: check item by item
            if special:
                return None
            # a finite sum has finite terms (inf + -inf is NaN); finite terms may still overflow it
            if not seq or ((typed or set(map(type, seq)) == _JUST_FLOAT)
                           and (math.isfinite(sum(seq)) or all(map(math.isfinite, seq)))
                           and (not has_lo or lo(min(seq))) and (not has_hi or hi(max(seq)))):
                return tuple(seq)
            return None
        check_float.many = many_floats
        return check_float
    if tp is str:
        lim = maxlen or MaxLen(_DEFAULT_MAX_STR)

        def check_str(value, path):
            if not isinstance(value, str):
                _fail(path, f"expected a string, got {_got(value)}")
            v = str(value)
            if not lim.min <= len(v) <= lim.max:
                _fail(path, f"string length {len(v)} outside [{lim.min}, {lim.max}]")
            return v
        return check_str
    if origin is Literal:
        choices = typing.get_args(tp)

        def check_literal(value, path):
            if not isinstance(value, str) or value not in choices:
                _fail(path, f"expected one of {list(choices)}, got {value!r}")
            return str(value)
        return check_literal
    if origin is Union or origin is types.UnionType:
        members = typing.get_args(tp)
        inner = [m for m in members if m is not type(None)]
        if len(inner) != 1:
            raise TypeError(f"unsupported union {tp!r}")  # schema bug, not input
        allow_none = type(None) in members
        inner_fn = _compiled(inner[0], mode)

        def check_optional(value, path):
            if value is None:
                if allow_none:
                    return None
                _fail(path, "None not allowed")
            return inner_fn(value, path)
        return check_optional
    if origin is tuple:
        args = typing.get_args(tp)

        def as_seq(value, path):
            if isinstance(value, (list, tuple)):
                seq = value
            elif not wire and isinstance(value, np.ndarray):
                seq = value.tolist()
            else:
                _fail(path, f"expected a list, got {_got(value)}")
            if len(seq) > _MAX_SEQ:
                _fail(path, "sequence too long")
            return seq

        if len(args) == 2 and args[1] is Ellipsis:
            item = _compiled(args[0], mode)

            many = getattr(item, "many", None)

            def check_items(value, path, typed=False):  # typed: every item has the right type (a packed bin)
                seq = as_seq(value, path)
                if maxlen is not None and not maxlen.min <= len(seq) <= maxlen.max:
                    _fail(path, f"expected {maxlen.min}..{maxlen.max} items, got {len(seq)}"
                          if len(seq) > maxlen.max or maxlen.min > 1 else "expected a non-empty list")
                if many is not None:
                    fast = many(seq, True) if typed else many(seq)
                    if fast is not None:
                        return fast
                return tuple([item(x, f"{path}[{i}]") for i, x in enumerate(seq)])

            def check_increasing(value, path, typed=False):
                seq = check_items(value, path, typed)
                if not all(map(operator.lt, seq, seq[1:])):  # the common case, at C speed
                    i = next(i for i in range(1, len(seq)) if not seq[i - 1] < seq[i])
                    _fail(f"{path}[{i}]", "must be strictly increasing (sorted, unique)")
                return seq
            check_seq = check_increasing if increasing else check_items
            if packed and mode == "wire":
                return _packed_checker(_packed_code(args[0]), check_seq)
            if packed:
                _packed_code(args[0])  # a schema bug shows in every mode
            return check_seq
        items = [_compiled(a, mode) for a in args]

        def check_fixed(value, path):
            seq = as_seq(value, path)
            if len(seq) != len(items):
                _fail(path, f"expected {len(items)} items, got {len(seq)}")
            return tuple([fn(x, f"{path}[{i}]") for i, (fn, x) in enumerate(zip(items, seq))])
        columns = [getattr(fn, "many", None) for fn in items]
        if all(c is not None for c in columns):
            k = len(items)

            def many_fixed(seq):  # lists / tuples of k items, each column at once; None: check one by one
                if not all((type(x) is list or type(x) is tuple) and len(x) == k for x in seq):
                    return None
                if seq and any(c(col) is None for c, col in zip(columns, zip(*seq))):
                    return None
                return tuple([tuple(x) for x in seq])
            check_fixed.many = many_fixed
        return check_fixed
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        cls = tp

        def check_dataclass(value, path):
            if isinstance(value, cls):
                return value
            if mode == "wire" and isinstance(value, dict):
                return from_wire(cls, value, path)
            if mode == "doc" and isinstance(value, dict):
                return _build_doc(cls, value, path)
            _fail(path, f"expected an object (table), got {_got(value)}")
        return check_dataclass
    raise TypeError(f"unsupported annotation {tp!r}")  # schema bug, not input


def _packed_checker(code: str, check_seq):
    """The wire checker of a ``Packed`` field: bin -> tuple, with the list's own checks."""
    size = struct.calcsize("<" + code)
    structs: dict[int, struct.Struct] = {}
    memo: dict[bytes, tuple] = {}

    def check_packed(value, path):
        if type(value) is not bytes:
            _fail(path, f"expected a packed list (msgpack bin of {size}-byte items), got {_got(value)}")
        hit = memo.get(value)
        if hit is not None:
            return hit
        n, rest = divmod(len(value), size)
        if rest:
            _fail(path, f"{len(value)} bytes are not a whole number of {size}-byte items")
        if n > _MAX_SEQ:
            _fail(path, "sequence too long")
        unpack = structs.get(n)
        if unpack is None:
            if len(structs) >= _PACKED_MEMO:
                structs.clear()
            unpack = structs[n] = struct.Struct(f"<{n}{code}").unpack
        seq = check_seq(unpack(value), path, True)  # struct gives ints / floats: no type scan
        if len(memo) >= _PACKED_MEMO:  # a flood of distinct lists: keep the table bounded
            memo.clear()
        memo[value] = seq
        return seq
    return check_packed


def _generated(source: str, what: str, scope: dict):
    """The function defined by ``source`` (our own generated code, never input), compiled
    under the name ``<schema what>`` for tracebacks, with ``scope`` as its globals."""
    exec(compile(source, f"<schema {what}>", "exec"), scope)  # noqa: S102 - our own source
    return scope.pop(source.split("(", 1)[0].removeprefix("def "))


_FAST_PYTHON: dict[type, Any] = {}


def _fast_python(cls: type):
    """``fast(obj)``: ``validate``'s per-field rules for ``cls``, generated once per class. A
    field whose value passes its inline test (``_scalar_test``) is left as it is; every
    other one goes through its compiled checker and is set to what it returns, in field
    order, so the same values are set and the same first error is raised as field by
    field."""
    fast = _FAST_PYTHON.get(cls)
    if fast is None:
        fns = _field_fns(cls, "python")
        slots = hasattr(cls, "__slots__")
        lines = ["def fast(obj):"] + ([] if slots else ["    d = obj.__dict__"])
        for i, (name, tp) in enumerate(_hints(cls).items()):
            test = _scalar_test(tp)
            lines.append(f"    v = GET(obj, {name!r})" if slots else f"    v = d[{name!r}]")
            convert = f"SET(obj, {name!r}, F[{i}](v, {name!r}))" if slots else f"d[{name!r}] = F[{i}](v, {name!r})"
            lines += [f"    {convert}"] if test is None else [f"    if not ({test}):", f"        {convert}"]
        lines.append("    return None")
        fast = _FAST_PYTHON[cls] = _generated("\n".join(lines), f"validator of {cls.__name__}",
                                              {"F": [fn for _, fn in fns], "GET": getattr, "SET": object.__setattr__})
    return fast


def validate(obj: Any, error: type[DpdpError] | None = None) -> None:
    """Normalize and check every field of a frozen schema dataclass in place.

    Called from ``__post_init__``. After the per-field rules, runs the class's optional
    ``_check(self)`` for cross-field rules (which raises ``MalformedMessage``). With
    ``error`` (e.g. ``ConfigError`` for configuration classes) a field error is raised as
    that type instead, with the same text.
    """
    try:
        _fast_python(type(obj))(obj)
        check = getattr(obj, "_check", None)
        if check is not None:
            check()
    except MalformedMessage as exc:
        if error is None:
            raise
        raise error(str(exc)) from None


def _scalar_test(tp: Any) -> str | None:
    """Python source of a test that value ``v`` of an int, bool, str or ``Literal`` field
    ``tp`` is in its canonical form: a value that passes it is what ``tp``'s checker
    returns unchanged in every mode (``_compile``); one that fails it is for the checker
    to convert or refuse. None for any other annotation."""
    bounds = maxlen = None
    if typing.get_origin(tp) is Annotated:
        tp, *extras = typing.get_args(tp)
        if any(isinstance(e, (Packed, Increasing)) for e in extras):
            return None
        bounds = next((e for e in extras if isinstance(e, Bounds)), None)
        maxlen = next((e for e in extras if isinstance(e, MaxLen)), None)
    if tp is bool:
        return "type(v) is bool"
    if tp is int:
        lo, hi = _int_range(bounds)
        return f"type(v) is int and {int(lo)} <= v <= {int(hi)}"
    if tp is str:
        lim = maxlen or MaxLen(_DEFAULT_MAX_STR)
        return f"type(v) is str and {lim.min} <= len(v) <= {lim.max}"
    if typing.get_origin(tp) is Literal and all(type(c) is str for c in typing.get_args(tp)):
        return f"type(v) is str and v in {frozenset(typing.get_args(tp))!r}"
    return None


_FAST_WIRE: dict[type, Any] = {}


def _fast_wire(cls: type):
    """``fast(body)``: ``cls`` built from a top-level wire map, or None. Generated once per
    class: one function whose field checks are inline for ints, bools and strings (the
    other fields call their compiled checker, ``_field_fns``), so a message touches one code
    object instead of one closure per field. It accepts exactly what ``from_wire`` accepts
    and builds the same instance; it returns None (``from_wire`` then checks field by
    field and names what is wrong) for a body that is not a map of exactly the fields, or
    whose int / bool / string field fails its test. A compiled checker that raises names
    the field as ``from_wire`` would: every field before it has passed."""
    fast = _FAST_WIRE.get(cls)
    if fast is None:
        fns = _field_fns(cls, "wire")
        names = [name for name, _ in fns]
        lines = ["def fast(body):", "    if type(body) is not dict or body.keys() != KEYS:", "        return None"]
        for i, (name, tp) in enumerate(_hints(cls).items()):
            test = _scalar_test(tp)
            lines.append(f"    v = body[{name!r}]")
            if test is None:
                lines.append(f"    v{i} = F[{i}](v, {name!r})")
            else:
                lines += [f"    if not ({test}):", "        return None", f"    v{i} = v"]
        lines.append("    obj = NEW(CLS)")
        if hasattr(cls, "__slots__"):  # no __dict__: one object.__setattr__ per field
            lines += [f"    SET(obj, {n!r}, v{i})" for i, n in enumerate(names)]
        else:  # a frozen dataclass's __dict__ takes the canonical values at once
            lines.append("    obj.__dict__.update({" + ", ".join(f"{n!r}: v{i}" for i, n in enumerate(names)) + "})")
        if getattr(cls, "_check", None) is not None:
            lines.append("    obj._check()")
        lines.append("    return obj")
        fast = _FAST_WIRE[cls] = _generated("\n".join(lines), f"wire decoder of {cls.__name__}",
                                            {"KEYS": dict.fromkeys(names).keys(), "F": [fn for _, fn in fns],
                                             "NEW": object.__new__, "SET": object.__setattr__, "CLS": cls})
    return fast


def from_wire(cls: type, body: Any, path: str = "") -> Any:
    """Build ``cls`` from a decoded msgpack map: exact field names, wire-typed values. A
    top-level map goes through the class's generated decoder first (``_fast_wire``)."""
    if not path:
        obj = _fast_wire(cls)(body)
        if obj is not None:
            return obj
    return _from_wire_fields(cls, body, path)


def _from_wire_fields(cls: type, body: Any, path: str) -> Any:
    """``from_wire`` field by field: the reference the generated decoder must agree with,
    and the path that names what is wrong."""
    if not isinstance(body, dict):
        _fail(path, f"expected a map, got {_got(body)}")
    hints = _hints(cls)
    prefix = f"{path}." if path else ""
    if body.keys() != hints.keys():  # the common case (exactly the fields) is one comparison
        for key in body:
            if not isinstance(key, str) or key not in hints:
                _fail(f"{prefix}{key}", "unexpected field")
        for name in hints:
            if name not in body:
                _fail(f"{prefix}{name}", "missing field")
    # The values are canonical once checked: set them without a second normalization
    # pass, then run the cross-field rules.
    obj = object.__new__(cls)
    setattr_ = object.__setattr__
    for name, fn in _field_fns(cls, "wire"):
        setattr_(obj, name, fn(body[name], prefix + name if prefix else name))
    check = getattr(obj, "_check", None)
    if check is not None:
        try:
            check()
        except MalformedMessage as e:
            if path:
                raise MalformedMessage(f"{path}.{e.field}", e.reason) from None
            raise
    return obj


def _build_doc(cls: type, data: dict, path: str) -> Any:
    hints = _hints(cls)
    prefix = f"{path}." if path else ""
    unknown = sorted(str(k) for k in data if not isinstance(k, str) or k not in hints)
    if unknown:
        _fail(path or "document", f"unknown key(s) {unknown}; known: {sorted(hints)}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    values = {}
    for name, tp in hints.items():
        if name in data:
            values[name] = _compiled(tp, "doc")(data[name], f"{prefix}{name}")
        elif fields[name].default is dataclasses.MISSING and fields[name].default_factory is dataclasses.MISSING:
            _fail(f"{prefix}{name}", f"missing key {name!r}")
    try:
        return cls(**values)
    except MalformedMessage as exc:
        if path and not exc.field.startswith(prefix):
            raise MalformedMessage(f"{prefix}{exc.field}", exc.reason) from None
        raise
    except ConfigError as exc:
        raise ConfigError(f"{prefix}{exc}" if path else str(exc)) from None


def from_doc(cls: type, data: Any, where: str = "") -> Any:
    """Build the schema dataclass ``cls`` from a decoded JSON / TOML document.

    Unknown keys and mistyped or out-of-range values raise ``ConfigError`` naming the field
    (prefixed with ``where``, e.g. ``"world"`` or a file name); missing keys take the
    field's default. Nested dataclass fields are tables.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'document'}: expected an object (table), got {_got(data)}")
    try:
        return _build_doc(cls, data, where)
    except MalformedMessage as exc:
        raise ConfigError(str(exc)) from None


_PLAIN = frozenset({int, float, str, bool, bytes, type(None)})


_WIRE_PLANS: dict[type, tuple[tuple[str, Any], ...]] = {}


def _wire_plan(cls: type) -> tuple[tuple[str, Any], ...]:
    """(field name, packer or None) of every field of ``cls``: a ``Packed`` field's packer
    turns its tuple into the bin (class ``Packed``); the others go through ``to_wire``."""
    plan = _WIRE_PLANS.get(cls)
    if plan is None:
        rows = []
        for name, tp in _hints(cls).items():
            packer = None
            if typing.get_origin(tp) is Annotated and any(isinstance(e, Packed) for e in typing.get_args(tp)[1:]):
                packer = _packer(_packed_code(typing.get_args(typing.get_args(tp)[0])[0]))
            rows.append((name, packer))
        plan = _WIRE_PLANS[cls] = tuple(rows)
    return plan


def _packer(code: str):
    """tuple -> the bin of a ``Packed`` field whose items have ``struct`` code ``code``."""
    def pack(values: tuple) -> bytes:
        return struct.pack(f"<{len(values)}{code}", *values)
    return pack


def _ready(tp: Any) -> bool:
    """Values of annotation ``tp`` are msgpack-ready as they are: no dataclass and no
    ``Packed`` list anywhere inside (tuples pack as arrays, like lists)."""
    if typing.get_origin(tp) is Annotated:
        tp, *extras = typing.get_args(tp)
        if any(isinstance(e, Packed) for e in extras):
            return False
    if tp in (bool, int, float, str, type(None)) or typing.get_origin(tp) is Literal:
        return True
    if typing.get_origin(tp) in (tuple, Union, types.UnionType):
        return all(a is Ellipsis or _ready(a) for a in typing.get_args(tp))
    return False


_WIRE_MAPS: dict[type, Any] = {}


def wire_map(msg: Any) -> dict:
    """The map ``codec.encode`` packs for the schema dataclass ``msg``: what ``to_wire``
    gives, with tuples of plain values left as tuples (msgpack packs a tuple as it packs a
    list: the same bytes). Generated once per class (one function: the fields read in
    order, each ``Packed`` one through its packer, a nested dataclass through ``to_wire``)."""
    cls = type(msg)
    fn = _WIRE_MAPS.get(cls)
    if fn is None:
        hints, plan = _hints(cls), _wire_plan(cls)
        items = []
        for i, (name, packer) in enumerate(plan):
            read = f"obj.{name}"
            items.append(f"{name!r}: {read}" if packer is None and _ready(hints[name]) else
                         f"{name!r}: P[{i}]({read})" if packer is not None else f"{name!r}: W({read})")
        fn = _WIRE_MAPS[cls] = _generated(f"def fn(obj):\n    return {{{', '.join(items)}}}", f"wire map of {cls.__name__}",
                                          {"P": [packer for _, packer in plan], "W": to_wire})
    return fn(msg)


def to_wire(value: Any) -> Any:
    """Plain msgpack-ready form: dataclass -> map in field order (``Packed`` fields as
    bins), tuple -> list."""
    if type(value) in _PLAIN:
        return value
    if isinstance(value, tuple):
        return [x if type(x) in _PLAIN else to_wire(x) for x in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {name: to_wire(getattr(value, name)) if packer is None else packer(getattr(value, name))
                for name, packer in _wire_plan(type(value))}
    return value
