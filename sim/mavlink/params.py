"""A simulated vehicle's parameter table, PX4's parameters, and the two wire encodings.

PX4 sends an INT32 parameter as its four bytes reinterpreted as the float field
of PARAM_VALUE/PARAM_SET (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), not
converted to a float; MAVSDK decodes it the same way when the autopilot is PX4.
Getting this wrong gives 1.4e-45 for the integer 1, so it is done in one place.
ArduPilot casts every value to a float (PARAM_ENCODE_C_CAST): a store made with
``encoding="cast"`` does that (``sim/mavlink/ardupilot/params.py`` has its table).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from couav.errors import ValidationError

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


def int_to_wire(value: int) -> float:
    """An int32 as the float whose bytes it is (bytewise encoding)."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def wire_to_int(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


# A Python float cannot carry a signalling NaN: converting one sets its quiet bit. The ints whose
# bytes are such a NaN (-8388607..-4194305 and above 2139095040) therefore travel as raw bytes:
# packed by hand on the way out, read from the frame on the way in.


def param_value_frame(
    mav,
    name: str,
    value: float,
    is_int: bool,
    mav_type: int,
    count: int,
    index: int,
    bytewise: bool = True,
) -> bytes:
    """A PARAM_VALUE frame whose value field holds the exact bytes (an integer bytewise, or
    cast to a float as ArduPilot sends it; a float as float32)."""
    from pymavlink.dialects.v20 import common as C

    msg = C.MAVLink_param_value_message(name.encode(), 0.0, mav_type, count, index)
    bytes_ = is_int and bytewise
    raw = struct.pack("<i", int(value)) if bytes_ else struct.pack("<f", float(value))
    payload = raw + struct.pack("<HH16sB", count, index & 0xFFFF, name.encode()[:16], mav_type)
    return msg._pack(mav, msg.crc_extra, payload)


def raw_param_int(msg) -> int | None:
    """The int32 in a received PARAM_SET's value field, read from the frame's bytes."""
    buf = bytes(msg.get_msgbuf())
    if not buf:
        return None
    start = 10 if buf[0] == 0xFD else 6
    payload = buf[start : start + buf[1]].ljust(4, b"\x00")
    return struct.unpack_from("<i", payload)[0]


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    is_int: bool = False
    lo: float = -math.inf
    hi: float = math.inf
    doc: str = ""
    int_type: int = MAV_PARAM_TYPE_INT32  # MAV_PARAM_TYPE_INT8/16/32 of an integer parameter
    checked: bool = True  # False: any value is stored, an integer truncated into lo..hi

    @property
    def mav_type(self) -> int:
        return self.int_type if self.is_int else MAV_PARAM_TYPE_REAL32


# fault injection, in every personality (docs/simulator-mavlink.md, SIM_* parameters)
SIM_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "SIM_BAT_SOC",
        -1.0,
        lo=-1.0,
        hi=1.0,
        doc="set the battery's state of charge now (0..1); -1: untouched",
    ),
    ParamSpec(
        "SIM_BAT_DRAIN",
        1.0,
        lo=0.0,
        hi=100.0,
        doc="multiplies the battery current drawn (faster drain for tests)",
    ),
    ParamSpec(
        "SIM_GPS_FAIL",
        0,
        is_int=True,
        lo=0,
        hi=1,
        doc="1: GPS has no fix (no position, arming refused, lands if flying)",
    ),
    ParamSpec(
        "SIM_LINK_OFF_S",
        0.0,
        lo=0.0,
        hi=3600.0,
        doc="drop the MAVLink link (both ways) for this many vehicle seconds",
    ),
    ParamSpec(
        "SIM_LINK_LOSS",
        0.0,
        lo=0.0,
        hi=1.0,
        doc="probability of dropping each MAVLink packet, both ways (seeded)",
    ),
)

