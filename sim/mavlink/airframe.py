"""What the autopilot needs from the simulated body it flies.

The world (``sim.world``) owns the physics, the wind and the sensors; the autopilot
only sets targets and reads state through this interface, so it flies the same way
whatever model is underneath.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from couav.energy.model import VehicleType


@dataclass(frozen=True)
class GpsFix:
    """A measured position in the local ENU frame, as the GPS reports it."""

    position: np.ndarray  # ENU m: the estimate the autopilot reports and flies (GPS bias included)
    velocity: np.ndarray  # ENU m/s
    ok: bool  # 3D fix
    satellites: int = 12
    eph_m: float = 0.8
    epv_m: float = 1.2
    raw: np.ndarray | None = (
        None  # the last raw GPS fix, ENU m (GPS_RAW_INT); None: same as position
    )


class Airframe(Protocol):
    """One simulated vehicle body. Units SI, positions local ENU metres."""

    vehicle_type: VehicleType  # its limits and controller: how the autopilot plans its corners

    @property
    def position(self) -> np.ndarray: ...  # true
    @property
    def velocity(self) -> np.ndarray: ...  # true, over ground
    @property
    def on_ground(self) -> bool: ...
    @property
    def attitude(
        self,
    ) -> tuple[float, float, float]: ...  # roll, pitch, yaw (rad; yaw from north, clockwise)
    @property
    def soc(self) -> float: ...
    @property
    def voltage(self) -> float: ...
    @property
    def current(self) -> float: ...
    @property
    def power_w(self) -> float: ...
    @property
    def wind(self) -> np.ndarray: ...  # true wind at the vehicle, ENU m/s (toward)
    @property
    def cells(self) -> int: ...
    @property
    def capacity_mah(self) -> float: ...
    @property
    def mass_kg(self) -> float: ...

    def gps(self) -> GpsFix: ...
    def set_soc(self, soc: float) -> None: ...
    def set_drain_factor(self, factor: float) -> None: ...
    def set_gps_failed(self, failed: bool) -> None: ...
    def goto(
        self,
        target: Sequence[float],
        speed_h: float | None = None,
        speed_up: float | None = None,
        speed_down: float | None = None,
        velocity: Sequence[float] | None = None,  # the target moves so (a trajectory), ENU m/s
        braked: bool | None = None,  # True: braked toward it as toward a corner (corner.py)
    ) -> None: ...
    def hold(self) -> None: ...
    def land(
        self, speed: float | None = None
    ) -> None: ...  # descend in place until the ground stops it
    def param_defaults(self) -> dict[str, float]: ...  # PX4 parameters describing this vehicle type
    def step(self, dt: float, armed: bool) -> None: ...
