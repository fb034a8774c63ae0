"""Message schemas: every payload couav puts on the bus, in this one module.

Wire format: one msgpack map per message, field names as keys, plus ``"_k"`` (the
message ``KIND``) and ``"_v"`` (its schema ``VERSION``). Nested records are maps,
sequences are arrays. Rules that hold for every message:

- A message is a frozen dataclass, validated when constructed (an invalid message
  cannot exist) and when decoded; :func:`decode` raises :class:`DecodeError`
  whose ``path`` names the bad field (``actions[3].alt``).
- Floats are always finite. A quantity that was not measured is ``None`` (msgpack
  nil), never NaN: NaN is rejected everywhere, so it cannot slip into a target.
- Unknown extra fields are ignored, so a newer peer that adds optional fields
  does not break an older one. ``VERSION`` is bumped only for incompatible
  changes; a payload with a different major version is rejected.
- A payload larger than :data:`MAX_PAYLOAD` bytes is rejected before unpacking.

Adding a message type: write one frozen dataclass with ``KIND`` and ``VERSION``,
decorate it with :func:`message`, and document it in ``docs/protocol.md``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, TypeVar

import msgpack

from couav.errors import DecodeError, Problem, ValidationError, number_problem
from couav.transport.keys import ID_PATTERN, RESERVED

MAX_PAYLOAD = 64 * 1024
"""Largest payload, in bytes, that :func:`decode` accepts (and :func:`encode` produces)."""

MAX_DEPTH = 8
"""Deepest nesting of free-form data (``Event.data``, ``SyncMsg.info``)."""

M = TypeVar("M")

REGISTRY: dict[str, type] = {}
"""``KIND`` -> message class, for every registered message."""


# ---- field constraints -----------------------------------------------------------------------


def fld(
    default: Any = dataclasses.MISSING,
    *,
    lo: float | None = None,
    hi: float | None = None,
    hi_open: bool = False,
    pattern: str | None = None,
    max_len: int | None = None,
    uav_id: bool = False,
    doc: str = "",
) -> Any:
    """A dataclass field with the range/shape constraints the validator checks."""
    meta = {
        "lo": lo,
        "hi": hi,
        "hi_open": hi_open,
        "max_len": max_len,
        "uav_id": uav_id,
        "doc": doc,
        "pattern": re.compile(pattern) if pattern else None,
    }
    if isinstance(default, (list, dict)):
        raise TypeError("use a tuple or None as default")
    return field(default=default, metadata=meta)


class _Fail(Exception):
    """Validation failure inside the coercer; carries every problem found (first is ``path``)."""

    def __init__(self, path: str, message: str, problems: list[Problem] | None = None) -> None:
        self.problems = problems or [Problem(path, message)]
        self.path, self.message = self.problems[0].path, self.problems[0].message


def _join(base: str, name: str) -> str:
    return f"{base}.{name}" if base else name


def _check_scalar_meta(value: Any, meta: dict, path: str) -> None:
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None or hi is not None:
        why = number_problem(
            value,
            lo=-math.inf if lo is None else lo,
            hi=math.inf if hi is None else hi,
            hi_open=bool(meta.get("hi_open")),
        )
        if why is not None:
            raise _Fail(path, why)
    if isinstance(value, str):
        max_len = meta.get("max_len")
        if max_len is not None and len(value) > max_len:
            raise _Fail(path, f"string of {len(value)} characters is longer than {max_len}")
        pat = meta.get("pattern")
        if pat is not None and not pat.fullmatch(value):
            raise _Fail(path, f"{value!r} does not match {pat.pattern}")
        if meta.get("uav_id"):
            if not ID_PATTERN.fullmatch(value):
                raise _Fail(path, f"{value!r} is not a valid id ({ID_PATTERN.pattern})")
            if value in RESERVED:
                raise _Fail(path, f"{value!r} is a reserved word, not an id")


def _free_data(value: Any, path: str, depth: int = 0) -> Any:
    """Free-form msgpack-able data: str-keyed maps, lists, str, bytes, int, finite float, bool,
    None."""
    if depth > MAX_DEPTH:
        raise _Fail(path, f"nested deeper than {MAX_DEPTH}")
    if value is None or isinstance(value, (bool, str, bytes)):
        return value
    if isinstance(value, (bytearray, memoryview)):
        return bytes(value)
    if isinstance(value, int):
        if not -(2**63) <= value < 2**64:
            raise _Fail(path, "integer out of 64-bit range")
        return value
    if isinstance(value, float):
        if (why := number_problem(value)) is not None:
            raise _Fail(path, why)
        return value
    if isinstance(value, (list, tuple)):
        return [_free_data(v, f"{path}[{i}]", depth + 1) for i, v in enumerate(value)]
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise _Fail(path, f"map key {k!r} is not a string")
            out[k] = _free_data(v, _join(path, k), depth + 1)
        return out
    raise _Fail(path, f"{type(value).__name__} is not msgpack data")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, meta: dict, path: str) -> Any:
    """Check ``value`` against annotation ``tp``; return the canonical value (tuples, floats)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None:
            if type(None) in args:
                return None
            raise _Fail(path, "is required (got null)")
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return _coerce(value, inner[0], meta, path)
        last: _Fail | None = None
        for a in inner:
            try:
                return _coerce(value, a, meta, path)
            except _Fail as e:
                last = e
        assert last is not None
        raise last
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices or isinstance(value, bool):
            raise _Fail(path, f"{value!r} is not one of {', '.join(map(str, choices))}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise _Fail(path, f"expected a list, got {type(value).__name__}")
        args = typing.get_args(tp)
        max_len = meta.get("max_len")
        if max_len is not None and len(value) > max_len:
            raise _Fail(path, f"list of {len(value)} items is longer than {max_len}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], meta, f"{path}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise _Fail(path, f"expected {len(args)} items, got {len(value)}")
        return tuple(
            _coerce(v, a, meta, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args))
        )
    if origin is dict:
        if not isinstance(value, dict):
            raise _Fail(path, f"expected a map, got {type(value).__name__}")
        _, vt = typing.get_args(tp)
        max_len = meta.get("max_len")
        if max_len is not None and len(value) > max_len:
            raise _Fail(path, f"map of {len(value)} entries is larger than {max_len}")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise _Fail(path, f"map key {k!r} is not a string")
            out[k] = (
                _free_data(v, _join(path, k)) if vt is Any else _coerce(v, vt, {}, _join(path, k))
            )
        return out
    if tp is Any:
        return _free_data(value, path)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise _Fail(path, f"expected a map ({tp.__name__}), got {type(value).__name__}")
        return _build(tp, value, path)
    if tp is float:
        if (
            why := number_problem(value)
        ) is not None:  # an int beyond float range too (from code or a file)
            raise _Fail(path, why)
        value = float(value)
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _Fail(path, f"expected an integer, got {type(value).__name__}")
    elif tp is bool:
        if not isinstance(value, bool):
            raise _Fail(path, f"expected true or false, got {type(value).__name__}")
    elif tp is str:
        if not isinstance(value, str):
            raise _Fail(path, f"expected a string, got {type(value).__name__}")
    else:  # pragma: no cover - a schema bug, not bad input
        raise TypeError(f"unsupported annotation {_type_name(tp)} at {path}")
    _check_scalar_meta(value, meta, path)
    return value


_HINTS: dict[type, list[tuple[dataclasses.Field, Any]]] = {}


def _fields(cls: type) -> list[tuple[dataclasses.Field, Any]]:
    got = _HINTS.get(cls)
    if got is None:
        hints = typing.get_type_hints(cls)
        got = [(f, hints[f.name]) for f in dataclasses.fields(cls)]
        _HINTS[cls] = got
    return got


def _build(cls: type, data: dict, path: str) -> Any:
    """Construct ``cls`` from a decoded map, ignoring unknown keys."""
    kwargs = {}
    for f, _tp in _fields(cls):
        if f.name in data:
            kwargs[f.name] = data[f.name]
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise _Fail(_join(path, f.name), "is missing")
    try:
        return cls(**kwargs)
    except ValidationError as e:
        problems = [Problem(_join(path, p.path) if p.path else path, p.message) for p in e.problems]
        raise _Fail("", "", problems or [Problem(path, str(e))]) from None


class Record:
    """Base of messages and their nested records: validates every field on construction."""

    def __post_init__(self) -> None:
        problems: list[Problem] = []
        for f, tp in _fields(type(self)):
            value = getattr(self, f.name)
            try:
                canon = _coerce(value, tp, f.metadata, f.name)
            except _Fail as e:
                problems.extend(e.problems)
                continue
            if canon is not value:
                object.__setattr__(self, f.name, canon)
        if problems:
            raise ValidationError(problems)
        problems = self.check()
        if problems:
            raise ValidationError(problems)

    def check(self) -> list[Problem]:
        """Cross-field rules of the whole record; ``[]`` when it is consistent."""
        return []

    def to_wire(self) -> dict:
        out = {}
        for f, _tp in _fields(type(self)):
            out[f.name] = _to_wire(getattr(self, f.name))
        return out


def _to_wire(value: Any) -> Any:
    if isinstance(value, Record):
        return value.to_wire()
    if isinstance(value, tuple):
        return [_to_wire(v) for v in value]
    return value


def _schema_signature(cls: type) -> tuple:
    def meta(f: dataclasses.Field) -> tuple:
        return tuple(
            sorted(
                (k, v.pattern if isinstance(v, re.Pattern) else v) for k, v in f.metadata.items()
            )
        )

    return (
        cls.__name__,
        cls.KIND,
        cls.VERSION,  # type: ignore[attr-defined]
        tuple((f.name, str(f.type), repr(f.default), meta(f)) for f in dataclasses.fields(cls)),
    )


def message(cls: type[M]) -> type[M]:
    """Register a message class (it must define ``KIND`` and ``VERSION``).

    Registering a class whose schema is identical to an already registered one returns the
    registered class (so a module that still defines a copy of a schema that moved here keeps
    working and shares the one class); a *different* schema under a taken kind is an error.
    """
    kind = cls.__dict__.get("KIND")
    if not isinstance(kind, str) or not kind:
        raise TypeError(f"{cls.__name__} needs a KIND")
    if not isinstance(cls.__dict__.get("VERSION"), int):
        raise TypeError(f"{cls.__name__} needs an integer VERSION")
    if kind in REGISTRY:
        existing = REGISTRY[kind]
        if existing is not cls and _schema_signature(existing) == _schema_signature(cls):
            return existing  # type: ignore[return-value]
        raise TypeError(
            f"message kind {kind!r} is already registered by {existing.__module__}."
            f"{existing.__qualname__} with another schema"
        )
    REGISTRY[kind] = cls
    return cls


# ---- encode / decode -------------------------------------------------------------------------


def encode(msg: Record) -> bytes:
    """msgpack bytes of a registered message (raises ValidationError if over MAX_PAYLOAD)."""
    kind = getattr(type(msg), "KIND", None)
    if kind not in REGISTRY or REGISTRY[kind] is not type(msg):
        raise TypeError(f"{type(msg).__name__} is not a registered message")
    body = msg.to_wire()
    body["_k"] = kind
    body["_v"] = type(msg).VERSION  # type: ignore[attr-defined]
    data = msgpack.packb(body, use_bin_type=True)
    if len(data) > MAX_PAYLOAD:
        raise ValidationError(f"{kind} message of {len(data)} bytes exceeds {MAX_PAYLOAD}")
    return data


def decode(msg_type: type[M], data: bytes | bytearray | memoryview) -> M:
    """Decode and validate ``data`` as ``msg_type``; :class:`DecodeError` names what is wrong."""
    try:
        size = len(data)
    except TypeError:
        raise DecodeError(f"payload is {type(data).__name__}, not bytes") from None
    if size > MAX_PAYLOAD:
        raise DecodeError(f"payload of {size} bytes exceeds {MAX_PAYLOAD}")
    try:
        obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, use_list=True)
    except Exception as e:  # msgpack raises several types: all mean "not msgpack"
        raise DecodeError(f"not msgpack: {type(e).__name__}: {e}"[:300]) from None
    if not isinstance(obj, dict):
        raise DecodeError(f"payload is a msgpack {type(obj).__name__}, not a map")
    kind = obj.get("_k")
    want = getattr(msg_type, "KIND", None)
    if kind != want:
        raise DecodeError(f"message kind is {kind!r}, expected {want!r}", path="_k")
    version = obj.get("_v")
    if isinstance(version, bool) or not isinstance(version, int):
        raise DecodeError(f"schema version {version!r} is not an integer", path="_v")
    if version != msg_type.VERSION:  # type: ignore[attr-defined]
        raise DecodeError(
            f"schema version {version} of {want} is not supported (this peer speaks "
            f"{msg_type.VERSION})",
            path="_v",
        )  # type: ignore[attr-defined]
    try:
        return _build(msg_type, obj, "")  # type: ignore[return-value]
    except _Fail as e:
        raise DecodeError(e.problems) from None
    except RecursionError:
        raise DecodeError("payload nested too deeply") from None


