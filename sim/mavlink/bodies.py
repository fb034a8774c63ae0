"""The body a MAVLink vehicle flies: ``sim.world.SimulatedUAV`` seen through :class:`Airframe`.

PX4 reports and flies its EKF estimate, not raw GPS; the world models that estimate
(``sim.sensors.NavEstimator``: the GPS's slow bias kept, its white noise smoothed, baro height) and
its flight model flies it, so a go-to target is an estimated position: the reported position
converges on the target and the true track carries the estimate's error, as with a real vehicle.
GPS_RAW_INT carries the raw fix (``GpsFix.raw``). The offline mode flies the same estimate.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as C

from couav.energy.model import hover_power_w
from sim.mavlink.airframe import GpsFix
from sim.wind import WindSpec
from sim.world import SimulatedUAV, UAVConfig

_MAV_TYPES = {
    3: C.MAV_TYPE_TRICOPTER,
    4: C.MAV_TYPE_QUADROTOR,
    6: C.MAV_TYPE_HEXAROTOR,
    8: C.MAV_TYPE_OCTOROTOR,
}


def wind_spec(wind_enu, gust_std_mps: float = 0.0) -> WindSpec:
    """An ENU wind vector (toward) as the world's spec (speed, where it blows from)."""
    e, n = float(wind_enu[0]), float(wind_enu[1])
    speed = math.hypot(e, n)
    from_deg = math.degrees(math.atan2(-e, -n)) % 360.0 if speed > 0 else 0.0
    return WindSpec(speed_mps=speed, from_deg=from_deg, gust_std_mps=gust_std_mps)


