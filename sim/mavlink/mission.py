"""The vehicle side of the MAVLink mission protocol, for missions, geofences and rally points.

Upload: GCS MISSION_COUNT -> vehicle MISSION_REQUEST_INT(seq) ... GCS MISSION_ITEM_INT -> vehicle
MISSION_ACK. Download: GCS MISSION_REQUEST_LIST -> vehicle MISSION_COUNT -> GCS MISSION_REQUEST_INT
-> vehicle MISSION_ITEM_INT ... GCS MISSION_ACK. Clear: MISSION_CLEAR_ALL -> MISSION_ACK. A plan
replaces the stored one only when its upload completed and every item was accepted, so a failed
upload leaves the old plan flying. Pure protocol: messages go out through ``send``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mavlink

MISSION, FENCE, RALLY = 0, 1, 2
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, NO_SPACE, INVALID = 0, 1, 2, 3, 4, 5
INVALID_SEQUENCE, DENIED = 13, 14
MAX_ITEMS = 1000

# Global frames in which x, y are latitude/longitude and z an altitude.
FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = (
    0,
    3,
    5,
    6,
)
FRAME_MISSION = 2
GLOBAL_FRAMES = frozenset(
    {FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT}
)
RELATIVE_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})

C = mavlink
NAV_COMMANDS = frozenset(
    {
        C.MAV_CMD_NAV_WAYPOINT,
        C.MAV_CMD_NAV_LOITER_UNLIM,
        C.MAV_CMD_NAV_LOITER_TIME,
        C.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        C.MAV_CMD_NAV_LAND,
        C.MAV_CMD_NAV_TAKEOFF,
    }
)
POSITIONED = frozenset(
    {
        C.MAV_CMD_NAV_WAYPOINT,
        C.MAV_CMD_NAV_LOITER_UNLIM,
        C.MAV_CMD_NAV_LOITER_TIME,
        C.MAV_CMD_NAV_LAND,
        C.MAV_CMD_NAV_TAKEOFF,
    }
)
# Commands a mission may hold that change nothing a point mass can show: accepted, "reached" at
# once.
NO_OP_COMMANDS = frozenset(
    {
        C.MAV_CMD_IMAGE_START_CAPTURE,
        C.MAV_CMD_IMAGE_STOP_CAPTURE,
        C.MAV_CMD_VIDEO_START_CAPTURE,
        C.MAV_CMD_VIDEO_STOP_CAPTURE,
        C.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
        C.MAV_CMD_DO_MOUNT_CONTROL,
        C.MAV_CMD_DO_MOUNT_CONFIGURE,
        C.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
        C.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
        C.MAV_CMD_DO_SET_ROI_LOCATION,
        C.MAV_CMD_DO_SET_ROI_NONE,
        C.MAV_CMD_DO_SET_SERVO,
        C.MAV_CMD_DO_SET_RELAY,
        C.MAV_CMD_DO_DIGICAM_CONTROL,
        C.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL,
    }
)
MISSION_COMMANDS = NAV_COMMANDS | NO_OP_COMMANDS | {C.MAV_CMD_NAV_DELAY, C.MAV_CMD_DO_CHANGE_SPEED}
FENCE_COMMANDS = frozenset(
    {
        C.MAV_CMD_NAV_FENCE_RETURN_POINT,
        C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    }
)
RALLY_COMMANDS = frozenset({C.MAV_CMD_NAV_RALLY_POINT})
ALLOWED = {MISSION: MISSION_COMMANDS, FENCE: FENCE_COMMANDS, RALLY: RALLY_COMMANDS}


@dataclass(frozen=True)
class Item:
    """One MISSION_ITEM_INT, as stored (x, y in degrees * 1e7 for global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION

    @classmethod
    def from_msg(cls, m) -> Item:
        if m.get_type() == "MISSION_ITEM":  # legacy float message: degrees as floats
            x = int(round(m.x * 1e7)) if m.frame in GLOBAL_FRAMES else int(m.x)
            y = int(round(m.y * 1e7)) if m.frame in GLOBAL_FRAMES else int(m.y)
        else:
            x, y = m.x, m.y
        return cls(
            m.seq,
            m.frame,
            m.command,
            m.current,
            m.autocontinue,
            m.param1,
            m.param2,
            m.param3,
            m.param4,
            x,
            y,
            m.z,
            getattr(m, "mission_type", MISSION),
        )

    @property
    def lat(self) -> float:
        return self.x * 1e-7

    @property
    def lon(self) -> float:
        return self.y * 1e-7

    def to_msg(self, target_system: int, target_component: int):
        return mavlink.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )


def check_item(item: Item) -> int:
    """MAV_MISSION_RESULT for one uploaded item (ACCEPTED when this vehicle can fly it)."""
    if item.command not in ALLOWED.get(item.mission_type, frozenset()):
        return UNSUPPORTED
    positioned = item.command in POSITIONED or item.mission_type in (FENCE, RALLY)
    if positioned and item.command != C.MAV_CMD_NAV_TAKEOFF:
        if item.frame not in GLOBAL_FRAMES:
            return UNSUPPORTED_FRAME
        if not (-90e7 <= item.x <= 90e7 and -180e7 <= item.y <= 180e7):
            return INVALID
    if item.command == C.MAV_CMD_NAV_TAKEOFF and item.frame not in GLOBAL_FRAMES | {FRAME_MISSION}:
        return UNSUPPORTED_FRAME
    if item.command in (C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION):
        if not (math.isfinite(item.param1) and item.param1 > 0):
            return 6  # MAV_MISSION_INVALID_PARAM1: radius
    if item.command in (
        C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    ):
        if not (math.isfinite(item.param1) and item.param1 >= 3):
            return 6  # vertex count
    return ACCEPTED


