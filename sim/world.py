"""A simulated UAV: couav's flight model flown in a world with wind, a GPS and a navigation
estimate.

``SimulatedUAV`` is what a MAVLink vehicle wraps: ``step(dt)`` advances the true state (wind ->
model -> mission sequencer -> GPS -> estimate). Like a real autopilot, the vehicle flies its
*estimate* (``estimated_position``: true position + the GPS's slow bias + smoothed noise, baro
height): the estimate converges on a target and the true position is off by the estimate's error.
The true, the estimated and the raw GPS position are all exposed, and a flight-record row of the
measured (GPS) or true state can be taken at any time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from couav.energy.model import (
    Multirotor,
    NavEvent,
    Navigator,
    VehicleType,
    WaypointMission,
    load_vehicle_type,
)
from couav.energy.model.fly import PHASE_NAMES
from couav.geo import GeoPoint, LocalFrame
from couav.records import Battery, RecordMeta
from sim.sensors import EstimateSpec, Gps, GpsSpec, NavEstimator
from sim.wind import WindField, WindSpec

DEFAULT_HOME = GeoPoint(
    31.887, 118.814, 10.0
)  # the field logs' site, Southeast University, Nanjing


@dataclass
class UAVConfig:
    """Everything that makes one simulated UAV: type, load, world, seed."""

    uav_id: str = "1"
    vehicle: str | VehicleType = "quad-3s"
    payload_kg: float = 0.0
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)  # start, ENU m from home
    home: GeoPoint = DEFAULT_HOME
    air_density: float = 1.225
    soc: float = 1.0
    wind: WindSpec = field(default_factory=WindSpec)
    gps: GpsSpec = field(default_factory=GpsSpec)
    estimate: EstimateSpec = field(default_factory=EstimateSpec)
    seed: int = 0
    overrides: dict = field(
        default_factory=dict
    )  # dotted vehicle-type fields, e.g. {"mass_kg": 1.6}


class SimulatedUAV:
    """One vehicle of the world. All positions ENU metres from ``config.home``."""

    def __init__(self, config: UAVConfig | None = None, **kw) -> None:
        self.config = config = config or UAVConfig(**kw)
        vt = load_vehicle_type(config.vehicle)
        if config.overrides:
            vt = vt.with_overrides(config.overrides)
        self.vehicle_type = vt
        self.model = Multirotor(
            vt, config.payload_kg, config.position, config.air_density, config.soc, armed=False
        )
        self.navigator = Navigator(self.model)
        seeds = np.random.SeedSequence(config.seed).spawn(3)  # spawn(2) had the same first two
        self.wind = WindField(config.wind, 1, seeds[0])
        self.gps = Gps(config.gps, 1, seeds[1])
        self.estimator = NavEstimator(config.estimate, 1, seeds[2])
        self.gps_failed = (
            False  # a lost GPS (fault injection): the estimate holds its horizontal error
        )
        self.frame = LocalFrame(config.home)
        self.home_enu = np.array(config.position, float)
        self.time_s = 0.0
        self._sense()

    # --- world ----------------------------------------------------------------
    def step(self, dt: float) -> list[NavEvent]:
        """Advance the world by ``dt`` s; returns the mission events of this step."""
        w = self.wind.step(dt)
        self.model.step(dt, w[0])
        events = self.navigator.step(dt)
        self.time_s = self.model.time_s
        self._sense()
        return events

    def _sense(self) -> None:
        """GPS fix when due; the estimate takes it and the controller flies the new estimate from
        the next step."""
        f = self.model.fleet
        due = self.gps.update(self.time_s, f.position, f.velocity)
        if due.any():
            self.estimator.update(self.time_s, due, self.gps.error, not self.gps_failed)
            f.estimate_error[self.model.index] = self.estimator.error[0]

    def start_mission(self, mission: WaypointMission, item: int = 0) -> None:
        self.navigator.start(mission, item)

    # --- state -----------------------------------------------------------------
    @property
    def true_position(self) -> np.ndarray:
        return self.model.position

    @property
    def true_velocity(self) -> np.ndarray:
        return self.model.velocity

    @property
    def estimated_position(self) -> np.ndarray:
        """Where the vehicle believes it is, ENU m: what it flies and reports
        (GLOBAL_POSITION_INT)."""
        return self.model.estimate

    @property
    def estimate_error(self) -> np.ndarray:
        """Estimate minus true position, ENU m (held between GPS fixes)."""
        return self.estimator.error[0].copy()

    @property
    def measured_position(self) -> np.ndarray:
        """The last raw GPS fix, ENU m (GPS_RAW_INT; the measured flight record)."""
        return self.gps.position[0].copy()

    @property
    def measured_velocity(self) -> np.ndarray:
        return self.gps.velocity[0].copy()

    def measured_geodetic(self) -> GeoPoint:
        e, n, u = self.gps.position[0]
        return self.frame.point(float(e), float(n), float(u))

    def true_geodetic(self) -> GeoPoint:
        e, n, u = self.model.fleet.position[0]
        return self.frame.point(float(e), float(n), float(u))

    @property
    def true_wind(self) -> np.ndarray:
        return self.model.wind

    def record_meta(self, source_notes: str = "") -> RecordMeta:
        vt = self.vehicle_type
        return RecordMeta(
            uav_id=self.config.uav_id,
            uav_type=vt.name,
            source="sim",
            mass_kg=vt.mass_kg,
            payload_kg=float(self.model.fleet.payload_kg[0]),
            battery=Battery(vt.battery.cells, vt.battery.capacity_mah),
            origin=self.config.home.as_dict(),
            notes=source_notes,
            extra={"seed": self.config.seed},
        )

    def record_row(self, truth: bool = False) -> dict:
        """One flight-record row (``couav.records`` columns): measured position by default, true
        with ``truth``."""
        f = self.model.fleet
        pos = f.position[0] if truth else self.gps.position[0]
        vel = f.velocity[0] if truth else self.gps.velocity[0]
        row = {
            "t": self.time_s,
            "x": pos[0],
            "y": pos[1],
            "z": pos[2],
            "vx": vel[0],
            "vy": vel[1],
            "vz": vel[2],
            "voltage": f.voltage[0],
            "current": f.current[0],
            "power": f.power_w[0],
            "payload_kg": f.payload_kg[0],
            "mode": PHASE_NAMES[int(self.navigator.phase)],
            "armed": bool(f.armed[0]),
            "tx": f.target[0, 0],
            "ty": f.target[0, 1],
            "tz": max(f.target[0, 2], 0.0),
            "cmd_speed": f.speed_h[0],
        }
        if truth:
            row.update(airspeed=self.model.airspeed, wind_x=f.wind[0, 0], wind_y=f.wind[0, 1])
        return row


__all__ = ["UAVConfig", "SimulatedUAV", "DEFAULT_HOME"]