def peek(data: bytes, name: str) -> Any:
    """Best-effort read of one top-level field of a payload that may not decode.

    Lets an agent acknowledge a rejected command by its ``cmd_id``. Returns ``None``
    when the payload is not a msgpack map or lacks the field; never raises.
    """
    try:
        if len(data) > MAX_PAYLOAD:
            return None
        obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=False)
        value = obj.get(name) if isinstance(obj, dict) else None
        return value if isinstance(value, (str, int, float, bool)) or value is None else None
    except Exception:
        return None


# ---- shared field shapes --------------------------------------------------------------------

_ID = dict(uav_id=True)
_KIND_PATTERN = r"^[a-z][a-z0-9_]{0,31}$"


def _lat(default: Any = dataclasses.MISSING) -> Any:
    return fld(default, lo=-90.0, hi=90.0, doc="latitude, degrees WGS-84")


def _lon(default: Any = dataclasses.MISSING) -> Any:
    return fld(default, lo=-180.0, hi=180.0, doc="longitude, degrees WGS-84")


def _t() -> Any:
    return fld(lo=0.0, doc="unix time, seconds (wall clock of the sender)")


# ---- messages --------------------------------------------------------------------------------


@message
@dataclass(frozen=True)
class Status(Record):
    """An agent's periodic report (paper packet 2), on ``couav/<id>/status``."""

    KIND: ClassVar[str] = "status"
    VERSION: ClassVar[int] = 1

    id: str = fld(**_ID)
    t: float = _t()
    vt: float = fld(lo=0.0, doc="vehicle time, seconds (autopilot clock; runs at the sim speed-up)")
    lat: float = _lat()
    lon: float = _lon()
    alt: float = fld(lo=-1000.0, hi=100_000.0, doc="m AMSL")
    rel_alt: float = fld(lo=-10_000.0, hi=100_000.0, doc="m above home")
    vx: float = fld(lo=-500.0, hi=500.0, doc="east velocity, m/s")
    vy: float = fld(lo=-500.0, hi=500.0, doc="north velocity, m/s")
    vz: float = fld(lo=-500.0, hi=500.0, doc="up velocity, m/s")
    heading: float = fld(
        lo=0.0, hi=360.0, doc="degrees from north, clockwise (360 == 0: x % 360 can round to 360)"
    )
    armed: bool = fld()
    mode: str = fld(max_len=32, doc="flight mode name, e.g. HOLD, TAKEOFF, MISSION")
    in_air: bool = fld()
    battery_v: float | None = fld(None, lo=0.0, hi=1000.0, doc="V; None if not measured")
    battery_a: float | None = fld(None, lo=-1000.0, hi=1000.0, doc="A; None if not measured")
    battery_pct: float | None = fld(None, lo=0.0, hi=100.0, doc="%; None if not measured")
    gps_ok: bool = fld(False)
    step: int | None = fld(None, lo=0, doc="task step being executed, None when idle")
    task: str | None = fld(None, **_ID)
    queue_len: int = fld(0, lo=0, doc="commands waiting in the FIFO queue")
    cmd_id: str | None = fld(None, max_len=64, doc="command being executed")
    link_ok: bool = fld(True, doc="ground-station heartbeat seen within the link-loss timeout")
    autopilot_ok: bool = fld(True, doc="MAVLink link to the autopilot is up")
    home_lat: float | None = _lat(None)
    home_lon: float | None = _lon(None)
    home_alt: float | None = fld(None, lo=-1000.0, hi=100_000.0, doc="home, m AMSL")
    target_lat: float | None = _lat(None)
    target_lon: float | None = _lon(None)
    target_alt: float | None = fld(
        None,
        lo=-1000.0,
        hi=100_000.0,
        doc="where the UAV is commanded to go, m AMSL (while paused: where it resumes to)",
    )
    target_speed: float | None = fld(
        None, lo=0.0, hi=100.0, doc="the commanded speed toward the target, m/s"
    )
    paused: bool = fld(False, doc="its task is paused (pause command): holding, task alive")