class WorldAirframe:
    """A :class:`SimulatedUAV` as the autopilot's :class:`~sim.mavlink.airframe.Airframe`."""

    def __init__(self, uav: SimulatedUAV, seed: int = 0) -> None:
        self.uav = uav
        self._fix: GpsFix | None = None  # per-step caches: many messages read the same state
        self._attitude: tuple[float, float, float] | None = None
        self.model = uav.model
        vt = uav.vehicle_type
        self.vehicle_type = vt
        self.mav_type = _MAV_TYPES.get(vt.rotor.rotors, C.MAV_TYPE_GENERIC)
        self.payload_kg = float(uav.config.payload_kg)
        self.hover_power_w = float(
            np.asarray(
                hover_power_w(vt.rotor, vt.mass_kg + self.payload_kg, uav.config.air_density)
            )
        )
        self._gps_failed = False
        self._drain = 1.0
        self._pending = None  # a command given while disarmed

    # --- what the autopilot reads ----------------------------------------------------
    position = property(lambda s: s.model.position)
    velocity = property(lambda s: s.model.velocity)
    on_ground = property(lambda s: s.model.on_ground)

    @property
    def attitude(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw (rad; yaw from north clockwise, as MAVLink)."""
        if self._attitude is None:
            self._attitude = self.model.attitude
        return self._attitude

    soc = property(lambda s: s.model.battery.soc)
    voltage = property(lambda s: s.model.battery.voltage)
    current = property(lambda s: s.model.battery.current)
    power_w = property(lambda s: s.model.power_w)
    wind = property(lambda s: s.model.wind)
    cells = property(lambda s: s.model.battery.cells)
    capacity_mah = property(lambda s: s.model.battery.capacity_mah)
    mass_kg = property(lambda s: float(s.vehicle_type.mass_kg))

    @property
    def estimate(self) -> np.ndarray:
        return self.uav.estimated_position

    def gps(self) -> GpsFix:
        if self._fix is None:
            spec = self.uav.gps.specs[0]
            raw = self.uav.measured_position
            ok = not self._gps_failed and bool(np.isfinite(raw).all())
            v = self.model.velocity
            self._fix = GpsFix(
                self.estimate,
                v + (self.uav.measured_velocity - v) * 0.3,
                ok,
                spec.satellites if ok else 0,
                spec.eph_m,
                spec.epv_m,
                raw=raw,
            )
        return self._fix

    def param_defaults(self) -> dict[str, float]:
        """PX4 parameters that describe this vehicle type, so MAVLink flies it like the offline
        model."""
        lim, nav, motion = self.vehicle_type.limits, self.vehicle_type.nav, self.vehicle_type.motion
        return {
            "MPC_XY_CRUISE": lim.speed_h_mps,
            "MPC_XY_VEL_MAX": lim.max_speed_h_mps,
            "MPC_Z_VEL_MAX_UP": lim.speed_up_mps,
            "MPC_TKO_SPEED": lim.speed_up_mps,
            "MPC_Z_VEL_MAX_DN": lim.speed_down_mps,
            "MPC_LAND_SPEED": lim.land_speed_mps,
            "NAV_ACC_RAD": nav.acceptance_radius_m,
            "MPC_XY_TRAJ_P": self.vehicle_type.motion.corner_accel_factor,
            # PX4 lands fast (MPC_Z_VEL_MAX_DN) above MPC_LAND_ALT1: the type's two-stage landing,
            # or none (0) when its whole descent is at the landing speed
            "MPC_LAND_ALT1": motion.land_alt_low_m
            if motion.land_speed_high_mps is not None
            else 0.0,
        }

    # --- faults ------------------------------------------------------------------------
    def set_soc(self, soc: float) -> None:
        # The model's battery view is read-only; its state array is the one place soc lives.
        self.model.fleet.soc[self.model.index] = float(soc)

    def set_drain_factor(self, factor: float) -> None:
        self._drain = float(factor)

    def set_gps_failed(self, failed: bool) -> None:
        self._gps_failed = bool(failed)
        self.uav.gps_failed = self._gps_failed  # the estimate holds its horizontal error meanwhile
        self._fix = None

    # --- commands (targets are estimated positions: the flight model flies the estimate) -----
    def _command(self, fn, *args) -> None:
        fn(*args)
        # Given before the motors are on (takeoff right after arm): applied again once armed, since
        # arming restarts the model at rest.
        self._pending = None if self.model.armed else (fn, args)

    def goto(
        self, target, speed_h=None, speed_up=None, speed_down=None, velocity=None, braked=None
    ) -> None:
        self._command(
            self.model.goto,
            np.asarray(target, float),
            speed_h,
            speed_up,
            speed_down,
            velocity,
            braked,
        )

    def hold(self) -> None:
        """Brake and hold where braking ends."""
        self._command(self.model.hold)

    def land(self, speed: float | None = None) -> None:
        """Descend where braking ends until the ground stops the body."""
        self._command(
            self.model.land,
            float(self.vehicle_type.limits.land_speed_mps) if speed is None else speed,
        )

    def step(self, dt: float, armed: bool) -> None:
        m = self.model
        if m.armed != armed:
            m.armed = (
                armed  # arming restarts at rest where the estimate is; disarming forgets the target
            )
            if armed and self._pending is not None:
                fn, args = self._pending
                fn(*args)
            self._pending = None
        soc0 = m.battery.soc
        self.uav.step(dt)
        self._fix = self._attitude = None
        if self._drain != 1.0:
            used = soc0 - m.battery.soc
            self.set_soc(max(0.0, m.battery.soc - (self._drain - 1.0) * used))


def make_body(
    config, system_id: int, position: np.ndarray, overrides: dict | None = None
) -> WorldAirframe:
    """The world body of vehicle ``system_id`` of a :class:`sim.fleet.FleetConfig`;
    ``overrides``: vehicle-type fields a parameter file tunes."""
    uav = SimulatedUAV(
        UAVConfig(
            uav_id=f"uav{system_id}",
            vehicle=config.vehicle_type,
            position=tuple(float(c) for c in position),
            home=config.home,
            wind=wind_spec(config.wind_enu, getattr(config, "gust_std_mps", 0.0)),
            seed=config.seed * 1000 + system_id,
            overrides=dict(overrides or {}),
        )
    )
    return WorldAirframe(uav, seed=config.seed * 1000 + system_id)
