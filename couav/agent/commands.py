"""The agent's side of a command: an action checked against this agent, and where it goes.

Actions are the structs of :mod:`couav.transport.actions`, the one vocabulary of the bus, the
task file and this parser: a command off the bus arrives decoded and validated, its fields in
range. What is left depends on the agent: its parameters (:func:`check_action`: the maximum
speed, the default take-off altitude), where a motion would take the UAV (:func:`check_target`:
the geofence and its ceiling, from the position the UAV will start it at) and how an action is
flown as the autopilot's single steps (:func:`expand`). A command that fails a check is
acknowledged ``rejected`` with the reason, and nothing else changes: the queue keeps flying.

Altitudes in actions are metres above home (``alt``), like task actions and mission waypoints;
the agent converts to AMSL for the autopilot.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import msgspec

from couav.agent.fence import Fence
from couav.agent.params import AgentParams
from couav.errors import CouavError, Problem, ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.transport import codec, fields
from couav.transport.actions import (
    HIGH_PRIORITY,
    Action,
    Goby,
    Goto,
    Hold,
    Land,
    Mission,
    Rtl,
    SetSpeed,
    Takeoff,
    Trajectory,
    plain,
)
from couav.transport.schemas import Command

ACTION_TYPE = Action
"""What the agent's parser decodes into: the bus's own action union."""


def is_high_priority(cmd: Command) -> bool:
    """hold, land and rtl always pre-empt; any action may be sent with ``priority="high"``."""
    return isinstance(cmd.action, HIGH_PRIORITY) or cmd.priority == "high"


def check_action(action: Action, params: AgentParams, base: str = "action") -> Action:
    """``action`` checked against this agent's parameters (the bare action, a take-off's
    default altitude filled in); :class:`ValidationError` names every problem."""
    action = plain(action)
    problems: list[Problem] = []

    def speed_ok(v: float | None, path: str) -> None:
        if v is not None and v > params.max_speed:
            problems.append(Problem(path, f"{v:g} m/s is outside (0, {params.max_speed:g}]"))

    speed_ok(getattr(action, "speed", None), f"{base}.speed")
    if isinstance(action, Mission):
        for i, w in enumerate(action.items):
            speed_ok(w.speed, f"{base}.items[{i}].speed")
    if problems:
        raise ValidationError(problems)
    if isinstance(action, Takeoff) and action.alt is None:
        action = msgspec.structs.replace(action, alt=params.takeoff_alt_m)
    return action


def parse_action(data: Any, params: AgentParams, base: str = "action") -> Action:
    """The checked action of plain data (``{"kind": "goto", "lat": ...}``); raises
    :class:`ValidationError` with every problem, paths under ``base``."""
    return check_action(codec.convert(data, ACTION_TYPE, base), params, base)


def parse_command(cmd: Command, params: AgentParams) -> Action:
    """The checked action of a decoded bus command."""
    return check_action(cmd.action, params)


def action_from_task(action: Any, index: int, params: AgentParams) -> Action:
    """The checked action of a task's action number ``index`` (problems at ``actions[i]``)."""
    return check_action(action, params, f"actions[{index}]")


def expand(action: Action, home: GeoPoint | None) -> list[Action]:
    """The single steps ``action`` is flown as: a local (north/east) target from home as
    lat/lon, a land at a target as a goto then a land, an rtl at a speed as that speed then the
    rtl, a ``hold_s`` after a move as a hold. Steps expand to themselves."""
    hold_s = getattr(action, "hold_s", None) if isinstance(action, (Takeoff, Goto, Goby)) else None
    main = msgspec.structs.replace(action, hold_s=None) if hold_s is not None else action
    if isinstance(main, Land) and main.has_target:
        leg = Goto(lat=main.lat, lon=main.lon, north=main.north, east=main.east, speed=main.speed)
        return [*expand(leg, home), Land()]
    if isinstance(main, Rtl) and main.speed is not None:
        return [SetSpeed(speed=main.speed), Rtl()]
    if isinstance(main, Goto) and main.has_local_target:
        if home is None:
            raise CouavError("a north/east target needs the home position, not known yet")
        lat, lon, _ = LocalFrame(home).to_geodetic(main.east, main.north, 0.0)
        main = msgspec.structs.replace(main, lat=float(lat), lon=float(lon), north=None, east=None)
    return [main, Hold(hold_s=hold_s)] if hold_s else [main]


# ---- where a motion goes ---------------------------------------------------------------------


