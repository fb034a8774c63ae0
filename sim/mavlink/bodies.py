"""The body a MAVLink vehicle flies: ``sim.world.SimulatedUAV`` seen through :class:`Airframe`.

Two things a real PX4 has that the world does not, added here:

* an *estimate*: PX4 reports (and flies) its EKF estimate, not raw GPS. Here the estimate is
  the true position plus a low-passed GPS error (time constant ``EST_TAU_S``): the GPS's slow
  bias stays, its white noise is smoothed away, as an EKF fusing IMU and baro would.
* a barometer: PX4 takes altitude from the barometer, not GPS, so the estimate's vertical error
  is a slow Gauss-Markov drift (``BARO_STD_M``, ``BARO_TAU_S``, seeded), not the GPS's metres.
* flying the estimate: a go-to target is an estimated position, so the body is steered to
  ``target - estimate_error``. The reported position therefore converges on the target and the
  true track carries the GPS error, as with a real vehicle.
"""

from __future__ import annotations

import math
import random

import numpy as np
from pymavlink.dialects.v20 import common as C

from couav.energy.model import hover_power_w
from sim.mavlink.airframe import GpsFix
from sim.world import SimulatedUAV, UAVConfig
from sim.wind import WindSpec

EST_TAU_S = 1.0
BARO_STD_M = 0.3
BARO_TAU_S = 120.0
RETARGET_M = 0.2  # re-steer a go-to when the estimate error has moved this much

