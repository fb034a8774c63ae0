"""Commands the agent executes: one typed action per kind, and their validation.

A :class:`~couav.transport.messages.Command` off the bus carries a ``kind`` and
free-form ``args``. :func:`parse_command` turns it into one of the typed actions
below or raises :class:`ValidationError` naming every problem (unknown kind,
unknown or missing argument, wrong type, NaN, out of range). :func:`check_target`
then checks where a motion would take the UAV against the geofence and its
ceiling, from the position the UAV will start it at. A command that fails either
is acknowledged ``rejected`` with the reason, and nothing else changes: the queue
keeps flying.

Altitudes in commands are metres above home (``alt``), like task actions and
mission waypoints; the agent converts to AMSL for the autopilot.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from couav.agent.params import AgentParams
from couav.errors import Problem, ValidationError, number_or_problem
from couav.geo import GeoPoint, LocalFrame
from couav.transport.messages import COMMAND_KINDS, HIGH_PRIORITY_KINDS, Command


@dataclass(frozen=True)
class Arm:
    kind = "arm"


@dataclass(frozen=True)
class Disarm:
    kind = "disarm"


@dataclass(frozen=True)
class Takeoff:
    alt: float  # m above home
    kind = "takeoff"


@dataclass(frozen=True)
class Goto:
    lat: float
    lon: float
    alt: float | None = None  # m above home; None keeps the altitude the leg starts at
    speed: float | None = None
    kind = "goto"


@dataclass(frozen=True)
class Goby:
    north: float
    east: float
    up: float = 0.0
    speed: float | None = None
    kind = "goby"


@dataclass(frozen=True)
class SetSpeed:
    speed: float
    kind = "set_speed"


@dataclass(frozen=True)
class Hold:
    hold_s: float | None = (
        None  # hover this long, then the command is done; None: done once holding
    )
    kind = "hold"


@dataclass(frozen=True)
class Land:
    kind = "land"


@dataclass(frozen=True)
class Rtl:
    kind = "rtl"


@dataclass(frozen=True)
class SetAutopilotParam:
    """Write one autopilot parameter (``RTL_RETURN_ALT``, the simulator's ``SIM_*`` faults...)."""

    name: str
    value: float | int  # an int is written as an integer parameter, a float as a float one
    kind = "set_autopilot_param"


@dataclass(frozen=True)
class Pause:
    """Suspend the running task: hold where it is; the task stays alive (``by`` names who
    pauses)."""

    task: str | None = None  # the task meant; None: whichever runs
    by: str = "operator"
    kind = "pause"


@dataclass(frozen=True)
class Resume:
    """Lift ``by``'s pause; the task goes on (its suspended action re-issued) once no one holds
    it."""

    task: str | None = None
    by: str = "operator"
    kind = "resume"


@dataclass(frozen=True)
class MissionWaypoint:
    lat: float
    lon: float
    alt: float  # m above home
    speed: float | None = None
    hold_s: float | None = None


@dataclass(frozen=True)
class Mission:
    items: tuple[MissionWaypoint, ...]
    kind = "mission"


Action = (
    Arm
    | Disarm
    | Takeoff
    | Goto
    | Goby
    | SetSpeed
    | Hold
    | Land
    | Rtl
    | Mission
    | SetAutopilotParam
    | Pause
    | Resume
)

# kind -> (class, required args, optional args)
_SCHEMA: dict[str, tuple[type, tuple[str, ...], tuple[str, ...]]] = {
    "arm": (Arm, (), ()),
    "disarm": (Disarm, (), ()),
    "takeoff": (Takeoff, (), ("alt",)),
    "goto": (Goto, ("lat", "lon"), ("alt", "speed")),
    "goby": (Goby, ("north", "east"), ("up", "speed")),
    "set_speed": (SetSpeed, ("speed",), ()),
    "hold": (Hold, (), ("hold_s",)),
    "land": (Land, (), ()),
    "rtl": (Rtl, (), ()),
    "mission": (Mission, ("items",), ()),
    "set_autopilot_param": (SetAutopilotParam, ("name", "value"), ()),
    "pause": (Pause, (), ("task", "by")),
    "resume": (Resume, (), ("task", "by")),
}
assert set(COMMAND_KINDS) <= set(_SCHEMA), "every transport COMMAND_KINDS kind needs a schema here"

IMMEDIATE_KINDS = ("set_autopilot_param",)
"""Kinds that do not move the UAV: run at once beside the queue, not after it."""
PARAM_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")  # a MAVLink param id: at most 16 characters
TASK_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
PAUSER = re.compile(r"^[a-z][a-z0-9_]{0,31}$")

_RANGES = {
    "lat": (-90.0, 90.0),
    "lon": (-180.0, 180.0),
    "alt": (-100.0, 10_000.0),
    "north": (-1e5, 1e5),
    "east": (-1e5, 1e5),
    "up": (-1e4, 1e4),
    "speed": (0.0, 100.0),
    "hold_s": (0.0, 86_400.0),
}
MIN_FLIGHT_ALT = 1.0  # a go-to or takeoff below this many metres above home is refused


def is_high_priority(cmd: Command) -> bool:
    """hold, land and rtl always pre-empt; any kind may be sent with ``priority="high"``."""
    return cmd.kind in HIGH_PRIORITY_KINDS or cmd.priority == "high"


def _number(value: Any, path: str, problems: list[Problem]) -> float | None:
    lo, hi = _RANGES.get(path.rsplit(".", 1)[-1], (-math.inf, math.inf))
    return number_or_problem(value, path, problems, lo=lo, hi=hi)


def _numbers(args: Mapping, names: tuple[str, ...], base: str, problems: list[Problem]) -> dict:
    out = {}
    for name in names:
        if name in args and args[name] is not None:
            out[name] = _number(args[name], f"{base}.{name}", problems)
    return out


def parse_action(kind: Any, args: Any, params: AgentParams, base: str = "args") -> Action:
    """A typed action from ``kind`` and ``args``; raises :class:`ValidationError` with every
    problem."""
    if not isinstance(kind, str) or kind not in _SCHEMA:
        raise ValidationError(
            f"unknown command kind {kind!r} (known: {', '.join(_SCHEMA)})", "kind"
        )
    if not isinstance(args, Mapping):
        raise ValidationError(f"expected a map of arguments, got {type(args).__name__}", base)
    cls, required, optional = _SCHEMA[kind]
    problems: list[Problem] = []
    for name in args:
        if name not in required and name not in optional:
            takes = ", ".join(required + optional) or "no arguments"
            problems.append(
                Problem(f"{base}.{name}", f"is not an argument of {kind} (it takes {takes})")
            )
    for name in required:
        if name not in args or args[name] is None:
            problems.append(Problem(f"{base}.{name}", f"is required for {kind}"))
    if kind == "mission":
        items = _mission_items(args.get("items"), f"{base}.items", params, problems)
        if problems:
            raise ValidationError(problems)
        return Mission(items)
    if kind == "set_autopilot_param":
        name = args.get("name")
        if name is not None and (not isinstance(name, str) or not PARAM_NAME.fullmatch(name)):
            problems.append(
                Problem(f"{base}.name", f"{name!r} is not a parameter name ({PARAM_NAME.pattern})")
            )
        value = (
            _number(args["value"], f"{base}.value", problems)
            if args.get("value") is not None
            else None
        )
        if problems:
            raise ValidationError(problems)
        return SetAutopilotParam(
            name, int(args["value"]) if isinstance(args["value"], int) else value
        )
    if kind in ("pause", "resume"):
        task, by = args.get("task"), args.get("by", "operator")
        if task is not None and (not isinstance(task, str) or not TASK_ID.fullmatch(task)):
            problems.append(
                Problem(f"{base}.task", f"{task!r} is not a task id ({TASK_ID.pattern})"[:200])
            )
        if not isinstance(by, str) or not PAUSER.fullmatch(by):
            problems.append(
                Problem(f"{base}.by", f"{by!r} is not a pauser name ({PAUSER.pattern})"[:200])
            )
        if problems:
            raise ValidationError(problems)
        return cls(task=task, by=by)
    values = _numbers(args, required + optional, base, problems)
    if "speed" in values and values["speed"] is not None:
        if values["speed"] <= 0 or values["speed"] > params.max_speed:
            problems.append(
                Problem(
                    f"{base}.speed", f"{values['speed']:g} m/s is outside (0, {params.max_speed:g}]"
                )
            )
    if kind == "takeoff":
        values.setdefault("alt", params.takeoff_alt_m)
    if (
        kind in ("takeoff", "goto")
        and values.get("alt") is not None
        and values["alt"] < MIN_FLIGHT_ALT
    ):
        problems.append(
            Problem(
                f"{base}.alt",
                f"{values['alt']:g} m is below the minimum flight altitude "
                f"{MIN_FLIGHT_ALT:g} m above home",
            )
        )
    if problems:
        raise ValidationError(problems)
    return cls(**values)


def _mission_items(
    items: Any, base: str, params: AgentParams, problems: list[Problem]
) -> tuple[MissionWaypoint, ...]:
    if items is None:
        return ()
    if not isinstance(items, (list, tuple)) or not items:
        problems.append(Problem(base, "expected a non-empty list of waypoints"))
        return ()
    out = []
    for i, item in enumerate(items):
        path = f"{base}[{i}]"
        if not isinstance(item, Mapping):
            problems.append(Problem(path, "expected a map with lat, lon, alt"))
            continue
        n_before = len(problems)
        for name in item:
            if name not in ("lat", "lon", "alt", "speed", "hold_s"):
                problems.append(
                    Problem(
                        f"{path}.{name}", "is not a waypoint field (lat, lon, alt, speed, hold_s)"
                    )
                )
        for name in ("lat", "lon", "alt"):
            if item.get(name) is None:
                problems.append(Problem(f"{path}.{name}", "is required"))
        v = _numbers(item, ("lat", "lon", "alt", "speed", "hold_s"), path, problems)
        if len(problems) == n_before:
            if v.get("speed") is not None and not 0 < v["speed"] <= params.max_speed:
                problems.append(
                    Problem(
                        f"{path}.speed", f"{v['speed']:g} m/s is outside (0, {params.max_speed:g}]"
                    )
                )
            if v["alt"] < MIN_FLIGHT_ALT:
                problems.append(
                    Problem(
                        f"{path}.alt", f"{v['alt']:g} m is below {MIN_FLIGHT_ALT:g} m above home"
                    )
                )
            out.append(MissionWaypoint(**v))
    return tuple(out)


def parse_command(cmd: Command, params: AgentParams) -> Action:
    """The typed action of a decoded bus command (see :func:`parse_action`)."""
    return parse_action(cmd.kind, cmd.args, params)


# ---- where a motion goes ---------------------------------------------------------------------


def motion_target(action: Action, start: GeoPoint, home: GeoPoint) -> GeoPoint | None:
    """Where ``action`` flown from ``start`` ends (AMSL), or None if it does not move the UAV on its
    own."""
    if isinstance(action, Takeoff):
        return GeoPoint(start.lat, start.lon, home.alt + action.alt)
    if isinstance(action, Goto):
        alt = start.alt if action.alt is None else home.alt + action.alt
        return GeoPoint(action.lat, action.lon, alt)
    if isinstance(action, Goby):
        return LocalFrame(start).point(action.east, action.north, action.up)
    return None


def check_target(
    action: Action, start: GeoPoint | None, home: GeoPoint | None, params: AgentParams
) -> GeoPoint | None:
    """Check the geofence and ceiling for ``action`` flown from ``start``; returns its target.

    Raises :class:`ValidationError` saying where the target is and what it breaks.
    Without a known start or home (no GPS yet) a relative motion cannot be checked
    and is refused rather than flown blind.
    """
    legs: list[tuple[GeoPoint, GeoPoint, str]] = []
    if isinstance(action, Mission):
        if home is None:
            raise ValidationError(
                "home is not known yet (no GPS fix): cannot check the mission", "args.items"
            )
        prev = start
        for i, w in enumerate(action.items):
            t = GeoPoint(w.lat, w.lon, home.alt + w.alt)
            legs.append((prev if prev is not None else t, t, f"args.items[{i}]"))
            prev = t
    else:
        if not isinstance(action, (Takeoff, Goto, Goby)):
            return None
        if start is None or home is None:
            if isinstance(action, Goto) and home is not None:
                start = GeoPoint(action.lat, action.lon, home.alt)
            else:
                raise ValidationError(
                    "the UAV's position is not known yet (no GPS fix): cannot check a "
                    f"{action.kind}",
                    "args",
                )
        target = motion_target(action, start, home)
        path = {"takeoff": "args.alt", "goby": "args.north"}.get(action.kind, "args.lat")
        legs.append((start, target, path))
    fence = params.geofence
    problems: list[Problem] = []
    for a, b, path in legs:
        rel = b.alt - home.alt
        if rel > 10_000.0 or rel < -100.0:
            problems.append(
                Problem(path, f"target altitude {rel:.1f} m above home is not plausible")
            )
        if fence is None:
            continue
        where = f"({b.lat:.6f}, {b.lon:.6f}, {rel:.1f} m above home)"
        if rel > fence.ceiling_m:
            problems.append(
                Problem(
                    path.replace("lat", "alt").replace("north", "up"),
                    f"target {where} is above the geofence ceiling {fence.ceiling_m:g} m",
                )
            )
        m = fence.margin(b.lat, b.lon)
        if m < 0:
            problems.append(
                Problem(
                    path,
                    f"target {where} is outside the geofence ({-m:.1f} m beyond its edge; "
                    f"{fence.describe()})",
                )
            )
        elif not fence.leg_inside(a, b):
            problems.append(
                Problem(path, f"the straight leg to {where} crosses outside the geofence")
            )
    if problems:
        raise ValidationError(problems)
    return legs[-1][1] if legs else None


# ---- task actions ----------------------------------------------------------------------------

_TASK_FIELDS = {
    "takeoff": ("alt",),
    "goto": ("lat", "lon", "alt", "speed"),
    "goby": ("north", "east", "speed"),
    "hold": ("hold_s",),
    "land": (),
    "rtl": (),
    "set_speed": ("speed",),
}


def action_from_task(action: Any, index: int, params: AgentParams) -> Action:
    """The typed action of a task's :class:`~couav.transport.messages.TaskAction` number ``index``.

    Only the keys the kind uses are taken; a key the kind does not use but that is
    set (say ``lat`` on a land) is an error, as in a command.
    """
    base = f"actions[{index}]"
    kind = action.kind
    if kind not in _TASK_FIELDS:
        raise ValidationError(
            f"unknown action kind {kind!r} (known: {', '.join(_TASK_FIELDS)})", f"{base}.kind"
        )
    wanted = _TASK_FIELDS[kind]
    problems = []
    args = {}
    for name in ("alt", "lat", "lon", "north", "east", "speed", "hold_s"):
        value = getattr(action, name, None)
        if value is None:
            continue
        if name in wanted:
            args[name] = value
        else:
            problems.append(Problem(f"{base}.{name}", f"is not used by a {kind} action"))
    if problems:
        raise ValidationError(problems)
    return parse_action(kind, args, params, base)