COMMAND_KINDS = (
    "arm",
    "disarm",
    "takeoff",
    "goto",
    "goby",
    "set_speed",
    "hold",
    "land",
    "rtl",
    "mission",
    "pause",
    "resume",
)
"""Command kinds every agent understands (task actions add more: see ``TaskAction.kind``)."""

HIGH_PRIORITY_KINDS = ("hold", "land", "rtl")
"""Kinds that pre-empt the queue (cancel what runs, tasks included)."""

TASK_CONTROL_KINDS = ("pause", "resume")
"""Kinds that act at once on the running task without ending it (never queued, never
pre-empting)."""


@dataclass(frozen=True)
class Waypoint(Record):
    """One mission item (``Command(kind="mission").args["items"]`` carries a list of maps)."""

    lat: float = _lat()
    lon: float = _lon()
    alt: float = fld(lo=-1000.0, hi=100_000.0, doc="m above home")
    speed: float | None = fld(None, lo=0.0, hi=100.0)
    hold_s: float | None = fld(None, lo=0.0, hi=86_400.0)


# Typed args of a Command / task action: name -> (lo, hi). Anything else in args must be
# free-form msgpack data; an agent rejects args it does not understand with an ack.
ARG_RANGES: dict[str, tuple[float, float]] = {
    "alt": (-1000.0, 100_000.0),
    "lat": (-90.0, 90.0),
    "lon": (-180.0, 180.0),
    "north": (-1e6, 1e6),
    "east": (-1e6, 1e6),
    "up": (-1e5, 1e5),
    "speed": (0.0, 100.0),
    "hold_s": (0.0, 86_400.0),
    "time_limit_s": (0.0, 86_400.0),
    "yaw": (-360.0, 360.0),
}


