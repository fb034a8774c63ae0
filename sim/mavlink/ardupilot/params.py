"""ArduCopter's parameters as the simulator flies them, and ArduPilot's parameter file format.

Names, types, units and defaults are ArduCopter 4.0's (the last release that navigates with
AC_WPNav's leash, as the field logs' 3.3.3 does): speeds and distances in cm and cm/s, times in
ms or s as ArduPilot has them. Where the vehicle type knows better (its cruise speed, its
accelerations, its battery), the default comes from the type, so a simulated ArduCopter flies
like the offline model of the same type.

ArduPilot sends every parameter as a float cast from its own type (INT8, INT16, INT32, REAL32),
never PX4's bytewise way, stores what it is sent without range checks, and answers a name it
does not have with nothing at all; :class:`~sim.mavlink.params.ParamStore` does the same when it
is made with ``encoding="cast"``.

A parameter file (``.param``, as Mission Planner and MAVProxy save it and as the field logs
carry it) is one ``NAME VALUE`` or ``NAME,VALUE`` per line, ``#`` comments. Names of ArduCopter
3.x that 3.6 renamed (``FS_BATT_ENABLE``, ``POS_XY_P``, ...) are read as their new names, as
ArduPilot converts them on upgrade (the table is QGroundControl's ArduCopter 3.6 remap).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from pathlib import Path

from couav.energy.model import VehicleType
from couav.errors import ValidationError
from sim.mavlink.params import SIM_PARAMS, ParamSpec

INT8, INT16, INT32 = 2, 4, 6  # MAV_PARAM_TYPE_*


def _int(name, default, doc, mav_type, bits):
    lo, hi = -(2 ** (bits - 1)), 2 ** (bits - 1) - 1
    return ParamSpec(name, default, True, lo, hi, doc, int_type=mav_type, checked=False)


def _i8(name, default, doc):
    return _int(name, default, doc, INT8, 8)


def _i16(name, default, doc):
    return _int(name, default, doc, INT16, 16)


def _i32(name, default, doc):
    return _int(name, default, doc, INT32, 32)


def _f(name, default, doc):
    return ParamSpec(name, default, doc=doc, checked=False)


# ArduCopter 4.0's defaults; the vehicle type replaces those it knows (type_defaults below).
COPTER_PARAMS: tuple[ParamSpec, ...] = (
    _i16("SYSID_THISMAV", 1, "this vehicle's MAVLink system id"),
    _i8("FRAME_CLASS", 1, "1 quad, 2 hexa, 3 octa (from the vehicle type)"),
    _i8("INITIAL_MODE", 0, "flight mode at boot (0 STABILIZE)"),
    _f("WPNAV_SPEED", 500.0, "waypoint (AUTO, GUIDED, RTL) horizontal speed, cm/s"),
    _f("WPNAV_SPEED_UP", 250.0, "waypoint climb speed, cm/s"),
    _f("WPNAV_SPEED_DN", 150.0, "waypoint descent speed, cm/s"),
    _f("WPNAV_ACCEL", 100.0, "waypoint horizontal acceleration, cm/s/s"),
    _f("WPNAV_ACCEL_Z", 100.0, "waypoint vertical acceleration, cm/s/s"),
    _f("WPNAV_RADIUS", 200.0, "a waypoint is reached within this, cm"),
    _f("PSC_POSXY_P", 1.0, "horizontal position gain (POS_XY_P before 3.6)"),
    _f("PSC_POSZ_P", 1.0, "vertical position gain (POS_Z_P before 3.6)"),
    _f("PSC_VELXY_P", 2.0, "horizontal velocity gain"),
    _f("PSC_VELXY_I", 1.0, "horizontal velocity integral gain"),
    _i16("ANGLE_MAX", 4500, "largest lean angle, centidegrees"),
    _i16("PILOT_SPEED_UP", 250, "climb rate of a user take-off in LOITER/POSHOLD, cm/s"),
    _i16("RTL_ALT", 1500, "RTL returns at least this high above home, cm"),
    _i16("RTL_ALT_FINAL", 0, "RTL ends this high over home, cm (0: lands)"),
    _i16("RTL_CLIMB_MIN", 0, "RTL first climbs at least this much, cm"),
    _i16("RTL_SPEED", 0, "RTL horizontal speed, cm/s (0: WPNAV_SPEED)"),
    _i32("RTL_LOIT_TIME", 5000, "RTL hovers this long over home before descending, ms"),
    _i16("LAND_SPEED", 50, "descent speed below LAND_ALT_LOW, cm/s"),
    _i16("LAND_SPEED_HIGH", 0, "descent speed above LAND_ALT_LOW, cm/s (0: WPNAV_SPEED_DN)"),
    _i16("LAND_ALT_LOW", 1000, "a landing slows to LAND_SPEED below this height, cm"),
    _i8("DISARM_DELAY", 10, "auto-disarm after this long landed and armed, s (0: never)"),
    _i32("ARMING_CHECK", 1, "pre-arm checks: 1 all, 0 only the mandatory ones"),
    _i32("AUTO_OPTIONS", 0, "bit 0: AUTO may be armed from a ground station"),
    _i8("FENCE_ENABLE", 0, "1: the fence is enforced"),
    _i8("FENCE_TYPE", 7, "bits: 1 altitude ceiling, 2 circle around home, 4 polygon (uploaded)"),
    _i8("FENCE_ACTION", 1, "on breach: 0 report, 1 RTL (land without position), 2 land, 4 brake"),
    _f("FENCE_ALT_MAX", 100.0, "altitude ceiling above home, m"),
    _f("FENCE_RADIUS", 300.0, "circle fence radius around home, m"),
    _f("FENCE_MARGIN", 2.0, "distance inside the fence the recovery aims for, m"),
    _i8("BATT_MONITOR", 4, "battery monitor (0: none, so no battery failsafe)"),
    _i32("BATT_CAPACITY", 3300, "pack capacity, mAh (from the vehicle type)"),
    _f("BATT_LOW_VOLT", 10.5, "low-battery failsafe below this voltage (for BATT_LOW_TIMER), V"),
    _f("BATT_LOW_MAH", 0.0, "low-battery failsafe when fewer mAh remain (0: off)"),
    _f("BATT_CRT_VOLT", 0.0, "critical-battery failsafe voltage, V (0: off)"),
    _f("BATT_CRT_MAH", 0.0, "critical-battery failsafe remaining mAh (0: off)"),
    _i8("BATT_LOW_TIMER", 10, "voltage must stay low this long, s"),
    _i8("BATT_FS_LOW_ACT", 0, "low battery: 0 none, 1 land, 2 RTL, 3/4 RTL, land, 5 terminate"),
    _i8("BATT_FS_CRT_ACT", 0, "critical battery: as BATT_FS_LOW_ACT"),
    _f("BATT_ARM_VOLT", 0.0, "arming refused below this voltage, V (0: off)"),
    _i32("BATT_ARM_MAH", 0, "arming refused with fewer mAh remaining (0: off)"),
    _i8("FS_GCS_ENABLE", 0, "ground-station loss: 0 none, 1 RTL, 2 continue AUTO, 3/4 RTL, 5 land"),
    _f("FS_GCS_TIMEOUT", 5.0, "no ground-station heartbeat this long is a loss, wall s"),
    _i8("FS_THR_ENABLE", 1, "radio failsafe (no RC is simulated: no effect)"),
) + SIM_PARAMS


# ArduCopter 3.x names and what 3.6 calls them (QGroundControl's ArduCopter 3.6 remap).
LEGACY_NAMES: dict[str, str] = {
    "FS_BATT_ENABLE": "BATT_FS_LOW_ACT",
    "FS_BATT_VOLTAGE": "BATT_LOW_VOLT",
    "FS_BATT_MAH": "BATT_LOW_MAH",
    "ARMING_MIN_VOLT": "BATT_ARM_VOLT",
    "POS_XY_P": "PSC_POSXY_P",
    "POS_Z_P": "PSC_POSZ_P",
    "VEL_XY_P": "PSC_VELXY_P",
    "VEL_XY_I": "PSC_VELXY_I",
    "PILOT_VELZ_MAX": "PILOT_SPEED_UP",
}


def type_defaults(vt: VehicleType) -> dict[str, float]:
    """The ArduCopter parameters that describe this vehicle type (ArduPilot's units)."""
    lim, nav, ctl, motion = vt.limits, vt.nav, vt.controller, vt.motion
    return {
        "FRAME_CLASS": {4: 1, 6: 2, 8: 3}.get(vt.rotor.rotors, 1),
        "WPNAV_SPEED": 100.0 * lim.speed_h_mps,
        "WPNAV_SPEED_UP": 100.0 * lim.speed_up_mps,
        "WPNAV_SPEED_DN": 100.0 * lim.speed_down_mps,
        "WPNAV_ACCEL": 100.0 * lim.accel_h_mps2,
        "WPNAV_ACCEL_Z": 100.0 * lim.accel_z_mps2,
        "WPNAV_RADIUS": 100.0 * nav.acceptance_radius_m,
        "PSC_POSXY_P": ctl.pos_gain,
        "PSC_POSZ_P": ctl.pos_gain,
        "PSC_VELXY_P": ctl.vel_gain,
        "PSC_VELXY_I": ctl.vel_i_gain,
        "ANGLE_MAX": round(100.0 * lim.tilt_max_deg),
        "LAND_SPEED": round(100.0 * lim.land_speed_mps),
        "LAND_SPEED_HIGH": round(100.0 * (motion.land_speed_high_mps or 0.0)),
        "LAND_ALT_LOW": round(100.0 * motion.land_alt_low_m),
        "BATT_CAPACITY": round(vt.battery.capacity_mah),
    }


_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")


def read_param_file(path: str | Path) -> dict[str, float]:
    """A parameter file's ``NAME VALUE`` lines, in file order; every malformed line is named."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="strict")
    except OSError as e:
        raise ValidationError(f"cannot read {p}: {e.strerror}", "params") from None
    except UnicodeDecodeError:
        raise ValidationError(f"{p} is not a text parameter file", "params") from None
    values: dict[str, float] = {}
    problems = []
    for no, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [x for x in re.split(r"[,\s]+", line) if x]
        where = f"{p.name} line {no}"
        if len(parts) != 2:
            problems.append(f"{where}: expected NAME VALUE, got {line!r}")
            continue
        name, raw = parts
        if not _NAME.match(name):
            problems.append(f"{where}: {name!r} is not a parameter name (A-Z, 0-9, _; 16 at most)")
            continue
        try:
            value = float(raw)
        except ValueError:
            problems.append(f"{where}: {name} value {raw!r} is not a number")
            continue
        if not math.isfinite(value):
            problems.append(f"{where}: {name} value must be finite, got {raw}")
            continue
        if name in values:
            problems.append(f"{where}: {name} is given twice")
            continue
        values[name] = value
    if problems:
        raise ValidationError("; ".join(problems), "params")
    if not values:
        raise ValidationError(f"{p} holds no parameters", "params")
    return values


def modernise(values: Mapping[str, float]) -> tuple[dict[str, float], dict[str, str]]:
    """3.x names as their 3.6+ successors (a file naming both keeps the new one); returns the
    values and the renames made."""
    out: dict[str, float] = {}
    renamed: dict[str, str] = {}
    for name, v in values.items():
        new = LEGACY_NAMES.get(name, name)
        if new != name:
            renamed[name] = new
            if new in values:
                continue
        out[new] = v
    return out, renamed


__all__ = [
    "COPTER_PARAMS",
    "LEGACY_NAMES",
    "type_defaults",
    "read_param_file",
    "modernise",
]
