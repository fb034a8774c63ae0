"""The flight model of n multirotors stepped together: dynamics, controller, power, battery.

One step function for every use: the offline mode steps a fleet of 20 at once, a MAVLink vehicle
is a :class:`~couav.energy.model.multirotor.Multirotor` view of a fleet of one (or of one row of a
shared fleet). So the physics of the two modes cannot drift apart.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Sequence

import numpy as np

from couav.energy.model.battery import current_for_power, ocv, ocv_table
from couav.energy.model.controller import SqrtLimits, shape_reference, tracking_accel, velocity_demand
from couav.energy.model.power import G, RotorParams, _norm, power_terms
from couav.energy.model.vehicle import VehicleType, load_vehicle_type
from couav.errors import ValidationError


def _stack(objs, cls):
    """One dataclass of per-vehicle arrays from n dataclasses of scalars."""
    return cls(**{f.name: np.array([getattr(o, f.name) for o in objs], dtype=float) for f in fields(cls)})


def _vec3(v, n: int, what: str) -> np.ndarray:
    a = np.array(v, dtype=float)
    if a.shape == (3,):
        a = np.tile(a, (n, 1))
    if a.shape != (n, 3) or not np.all(np.isfinite(a)):
        raise ValidationError(f"must be 3 finite numbers (east, north, up) per vehicle, got {v!r}", what)
    return a


def _per_vehicle(v, n: int, what: str, lo: float, hi: float, lo_open: bool = False) -> np.ndarray:
    a = np.array(v, dtype=float)
    a = np.full(n, float(a)) if a.ndim == 0 else a
    bad = ~np.isfinite(a) | ((a <= lo) if lo_open else (a < lo)) | (a > hi)
    if a.shape != (n,) or bad.any():
        raise ValidationError(f"must be a number in {'(' if lo_open else '['}{lo}, {hi}], got {v!r}", what)
    return a


class FleetModel:
    """True state of n vehicles (ENU m, m/s, m/s^2 from home) and their controllers' targets."""

    def __init__(self, types: Sequence[VehicleType | str], payload_kg=0.0, position=(0.0, 0.0, 0.0),
                 air_density=1.225, soc=1.0, armed=True) -> None:
        self.types = [load_vehicle_type(t) for t in types]
        n = self.n = len(self.types)
        if n == 0:
            raise ValidationError("a fleet model needs at least one vehicle", "types")
        self.payload_kg = _per_vehicle(payload_kg, n, "payload_kg", 0.0, 1000.0)
        self.air_density = _per_vehicle(air_density, n, "air_density", 0.3, 2.0)
        self.soc = _per_vehicle(soc, n, "soc", 0.0, 1.0)
        for i, t in enumerate(self.types):
            if self.payload_kg[i] > t.max_payload_kg:
                raise ValidationError(f"{self.payload_kg[i]} kg exceeds {t.name}'s max_payload_kg {t.max_payload_kg}",
                                      "payload_kg")
        self.rotor = _stack([t.rotor for t in self.types], RotorParams)
        self.mass0 = np.array([t.mass_kg for t in self.types])
        L = [t.limits for t in self.types]
        C = [t.controller for t in self.types]
        arr = lambda objs, name: np.array([getattr(o, name) for o in objs], dtype=float)  # noqa: E731
        self.default_speed_h = arr(L, "speed_h_mps")
        self.max_speed_h = arr(L, "max_speed_h_mps")
        self.default_speed_up = arr(L, "speed_up_mps")
        self.default_speed_down = arr(L, "speed_down_mps")
        self.accel_h = arr(L, "accel_h_mps2")
        self.accel_z = arr(L, "accel_z_mps2")
        self.jerk = arr(L, "jerk_mps3")
        self.tilt_max = np.radians(arr(L, "tilt_max_deg"))
        self.land_speed = arr(L, "land_speed_mps")
        self.pos_gain = arr(C, "pos_gain")
        self.vel_gain = arr(C, "vel_gain")
        self.vel_i_gain = arr(C, "vel_i_gain")
        self.vel_i_max = arr(C, "vel_i_max_mps2")
        self.shape_gain = arr(C, "vel_shape_gain")
        self.ocv_table = ocv_table([t.battery for t in self.types])
        self.r_int = np.array([t.battery.internal_resistance_ohm for t in self.types])
        self.capacity_c = np.array([t.battery.capacity_c for t in self.types])
        self.v_empty = np.array([t.battery.min_cell_v * t.battery.cells for t in self.types])
        self._pos_ctl = SqrtLimits(np.column_stack([self.pos_gain, self.pos_gain]),
                                   np.column_stack([self.accel_h, self.accel_z]))
        self._shape_ctl = SqrtLimits(np.column_stack([self.shape_gain, self.shape_gain]),
                                     np.column_stack([self.jerk, self.jerk]))
        self._accel_max = np.column_stack([self.accel_h, self.accel_z])
        self._int_max = self.vel_i_max / np.maximum(self.vel_i_gain, 1e-9)
        self._tilt_accel_max = G * np.tan(self.tilt_max)
        self.time_s = 0.0
        self.set_mass()
        # State.
        self.position = _vec3(position, n, "position")
        self.velocity = np.zeros((n, 3))
        self.acceleration = np.zeros((n, 3))
        self.accel_cmd = np.zeros((n, 3))
        self.v_ref = np.zeros((n, 3))
        self.a_ref = np.zeros((n, 3))
        self.vel_int = np.zeros((n, 3))
        self.wind = np.zeros((n, 3))
        self.target = self.position.copy()
        self.speed_h = self.default_speed_h.copy()
        self.speed_up = self.default_speed_up.copy()
        self.speed_down = self.default_speed_down.copy()
        self.armed = np.broadcast_to(np.asarray(armed, bool), (n,)).copy()
        self.on_ground = self.position[:, 2] <= 0.0
        self.position[:, 2] = np.maximum(self.position[:, 2], 0.0)
        self.yaw = np.zeros(n)
        self.power_w = np.zeros(n)
        self.voltage = ocv(self.ocv_table, self.soc)
        self.current = np.zeros(n)
        self.energy_j = np.zeros(n)
        self.charge_used_c = np.zeros(n)
        self.battery_empty = self.voltage < self.v_empty

    def set_mass(self, payload_kg=None) -> None:
        """Change the payload (kg per vehicle) in flight, e.g. after a drop."""
        if payload_kg is not None:
            self.payload_kg = _per_vehicle(payload_kg, self.n, "payload_kg", 0.0, 1000.0)
        self.mass = self.mass0 + self.payload_kg
        tw = np.array([t.rotor.max_thrust_to_weight for t in self.types])
        self.climb_accel_max = tw * self.mass0 / self.mass * G - G
        self._k_drag = 0.5 * self.air_density * self.rotor.drag_area_m2 / self.mass

    # --- commands (per vehicle index) -------------------------------------------
    def goto(self, i, target, speed_h=None, speed_up=None, speed_down=None) -> None:
        """Position-controller target for vehicle(s) ``i``; a speed of None is the vehicle's default."""
        t = np.asarray(target, float)
        if t.shape[-1:] != (3,) or not np.all(np.isfinite(t)):
            raise ValidationError(f"target must be 3 finite numbers (east, north, up), got {target!r}", "target")
        self.target[i] = t
        for arr, default, v, name in ((self.speed_h, self.default_speed_h, speed_h, "speed_h"),
                                      (self.speed_up, self.default_speed_up, speed_up, "speed_up"),
                                      (self.speed_down, self.default_speed_down, speed_down, "speed_down")):
            if v is None:
                arr[i] = default[i]
            else:
                if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > 0):
                    raise ValidationError(f"must be a positive number of m/s, got {v!r}", name)
                arr[i] = min(float(v), self.max_speed_h[i] if name == "speed_h" else float(v))

    def stopping_point(self, i) -> np.ndarray:
        """Where vehicle(s) ``i`` come to rest braking from their reference velocity at full deceleration."""
        v = self.v_ref[i]
        ah = self.accel_h[i]
        az = self.accel_z[i]
        p = self.position[i].copy()
        p[..., :2] += v[..., :2] * (np.linalg.norm(v[..., :2], axis=-1) / (2.0 * ah))[..., None]
        p[..., 2] += v[..., 2] * np.abs(v[..., 2]) / (2.0 * az)
        p[..., 2] = np.maximum(p[..., 2], 0.0)
        return p

    def hold(self, i) -> None:
        """Brake to a stop and hold there."""
        self.target[i] = self.stopping_point(i)

    def land(self, i, speed=None) -> None:
        """Descend in place at the landing speed until the ground stops the vehicle."""
        t = self.stopping_point(i)
        t[..., 2] = -1.0  # below the ground: the vehicle keeps descending until it touches down
        self.target[i] = t
        self.speed_down[i] = self.land_speed[i] if speed is None else speed

    # --- physics ---------------------------------------------------------------
    def step(self, dt: float, wind_enu=None) -> None:
        """Advance all vehicles by ``dt`` s in ``wind_enu`` (m/s the air moves toward, (3,) or (n, 3))."""
        n = self.n
        if wind_enu is None:
            self.wind[:] = 0.0
        else:
            self.wind[:] = wind_enu
        p, v = self.position, self.velocity
        err = self.target - p
        speed_max = np.empty((n, 2))
        speed_max[:, 0] = self.speed_h
        speed_max[:, 1] = np.where(err[:, 2] > 0.0, self.speed_up, self.speed_down)
        v_des = velocity_demand(err, self._pos_ctl, speed_max, dt)
        shape_reference(v_des, self.v_ref, self.a_ref, self._shape_ctl, self._accel_max, self.jerk, dt)
        k_drag = self._k_drag
        drag_ff = (k_drag * _norm(v))[:, None] * v  # the controller assumes still air
        a_cmd = tracking_accel(self.v_ref, self.a_ref, v, self.vel_int, drag_ff, self.vel_gain, self.vel_i_gain,
                               self._int_max, self._tilt_accel_max, self.climb_accel_max, dt)
        if not self.armed.all():
            a_cmd[~self.armed] = (0.0, 0.0, -G)  # motors off: nothing holds the vehicle up
        airspeed = v - self.wind
        drag = -(k_drag * _norm(airspeed))[:, None] * airspeed
        a = a_cmd + drag
        v_new = v + a * dt
        p += v_new * dt
        # Ground contact: the ground stops a descent; a vehicle resting on it stays put.
        below = p[:, 2] <= 0.0
        grounded = below & ((self.v_ref[:, 2] <= 0.0) | ~self.armed)
        if below.any():
            p[below, 2] = 0.0
            v_new[below, 2] = np.maximum(v_new[below, 2], 0.0)
            if grounded.any():
                v_new[grounded] = 0.0
                self.v_ref[grounded] = 0.0
                self.a_ref[grounded] = 0.0
                self.vel_int[grounded] = 0.0
        self.acceleration = (v_new - v) / dt
        self.velocity = v_new
        self.accel_cmd = a_cmd
        self.on_ground = grounded
        # Heading: face the target (ArduPilot WP_YAW_BEHAVIOR 2), kept when close to it.
        far = np.hypot(err[:, 0], err[:, 1]) > 1.0
        if far.any():
            self.yaw[far] = np.arctan2(err[far, 0], err[far, 1])
        # Power and battery.
        terms = power_terms(self.rotor, airspeed + (v_new - v), self.acceleration, self.velocity, self.mass,
                            self.air_density)
        pw = terms.electrical_w
        rest = grounded | ~self.armed
        if rest.any():
            pw = np.where(rest, self.rotor.avionics_w + np.where(self.armed, self.rotor.idle_w, 0.0), pw)
        e = ocv(self.ocv_table, self.soc)
        cur = current_for_power(pw, e, self.r_int)
        self.current = cur
        self.voltage = e - cur * self.r_int
        self.power_w = pw
        self.charge_used_c += cur * dt
        self.energy_j += pw * dt
        self.soc = np.maximum(self.soc - cur * dt / self.capacity_c, 0.0)
        self.battery_empty = (self.soc <= 0.0) | (self.voltage < self.v_empty)
        self.time_s += dt

    # --- derived ---------------------------------------------------------------
    def attitude(self) -> np.ndarray:
        """(n, 3) roll, pitch, yaw in rad (aviation: yaw from north clockwise, pitch nose up), from the thrust."""
        f = self.accel_cmd.copy()
        f[:, 2] += G
        s, c = np.sin(self.yaw), np.cos(self.yaw)
        fwd = f[:, 0] * s + f[:, 1] * c
        right = f[:, 0] * c - f[:, 1] * s
        up = np.maximum(f[:, 2], 1e-6)
        roll = np.arctan2(right, np.hypot(up, fwd))
        pitch = -np.arctan2(fwd, up)
        return np.column_stack([roll, pitch, self.yaw])

    def airspeed(self) -> np.ndarray:
        return np.linalg.norm(self.velocity - self.wind, axis=1)

    def distance_to_target(self) -> np.ndarray:
        return np.linalg.norm(self.target - self.position, axis=1)


__all__ = ["FleetModel"]
