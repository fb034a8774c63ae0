"""Plans in the formats people already open: QGroundControl ``.plan`` and GeoJSON.

Pure functions returning dicts; the CLI writes the files. Local ENU metres
become WGS-84 through ``couav.geo.LocalFrame`` (pymap3d). The planner is 2-D;
each UAV gets its own altitude (``altitude_m + uav * altitude_step_m``) so
that UAVs sharing the depot are vertically separated. Synchronisation is not
expressible in a ``.plan`` file: these files show and fly each route alone;
cooperative flight goes through a couav task (see handoff.py).
"""

from __future__ import annotations

import numpy as np

from couav.geo import LocalFrame
from couav.plan.problem import Problem
from couav.plan.routes import Plan

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2


def _corners(xy: np.ndarray) -> np.ndarray:
    """Drop waypoints that lie on the straight line between their neighbours (waits,
    pass-throughs)."""
    keep = [0]
    for k in range(1, len(xy) - 1):
        a, b, c = xy[keep[-1]], xy[k], xy[k + 1]
        if np.linalg.norm(b - a) < 1e-6:
            continue
        cross = abs((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])
        if cross > 1e-6 * max(np.linalg.norm(c - a), 1e-9) or np.dot(b - a, c - b) < 0:
            keep.append(k)
    if len(xy) > 1 and np.linalg.norm(xy[-1] - xy[keep[-1]]) >= 1e-6:
        keep.append(len(xy) - 1)
    return xy[keep]


def qgc_plan(
    plan: Plan,
    problem: Problem,
    uav: int,
    frame: LocalFrame,
    altitude_m: float = 20.0,
    altitude_step_m: float = 3.0,
) -> dict:
    """One UAV's route as a QGroundControl plan document (mission items in WGS-84)."""
    alt = altitude_m + uav * altitude_step_m
    xy = _corners(plan.routes[uav].xy)
    lat, lon, _ = frame.to_geodetic(xy[:, 0], xy[:, 1], np.zeros(len(xy)))
    lat, lon = np.atleast_1d(lat), np.atleast_1d(lon)
    home_lat, home_lon, home_alt = frame.to_geodetic(*problem.starts[uav], 0.0)
    items = []

    def item(cmd: int, params: list, altitude: float | None = None) -> None:
        d = {
            "type": "SimpleItem",
            "autoContinue": True,
            "command": cmd,
            "doJumpId": len(items) + 1,
            "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
            "params": params,
        }
        if altitude is not None:
            d.update({"Altitude": altitude, "AltitudeMode": 1, "AMSLAltAboveTerrain": None})
        items.append(d)

    item(MAV_CMD_NAV_TAKEOFF, [0, 0, 0, None, float(lat[0]), float(lon[0]), alt], alt)
    item(MAV_CMD_DO_CHANGE_SPEED, [1, problem.speed, -1, 0, 0, 0, 0])
    for la, lo in zip(lat[1:], lon[1:]):
        item(MAV_CMD_NAV_WAYPOINT, [0, problem.tolerance, 0, None, float(la), float(lo), alt], alt)
    if problem.return_to_depot:
        item(MAV_CMD_NAV_RETURN_TO_LAUNCH, [0, 0, 0, 0, 0, 0, 0])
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
            "globalPlanAltitudeMode": 1,
            "cruiseSpeed": problem.speed,
            "hoverSpeed": problem.speed,
            "plannedHomePosition": [float(home_lat), float(home_lon), float(home_alt)],
            "items": items,
        },
    }


def geojson(plan: Plan, problem: Problem, frame: LocalFrame) -> dict:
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


def plan_document(plan: Plan, problem: Problem) -> dict:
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