@message
@dataclass(frozen=True)
class Command(Record):
    """A command to one agent (paper packet 4), on ``couav/<id>/cmd``."""

    KIND: ClassVar[str] = "command"
    VERSION: ClassVar[int] = 1

    cmd_id: str = fld(pattern=r"^[A-Za-z0-9_.:-]{1,64}$", doc="unique per sender; acks carry it")
    kind: str = fld(pattern=_KIND_PATTERN, doc="arm, takeoff, goto, ... (COMMAND_KINDS)")
    args: dict[str, Any] = fld(
        doc="typed arguments: alt, lat, lon, north, east, speed, hold_s, ..."
    )
    priority: Literal["normal", "high"] = fld("normal")
    seq: int = fld(0, lo=0, doc="sender's sequence number (replay protection)")
    t: float = fld(0.0, lo=0.0, doc="unix time the command was sent")
    sender: str = fld("", max_len=64, doc="who sent it (free text, for logs)")

    def check(self) -> list[Problem]:
        problems = []
        for name, value in self.args.items():
            rng = ARG_RANGES.get(name)
            path = f"args.{name}"
            if rng is not None and (why := number_problem(value, lo=rng[0], hi=rng[1])) is not None:
                problems.append(Problem(path, why))
        if "items" in self.args:
            items = self.args["items"]
            if not isinstance(items, list):
                problems.append(Problem("args.items", "expected a list of waypoints"))
            else:
                for i, item in enumerate(items):
                    try:
                        _coerce(item, Waypoint, {}, f"args.items[{i}]")
                    except _Fail as e:
                        problems.extend(e.problems)
        return problems

    @property
    def waypoints(self) -> tuple[Waypoint, ...]:
        """``args["items"]`` of a mission command as typed waypoints."""
        return tuple(Waypoint(**w) for w in self.args.get("items", ()))