# PX4's names and defaults for what this simulator uses, then SIM_* fault injection.
PX4_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, lo=0.0, hi=200.0, doc="takeoff altitude above home, m"),
    ParamSpec(
        "RTL_RETURN_ALT",
        60.0,
        lo=0.0,
        hi=500.0,
        doc="RTL climbs to at least this height above home, m",
    ),
    ParamSpec(
        "RTL_DESCEND_ALT",
        30.0,
        lo=0.0,
        hi=500.0,
        doc="RTL descends to this height over home before landing, m",
    ),
    ParamSpec(
        "RTL_LAND_DELAY",
        0.0,
        lo=-1.0,
        hi=300.0,
        doc="hover over home before landing, s (-1: hover forever)",
    ),
    ParamSpec(
        "MPC_XY_CRUISE", 5.0, lo=0.5, hi=20.0, doc="default horizontal speed in auto modes, m/s"
    ),
    ParamSpec("MPC_XY_VEL_MAX", 12.0, lo=0.5, hi=20.0, doc="largest horizontal speed, m/s"),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, lo=0.5, hi=8.0, doc="largest climb rate, m/s"),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, lo=0.5, hi=4.0, doc="largest descent rate, m/s"),
    ParamSpec("MPC_TKO_SPEED", 1.5, lo=0.5, hi=5.0, doc="takeoff climb rate, m/s"),
    ParamSpec(
        "MPC_LAND_SPEED", 0.7, lo=0.3, hi=3.0, doc="landing descent rate below MPC_LAND_ALT1, m/s"
    ),
    ParamSpec(
        "MPC_LAND_ALT1",
        10.0,
        lo=0.0,
        hi=100.0,
        doc="below this height a landing slows to MPC_LAND_SPEED, m",
    ),
    ParamSpec(
        "MPC_XY_TRAJ_P",
        0.5,
        lo=0.1,
        hi=1.0,
        doc="share of the horizontal acceleration a turn through a mission waypoint uses "
        "sideways (its corner speed)",
    ),
    ParamSpec(
        "NAV_ACC_RAD",
        2.0,
        lo=0.05,
        hi=200.0,
        doc="waypoint acceptance radius when the item gives none, m",
    ),
    ParamSpec(
        "COM_DISARM_LAND", 2.0, lo=-1.0, hi=20.0, doc="auto-disarm after landing, s (-1: never)"
    ),
    ParamSpec(
        "COM_DISARM_PRFLT",
        10.0,
        lo=-1.0,
        hi=60.0,
        doc="auto-disarm when armed but not taking off, s (-1: never)",
    ),
    ParamSpec(
        "COM_DL_LOSS_T",
        10.0,
        lo=5.0,
        hi=300.0,
        doc="no GCS heartbeat for this long (WALL seconds: a GCS beats in wall time) is a "
        "data-link loss",
    ),
    ParamSpec(
        "NAV_DLL_ACT",
        0,
        is_int=True,
        lo=0,
        hi=3,
        doc="on data-link loss: 0 nothing, 1 hold, 2 RTL, 3 land",
    ),
    ParamSpec(
        "COM_LOW_BAT_ACT",
        0,
        is_int=True,
        lo=0,
        hi=3,
        doc="0 warn, 1 RTL at critical, 2 land at emergency, 3 both",
    ),
    ParamSpec("BAT_LOW_THR", 0.15, lo=0.0, hi=0.5, doc="low battery state of charge"),
    ParamSpec(
        "BAT_CRIT_THR",
        0.07,
        lo=0.0,
        hi=0.5,
        doc="critical battery state of charge (arming refused below)",
    ),
    ParamSpec("BAT_EMERGEN_THR", 0.05, lo=0.0, hi=0.5, doc="emergency battery state of charge"),
    ParamSpec(
        "GF_ACTION",
        1,
        is_int=True,
        lo=0,
        hi=5,
        doc="geofence breach: 0 none, 1 warn, 2 hold, 3 RTL, 5 land",
    ),
    ParamSpec(
        "CAL_GYRO0_ID",
        1310988,
        is_int=True,
        doc="calibrated sensor id (MAVSDK's health check reads it)",
    ),
    ParamSpec("CAL_ACC0_ID", 1310988, is_int=True, doc="calibrated sensor id"),
    ParamSpec("CAL_MAG0_ID", 197388, is_int=True, doc="calibrated sensor id"),
    ParamSpec("SYS_HITL", 0, is_int=True, lo=0, hi=2, doc="hardware in the loop (always 0 here)"),
    ParamSpec(
        "MAV_SYS_ID",
        1,
        is_int=True,
        lo=1,
        hi=250,
        doc="this vehicle's MAVLink system id (read-only here)",
    ),
) + SIM_PARAMS

