"""PX4 flight modes as MAVLink carries them.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main_mode << 16 | sub_mode << 24``
(px4_custom_mode.h) and takes it in MAV_CMD_DO_SET_MODE as param2 (main) and
param3 (sub). MAVSDK decodes the same bytes, so a mode here is what MAVSDK's
``telemetry.flight_mode()`` reports.
"""

from __future__ import annotations

import enum


class MainMode(enum.IntEnum):
    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSubMode(enum.IntEnum):
    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    FOLLOW_TARGET = 8
    PRECLAND = 9


class FlightMode(enum.Enum):
    """The modes this simulator flies, with their PX4 (main, sub) encoding."""

    HOLD = (MainMode.AUTO, AutoSubMode.LOITER)
    TAKEOFF = (MainMode.AUTO, AutoSubMode.TAKEOFF)
    LAND = (MainMode.AUTO, AutoSubMode.LAND)
    RTL = (MainMode.AUTO, AutoSubMode.RTL)
    MISSION = (MainMode.AUTO, AutoSubMode.MISSION)
    POSCTL = (MainMode.POSCTL, 0)
    ALTCTL = (MainMode.ALTCTL, 0)
    OFFBOARD = (MainMode.OFFBOARD, 0)
    MANUAL = (MainMode.MANUAL, 0)
    STABILIZED = (MainMode.STABILIZED, 0)
    ACRO = (MainMode.ACRO, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (int(main) << 16) | (int(sub) << 24)

    @property
    def label(self) -> str:
        """Name used in flight records' ``mode`` column (MAVSDK's spelling)."""
        return _LABELS[self]


_LABELS = {
    FlightMode.HOLD: "Hold",
    FlightMode.TAKEOFF: "Takeoff",
    FlightMode.LAND: "Land",
    FlightMode.RTL: "ReturnToLaunch",
    FlightMode.MISSION: "Mission",
    FlightMode.POSCTL: "Posctl",
    FlightMode.ALTCTL: "Altctl",
    FlightMode.OFFBOARD: "Offboard",
    FlightMode.MANUAL: "Manual",
    FlightMode.STABILIZED: "Stabilized",
    FlightMode.ACRO: "Acro",
}


def decode_custom_mode(custom_mode: int) -> FlightMode | None:
    """HEARTBEAT.custom_mode -> mode, or None when this simulator has no such mode."""
    return from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


def from_main_sub(main: int, sub: int) -> FlightMode | None:
    """DO_SET_MODE's (param2, param3) -> mode. A non-AUTO main mode ignores the sub mode."""
    for mode in FlightMode:
        m, s = mode.value
        if int(m) == main and (int(m) != MainMode.AUTO or int(s) == sub):
            return mode
    return None