@message
@dataclass(frozen=True)
class Ack(Record):
    """An agent's acknowledgement of one command, on ``couav/<id>/ack``."""

    KIND: ClassVar[str] = "ack"
    VERSION: ClassVar[int] = 1

    cmd_id: str = fld(max_len=64, doc="the command's id ('' if the command was unreadable)")
    state: Literal["accepted", "done", "rejected", "failed"] = fld()
    reason: str = fld("", max_len=1024)
    t: float = fld(0.0, lo=0.0)
    id: str | None = fld(None, **_ID, doc="the acknowledging UAV")


@message
@dataclass(frozen=True)
class Event(Record):
    """An exception or notable happening at an agent, on ``couav/<id>/event``."""

    KIND: ClassVar[str] = "event"
    VERSION: ClassVar[int] = 1

    id: str = fld(**_ID)
    t: float = _t()
    severity: Literal["info", "warning", "critical", "emergency"] = fld()
    kind: str = fld(pattern=_KIND_PATTERN, doc="battery_low, geofence, link_lost, gps_lost, ...")
    message: str = fld("", max_len=1024)
    data: dict[str, Any] = fld(None, max_len=256, doc="kind-specific details (msgpack data)")

    def __post_init__(self) -> None:
        if self.data is None:
            object.__setattr__(self, "data", {})
        super().__post_init__()


@dataclass(frozen=True)
class Geofence(Record):
    """A circle (``lat``, ``lon``, ``radius_m``) or a polygon of ``[lat, lon]`` vertices, with a
    ceiling."""

    shape: Literal["circle", "polygon"] = fld()
    ceiling_m: float = fld(lo=0.0, hi=10_000.0, doc="m above home")
    lat: float | None = _lat(None)
    lon: float | None = _lon(None)
    radius_m: float | None = fld(None, lo=0.0, hi=1e6, hi_open=False)
    polygon: tuple[tuple[float, float], ...] | None = fld(
        None, max_len=1000, doc="[[lat, lon], ...]"
    )

    def check(self) -> list[Problem]:
        problems = []
        if self.shape == "circle":
            for name in ("lat", "lon", "radius_m"):
                if getattr(self, name) is None:
                    problems.append(Problem(name, "is required for a circle"))
            if self.radius_m is not None and self.radius_m <= 0:
                problems.append(Problem("radius_m", "must be positive"))
            if self.polygon is not None:
                problems.append(Problem("polygon", "is not allowed for a circle"))
        else:
            if self.polygon is None or len(self.polygon) < 3:
                problems.append(Problem("polygon", "needs at least 3 vertices"))
            else:
                for i, (la, lo) in enumerate(self.polygon):
                    if not -90 <= la <= 90:
                        problems.append(
                            Problem(f"polygon[{i}][0]", f"latitude {la} outside [-90, 90]")
                        )
                    if not -180 <= lo <= 180:
                        problems.append(
                            Problem(f"polygon[{i}][1]", f"longitude {lo} outside [-180, 180]")
                        )
                if not problems:
                    from shapely.geometry import Polygon

                    poly = Polygon([(lo, la) for la, lo in self.polygon])
                    if not poly.is_valid or poly.area <= 0:
                        problems.append(
                            Problem(
                                "polygon", "is not a simple polygon (edges cross or it has no area)"
                            )
                        )
            for name in ("lat", "lon", "radius_m"):
                if getattr(self, name) is not None:
                    problems.append(Problem(name, "is not allowed for a polygon"))
        if self.ceiling_m <= 0:
            problems.append(Problem("ceiling_m", "must be positive"))
        return problems


