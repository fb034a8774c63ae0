"""The ArduPilot family through MAVSDK: what MAVSDK's plugins do not do for ArduCopter, in one
place.

MAVSDK keys its ArduPilot code paths on the heartbeat (Action's take-off switches to GUIDED first,
Hold is LOITER, parameters are cast, not bytewise), but some of what the agent needs it does not
cover, or covers the PX4 way:

- its Telemetry folds ArduCopter's modes into PX4's few names (BRAKE, ALT_HOLD, ... are
  "UNKNOWN"): the mode here is the HEARTBEAT's custom mode, named as ArduCopter's ``mode.h``;
- there is no plugin call for a custom mode: DO_SET_MODE with ArduCopter's numbers;
- its arm switches a vehicle it last saw in LAND, RTL or AUTO to Hold first, BRAKE for MAVSDK 4,
  where ArduCopter refuses to arm: the agent switches to GUIDED and arms with ARM_DISARM itself;
- ``goto_location`` sends DO_REPOSITION, which ArduCopter took only from 4.1: a GUIDED position
  target (SET_POSITION_TARGET_GLOBAL_INT) flies on every ArduCopter;
- the Mission plugin puts the first waypoint at item 0, which ArduPilot keeps for home and never
  flies: missions go through MissionRaw with home at 0, and AUTO starts on the ground only with
  MAV_CMD_MISSION_START;
- a write of a parameter must carry its own type (an INT16 written as a float is answered as an
  INT16 and MAVSDK retries until it times out): the type is read first.

Everything here goes through MAVSDK's MAVLink passthrough (``MavlinkDirect``) or MissionRaw, on
the same MAVSDK instance and system as the rest of
:class:`~couav.agent.mavsdk_autopilot.MavsdkAutopilot`.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Sequence

from mavsdk.plugins.mavlink_direct import MavlinkMessage
from mavsdk.plugins.mission_raw import MissionItem as RawItem
from mavsdk.plugins.mission_raw import MissionRaw

from couav.agent.autopilot import CommandDenied, MissionItem, MissionProgress
from couav.errors import AutopilotError

# ArduCopter's mode numbers (ArduCopter/mode.h)
COPTER_MODES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
    28: "TURTLE",
}
GUIDED, AUTO = 4, 3
# the modes ArduCopter arms in from a ground station (mode.h, ``allows_arming``); in the others
# (LAND, BRAKE, RTL, AUTO, ... where a landing or a hold leaves it) the agent switches to GUIDED
ARMABLE = frozenset(
    ("STABILIZE", "ACRO", "ALT_HOLD", "SPORT", "DRIFT", "GUIDED", "LOITER", "POSHOLD", "ZIGZAG")
)

# couav's neutral activity for a mode (the agent refines "hold" to "leg" while a go-to runs)
MODE_ACTIVITY = {
    "AUTO": "mission",
    "AUTO_RTL": "rtl",
    "RTL": "rtl",
    "SMART_RTL": "rtl",
    "LAND": "land",
    "GUIDED": "hold",
    "LOITER": "hold",
    "BRAKE": "hold",
    "POSHOLD": "hold",
    "CIRCLE": "mission",
}

MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_TAKEOFF, MAV_CMD_MISSION_START = 176, 22, 300
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_NAV_WAYPOINT, MAV_CMD_DO_CHANGE_SPEED = 16, 178
FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_INT, FRAME_RELATIVE_INT = 0, 2, 5, 6
RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED"}
POSITION_ONLY = 0b110111111000  # SET_POSITION_TARGET type mask: x, y, z used


class ArduPilotCommands:
    """The ArduPilot-only calls of one MAVSDK system (blocking: the caller runs them off the
    loop, as every MAVSDK command)."""

    def __init__(self, system, direct) -> None:
        self.system_id = system.get_system_id()
        self.direct = direct
        self.mission = MissionRaw(system)
        self._lock = threading.Lock()
        self.custom_mode: int | None = None
        self._reached: set[int] = set()
        self._last_raw = -1  # the raw sequence number of the mission's last item
        self._current = -1

    # ---- what the heartbeat and mission messages say (MAVSDK's thread) ----------------------
    def on_message(self, msg) -> None:
        if msg.system_id != self.system_id or msg.component_id != 1:
            return
        try:
            f = json.loads(msg.fields_json)
        except ValueError:
            return
        name = msg.message_name
        with self._lock:
            if name == "HEARTBEAT" and f.get("autopilot") == 3:
                self.custom_mode = int(f.get("custom_mode", -1))
            elif name == "MISSION_ITEM_REACHED":
                self._reached.add(int(f.get("seq", -1)))
            elif name == "MISSION_CURRENT":
                self._current = int(f.get("seq", -1))

    @property
    def mode(self) -> str:
        with self._lock:
            m = self.custom_mode
        if m is None:
            return "UNKNOWN"
        return COPTER_MODES.get(m, f"MODE_{m}")

    # ---- commands -----------------------------------------------------------------------------
    def command(self, command: int, *params: float, what: str) -> None:
        """COMMAND_LONG through the passthrough; refused (any result but ACCEPTED) raises
        :class:`CommandDenied` naming ArduPilot's result."""
        fields = {"target_system": self.system_id, "target_component": 1, "command": command}
        for k, v in enumerate(params, 1):
            fields[f"param{k}"] = float(v)
        msg = MavlinkMessage("COMMAND_LONG", 245, 190, self.system_id, 1, json.dumps(fields))
        ack = self.direct.send_command(msg)
        try:
            result = int(json.loads(ack.fields_json).get("result", -1))
        except (ValueError, AttributeError):
            raise AutopilotError(f"{what}: unreadable COMMAND_ACK") from None
        if result != 0:
            raise CommandDenied(f"{what} refused by the autopilot: {RESULTS.get(result, result)}")

    def set_mode(self, number: int, what: str) -> None:
        if self.custom_mode == number:
            return  # ArduCopter changes nothing for the mode it is in
        self.command(MAV_CMD_DO_SET_MODE, 1, number, what=f"{what}: {COPTER_MODES[number]}")

    def arm(self) -> None:
        """ARM_DISARM straight: MAVSDK's arm switches an ArduPilot it last saw in LAND, RTL or AUTO
        to its Hold first, which MAVSDK 4 takes for BRAKE, where ArduCopter does not arm."""
        self.command(MAV_CMD_COMPONENT_ARM_DISARM, 1, what="arm")

    def takeoff(self, rel_alt: float) -> None:
        """NAV_TAKEOFF in GUIDED (the mode must be GUIDED before: ArduCopter refuses a take-off in
        STABILIZE, LAND, AUTO, ...)."""
        self.command(MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float(rel_alt), what="takeoff")

    def goto(self, lat: float, lon: float, alt_amsl: float) -> None:
        """A GUIDED position target. It has no acknowledgement; sent twice so that one lost
        datagram does not lose the go-to (the same target twice is the same leg)."""
        fields = {
            "time_boot_ms": 0,
            "target_system": self.system_id,
            "target_component": 1,
            "coordinate_frame": FRAME_GLOBAL_INT,
            "type_mask": POSITION_ONLY,
            "lat_int": int(round(lat * 1e7)),
            "lon_int": int(round(lon * 1e7)),
            "alt": float(alt_amsl),
        }
        msg = MavlinkMessage(
            "SET_POSITION_TARGET_GLOBAL_INT", 245, 190, self.system_id, 1, json.dumps(fields)
        )
        for _ in range(2):
            self.direct.send_message(msg)

    # ---- missions -----------------------------------------------------------------------------
    def upload_mission(self, items: Sequence[MissionItem], home) -> None:
        """Item 0 home, then per waypoint its speed (DO_CHANGE_SPEED before it: ArduPilot runs a
        DO item when the navigation item before it is done) and a NAV_WAYPOINT whose delay is the
        hold (whole seconds: AP_Mission keeps it as an integer)."""
        raw = [_raw(0, FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, home.lat, home.lon, home.alt, current=1)]
        for w in items:
            if w.speed is not None:
                raw.append(_raw(len(raw), FRAME_MISSION, MAV_CMD_DO_CHANGE_SPEED, p1=1, p2=w.speed))
            hold = float(math.floor(w.hold_s)) if w.hold_s else 0.0
            raw.append(
                _raw(
                    len(raw),
                    FRAME_RELATIVE_INT,
                    MAV_CMD_NAV_WAYPOINT,
                    w.lat,
                    w.lon,
                    w.rel_alt,
                    hold,
                )
            )
        self.mission.upload_mission(raw)
        with self._lock:
            self._reached.clear()
            self._current = -1
            self._last_raw = len(raw) - 1
            self._nav = [k for k, it in enumerate(raw) if it.command == MAV_CMD_NAV_WAYPOINT][1:]

    def start_mission(self) -> None:
        """AUTO, and MISSION_START (which also starts it on the ground, where ArduCopter waits
        for the pilot's throttle)."""
        self.set_mode(AUTO, "mission start")
        self.command(MAV_CMD_MISSION_START, 0, 0, what="mission start")

    def mission_progress(self) -> MissionProgress:
        """In the agent's items (home and speed items left out): the waypoint flown now, and all
        of them once the last one is reached."""
        with self._lock:
            nav = list(getattr(self, "_nav", []))
            if not nav:
                return MissionProgress(0, 0)
            if self._last_raw in self._reached:
                return MissionProgress(len(nav), len(nav))
            current = sum(1 for k in nav if k < self._current)
            return MissionProgress(min(current, len(nav) - 1), len(nav))


def _raw(seq, frame, command, lat=0.0, lon=0.0, alt=0.0, p1=0.0, p2=0.0, current=0) -> RawItem:
    glob = frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT, FRAME_RELATIVE_INT)
    x, y = (int(round(lat * 1e7)), int(round(lon * 1e7))) if glob else (0, 0)
    return RawItem(seq, frame, command, current, 1, p1, p2, 0.0, 0.0, x, y, float(alt), 0)


__all__ = ["ArduPilotCommands", "COPTER_MODES", "MODE_ACTIVITY"]