READ_ONLY = frozenset({"MAV_SYS_ID"})


class ParamStore:
    """Typed values in the table's order; ``on_set`` hooks react to writes.

    ``encoding``: ``"bytewise"`` (PX4's integers) or ``"cast"`` (ArduPilot's). ``errors``: a
    write or read the store cannot take is answered with PARAM_ERROR (this simulator's PX4; MAVSDK
    4 understands it), or with nothing at all (ArduPilot)."""

    def __init__(
        self,
        specs: tuple[ParamSpec, ...] = PX4_PARAMS,
        overrides: dict[str, float] | None = None,
        encoding: str = "bytewise",
        errors: bool = True,
    ) -> None:
        if encoding not in ("bytewise", "cast"):
            raise ValidationError(f"unknown parameter encoding {encoding!r}", "encoding")
        self.bytewise = encoding == "bytewise"
        self.errors = errors
        self._specs = {s.name: s for s in specs}
        self._order = [s.name for s in specs]
        self._values: dict[str, float] = {s.name: s.default for s in specs}
        self._hooks: dict[str, list[Callable[[str, float], None]]] = {}
        for name, value in (overrides or {}).items():
            self.set(name, value, force=True)

    def __contains__(self, name: str) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._order)

    def names(self) -> Iterator[str]:
        return iter(self._order)

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def index(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def get(self, name: str) -> float:
        return self._values[name]

    def on_set(self, name: str, hook: Callable[[str, float], None]) -> None:
        self._hooks.setdefault(name, []).append(hook)

    def set(self, name: str, value: float, force: bool = False) -> float:
        """Validate and store; returns the stored value. Raises ValidationError naming the
        parameter."""
        spec = self._specs.get(name)
        if spec is None:
            raise ValidationError(f"no such parameter {name!r}", name)
        if name in READ_ONLY and not force:
            raise ValidationError(f"{name} is read-only", name)
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValidationError(f"{name} must be a finite number, got {value!r}", name)
        if not spec.checked:  # ArduPilot stores what it is sent, cast to the parameter's type
            value = int(min(max(value, spec.lo), spec.hi)) if spec.is_int else float(value)
        elif spec.is_int:
            if float(value) != int(value):
                raise ValidationError(f"{name} is an integer parameter, got {value!r}", name)
            value = int(value)
        else:
            value = float(value)
        if spec.checked and not spec.lo <= value <= spec.hi:
            raise ValidationError(f"{name} must be in [{spec.lo}, {spec.hi}], got {value!r}", name)
        self._values[name] = value
        for hook in self._hooks.get(name, ()):
            hook(name, value)
        return value

    # --- wire ---------------------------------------------------------------
    def wire_value(self, name: str) -> tuple[float, int]:
        """(param_value, param_type) as PARAM_VALUE carries them."""
        spec = self._specs[name]
        v = self._values[name]
        return (int_to_wire(int(v)) if spec.is_int and self.bytewise else float(v)), spec.mav_type

    @staticmethod
    def from_wire(value: float, mav_type: int) -> float:
        """PARAM_SET's (param_value, param_type) -> the number meant."""
        if mav_type == MAV_PARAM_TYPE_INT32:
            return wire_to_int(value)
        if mav_type in (
            1,
            2,
            3,
            4,
            5,
        ):  # u8/i8/u16/i16/u32 bytewise: the low bytes hold the integer
            raw = struct.unpack("<I", struct.pack("<f", value))[0]
            width = {1: 8, 2: 8, 3: 16, 4: 16, 5: 32}[mav_type]
            raw &= (1 << width) - 1
            if mav_type in (2, 4) and raw >= 1 << (width - 1):
                raw -= 1 << width
            return raw
        return value