@message
@dataclass(frozen=True)
class ParamSet(Record):
    """Parameter settings for one agent (paper packet 3 and more), on ``couav/<id>/param``.

    Every field is optional; ``None`` leaves that parameter unchanged. The set is
    validated as a whole, so an inconsistent one is rejected before any is applied.
    """

    KIND: ClassVar[str] = "param"
    VERSION: ClassVar[int] = 1

    geofence: Geofence | None = fld(None)
    comm_range_m: float | None = fld(None, lo=0.0, hi=1e6)
    battery_warn_pct: float | None = fld(None, lo=0.0, hi=100.0)
    battery_crit_pct: float | None = fld(None, lo=0.0, hi=100.0)
    battery_crit_action: Literal["land", "rtl"] | None = fld(None)
    default_speed: float | None = fld(None, lo=0.0, hi=100.0)
    link_loss_timeout_s: float | None = fld(None, lo=0.0, hi=3600.0)
    link_loss_rtl_s: float | None = fld(None, lo=0.0, hi=3600.0)
    status_rate_hz: float | None = fld(None, lo=0.1, hi=100.0)
    t: float = fld(0.0, lo=0.0)
    seq: int = fld(0, lo=0)

    def check(self) -> list[Problem]:
        problems = []
        w, c = self.battery_warn_pct, self.battery_crit_pct
        if w is not None and c is not None and c >= w:
            problems.append(Problem("battery_crit_pct", f"{c} must be below battery_warn_pct {w}"))
        for name in ("comm_range_m", "default_speed", "link_loss_timeout_s", "link_loss_rtl_s"):
            v = getattr(self, name)
            if v is not None and v <= 0:
                problems.append(Problem(name, "must be positive"))
        return problems


TASK_ACTION_KINDS = ("takeoff", "goto", "goby", "hold", "land", "rtl", "set_speed")


@dataclass(frozen=True)
class TaskAction(Record):
    """One action of a UAV's part of a task: compulsory kind, step, sync; optional targets."""

    kind: str = fld(pattern=_KIND_PATTERN, doc="takeoff, goto, goby, hold, land, rtl, ...")
    step: int = fld(lo=0, hi=1_000_000)
    sync: bool = fld()
    alt: float | None = fld(None, lo=-1000.0, hi=100_000.0, doc="m above home")
    lat: float | None = _lat(None)
    lon: float | None = _lon(None)
    north: float | None = fld(None, lo=-1e6, hi=1e6, doc="go-by, m")
    east: float | None = fld(None, lo=-1e6, hi=1e6, doc="go-by, m")
    speed: float | None = fld(None, lo=0.0, hi=100.0)
    hold_s: float | None = fld(None, lo=0.0, hi=86_400.0)
    time_limit_s: float | None = fld(None, lo=0.0, hi=86_400.0)


@message
@dataclass(frozen=True)
class TaskAssignment(Record):
    """A UAV's own actions of a task (paper packet 4 for a sub-task), on ``couav/<id>/task``."""

    KIND: ClassVar[str] = "task"
    VERSION: ClassVar[int] = 1

    task_id: str = fld(**_ID)
    uav_id: str = fld(**_ID)
    members: tuple[str, ...] = fld(max_len=256, **_ID)
    policy: Literal["abort", "continue"] = fld()
    actions: tuple[TaskAction, ...] = fld(max_len=10_000)
    t: float = fld(0.0, lo=0.0)

    def check(self) -> list[Problem]:
        problems = []
        if self.uav_id not in self.members:
            problems.append(Problem("members", f"does not include uav_id {self.uav_id!r}"))
        if len(set(self.members)) != len(self.members):
            problems.append(Problem("members", "has duplicates"))
        prev = -1
        for i, a in enumerate(self.actions):
            if a.step < prev:
                problems.append(
                    Problem(f"actions[{i}].step", f"{a.step} is before the previous step {prev}")
                )
            prev = a.step
        return problems


