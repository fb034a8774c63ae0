"""Bytes and plain data to typed structs and back: one decode that also validates.

msgspec does the work: a cached ``msgpack.Decoder(T)`` per type decodes and checks every field
against its type from :mod:`couav.transport.fields` in one pass, and ``__post_init__`` checks
the rules across fields. This module adds what couav promises on top:

- the envelope: every message is a :class:`Message` whose map carries ``"_k"`` (its kind, the
  msgspec tag) and ``"_v"`` (:data:`VERSION`); a payload of another kind or version is refused;
- :data:`MAX_PAYLOAD`: larger payloads are refused before unpacking, and never produced;
- :func:`encode` refuses a message a peer would refuse (it decodes what it would send), so an
  invalid message never leaves;
- errors in couav's words. msgspec stops at the first error and words it its own way; when it
  refuses something, :func:`parse` walks the data against the type once more and reports every
  problem, each with its couav path (``actions[3].alt``) and the bad value, numbers through the
  one number check (``alt: must be >= 1 and <= 10000, got 0.2``). The walk only words; msgspec
  stays the judge (what the walk lets through is converted by msgspec again).
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Mapping
from typing import Any, Literal, TypeVar

import msgspec
import msgspec.inspect as mi

from couav.errors import DecodeError, Problem, ValidationError, describe, number_problem

T = TypeVar("T")

VERSION = 2
"""The wire's version, in every message's ``"_v"``. 2: commands carry a typed ``action``
(couav 0.2); every peer is couav, so a change of the wire bumps it for all messages."""

MAX_PAYLOAD = 64 * 1024
"""Largest payload, in bytes, that :func:`decode` accepts (and :func:`encode` produces)."""

MAX_DEPTH = 8
"""Deepest nesting of free-form data (``Event.data``, ``SyncMsg.info``)."""


class Message(msgspec.Struct, tag_field="_k", frozen=True, kw_only=True):
    """Base of every bus message: a subclass names its kind with ``tag="..."``."""

    version: Literal[2] = msgspec.field(default=VERSION, name="_v")


def kind_of(cls: type) -> str:
    """The ``"_k"`` of a message class (its msgspec tag)."""
    return cls.__struct_config__.tag  # type: ignore[attr-defined]


# ---- encode ----------------------------------------------------------------------------------


def _enc_hook(obj: Any) -> Any:
    # numpy scalars (a planner's output) are numbers like any other
    if isinstance(obj, numbers.Integral):
        return int(obj)
    if isinstance(obj, numbers.Real):
        return float(obj)
    raise TypeError(f"{type(obj).__name__} is not message data")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
_DECODERS: dict[Any, msgspec.msgpack.Decoder] = {}


def _decoder(type_: Any) -> msgspec.msgpack.Decoder:
    dec = _DECODERS.get(type_)
    if dec is None:
        dec = _DECODERS[type_] = msgspec.msgpack.Decoder(type_)
    return dec


def encode(msg: Message) -> bytes:
    """msgpack bytes of ``msg``; :class:`ValidationError` if a peer would refuse them."""
    if not isinstance(msg, Message) or not isinstance(kind_of(type(msg)), str):
        raise TypeError(f"{type(msg).__name__} is not a couav message")
    try:
        data = _ENCODER.encode(msg)
    except (TypeError, ValueError, OverflowError, RecursionError) as e:
        raise ValidationError(f"{kind_of(type(msg))} message cannot be encoded: {e}") from None
    if len(data) > MAX_PAYLOAD:
        raise ValidationError(
            f"{kind_of(type(msg))} message of {len(data)} bytes exceeds {MAX_PAYLOAD}"
        )
    try:
        _decoder(type(msg)).decode(data)
    except (msgspec.ValidationError, ValidationError):
        _, problems = parse(msgspec.msgpack.decode(data), type(msg))
        raise ValidationError(problems or f"{kind_of(type(msg))} message is invalid") from None
    return data


# ---- decode ----------------------------------------------------------------------------------


def decode(type_: type[T], data: bytes | bytearray | memoryview) -> T:
    """Decode and validate ``data`` as message ``type_``; :class:`DecodeError` says what is wrong
    (every problem, each with its path: ``actions[3].alt``)."""
    try:
        size = len(data)
    except TypeError:
        raise DecodeError(f"payload is {type(data).__name__}, not bytes") from None
    if size > MAX_PAYLOAD:
        raise DecodeError(f"payload of {size} bytes exceeds {MAX_PAYLOAD}")
    try:
        return _decoder(type_).decode(data)
    except (msgspec.ValidationError, ValidationError):
        pass
    except msgspec.DecodeError as e:
        raise DecodeError(f"not msgpack: {e}"[:300]) from None
    except RecursionError:
        raise DecodeError("payload nested too deeply") from None
    # refused: find out why, in couav's words (a slow path: only for bad payloads)
    try:
        raw = msgspec.msgpack.decode(data)
    except msgspec.DecodeError as e:
        raise DecodeError(f"not msgpack: {e}"[:300]) from None
    except RecursionError:
        raise DecodeError("payload nested too deeply") from None
    if not isinstance(raw, dict):
        raise DecodeError(f"payload is a msgpack {_kind_of_value(raw)}, not a map")
    want = kind_of(type_)
    if raw.get("_k") != want:
        raise DecodeError(f"message kind is {raw.get('_k')!r}, expected {want!r}", path="_k")
    version = raw.get("_v")
    if version != VERSION or isinstance(version, bool):
        raise DecodeError(
            f"schema version {version!r} of {want} is not supported (this peer speaks {VERSION})",
            path="_v",
        )
    value, problems = parse(raw, type_)
    if problems:
        raise DecodeError(problems)
    return value  # type: ignore[return-value]


def peek(data: bytes, name: str) -> Any:
    """Best-effort read of one top-level field of a payload that may not decode (so an agent can
    acknowledge a rejected command by its ``cmd_id``); None when there is none. Never raises."""
    try:
        if len(data) > MAX_PAYLOAD:
            return None
        obj = msgspec.msgpack.decode(data)
        value = obj.get(name) if isinstance(obj, dict) else None
        return value if isinstance(value, (str, int, float, bool)) or value is None else None
    except Exception:
        return None


# ---- plain data (files, dicts from people) -----------------------------------------------------


def convert(obj: Any, type_: type[T] | Any, path: str = "") -> T:
    """``obj`` (plain data: a dict from JSON, YAML or code) as ``type_``, validated;
    :class:`ValidationError` with every problem, paths starting at ``path``."""
    value, problems = parse(obj, type_, path)
    if problems:
        raise ValidationError(problems)
    return value


def parse(obj: Any, type_: Any, path: str = "") -> tuple[Any, list[Problem]]:
    """``(value, [])`` for data ``type_`` accepts, else ``(None, every problem)``."""
    try:
        return msgspec.convert(obj, type_), []
    except (msgspec.ValidationError, ValidationError):
        pass
    except RecursionError:
        return None, [Problem(path, "nested too deeply")]
    fixed, problems = _walk(obj, _info(type_), path, {})
    if problems:
        return None, problems
    try:  # the walk found nothing (a whole float for an int, say): msgspec judges once more
        return msgspec.convert(fixed, type_), []
    except msgspec.ValidationError as e:
        return None, _from_msgspec(e, path)
    except ValidationError as e:
        return None, _rebase(e, path)


def validate(obj: T) -> T:
    """A struct built in code, checked as if it had been decoded (a copy with numbers
    canonical); :class:`ValidationError` as :func:`convert`."""
    try:
        data = msgspec.to_builtins(obj, enc_hook=_enc_hook)
    except (TypeError, ValueError, OverflowError) as e:
        raise ValidationError(f"{type(obj).__name__} cannot be encoded: {e}") from None
    return convert(data, type(obj))


def plain(obj: Any, otherwise: Any = None) -> Any:
    """A struct (or anything msgspec encodes) as JSON-able plain data: maps, lists, numbers
    (numpy scalars too), strings, null; NaN and infinity become null. ``otherwise``: what to
    make of any other object (say ``str``); without it such an object is a TypeError."""

    def hook(o: Any) -> Any:
        try:
            return _enc_hook(o)
        except TypeError:
            if otherwise is None:
                raise
            return otherwise(o)

    return msgspec.json.decode(msgspec.json.encode(obj, enc_hook=hook))


# ---- free-form data ----------------------------------------------------------------------------


def check_data(value: Any, path: str, depth: int = 0) -> None:
    """Free-form message data (``Event.data`` ...): str-keyed maps, lists, strings, bytes, ints
    of 64 bits, finite floats, booleans, null; at most :data:`MAX_DEPTH` deep."""
    problems: list[Problem] = []
    _data_problems(value, path, depth, problems)
    if problems:
        raise ValidationError(problems)


def _data_problems(value: Any, path: str, depth: int, problems: list[Problem]) -> None:
    if depth > MAX_DEPTH:
        problems.append(Problem(path, f"nested deeper than {MAX_DEPTH}"))
    elif value is None or isinstance(value, (bool, str, bytes)):
        pass
    elif isinstance(value, int):
        if not -(2**63) <= value < 2**64:
            problems.append(Problem(path, "integer out of 64-bit range"))
    elif isinstance(value, float):
        if not math.isfinite(value):
            problems.append(Problem(path, f"must be a finite number, got {value}"))
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _data_problems(v, f"{path}[{i}]", depth + 1, problems)
    elif isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                problems.append(Problem(path, f"map key {k!r} is not a string"))
            else:
                _data_problems(v, _join(path, k), depth + 1, problems)
    else:
        problems.append(Problem(path, f"{type(value).__name__} is not message data"))


# ---- errors in couav's words ----------------------------------------------------------------


_INFOS: dict[Any, mi.Type] = {}


def _info(type_: Any) -> mi.Type:
    """msgspec's description of ``type_``, built once per type (it is not cheap)."""
    info = _INFOS.get(type_)
    if info is None:
        info = _INFOS[type_] = mi.type_info(type_)
    return info


