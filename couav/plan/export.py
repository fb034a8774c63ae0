"""Plans in the formats people already open: QGroundControl ``.plan`` and GeoJSON.

Pure functions returning dicts; the CLI writes the files. Local ENU metres
become WGS-84 through ``couav.geo.LocalFrame`` (pymap3d). The planner is 2-D;
each UAV gets its own altitude (``altitude_m + uav * altitude_step_m``) so
that UAVs sharing the depot are vertically separated. A ``.plan`` file keeps its
route's timeline (each leg's speed, each wait), so missions started together fly
the plan's timing as far as open-loop waypoint missions can; they do not watch
each other: cooperative flight goes through a couav task (see handoff.py).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from couav.errors import ValidationError
from couav.geo import LocalFrame
from couav.plan.problem import PlanningProblem
from couav.plan.routes import Plan

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_FRAME_MISSION = 2  # "not a coordinate frame, a mission command": items without a position
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
SPEED_TYPE_GROUND = 1  # DO_CHANGE_SPEED param1
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2
ALTITUDE_MODE_RELATIVE = 1  # QGC's AltitudeMode / globalPlanAltitudeMode: above home
SPEED_STEP_MPS = 0.01  # leg speeds closer than this are one speed (no change-speed item between)
PLACE_M = 1e-6  # points closer than this are one place


def _corners(xy: np.ndarray) -> np.ndarray:
    """Drop waypoints that lie on the straight line between their neighbours (waits,
    pass-throughs)."""
    keep = [0]
    for k in range(1, len(xy) - 1):
        a, b, c = xy[keep[-1]], xy[k], xy[k + 1]
        if np.linalg.norm(b - a) < PLACE_M:
            continue
        cross = abs((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])
        if cross > PLACE_M * max(np.linalg.norm(c - a), 1e-9) or np.dot(b - a, c - b) < 0:
            keep.append(k)
    if len(xy) > 1 and np.linalg.norm(xy[-1] - xy[keep[-1]]) >= PLACE_M:
        keep.append(len(xy) - 1)
    return xy[keep]


@dataclass(frozen=True)
class Leg:
    """One mission waypoint of a timed route: flown to at ``speed_mps``, then held ``hold_s``."""

    x: float
    y: float
    speed_mps: float
    hold_s: float = 0.0


def mission_legs(waypoints: np.ndarray, speed: float) -> list[Leg]:
    """A timed route ``[t, x, y]`` as the legs a waypoint mission flies, keeping its timeline.

    Each move keeps the speed the plan gives it (distance over time, never above ``speed``);
    a stay in place is a hold at the waypoint before it (at the start: a waypoint where the UAV
    took off). Consecutive moves in one direction at one speed are one leg, so the mission has a
    waypoint where the route turns, changes speed or waits."""
    w = np.asarray(waypoints, float)
    legs: list[Leg] = []
    origin = here = w[0, 1:]  # where the last leg began, where the route is now
    for k in range(1, len(w)):
        dt = float(w[k, 0] - w[k - 1, 0])
        step = w[k, 1:] - here
        dist = float(np.linalg.norm(step))
        if dist < PLACE_M:
            if dt > 0:
                if not legs:
                    legs.append(Leg(float(here[0]), float(here[1]), speed))
                legs[-1] = replace(legs[-1], hold_s=legs[-1].hold_s + dt)
            continue
        v = min(dist / dt, speed) if dt > 0 else speed
        v = max(round(v / SPEED_STEP_MPS) * SPEED_STEP_MPS, SPEED_STEP_MPS)
        last = legs[-1] if legs else None
        if last is not None and last.hold_s == 0 and abs(last.speed_mps - v) < SPEED_STEP_MPS / 2:
            before = here - origin
            span = float(np.linalg.norm(before))
            cross = abs(before[0] * step[1] - before[1] * step[0])
            if span > PLACE_M and cross <= PLACE_M * span * dist and before @ step > 0:
                here = w[k, 1:]
                legs[-1] = replace(last, x=float(here[0]), y=float(here[1]))
                continue
        origin, here = here, w[k, 1:]
        legs.append(Leg(float(here[0]), float(here[1]), v))
    return legs


def qgc_plan(
    plan: Plan,
    problem: PlanningProblem,
    uav: int,
    frame: LocalFrame,
    altitude_m: float = 20.0,
    altitude_step_m: float = 3.0,  # couav.swarm.plan_task.LAYER_M: wider than the collision band
) -> dict:
    """One UAV's route as a QGroundControl plan document that an autopilot flies as planned.

    Take off where the UAV starts; one waypoint per leg of its timed route (each leg at the
    plan's own speed for it, a change-speed item where that changes, a hold where the plan
    waits); then return to launch if the route ends where it started, else land where it ends.
    Items without a position (change speed, return) are in ``MAV_FRAME_MISSION``, as QGC and
    PX4 write them; positions are WGS-84 with altitudes above home, and the planned home is the
    launch point with ``frame``'s altitude (AMSL). ``frame.origin.alt`` must be the ground's
    altitude there: an autopilot flies relative altitudes above its own home."""
    alt = altitude_m + uav * altitude_step_m
    route = plan.routes[uav]
    start = route.xy[0]
    legs = mission_legs(route.waypoints, problem.speed)
    home_lat, home_lon, home_alt = (float(v) for v in frame.to_geodetic(*start, 0.0))
    items = []

    def item(cmd: int, params: list, altitude: float | None = None) -> None:
        d = {
            "type": "SimpleItem",
            "autoContinue": True,
            "command": cmd,
            "doJumpId": len(items) + 1,
            "frame": MAV_FRAME_MISSION if altitude is None else MAV_FRAME_GLOBAL_RELATIVE_ALT,
            "params": params,
        }
        if altitude is not None:
            d.update(
                {
                    "Altitude": altitude,
                    "AltitudeMode": ALTITUDE_MODE_RELATIVE,
                    "AMSLAltAboveTerrain": None,
                }
            )
        items.append(d)

    def at(x: float, y: float) -> tuple[float, float]:
        lat, lon, _ = frame.to_geodetic(x, y, 0.0)
        return float(lat), float(lon)

    def change_speed(v: float) -> None:
        item(MAV_CMD_DO_CHANGE_SPEED, [SPEED_TYPE_GROUND, round(v, 3), -1, 0, 0, 0, 0])

    item(MAV_CMD_NAV_TAKEOFF, [0, 0, 0, None, home_lat, home_lon, alt], alt)
    speed = None
    for leg in legs:
        if speed is None or abs(leg.speed_mps - speed) >= SPEED_STEP_MPS / 2:
            speed = leg.speed_mps
            change_speed(speed)
        lat, lon = at(leg.x, leg.y)
        item(
            MAV_CMD_NAV_WAYPOINT,
            [round(leg.hold_s, 3), problem.tolerance, 0, None, lat, lon, alt],
            alt,
        )
    end = route.xy[-1]
    if np.linalg.norm(end - start) < problem.tolerance + PLACE_M:
        if speed != problem.speed:
            change_speed(problem.speed)
        item(MAV_CMD_NAV_RETURN_TO_LAUNCH, [0, 0, 0, 0, 0, 0, 0])
    else:
        lat, lon = at(*end)
        item(MAV_CMD_NAV_LAND, [0, 0, 0, None, lat, lon, 0], 0)
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "couav",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "version": 2,
            "firmwareType": MAV_AUTOPILOT_PX4,
            "vehicleType": MAV_TYPE_QUADROTOR,
            "globalPlanAltitudeMode": ALTITUDE_MODE_RELATIVE,
            "cruiseSpeed": problem.speed,
            "hoverSpeed": problem.speed,
            "plannedHomePosition": [home_lat, home_lon, home_alt],
            "items": items,
        },
    }


def geojson(plan: Plan, problem: PlanningProblem, frame: LocalFrame) -> dict:
    """The whole plan as a GeoJSON FeatureCollection: one LineString per UAV, the targets, the
    depot."""

    def lonlat(xy: np.ndarray) -> list[list[float]]:
        lat, lon, _ = frame.to_geodetic(xy[:, 0], xy[:, 1], np.zeros(len(xy)))
        return [[float(a), float(b)] for a, b in zip(np.atleast_1d(lon), np.atleast_1d(lat))]

    feats = []
    for j, r in enumerate(plan.routes):
        coords = lonlat(r.xy)
        geom = (
            {"type": "LineString", "coordinates": coords}
            if len(coords) > 1
            else {"type": "Point", "coordinates": coords[0]}
        )
        feats.append(
            {
                "type": "Feature",
                "geometry": geom,
                "properties": {
                    "kind": "route",
                    "uav": j,
                    "length_m": round(r.length, 3),
                    "duration_s": round(r.end_time, 3),
                    "algo": plan.algo,
                },
            }
        )
    for i, c in enumerate(lonlat(problem.points)):
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": c},
                "properties": {"kind": "target", "index": i},
            }
        )
    feats.append(
        {
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": lonlat(problem.depot_xy[None])[0]},
            "properties": {"kind": "depot"},
        }
    )
    return {
        "type": "FeatureCollection",
        "features": feats,
        "properties": {
            "algo": plan.algo,
            "longest_route_m": round(plan.longest_route_m, 3),
            "lower_bound_m": round(plan.lower_bound_m, 3),
            "verified": plan.verified,
        },
    }


def plan_document(plan: Plan, problem: PlanningProblem) -> dict:
    """The JSON that ``couav plan --json`` prints (routes as [t, x, y] on the shared clock)."""
    return {
        "algo": plan.algo,
        "n_points": problem.n_points,
        "n_uavs": problem.n_uavs,
        "comm_range": problem.comm_range,
        "connectivity": problem.connectivity,
        "depot": list(problem.depot),
        "return_to_depot": problem.return_to_depot,
        "speed": problem.speed,
        "points": problem.points.tolist(),
        "longest_route_m": plan.longest_route_m,
        "duration_s": plan.duration_s,
        "lower_bound_m": plan.lower_bound_m,
        "verified": plan.verified,
        "violations": [str(v) for v in plan.verification.violations[:50]],
        "routes": plan.routes.as_lists(),
    }


def qgc_waypoints(doc: dict) -> list[dict]:
    """A QGroundControl plan's waypoints as the items of a ``mission`` action: lat, lon, the
    altitude above home, the speed of the change-speed item before it (if any) and its hold, in
    order. What an agent uploads and flies as a MAVSDK mission; the take-off, the return and the
    landing are the agent's own actions. Only what :func:`qgc_plan` writes is read: waypoints in
    the relative-altitude frame; an item of another kind that moves the vehicle is refused."""
    try:
        raw = doc["mission"]["items"]
    except (KeyError, TypeError):
        raise ValidationError("not a QGroundControl plan: no mission.items", "mission") from None
    out: list[dict] = []
    speed = None
    for k, it in enumerate(raw):
        where = f"mission.items[{k}]"
        if not isinstance(it, dict) or it.get("type") != "SimpleItem":
            raise ValidationError("only simple items are read", where)
        cmd, p = it.get("command"), it.get("params") or []
        if cmd == MAV_CMD_DO_CHANGE_SPEED:
            speed = float(p[1]) if len(p) > 1 and p[1] is not None and p[1] > 0 else None
        elif cmd == MAV_CMD_NAV_WAYPOINT:
            if it.get("frame") != MAV_FRAME_GLOBAL_RELATIVE_ALT or len(p) < 7:
                raise ValidationError("a waypoint must be lat/lon/altitude above home", where)
            w = {"lat": float(p[4]), "lon": float(p[5]), "alt": float(p[6])}
            if speed is not None:
                w["speed"] = speed
            if p[0]:
                w["hold_s"] = float(p[0])
            out.append(w)
        elif cmd not in (MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_NAV_LAND):
            raise ValidationError(f"command {cmd} is not one couav writes", where)
    if not out:
        raise ValidationError("the plan has no waypoint", "mission.items")
    return out
