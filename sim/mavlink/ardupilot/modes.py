"""ArduCopter's flight modes as MAVLink carries them (HEARTBEAT.custom_mode = the mode number).

Numbers and names from ArduCopter's ``mode.h`` (``Mode::Number``); the properties each mode has
there (needs a position estimate, may be armed from a ground station, takes a user take-off
``MAV_CMD_NAV_TAKEOFF``, is GUIDED for position targets) decide what the simulator allows.
MAVSDK maps them to its own flight modes (GUIDED -> Offboard, LOITER -> Hold, AUTO -> Mission);
the agent reports the names here.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class CopterMode(enum.IntEnum):
    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28


@dataclass(frozen=True)
class ModeRules:
    """What ArduCopter's ``Mode`` subclass says about a mode (mode.h)."""

    requires_position: bool
    allows_arming: bool  # from a ground station
    user_takeoff: bool  # takes MAV_CMD_NAV_TAKEOFF (has_user_takeoff(must_navigate=True))
    pilot: bool = False  # flown from the sticks: without an RC the simulator holds (see docs)
    takeoff_unnavigated: bool = False  # takes it when param3 lets the pilot steer (ALT_HOLD)


M = CopterMode
RULES: dict[CopterMode, ModeRules] = {
    M.STABILIZE: ModeRules(False, True, False, pilot=True),
    M.ACRO: ModeRules(False, True, False, pilot=True),
    M.ALT_HOLD: ModeRules(False, True, False, pilot=True, takeoff_unnavigated=True),
    M.SPORT: ModeRules(False, True, False, pilot=True, takeoff_unnavigated=True),
    M.DRIFT: ModeRules(True, True, False, pilot=True),
    M.AUTO: ModeRules(True, False, False),  # arming in AUTO needs AUTO_OPTIONS (not simulated)
    M.GUIDED: ModeRules(True, True, True),
    M.LOITER: ModeRules(True, True, True),
    M.POSHOLD: ModeRules(True, True, True, pilot=True),
    M.RTL: ModeRules(True, False, False),
    M.LAND: ModeRules(False, False, False),
    M.BRAKE: ModeRules(True, False, False),
}
"""The modes this simulator flies. The others exist in ArduCopter and are refused here with its
"Flight mode change failed" (docs/simulator-mavlink.md, "ArduPilot personality")."""


def mode_name(number: int) -> str:
    """The mode's name as ArduCopter spells it (``UNKNOWN(n)`` for a number it does not have)."""
    try:
        return CopterMode(number).name
    except ValueError:
        return f"UNKNOWN({number})"


__all__ = ["CopterMode", "ModeRules", "RULES", "mode_name"]
