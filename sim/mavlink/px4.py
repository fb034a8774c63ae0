"""The PX4 personality: the PX4 flight logic of ``autopilot.py`` behind the personality contract.

What PX4 does with each command, how it encodes its modes in the heartbeat (``px4_modes.py``),
its parameter table (``params.py``) with PX4's bytewise integers. The flight logic itself
(behaviours, missions, failsafes) is :class:`sim.mavlink.autopilot.Px4FlightLogic`.
"""

from __future__ import annotations

import math
from pathlib import Path

from pymavlink.dialects.v20 import common as C

from couav.errors import ValidationError
from sim.mavlink.ardupilot.params import read_param_file
from sim.mavlink.autopilot import DENIED, UNSUPPORTED, Px4FlightLogic
from sim.mavlink.command import MavCommand, global_target
from sim.mavlink.params import PX4_PARAMS, ParamStore
from sim.mavlink.personality import Personality, Result
from sim.mavlink.px4_modes import FlightMode, from_main_sub

VERSION = (1, 15, 0)

CAPABILITIES = (
    C.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | C.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | C.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | C.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | C.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | C.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | C.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | C.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)


class Px4Logic(Px4FlightLogic):
    """PX4's :class:`Px4FlightLogic` with the faces the MAVLink vehicle asks of a flight logic."""

    def __init__(self, body, frame, params, events=None, gcs_silence=None) -> None:
        super().__init__(body, frame, params, events, gcs_silence)
        params.on_set("MPC_XY_CRUISE", lambda n, v: setattr(self, "cruise_speed", v))

    @property
    def mode_label(self) -> str:
        return self.mode.label

    @property
    def state_key(self) -> tuple:
        return (self.mode, self.armed, self.landed_state)

    @property
    def battery_remaining_pct(self) -> int:
        return int(round(self.body.soc * 100))

    @property
    def armable(self) -> bool:
        return self.body.gps().ok and self.body.soc > self.p("BAT_CRIT_THR")

    def heartbeat(self) -> tuple[int, int, int]:
        base = (
            C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | C.MAV_MODE_FLAG_STABILIZE_ENABLED
            | C.MAV_MODE_FLAG_GUIDED_ENABLED
            | C.MAV_MODE_FLAG_AUTO_ENABLED
        )
        if self.armed:
            base |= C.MAV_MODE_FLAG_SAFETY_ARMED
        status = C.MAV_STATE_ACTIVE if self.armed else C.MAV_STATE_STANDBY
        if self.battery_level >= 2 and self.armed:
            status = C.MAV_STATE_CRITICAL
        return base, self.mode.custom_mode, status

    def command(self, cmd: MavCommand) -> Result | None:
        p, c = cmd.params, cmd.command
        if c == C.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - 21196.0) < 0.5
            return self.arm(force) if p[0] >= 0.5 else self.disarm(force)
        if c == C.MAV_CMD_NAV_TAKEOFF:
            return self.takeoff(p[6] if math.isfinite(p[6]) else None)
        if c == C.MAV_CMD_NAV_LAND:
            return self.land()
        if c == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.start_rtl()
        if c == C.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return DENIED, "only PX4 custom modes are supported"
            mode = from_main_sub(int(p[1]), int(p[2]))
            if mode is None:
                return UNSUPPORTED, f"mode {int(p[1])}/{int(p[2])} is not simulated"
            return self.set_mode(mode)
        if c == C.MAV_CMD_DO_REPOSITION:
            target = global_target(cmd, self.frame, self.home_geo, self.pos)
            return self.reposition(target, p[0] if p[0] > 0 else None)
        if c == C.MAV_CMD_DO_CHANGE_SPEED:
            return self.change_speed(int(p[0]), p[1])
        if c == C.MAV_CMD_MISSION_START:
            first = int(p[0]) if math.isfinite(p[0]) and p[0] > 0 else None
            return self.start_mission(first)
        if c == C.MAV_CMD_DO_SET_MISSION_CURRENT:
            return self.set_mission_current(int(p[0]))
        return None

    def set_mode_message(self, base_mode: int, custom_mode: int) -> None:
        mode = from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
        if base_mode & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and mode is not None:
            self.set_mode(mode)

    def position_target(self, kind: str, vec, velocity=None) -> None:
        self.set_offboard_setpoint(kind, vec, velocity)

    def mission_status(self, periodic: bool) -> tuple[int, int, int, int]:
        n = len(self.mission_items)
        if n == 0:
            state = C.MISSION_STATE_NO_MISSION
        elif self.mission_finished:
            state = C.MISSION_STATE_COMPLETE
        elif self.mode == FlightMode.MISSION and self.armed:
            state = C.MISSION_STATE_ACTIVE
        elif self.mission_current > 0 and not periodic:
            state = C.MISSION_STATE_PAUSED
        else:
            state = C.MISSION_STATE_NOT_STARTED
        return self.mission_current, n, state, 1 if self.mode == FlightMode.MISSION else 2


def make_params(body, overrides: dict[str, float] | None = None) -> ParamStore:
    defaults = body.param_defaults() if hasattr(body, "param_defaults") else {}
    return ParamStore(PX4_PARAMS, overrides={**defaults, **(overrides or {})})


def load_params(path: str | Path) -> tuple[dict[str, float], dict[str, str]]:
    """A parameter file (ArduPilot's NAME VALUE format) of PX4 parameters this simulator has."""
    values = read_param_file(path)
    known = {s.name for s in PX4_PARAMS}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValidationError(
            f"{Path(path).name}: not PX4 parameters of this simulator: {', '.join(unknown[:8])}"
            + (f" (and {len(unknown) - 8} more)" if len(unknown) > 8 else ""),
            "params",
        )
    return values, {}


PX4 = Personality(
    name="px4",
    autopilot=C.MAV_AUTOPILOT_PX4,
    version=VERSION,
    capabilities=CAPABILITIES,
    home_item=False,
    make_params=make_params,
    make_logic=Px4Logic,
    load_params=load_params,
    body_overrides=lambda values: {},
    system_id_param="MAV_SYS_ID",
)

__all__ = ["PX4", "Px4Logic"]
