"""One multirotor: a view of one row of a :class:`FleetModel`.

A MAVLink vehicle drives a ``Multirotor``; the offline mode steps a whole ``FleetModel``. Both run
the same step function, so they fly the same physics.
"""

from __future__ import annotations

import numpy as np

from couav.energy.model.battery import BatteryView
from couav.energy.model.fleet import FleetModel
from couav.energy.model.vehicle import VehicleType
from couav.errors import CouavError


class Multirotor:
    """True state of one vehicle (ENU m from home) and its position controller."""

    def __init__(
        self,
        vehicle_type: VehicleType | str,
        payload_kg: float = 0.0,
        position=(0.0, 0.0, 0.0),
        air_density: float = 1.225,
        soc: float = 1.0,
        armed: bool = True,
    ) -> None:
        self._init_view(
            FleetModel([vehicle_type], payload_kg, position, air_density, soc, armed), 0, owner=True
        )

    @classmethod
    def view(cls, fleet: FleetModel, index: int) -> Multirotor:
        """Vehicle ``index`` of a shared fleet; ``fleet.step`` advances it (its own ``step``
        refuses)."""
        m = cls.__new__(cls)
        m._init_view(fleet, index, owner=False)
        return m

    def _init_view(self, fleet: FleetModel, i: int, owner: bool) -> None:
        self.fleet, self.index, self._owner = fleet, i, owner
        self.vehicle_type = fleet.types[i]
        self.battery = BatteryView(fleet, i)

    # --- commands --------------------------------------------------------------
    def goto(
        self,
        target_enu,
        speed_h: float | None = None,
        speed_up: float | None = None,
        speed_down: float | None = None,
        velocity=None,
        braked: bool | None = None,
    ) -> None:
        self.fleet.goto(self.index, target_enu, speed_h, speed_up, speed_down, velocity, braked)

    def hold(self) -> None:
        self.fleet.hold(self.index)

    def land(self, speed: float | None = None) -> None:
        self.fleet.land(self.index, speed)

    def set_payload(self, payload_kg: float) -> None:
        p = self.fleet.payload_kg.copy()
        p[self.index] = payload_kg
        self.fleet.set_mass(p)

    @property
    def armed(self) -> bool:
        return bool(self.fleet.armed[self.index])

    @armed.setter
    def armed(self, value: bool) -> None:
        """Motors on or off; switching on resets the controller to rest where the vehicle believes
        it is."""
        i = self.index
        if value and not self.fleet.armed[i]:
            self.fleet.target[i] = self.fleet.position[i] + self.fleet.estimate_error[i]
            self.fleet.v_ref[i] = self.fleet.a_ref[i] = self.fleet.vel_int[i] = 0.0
        self.fleet.armed[i] = bool(value)

    def step(self, dt: float, wind_enu=None) -> None:
        if not self._owner:
            raise CouavError("this Multirotor is a view of a shared FleetModel: step the fleet")
        self.fleet.step(dt, wind_enu)

    # --- state (copies, so a caller cannot change the model by accident) -------
    @property
    def time_s(self) -> float:
        return self.fleet.time_s

    @property
    def position(self) -> np.ndarray:
        return self.fleet.position[self.index].copy()

    @property
    def estimate(self) -> np.ndarray:
        """Where the vehicle believes it is (true position + the fleet's ``estimate_error``): what
        it flies."""
        return self.fleet.position[self.index] + self.fleet.estimate_error[self.index]

    @property
    def velocity(self) -> np.ndarray:
        return self.fleet.velocity[self.index].copy()

    @property
    def acceleration(self) -> np.ndarray:
        return self.fleet.acceleration[self.index].copy()

    @property
    def target(self) -> np.ndarray:
        return self.fleet.target[self.index].copy()

    @property
    def speed_h(self) -> float:
        return float(self.fleet.speed_h[self.index])

    @property
    def on_ground(self) -> bool:
        return bool(self.fleet.on_ground[self.index])

    @property
    def power_w(self) -> float:
        return float(self.fleet.power_w[self.index])

    @property
    def airspeed(self) -> float:
        v = self.fleet.velocity[self.index] - self.fleet.wind[self.index]
        return float(np.linalg.norm(v))

    @property
    def wind(self) -> np.ndarray:
        return self.fleet.wind[self.index].copy()

    @property
    def attitude(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) rad; yaw from north clockwise (MAVLink's convention), pitch nose
        up."""
        r, p, y = self.fleet.attitude()[self.index]
        return float(r), float(p), float(y)

    @property
    def mass_kg(self) -> float:
        return float(self.fleet.mass[self.index])

    def arrived(self, tol: float | None = None) -> bool:
        """At the target by its estimate (within ``tol`` m, default the acceptance radius) and
        nearly stopped."""
        nav = self.vehicle_type.nav
        tol = nav.acceptance_radius_m if tol is None else tol
        i = self.index
        d = np.linalg.norm(self.fleet.target[i] - self.estimate)
        if self.fleet.target[i][2] < 0:  # landing target: arrived on the ground
            return self.on_ground
        return bool(d <= tol and np.linalg.norm(self.fleet.velocity[i]) <= nav.arrive_speed_mps)


__all__ = ["Multirotor"]