_MAV_TYPES = {3: C.MAV_TYPE_TRICOPTER, 4: C.MAV_TYPE_QUADROTOR, 6: C.MAV_TYPE_HEXAROTOR, 8: C.MAV_TYPE_OCTOROTOR}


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
        self._baro_rng = random.Random(seed * 7 + 0xBA20)
        self._baro = BARO_STD_M * self._baro_rng.gauss(0.0, 1.0)
        self._fix: GpsFix | None = None  # per-step caches: many messages read the same state
        self._attitude: tuple[float, float, float] | None = None
        self.model = uav.model
        vt = uav.vehicle_type
        self.vehicle_type = vt
        self.mav_type = _MAV_TYPES.get(vt.rotor.rotors, C.MAV_TYPE_GENERIC)
        self.payload_kg = float(uav.config.payload_kg)
        self.hover_power_w = float(np.asarray(hover_power_w(vt.rotor, vt.mass_kg + self.payload_kg, uav.config.air_density)))
        self._err = np.zeros(3)
        self._have_err = False
        self._goal: tuple[np.ndarray, float | None, float | None, float | None] | None = None
        self._goal_err = np.zeros(3)
        self._gps_failed = False
        self._drain = 1.0
        self._fix_t = -math.inf
        self._update_err(1.0)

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
        return self.model.position + self._err

    def gps(self) -> GpsFix:
        if self._fix is None:
            spec = self.uav.gps.specs[0]
            raw = self.uav.measured_position
            ok = not self._gps_failed and bool(np.isfinite(raw).all())
            v = self.model.velocity
            self._fix = GpsFix(self.estimate, v + (self.uav.measured_velocity - v) * 0.3, ok,
                               spec.satellites if ok else 0, spec.eph_m, spec.epv_m, raw=raw)
        return self._fix

    def param_defaults(self) -> dict[str, float]:
        """PX4 parameters that describe this vehicle type, so MAVLink flies it like the offline model."""
        lim, nav = self.vehicle_type.limits, self.vehicle_type.nav
        return {"MPC_XY_CRUISE": lim.speed_h_mps, "MPC_XY_VEL_MAX": lim.max_speed_h_mps,
                "MPC_Z_VEL_MAX_UP": lim.speed_up_mps, "MPC_TKO_SPEED": lim.speed_up_mps,
                "MPC_Z_VEL_MAX_DN": lim.speed_down_mps, "MPC_LAND_SPEED": lim.land_speed_mps,
                "NAV_ACC_RAD": nav.acceptance_radius_m}

    # --- faults ------------------------------------------------------------------------
    def set_soc(self, soc: float) -> None:
        # The model's battery view is read-only; its state array is the one place soc lives.
        self.model.fleet.soc[self.model.index] = float(soc)

    def set_drain_factor(self, factor: float) -> None:
        self._drain = float(factor)

    def set_gps_failed(self, failed: bool) -> None:
        self._gps_failed = bool(failed)
        self._fix = None

    # --- commands ----------------------------------------------------------------------
    def goto(self, target, speed_h=None, speed_up=None, speed_down=None) -> None:
        t = np.asarray(target, float)
        self._goal = (t, speed_h, speed_up, speed_down)
        self._goal_err = self._err.copy()
        self._steer()

    def _steer(self) -> None:
        t, h, up, down = self._goal
        aim = t - self._goal_err
        if t[2] > 0:
            aim[2] = max(aim[2], 0.0)
        self.model.goto(aim, h, up, down)

    def hold(self) -> None:
        """Brake and hold where braking ends, in the estimate's frame (as a go-to there)."""
        stop = self.model.fleet.stopping_point(self.model.index)
        self._goal = (stop + self._err, None, None, None)
        self._goal_err = self._err.copy()
        self._steer()

    def land(self, speed: float | None = None) -> None:
        """Descend where braking ends (estimate frame) until the ground stops the body."""
        stop = self.model.fleet.stopping_point(self.model.index) + self._err
        stop[2] = -1.0  # below the ground: keeps descending until it touches down
        down = float(self.vehicle_type.limits.land_speed_mps) if speed is None else speed
        self._goal = (stop, None, None, down)
        self._goal_err = self._err.copy()
        self._steer()

    def step(self, dt: float, armed: bool) -> None:
        m = self.model
        if not armed:
            self._goal = None  # motors off: no target (arming restarts at rest where it stands)
        if m.armed != armed:
            m.armed = armed
        soc0 = m.battery.soc
        self.uav.step(dt)
        self._fix = self._attitude = None
        if self._drain != 1.0:
            used = soc0 - m.battery.soc
            self.set_soc(max(0.0, m.battery.soc - (self._drain - 1.0) * used))
        self._update_err(dt)

    def _update_err(self, dt: float) -> None:
        """Baro drift every step; the horizontal error only when the GPS took a new fix (5 Hz)."""
        decay = math.exp(-dt / BARO_TAU_S)
        self._baro = self._baro * decay + BARO_STD_M * math.sqrt(1.0 - decay * decay) * self._baro_rng.gauss(0.0, 1.0)
        self._err[2] = self._baro
        fix_t = float(self.uav.gps.fix_time[0])
        if fix_t == self._fix_t or self._gps_failed:
            return
        since = fix_t - self._fix_t if math.isfinite(self._fix_t) else math.inf
        self._fix_t = fix_t
        meas = self.uav.gps.position[0]
        if not (math.isfinite(meas[0]) and math.isfinite(meas[1])):
            return
        true = self.model.fleet.position[self.model.index]
        ex, ey = meas[0] - true[0], meas[1] - true[1]
        k = 1.0 if not self._have_err else min(1.0, since / EST_TAU_S)
        self._have_err = True
        self._err[0] += (ex - self._err[0]) * k
        self._err[1] += (ey - self._err[1]) * k
        if self._goal is not None and math.hypot(*(self._err - self._goal_err)) > RETARGET_M:
            self._goal_err = self._err.copy()
            self._steer()


def make_body(config, system_id: int, position: np.ndarray) -> WorldAirframe:
    """The world body of vehicle ``system_id`` of a :class:`sim.fleet.FleetConfig`."""
    uav = SimulatedUAV(UAVConfig(uav_id=f"uav{system_id}", vehicle=config.vehicle_type,
                                 position=tuple(float(c) for c in position), home=config.home,
                                 wind=wind_spec(config.wind_enu, getattr(config, "gust_std_mps", 0.0)),
                                 seed=config.seed * 1000 + system_id))
    return WorldAirframe(uav, seed=config.seed * 1000 + system_id)