def _join(base: str, name: str) -> str:
    return f"{base}.{name}" if base else name


def _kind_of_value(v: Any) -> str:
    return {list: "array", dict: "map", str: "string"}.get(type(v), type(v).__name__)


def _rebase(e: ValidationError, path: str) -> list[Problem]:
    return [Problem(_join(path, p.path) if p.path else path, p.message) for p in e.problems]


_AT = re.compile(r"^(?P<msg>.*?)(?: - at `(?:key` in `)?\$(?P<path>[^`]*)`)?$", re.S)


def _from_msgspec(e: msgspec.ValidationError, path: str) -> list[Problem]:
    """A msgspec error as a couav problem (the walk's fallback): ``$.a[1].b`` -> ``a[1].b``."""
    cause = e.__cause__ or e.__context__
    m = _AT.match(str(e))
    at = (m.group("path") or "").lstrip(".") if m else ""
    where = _join(path, at) if at else path
    if isinstance(cause, ValidationError):
        return _rebase(cause, where)
    return [Problem(where, m.group("msg") if m else str(e))]


def _bounds(t: mi.IntType | mi.FloatType) -> dict[str, Any]:
    lo, lo_open = (t.gt, True) if t.gt is not None else (t.ge, False)
    hi, hi_open = (t.lt, True) if t.lt is not None else (t.le, False)
    return {
        "lo": -math.inf if lo is None else lo,
        "hi": math.inf if hi is None else hi,
        "lo_open": lo_open,
        "hi_open": hi_open,
    }


