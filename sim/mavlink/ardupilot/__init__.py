"""The ArduPilot personality: a simulated vehicle that MAVSDK (and any GCS) sees as ArduCopter.

``modes`` (its custom modes), ``params`` (its parameter table and file format), ``wpnav`` (its
leash navigation, on couav's flight model), ``auto`` (its missions), ``copter`` (modes, command
rules, failsafes). See docs/simulator-mavlink.md, "ArduPilot personality".
"""

from __future__ import annotations

from pathlib import Path

from pymavlink.dialects.v20 import common as C

from couav.energy.model.leash import wpnav_overrides
from sim.mavlink.ardupilot.copter import ArduCopter
from sim.mavlink.ardupilot.params import COPTER_PARAMS, modernise, read_param_file, type_defaults
from sim.mavlink.params import ParamSpec, ParamStore
from sim.mavlink.personality import Personality

VERSION = (4, 0, 7)  # the last ArduCopter that navigates with the leash (AC_WPNav before S-curves)

CAPABILITIES = (
    C.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | C.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | C.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | C.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | C.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | C.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | C.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
    | C.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | C.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | C.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | C.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
)


def load_params(path: str | Path) -> tuple[dict[str, float], dict[str, str]]:
    """A parameter file's values under 4.0's names, and the 3.x names it renamed."""
    return modernise(read_param_file(path))


def body_overrides(values: dict[str, float]) -> dict[str, float]:
    """The vehicle-type fields a parameter file tunes (WPNAV_ACCEL, position gains, ...): the
    body flies with the file's tuning, as the resimulation of its logs does."""
    return wpnav_overrides(values)


def make_params(body, overrides: dict[str, float] | None = None) -> ParamStore:
    """The table with the vehicle type's values, then ``overrides`` (a parameter file, the
    system id); names the table does not have are kept as plain REAL32 parameters, as a full
    parameter dump holds many the simulator does not model."""
    known = {s.name for s in COPTER_PARAMS}
    extra = tuple(
        ParamSpec(name, value, doc="kept from the parameter file; not simulated")
        for name, value in (overrides or {}).items()
        if name not in known
    )
    defaults = type_defaults(body.vehicle_type)
    given = {k: v for k, v in (overrides or {}).items() if k in known}
    return ParamStore(
        COPTER_PARAMS + extra, overrides={**defaults, **given}, encoding="cast", errors=False
    )


ARDUPILOT = Personality(
    name="ardupilot",
    autopilot=C.MAV_AUTOPILOT_ARDUPILOTMEGA,
    version=VERSION,
    capabilities=CAPABILITIES,
    home_item=True,
    make_params=make_params,
    make_logic=ArduCopter,
    load_params=load_params,
    body_overrides=body_overrides,
    system_id_param="SYSID_THISMAV",
)

__all__ = ["ARDUPILOT", "VERSION"]