@message
@dataclass(frozen=True)
class SyncArrival(Record):
    """ "I finished step ``step`` of ``task_id``" (paper packet 5), on
    ``couav/sync/<task>/<step>/<id>``."""

    KIND: ClassVar[str] = "sync"
    VERSION: ClassVar[int] = 1

    task_id: str = fld(**_ID)
    step: int = fld(lo=0, hi=1_000_000)
    id: str = fld(**_ID)
    t: float = _t()
    incarnation: str = fld(max_len=64, doc="random per agent start: tells a restarted agent apart")


@message
@dataclass(frozen=True)
class GsHeartbeat(Record):
    """The ground station is there, on ``couav/gs/heartbeat`` (agents' link-loss detection)."""

    KIND: ClassVar[str] = "gs_heartbeat"
    VERSION: ClassVar[int] = 1

    t: float = _t()
    seq: int = fld(lo=0)
    sender: str = fld("", max_len=64)


@message
@dataclass(frozen=True)
class Ping(Record):
    """Query payload on ``couav/<id>/ping``: the swarm API ``ping(ID)``."""

    KIND: ClassVar[str] = "ping"
    VERSION: ClassVar[int] = 1

    t: float = _t()
    seq: int = fld(0, lo=0)


@message
@dataclass(frozen=True)
class Pong(Record):
    """Reply to :class:`Ping`: echoes ``t`` and ``seq``; ``t_reply`` is the replier's clock."""

    KIND: ClassVar[str] = "pong"
    VERSION: ClassVar[int] = 1

    id: str = fld(**_ID)
    t: float = _t()
    seq: int = fld(0, lo=0)
    t_reply: float = fld(0.0, lo=0.0)


@message
@dataclass(frozen=True)
class SyncMsg(Record):
    """Query payload on ``couav/<id>/syncmsg``: the paper's ``sendSyncMsg(ID, info, callback)``."""

    KIND: ClassVar[str] = "syncmsg"
    VERSION: ClassVar[int] = 1

    info: dict[str, Any] = fld(max_len=1024, doc="application data")
    t: float = fld(0.0, lo=0.0)
    sender: str = fld("", max_len=64)


@message
@dataclass(frozen=True)
class SyncMsgReply(Record):
    """The agent's answer to a :class:`SyncMsg`."""

    KIND: ClassVar[str] = "syncmsg_reply"
    VERSION: ClassVar[int] = 1

    id: str = fld(**_ID)
    info: dict[str, Any] = fld(max_len=1024)
    ok: bool = fld(True)
    reason: str = fld("", max_len=1024)
    t: float = fld(0.0, lo=0.0)


# ---- the monitor and its GUI APIs (keys: couav/monitor/...) ----------------------------------


@message
@dataclass(frozen=True)
class MonitorPlan(Record):
    """A plan for the page to draw, on ``couav/monitor/plan`` (see
    :class:`~couav.monitor.plan_view.PlanView`)."""

    KIND: ClassVar[str] = "monitor_plan"
    VERSION: ClassVar[int] = 1

    plan: dict[str, Any] = fld(max_len=64, doc="PlanView.to_json()")
    started: bool = fld(False, doc="the routes' clock starts now (the fleet took off)")
    t: float = fld(0.0, lo=0.0)


@message
@dataclass(frozen=True)
class GuiSpec(Record):
    """An application's panels and map overlays, on ``couav/monitor/gui/<app>/spec``."""

    KIND: ClassVar[str] = "gui_spec"
    VERSION: ClassVar[int] = 1

    app: str = fld(uav_id=True, doc="the application's name (id rules)")
    seq: int = fld(lo=0, doc="increases with every change; the monitor drops older ones")
    title: str = fld("", max_len=200)
    panels: tuple[dict[str, Any], ...] = fld((), max_len=20)
    overlays: tuple[dict[str, Any], ...] = fld((), max_len=100)
    t: float = fld(0.0, lo=0.0)


@message
@dataclass(frozen=True)
class GuiEvent(Record):
    """An operator action (query payload on ``couav/monitor/gui/<app>/event``)."""

    KIND: ClassVar[str] = "gui_event"
    VERSION: ClassVar[int] = 1

    app: str = fld(uav_id=True)
    widget: str = fld(pattern=r"^[A-Za-z][A-Za-z0-9_-]{0,63}$")
    kind: str = fld(pattern=r"^(click|change)$")
    value: Any = fld(None, doc="the widget's new value (change)")
    values: dict[str, Any] = fld(
        None, max_len=200, doc="every input of the application, by widget id"
    )
    t: float = fld(0.0, lo=0.0)

    def __post_init__(self) -> None:
        if self.values is None:
            object.__setattr__(self, "values", {})
        super().__post_init__()


