"""An autopilot personality: what makes a simulated vehicle PX4 or ArduPilot on MAVLink.

The MAVLink side (``vehicle.py``) is what both share: the streams, the parameter and mission
transfers, message requests and intervals, PING, TIMESYNC. A personality gives it the rest:

- who the vehicle says it is (HEARTBEAT.autopilot, AUTOPILOT_VERSION, capabilities);
- its parameters (names, types, defaults from the vehicle type, the wire encoding);
- its flight logic, a :class:`FlightLogic`: the modes and how MAVLink encodes them, which
  commands it takes in which state and how it refuses the others, how it navigates, its
  failsafes;
- its mission conventions (ArduPilot: item 0 is home).

``sim/mavlink/px4.py`` and ``sim/mavlink/ardupilot/`` are the two; :func:`personality` finds one
by name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from couav.errors import ValidationError
from sim.mavlink.command import MavCommand
from sim.mavlink.params import ParamStore

Result = tuple[int, str]


class FlightLogic(Protocol):
    """What the MAVLink vehicle needs from an autopilot's flight logic."""

    armed: bool
    landed_state: int  # MAV_LANDED_STATE_*
    mission_items: list
    mission_current: int
    mission_finished: bool
    cruise_speed: float  # m/s, the horizontal speed commanded now (records)

    @property
    def in_air(self) -> bool: ...
    @property
    def pos(self) -> np.ndarray: ...  # the estimate it flies, local ENU
    @property
    def home_local(self) -> np.ndarray: ...
    @property
    def home_geo(self): ...  # couav.geo.GeoPoint
    @property
    def battery_level(self) -> int: ...  # 0 ok, 1 low, 2 critical, 3 emergency
    @property
    def battery_remaining_pct(self) -> int: ...
    @property
    def target(self) -> np.ndarray | None: ...  # the controller's target (records' tx, ty, tz)
    @property
    def mode_label(self) -> str: ...  # the mode's name (records' mode column)
    @property
    def state_key(self) -> tuple: ...  # changes when a GCS should hear a heartbeat at once
    @property
    def armable(self) -> bool: ...  # SYS_STATUS pre-arm check bit

    def heartbeat(self) -> tuple[int, int, int]: ...  # base_mode, custom_mode, system_status
    def command(self, cmd: MavCommand) -> Result | None: ...  # None: not a flight command
    def set_mode_message(self, base_mode: int, custom_mode: int) -> None: ...  # legacy SET_MODE
    def position_target(self, kind: str, vec: np.ndarray, velocity=None) -> None: ...
    def mission_changed(self, mission_type: int, items: list) -> None: ...
    def set_mission_current(self, seq: int) -> Result: ...
    def mission_status(self, periodic: bool) -> tuple[int, int, int, int]: ...
    def gcs_heartbeat(self) -> None: ...
    def step(self, dt: float) -> None: ...


@dataclass(frozen=True)
class Personality:
    name: str  # as --autopilot takes it
    autopilot: int  # HEARTBEAT.autopilot (MAV_AUTOPILOT_*)
    version: tuple[int, int, int]
    capabilities: int  # AUTOPILOT_VERSION.capabilities
    home_item: bool  # mission item 0 is home: never flown, downloaded as the current home
    make_params: Callable[..., ParamStore]  # (body, overrides) -> the parameter table
    make_logic: Callable[..., FlightLogic]  # (body, frame, params, events, gcs_silence)
    load_params: Callable[..., tuple[dict[str, float], dict[str, str]]]  # a file -> values, renames
    body_overrides: Callable[[dict[str, float]], dict[str, float]]  # file values -> vehicle type
    system_id_param: str  # the parameter that holds the system id


NAMES = ("px4", "ardupilot")


def personality(name: str) -> Personality:
    """The personality called ``name`` (``px4`` or ``ardupilot``)."""
    if name == "px4":
        from sim.mavlink.px4 import PX4

        return PX4
    if name == "ardupilot":
        from sim.mavlink.ardupilot import ARDUPILOT

        return ARDUPILOT
    raise ValidationError(f"unknown autopilot {name!r} (known: {', '.join(NAMES)})", "autopilot")


__all__ = ["FlightLogic", "NAMES", "Personality", "Result", "personality"]