def _fields_of(t: mi.StructType) -> str:
    return ", ".join(f.encode_name for f in t.fields) or "no fields"


def _struct_name(t: mi.StructType) -> str:
    return t.tag if isinstance(t.tag, str) else t.cls.__name__


def _walk(value: Any, t: mi.Type, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    """``(value made canonical, problems)`` of ``value`` against type info ``t``."""
    walker = _WALKERS.get(type(t))
    if walker is None:
        return value, []  # a type couav does not use: msgspec judges it alone
    return walker(value, t, path, hints)


def _walk_meta(value: Any, t: mi.Metadata, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    return _walk(value, t.type, path, {**hints, **t.extra} if t.extra else hints)


def _walk_none(value: Any, t: mi.NoneType, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    if value is None:
        return None, []
    return None, [Problem(path, f"must be null, got {describe(value)}")]


def _walk_int(value: Any, t: mi.IntType, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    why = number_problem(value, integer=True, **_bounds(t))
    return (None, [Problem(path, why)]) if why else (int(value), [])


def _walk_float(value: Any, t: mi.FloatType, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    why = number_problem(value, **_bounds(t))
    return (None, [Problem(path, why)]) if why else (float(value), [])


def _walk_bool(value: Any, t: mi.BoolType, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    if isinstance(value, bool):
        return value, []
    return None, [Problem(path, f"must be true or false, got {describe(value)}")]


def _walk_literal(
    value: Any, t: mi.LiteralType, path: str, hints: dict
) -> tuple[Any, list[Problem]]:
    if value in t.values and type(value) in {type(v) for v in t.values}:
        return value, []
    choices = ", ".join(map(str, t.values))
    return None, [Problem(path, f"must be one of {choices}, got {describe(value)}")]


def _walk_bytes(value: Any, t: mi.BytesType, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    if isinstance(value, bytes):
        return value, []
    return None, [Problem(path, f"must be bytes, got {describe(value)}")]


def _walk_union(value: Any, t: mi.UnionType, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    members = [m for m in t.types if not isinstance(m, mi.NoneType)]
    if value is None:
        if len(members) < len(t.types):
            return None, []
        return None, [Problem(path, "is required (got null)")]
    structs = [m for m in members if isinstance(m, mi.StructType) and m.tag_field]
    if structs and len(structs) == len(members):  # a tagged union: the tag picks the struct
        tag_field = structs[0].tag_field
        if not isinstance(value, dict):
            return None, [Problem(path, f"must be a map with {tag_field}, got {describe(value)}")]
        if tag_field not in value:
            return None, [Problem(_join(path, tag_field), "is missing")]
        by_tag = {m.tag: m for m in structs}
        tag = value[tag_field]
        chosen = (
            by_tag.get(tag) if isinstance(tag, (str, int)) and not isinstance(tag, bool) else None
        )
        if chosen is None:
            choices = ", ".join(map(str, by_tag))
            return None, [
                Problem(
                    _join(path, tag_field),
                    f"must be one of {choices}, got {describe(value[tag_field])}",
                )
            ]
        return _walk_struct(value, chosen, path)
    first: list[Problem] = []
    for m in members:
        got, problems = _walk(value, m, path, hints)
        if not problems:
            return got, []
        first = first or problems
    return None, first


def _walk_struct(
    value: Any, t: mi.StructType, path: str, hints: dict | None = None
) -> tuple[Any, list[Problem]]:
    name = _struct_name(t)
    if not isinstance(value, Mapping):
        return None, [Problem(path, f"must be a map ({name}), got {describe(value)}")]
    problems: list[Problem] = []
    known = {f.encode_name: f for f in t.fields}
    fixed: dict[str, Any] = {}
    for key, v in value.items():
        if key == t.tag_field:
            fixed[key] = v
        elif key in known:
            got, p = _walk(v, known[key].type, _join(path, str(key)), {})
            fixed[key] = got
            problems += p
        elif t.forbid_unknown_fields:
            problems.append(
                Problem(
                    _join(path, str(key)), f"is not a field of {name} (it has: {_fields_of(t)})"
                )
            )
    for f in t.fields:
        if f.required and f.encode_name not in value:
            problems.append(Problem(_join(path, f.encode_name), "is missing"))
    if t.tag_field and t.tag_field in value and value[t.tag_field] != t.tag:
        problems.append(
            Problem(
                _join(path, t.tag_field),
                f"must be {t.tag}, got {describe(value.get(t.tag_field))}",
            )
        )
    if problems:
        return None, problems
    try:  # every field is right: the rules across fields (__post_init__) have their say
        msgspec.convert(fixed, t.cls)
    except ValidationError as e:
        return None, _rebase(e, path)
    except msgspec.ValidationError as e:
        return None, _from_msgspec(e, path)
    return fixed, []


def _walk_items(
    value: Any, item_types: list[mi.Type], t: Any, path: str, hints: dict
) -> tuple[Any, list[Problem]]:
    if not isinstance(value, (list, tuple)):
        return None, [Problem(path, f"must be a list, got {describe(value)}")]
    fixed_len = isinstance(t, mi.TupleType)
    lo = len(item_types) if fixed_len else (getattr(t, "min_length", None) or 0)
    hi = len(item_types) if fixed_len else getattr(t, "max_length", None)
    if fixed_len and len(value) != len(item_types):
        return None, [Problem(path, f"must have {len(item_types)} items, got {len(value)}")]
    if len(value) < lo:
        return None, [Problem(path, f"must have at least {lo} items, got {len(value)}")]
    if hi is not None and len(value) > hi:
        return None, [Problem(path, f"must have at most {hi} items, got {len(value)}")]
    problems: list[Problem] = []
    fixed = []
    for i, v in enumerate(value):
        got, p = _walk(v, item_types[i] if fixed_len else item_types[0], f"{path}[{i}]", hints)
        fixed.append(got)
        problems += p
    return fixed, problems


def _walk_dict(value: Any, t: mi.DictType, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    if not isinstance(value, Mapping):
        return None, [Problem(path, f"must be a map, got {describe(value)}")]
    if t.max_length is not None and len(value) > t.max_length:
        return None, [Problem(path, f"must have at most {t.max_length} entries, got {len(value)}")]
    problems: list[Problem] = []
    fixed = {}
    for k, v in value.items():
        where = _join(path, str(k))
        key, p = _walk(k, t.key_type, where, {})
        problems += p
        got, p = _walk(v, t.value_type, where, hints)
        problems += p
        fixed[key] = got
    return fixed, problems


def _walk_str(value: Any, t: mi.StrType, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    what = hints.get("what")
    if not isinstance(value, str):
        return None, [Problem(path, f"must be a {what or 'string'}, got {describe(value)}")]
    if t.max_length is not None and len(value) > t.max_length:
        return None, [Problem(path, f"must be at most {t.max_length} characters, got {len(value)}")]
    if t.min_length is not None and len(value) < t.min_length:
        return None, [
            Problem(
                path,
                "must not be empty"
                if t.min_length == 1
                else f"must be at least {t.min_length} characters, got {len(value)}",
            )
        ]
    if t.pattern is not None and not re.search(t.pattern, value):
        shown = repr(value)[:80]
        if value in hints.get("reserved", ()):
            return None, [
                Problem(path, f"{shown} is a reserved word of the key scheme, not a {what}")
            ]
        if what:
            return None, [Problem(path, f"{shown} is not a valid {what} ({hints.get('help')})")]
        return None, [Problem(path, f"{shown} does not match {t.pattern}")]
    return value, []


def _walk_list(value: Any, t: Any, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    return _walk_items(value, [t.item_type], t, path, hints)


def _walk_tuple(value: Any, t: mi.TupleType, path: str, hints: dict) -> tuple[Any, list[Problem]]:
    return _walk_items(value, list(t.item_types), t, path, hints)


_WALKERS: dict[type, Any] = {
    mi.Metadata: _walk_meta,
    mi.AnyType: lambda value, t, path, hints: (value, []),
    mi.NoneType: _walk_none,
    mi.UnionType: _walk_union,
    mi.StructType: _walk_struct,
    mi.ListType: _walk_list,
    mi.VarTupleType: _walk_list,
    mi.SetType: _walk_list,
    mi.FrozenSetType: _walk_list,
    mi.TupleType: _walk_tuple,
    mi.DictType: _walk_dict,
    mi.IntType: _walk_int,
    mi.FloatType: _walk_float,
    mi.BoolType: _walk_bool,
    mi.StrType: _walk_str,
    mi.LiteralType: _walk_literal,
    mi.BytesType: _walk_bytes,
}
"""How each kind of msgspec type is walked (dispatch on the type info's class)."""