@message
@dataclass(frozen=True)
class GuiReply(Record):
    """The application's answer to a :class:`GuiEvent`: shown to the operator."""

    KIND: ClassVar[str] = "gui_reply"
    VERSION: ClassVar[int] = 1

    ok: bool = fld(True)
    message: str = fld("", max_len=2000)
    t: float = fld(0.0, lo=0.0)


@message
@dataclass(frozen=True)
class MonitorHello(Record):
    """A monitor's query for the specs and plan that were published before it started."""

    KIND: ClassVar[str] = "monitor_hello"
    VERSION: ClassVar[int] = 1

    t: float = fld(0.0, lo=0.0)


__all__ = [
    "MAX_PAYLOAD",
    "REGISTRY",
    "COMMAND_KINDS",
    "HIGH_PRIORITY_KINDS",
    "TASK_CONTROL_KINDS",
    "TASK_ACTION_KINDS",
    "ARG_RANGES",
    "Record",
    "message",
    "encode",
    "decode",
    "peek",
    "Status",
    "Command",
    "Waypoint",
    "Ack",
    "Event",
    "Geofence",
    "ParamSet",
    "TaskAction",
    "TaskAssignment",
    "SyncArrival",
    "GsHeartbeat",
    "Ping",
    "Pong",
    "SyncMsg",
    "SyncMsgReply",
    "MonitorPlan",
    "GuiSpec",
    "GuiEvent",
    "GuiReply",
    "MonitorHello",
]


def _describe_type(tp: Any) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else _describe_type(a) for a in args)
    if origin is Literal:
        return "one of " + ", ".join(map(str, args))
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_describe_type(args[0])}"
        return "[" + ", ".join(_describe_type(a) for a in args) + "]"
    if origin is dict:
        return "map of data" if args[1] is Any else f"map of {_describe_type(args[1])}"
    if tp is Any:
        return "data"
    return getattr(tp, "__name__", str(tp))


def schema_markdown() -> str:
    """Markdown tables of every registered message and nested record (``docs/protocol.md``)."""
    nested = [Waypoint, Geofence, TaskAction]
    out = []
    own = [c for c in REGISTRY.values() if c.__module__ == __name__]  # not other packages' messages
    for cls in [*sorted(own, key=lambda c: c.KIND), *nested]:
        head = f"### `{cls.__name__}`"
        if cls in REGISTRY.values():
            head += f" (kind `{cls.KIND}`, version {cls.VERSION})"
        doc = " ".join((cls.__doc__ or "").strip().split("\n\n")[0].split())
        out += [
            head,
            "",
            doc,
            "",
            "| field | type | default | constraint | meaning |",
            "|---|---|---|---|---|",
        ]
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            meta = f.metadata
            tp = _describe_type(hints[f.name])
            default = "required" if f.default is dataclasses.MISSING else f"`{f.default!r}`"
            cons = []
            lo, hi = meta.get("lo"), meta.get("hi")
            if lo is not None and hi is not None:
                cons.append(f"[{lo:g}, {hi:g}{')' if meta.get('hi_open') else ']'}")
            elif lo is not None:
                cons.append(f">= {lo:g}")
            elif hi is not None:
                cons.append(f"<= {hi:g}")
            if meta.get("uav_id"):
                cons.append("id")
            if meta.get("pattern") is not None:
                cons.append(f"`{meta['pattern'].pattern}`")
            if meta.get("max_len") is not None:
                cons.append(f"max {meta['max_len']}")
            out.append(
                f"| `{f.name}` | `{tp}` | {default} | {' '.join(cons).replace('|', '/')} | "
                f"{meta.get('doc', '')} |"
            )
        out.append("")
    return "\n".join(out)


_DOC_BEGIN = (
    "<!-- message tables: generated by couav.transport.messages.update_doc(); do not edit by "
    "hand -->\n"
)
_DOC_END = "<!-- end of message tables -->\n"


def update_doc(path: str = "docs/protocol.md") -> None:
    """Rewrite the generated message tables of ``docs/protocol.md`` from the schemas."""
    with open(path, encoding="utf-8") as f:
        text = f.read()
    a, b = text.index(_DOC_BEGIN) + len(_DOC_BEGIN), text.index(_DOC_END)
    with open(path, "w", encoding="utf-8") as f:
        f.write(text[:a] + schema_markdown() + text[b:])