def trajectory_frame(action: Trajectory, home: GeoPoint) -> LocalFrame:
    """The frame of a trajectory's points: its origin (or home), at its ``origin_alt`` (or home's
    altitude: ``alt`` above home, like a goto's). With ``origin_alt`` every member of a task flies
    its layer in one altitude frame: above each UAV's own home, two layers 3 m apart were as far
    apart as the homes' altitudes at arming let them (the simulator's fixes: up to 1.1 m less)."""
    up = home.alt if action.origin_alt is None else action.origin_alt
    if action.origin_lat is None:
        return LocalFrame(GeoPoint(home.lat, home.lon, up))
    return LocalFrame(GeoPoint(action.origin_lat, action.origin_lon, up))


def _moves(action: Action) -> bool:
    return isinstance(action, (Takeoff, Goto, Goby)) or (
        isinstance(action, Land) and action.has_target
    )


def motion_target(action: Action, start: GeoPoint, home: GeoPoint) -> GeoPoint | None:
    """Where ``action`` flown from ``start`` ends (AMSL; a land at a target: above it), or None
    if it does not move the UAV on its own."""
    if isinstance(action, Takeoff):
        return GeoPoint(start.lat, start.lon, home.alt + (action.alt or 0.0))
    if isinstance(action, (Goto, Land)) and (action.lat is not None or action.north is not None):
        alt = getattr(action, "alt", None)
        up = start.alt if alt is None else home.alt + alt
        if action.lat is not None:
            return GeoPoint(action.lat, action.lon, up)
        p = LocalFrame(home).point(action.east, action.north, 0.0)
        return GeoPoint(p.lat, p.lon, up)
    if isinstance(action, Goby):
        p = LocalFrame(start).point(action.east, action.north, action.up or 0.0)
        return p if action.alt is None else GeoPoint(p.lat, p.lon, home.alt + action.alt)
    if isinstance(action, Trajectory):
        _, east, north = action.points[-1]
        return trajectory_frame(action, home).point(east, north, action.alt)
    return None


def check_target(
    action: Action,
    start: GeoPoint | None,
    home: GeoPoint | None,
    params: AgentParams,
    base: str = "action",
    fences: Sequence[Fence] | None = None,
) -> GeoPoint | None:
    """Check the geofences and ceilings for ``action`` flown from ``start``; returns its target.

    ``fences``: the fences in force (default: the agent's ``geofence`` parameter; a running
    task adds its own). Raises :class:`ValidationError` saying where the target is and what it
    breaks. Without a known start or home (no GPS yet) a relative motion cannot be checked and
    is refused rather than flown blind.
    """
    if fences is None:
        fences = [params.geofence] if params.geofence is not None else []
    legs: list[tuple[GeoPoint, GeoPoint, str]] = []
    if isinstance(action, Trajectory):
        if home is None:
            raise ValidationError(
                "home is not known yet (no GPS fix): cannot check the trajectory", f"{base}.points"
            )
        frame = trajectory_frame(action, home)
        prev = start
        every = max(len(action.points) // 200, 1)  # every point's place, at most ~200 checked
        for i in [*range(0, len(action.points), every), len(action.points) - 1]:
            _, east, north = action.points[i]
            t = frame.point(east, north, action.alt)
            legs.append((prev if prev is not None else t, t, f"{base}.points[{i}]"))
            prev = t
    elif isinstance(action, Mission):
        if home is None:
            raise ValidationError(
                "home is not known yet (no GPS fix): cannot check the mission", f"{base}.items"
            )
        prev = start
        for i, w in enumerate(action.items):
            t = GeoPoint(w.lat, w.lon, home.alt + w.alt)
            legs.append((prev if prev is not None else t, t, f"{base}.items[{i}]"))
            prev = t
    else:
        if not _moves(action):
            return None
        if start is None or home is None:
            if isinstance(action, Goto) and home is not None:  # checked from its target itself
                over = motion_target(action, home, home)
                start = GeoPoint(over.lat, over.lon, home.alt)
            else:
                raise ValidationError(
                    "the UAV's position is not known yet (no GPS fix): cannot check a "
                    f"{action.kind}",
                    base,
                )
        target = motion_target(action, start, home)
        local = isinstance(action, (Goto, Land)) and action.north is not None
        key = {"takeoff": "alt", "goby": "north"}.get(action.kind, "north" if local else "lat")
        path = f"{base}.{key}"
        legs.append((start, target, path))
    problems: list[Problem] = []
    for (a, b, path), fence in [(leg, f) for leg in legs for f in [None, *fences]]:
        rel = b.alt - home.alt
        if fence is None:
            if not fields.MIN_TARGET_ALT <= rel <= fields.MAX_FLIGHT_ALT:
                problems.append(
                    Problem(path, f"target altitude {rel:.1f} m above home is not plausible")
                )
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
