"""A checker of QGroundControl ``.plan`` files, written from QGC's documented format.

Source: QGroundControl developer guide, "Plan File Format"
(docs/en/qgc-dev-guide/file_formats/plan.md): the top-level keys, the mission object's required
keys, a ``SimpleItem``'s keys (``params`` is MISSION_ITEM param1-4, x, y, z: seven values, null for
NaN; ``doJumpId`` auto-numbered from 1), the required (possibly empty) geofence and rally objects.
On top of the file format, what a MAVLink autopilot needs to accept and finish the mission (the
MAVLink mission protocol): an item with a position in a global frame with a real latitude and
longitude; an item without one (a DO command, return to launch, a delay) in ``MAV_FRAME_MISSION``;
a change of speed with a speed type and a speed; and, with ``require_end``, a mission that ends by
returning or landing rather than hovering until its battery fails.

It is the test's own reading of the format, apart from ``couav.plan.export``: command and frame
numbers come from pymavlink's MAVLink definitions, not from the exporter's constants.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

CMD = mavlink.enums["MAV_CMD"]
FRAMES = mavlink.enums["MAV_FRAME"]
AUTOPILOTS = mavlink.enums["MAV_AUTOPILOT"]
VEHICLE_TYPES = mavlink.enums["MAV_TYPE"]
GLOBAL_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
POSITIONED = {
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_NAV_LOITER_TURNS,
    mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_TAKEOFF,
}
NOT_POSITIONED_NAV = {mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_DELAY}
ENDS = {mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_NAV_LAND}
# QGC's AltitudeMode for the frames it writes: 1 relative to home, 2 AMSL, 3 above terrain.
ALTITUDE_MODE_OF_FRAME = {
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: 1,
    mavlink.MAV_FRAME_GLOBAL: 2,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: 3,
}


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _keys(obj, path: str, required: dict, errors: list[str]) -> bool:
    if not isinstance(obj, dict):
        errors.append(f"{path}: must be an object")
        return False
    for key, kind in required.items():
        if key not in obj:
            errors.append(f"{path}.{key}: missing")
        elif kind is not None and not kind(obj[key]):
            errors.append(f"{path}.{key}: bad value {obj[key]!r}")
    return True


def check_plan(doc, require_end: bool = True) -> list[str]:
    """Every problem of a ``.plan`` document, each naming its path; empty when it is good."""
    errors: list[str] = []
    if not _keys(
        doc,
        "plan",
        {
            "fileType": lambda v: v == "Plan",
            "version": lambda v: v == 1,
            "groundStation": lambda v: isinstance(v, str),
            "mission": None,
            "geoFence": None,
            "rallyPoints": None,
        },
        errors,
    ):
        return errors
    fence = doc.get("geoFence")
    if fence is not None:
        _keys(
            fence,
            "plan.geoFence",
            {
                "circles": lambda v: isinstance(v, list),
                "polygons": lambda v: isinstance(v, list),
                "version": lambda v: isinstance(v, int),
            },
            errors,
        )
    rally = doc.get("rallyPoints")
    if rally is not None:
        _keys(
            rally,
            "plan.rallyPoints",
            {"points": lambda v: isinstance(v, list), "version": lambda v: isinstance(v, int)},
            errors,
        )
    mission = doc.get("mission")
    if mission is None or not _keys(
        mission,
        "plan.mission",
        {
            "version": lambda v: v == 2,
            "firmwareType": lambda v: isinstance(v, int) and v in AUTOPILOTS,
            "vehicleType": lambda v: isinstance(v, int) and v in VEHICLE_TYPES,
            "globalPlanAltitudeMode": lambda v: isinstance(v, int),
            "cruiseSpeed": lambda v: _number(v) and v > 0,
            "hoverSpeed": lambda v: _number(v) and v > 0,
            "items": lambda v: isinstance(v, list) and len(v) > 0,
            "plannedHomePosition": lambda v: (
                isinstance(v, list)
                and len(v) == 3
                and all(_number(x) for x in v)
                and -90 <= v[0] <= 90
                and -180 <= v[1] <= 180
            ),
        },
        errors,
    ):
        return errors
    items = mission.get("items")
    if not isinstance(items, list):
        return errors
    last_nav = None
    for k, it in enumerate(items):
        path = f"plan.mission.items[{k}]"
        if isinstance(it, dict) and it.get("type") == "ComplexItem":
            errors.append(f"{path}: complex items are not read by this checker")
            continue
        if not _keys(
            it,
            path,
            {
                "type": lambda v: v == "SimpleItem",
                "autoContinue": lambda v: isinstance(v, bool),
                "command": lambda v: isinstance(v, int) and v in CMD,
                "doJumpId": lambda v: isinstance(v, int) and not isinstance(v, bool),
                "frame": lambda v: isinstance(v, int) and v in FRAMES,
                "params": lambda v: (
                    isinstance(v, list) and len(v) == 7 and all(x is None or _number(x) for x in v)
                ),
            },
            errors,
        ):
            continue
        if it.get("doJumpId") != k + 1:
            errors.append(
                f"{path}.doJumpId: must number the items from 1, got {it.get('doJumpId')}"
            )
        cmd, frame, params = it.get("command"), it.get("frame"), it.get("params")
        if not (isinstance(params, list) and len(params) == 7):
            continue
        if cmd in POSITIONED:
            last_nav = cmd
            if frame not in GLOBAL_FRAMES:
                errors.append(f"{path}.frame: a positioned item needs a global frame, got {frame}")
            lat, lon, alt = params[4], params[5], params[6]
            if not (_number(lat) and -90 <= lat <= 90 and lat != 0):
                errors.append(f"{path}.params[4]: latitude {lat!r}")
            if not (_number(lon) and -180 <= lon <= 180 and lon != 0):
                errors.append(f"{path}.params[5]: longitude {lon!r}")
            if not _number(alt):
                errors.append(f"{path}.params[6]: altitude {alt!r}")
            if "Altitude" in it and it["Altitude"] != alt:
                errors.append(f"{path}.Altitude: {it['Altitude']!r} is not params[6] {alt!r}")
            mode = ALTITUDE_MODE_OF_FRAME.get(frame)
            if "AltitudeMode" in it and mode is not None and it["AltitudeMode"] != mode:
                errors.append(
                    f"{path}.AltitudeMode: {it['AltitudeMode']!r} does not match frame {frame}"
                )
        elif frame != mavlink.MAV_FRAME_MISSION:
            errors.append(
                f"{path}.frame: command {cmd} has no position: it belongs in MAV_FRAME_MISSION "
                f"({mavlink.MAV_FRAME_MISSION}), got {frame}"
            )
        if cmd in NOT_POSITIONED_NAV:
            last_nav = cmd
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            kind, speed = params[0], params[1]
            if kind not in (0, 1, 2, 3):
                errors.append(f"{path}.params[0]: speed type {kind!r}")
            if not (_number(speed) and (speed > 0 or speed in (-1, -2))):
                errors.append(f"{path}.params[1]: speed {speed!r}")
        if cmd in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME):
            if not (params[0] is None or (_number(params[0]) and params[0] >= 0)):
                errors.append(f"{path}.params[0]: hold time {params[0]!r}")
    if require_end and last_nav not in ENDS:
        errors.append(
            "plan.mission.items: the mission neither returns nor lands at its end (the vehicle "
            "would hover there until its battery fails)"
        )
    return errors