@dataclass
class _Upload:
    mission_type: int
    count: int
    peer: tuple[int, int]
    items: list[Item]
    last_request_wall: float = 0.0
    retries: int = 0


class MissionServer:
    """Stores one plan per mission type and runs the transfers for them.

    ``on_changed(mission_type)`` is called after a plan is replaced or cleared. With
    ``home_item`` (ArduPilot) a mission's item 0 is home: a download always has it, and it is
    where home is now, whatever was uploaded there.
    """

    REQUEST_TIMEOUT_S = 0.5  # wall time: MAVSDK's own timeouts are wall time
    MAX_RETRIES = 5

    def __init__(
        self,
        send: Callable[[object], None],
        on_changed: Callable[[int], None],
        home_item: Callable[[], Item] | None = None,
    ) -> None:
        self.plans: dict[int, list[Item]] = {MISSION: [], FENCE: [], RALLY: []}
        self._send = send
        self._on_changed = on_changed
        self._home_item = home_item
        self._upload: _Upload | None = None

    # --- upload -------------------------------------------------------------
    def handle_count(self, m, wall: float) -> None:
        mt = getattr(m, "mission_type", MISSION)
        peer = (m.get_srcSystem(), m.get_srcComponent())
        if mt not in self.plans:
            self._ack(peer, UNSUPPORTED, mt)
            return
        if m.count > MAX_ITEMS:
            self._ack(peer, NO_SPACE, mt)
            return
        if m.count == 0:
            self._upload = None
            self._replace(mt, [])
            self._ack(peer, ACCEPTED, mt)
            return
        self._upload = _Upload(mt, m.count, peer, [])
        self._request_next(wall)

    def handle_item(self, m, wall: float) -> None:
        up = self._upload
        mt = getattr(m, "mission_type", MISSION)
        if up is None or mt != up.mission_type:
            return  # a stray or duplicated item after the transfer ended: ignore, as PX4 does
        if m.seq != len(up.items):
            if m.seq < len(up.items):
                return  # a duplicate of one we have
            self._request_next(wall)
            return
        item = Item.from_msg(m)
        result = check_item(item)
        if result != ACCEPTED:
            self._upload = None
            self._ack(up.peer, result, mt)
            return
        up.items.append(replace(item, mission_type=mt))
        if len(up.items) == up.count:
            self._upload = None
            self._replace(mt, up.items)
            self._ack(up.peer, ACCEPTED, mt)
        else:
            self._request_next(wall)

    def _request_next(self, wall: float) -> None:
        up = self._upload
        assert up is not None
        up.last_request_wall = wall
        self._send(
            mavlink.MAVLink_mission_request_int_message(
                up.peer[0], up.peer[1], len(up.items), up.mission_type
            )
        )

    def poll(self, wall: float) -> None:
        """Re-request a lost item; give the upload up after MAX_RETRIES."""
        up = self._upload
        if up is None or wall - up.last_request_wall < self.REQUEST_TIMEOUT_S:
            return
        up.retries += 1
        if up.retries > self.MAX_RETRIES:
            self._upload = None
            self._ack(up.peer, ERROR, up.mission_type)
            return
        self._request_next(wall)

    # --- download -----------------------------------------------------------
    def handle_request_list(self, m) -> None:
        mt = getattr(m, "mission_type", MISSION)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if mt not in self.plans:
            self._ack(src, UNSUPPORTED, mt)
            return
        count = len(self.plans[mt])
        if mt == MISSION and self._home_item is not None:
            count = max(count, 1)
        self._send(mavlink.MAVLink_mission_count_message(src[0], src[1], count, mt))

    def handle_request(self, m) -> None:
        mt = getattr(m, "mission_type", MISSION)
        src = (m.get_srcSystem(), m.get_srcComponent())
        plan = self.plans.get(mt)
        home = mt == MISSION and self._home_item is not None and m.seq == 0
        if plan is None or not (home or 0 <= m.seq < len(plan)):
            self._ack(src, INVALID_SEQUENCE, mt)
            return
        item = self._home_item() if home else plan[m.seq]
        if m.get_type() == "MISSION_REQUEST":  # legacy: answer with the float message
            g = item.frame in GLOBAL_FRAMES
            self._send(
                mavlink.MAVLink_mission_item_message(
                    src[0],
                    src[1],
                    item.seq,
                    item.frame,
                    item.command,
                    item.current,
                    item.autocontinue,
                    item.param1,
                    item.param2,
                    item.param3,
                    item.param4,
                    item.lat if g else item.x,
                    item.lon if g else item.y,
                    item.z,
                    mt,
                )
            )
        else:
            self._send(item.to_msg(*src))

    # --- clear --------------------------------------------------------------
    def handle_clear_all(self, m) -> None:
        mt = getattr(m, "mission_type", MISSION)
        src = (m.get_srcSystem(), m.get_srcComponent())
        if mt == 255:  # MAV_MISSION_TYPE_ALL
            for t in self.plans:
                self._replace(t, [])
        elif mt in self.plans:
            self._replace(mt, [])
        else:
            self._ack(src, UNSUPPORTED, mt)
            return
        self._ack(src, ACCEPTED, mt)

    # --- helpers ------------------------------------------------------------
    def _replace(self, mt: int, items: list[Item]) -> None:
        self.plans[mt] = list(items)
        self._on_changed(mt)

    def _ack(self, peer: tuple[int, int], result: int, mt: int) -> None:
        self._send(mavlink.MAVLink_mission_ack_message(peer[0], peer[1], result, mt))
