"""The flight model of n multirotors stepped together: dynamics, controller, power, battery.

One step function for every use: the offline mode steps a fleet of 20 at once, a MAVLink vehicle
is a :class:`~couav.energy.model.multirotor.Multirotor` view of a fleet of one (or of one row of a
shared fleet). So the physics of the two modes cannot drift apart.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import fields

import numba
import numpy as np

from couav.energy.model.battery import current_scalar, ocv, ocv_scalar, ocv_table
from couav.energy.model.controller import shape_reference, tracking_accel, velocity_demand
from couav.energy.model.power import G, RotorParams, power_scalar, rotor_param_matrix
from couav.energy.model.vehicle import VehicleType, load_vehicle_type
from couav.errors import ValidationError, check_number


def _stack(objs, cls):
    """One dataclass of per-vehicle arrays from n dataclasses of scalars."""
    return cls(
        **{f.name: np.array([getattr(o, f.name) for o in objs], dtype=float) for f in fields(cls)}
    )


def _vec3(v, n: int, what: str) -> np.ndarray:
    a = np.array(v, dtype=float)
    if a.shape == (3,):
        a = np.tile(a, (n, 1))
    if a.shape != (n, 3) or not np.all(np.isfinite(a)):
        raise ValidationError(
            f"must be 3 finite numbers (east, north, up) per vehicle, got {v!r}", what
        )
    return a


def _per_vehicle(v, n: int, what: str, lo: float, hi: float, lo_open: bool = False) -> np.ndarray:
    a = np.array(v, dtype=float)
    a = np.full(n, float(a)) if a.ndim == 0 else a
    bad = ~np.isfinite(a) | ((a <= lo) if lo_open else (a < lo)) | (a > hi)
    if a.shape != (n,) or bad.any():
        raise ValidationError(
            f"must be a number in {'(' if lo_open else '['}{lo}, {hi}], got {v!r}", what
        )
    return a


# Columns of the per-vehicle controller/airframe matrix the step kernel reads.
(
    _POS_GAIN,
    _VEL_GAIN,
    _VEL_I_GAIN,
    _INT_MAX,
    _SHAPE_GAIN,
    _ACCEL_H,
    _ACCEL_Z,
    _JERK,
    _TILT_ACC,
    _CLIMB_ACC,
    _K_DRAG,
    _IDLE,
    _YAW_RATE,
    _BRAKE_LAG,
    _NC,
) = range(15)


# On the ground, a target less than this above the estimate does not lift the vehicle (PX4's takeoff
# trigger, FlightTask::_checkTakeoff); the height setpoint then follows the estimate.
TAKEOFF_TRIGGER_M = 0.2


@numba.njit(cache=True)
def _step_fleet(
    dt,
    rp,
    cp,
    ocv_table,
    r_int,
    r_pol,
    tau_pol,
    v_pol,
    capacity_c,
    v_empty,
    armed,
    mass,
    rho,
    target,
    speed_h,
    speed_up,
    speed_down,
    vel_ff,
    max_speed_h,
    wind,
    pos,
    est_err,
    vel,
    acc,
    acc_cmd,
    v_ref,
    a_ref,
    vel_int,
    yaw,
    on_ground,
    soc,
    power,
    voltage,
    current,
    energy,
    charge,
    empty,
    target_dist,
    speed,
):
    """One step of every vehicle: controller, point-mass dynamics with drag and ground, power,
    battery.

    The controller flies the estimate ``pos + est_err`` to the target (as an autopilot flies its
    EKF's estimate); the dynamics move the true ``pos``.
    """
    v_old = np.empty(3)
    for i in range(pos.shape[0]):
        c = cp[i]
        ex = target[i, 0] - (pos[i, 0] + est_err[i, 0])
        ey = target[i, 1] - (pos[i, 1] + est_err[i, 1])
        ez = target[i, 2] - (pos[i, 2] + est_err[i, 2])
        if on_ground[i] and ez < TAKEOFF_TRIGGER_M:
            # Landed and not asked to take off: the height setpoint follows the estimate (as PX4
            # resets its setpoint to the current state while landed), so a drifting estimate does
            # not lift it.
            target[i, 2] = pos[i, 2] + est_err[i, 2]
            ez = 0.0
        vdx, vdy, vdz = velocity_demand(
            ex,
            ey,
            ez,
            speed_h[i],
            speed_up[i],
            speed_down[i],
            c[_POS_GAIN],
            c[_ACCEL_H],
            c[_ACCEL_Z],
            c[_BRAKE_LAG],
            dt,
        )
        if vel_ff[i, 0] != 0.0 or vel_ff[i, 1] != 0.0 or vel_ff[i, 2] != 0.0:
            # a moving setpoint (a trajectory): its velocity plus the correction toward it, no
            # faster than the vehicle may fly (ArduPilot's and PX4's position controllers)
            vdx += vel_ff[i, 0]
            vdy += vel_ff[i, 1]
            vdz = min(max(vdz + vel_ff[i, 2], -speed_down[i]), speed_up[i])
            vh = math.sqrt(vdx * vdx + vdy * vdy)
            if vh > max_speed_h[i]:
                vdx *= max_speed_h[i] / vh
                vdy *= max_speed_h[i] / vh
        shape_reference(
            vdx,
            vdy,
            vdz,
            v_ref[i],
            a_ref[i],
            c[_SHAPE_GAIN],
            c[_ACCEL_H],
            c[_ACCEL_Z],
            c[_JERK],
            dt,
        )
        tracking_accel(
            v_ref[i],
            a_ref[i],
            vel[i],
            vel_int[i],
            c[_K_DRAG],
            c[_VEL_GAIN],
            c[_VEL_I_GAIN],
            c[_INT_MAX],
            c[_TILT_ACC],
            c[_CLIMB_ACC],
            dt,
            acc_cmd[i],
        )
        if not armed[i]:  # motors off: nothing holds the vehicle up
            acc_cmd[i, 0] = 0.0
            acc_cmd[i, 1] = 0.0
            acc_cmd[i, 2] = -G
        # Point mass: commanded (thrust) acceleration plus body drag in the real air.
        vax = vel[i, 0] - wind[i, 0]
        vay = vel[i, 1] - wind[i, 1]
        vaz = vel[i, 2] - wind[i, 2]
        sa = math.sqrt(vax * vax + vay * vay + vaz * vaz)
        kd = c[_K_DRAG] * sa
        for j in range(3):
            v_old[j] = vel[i, j]
        vel[i, 0] += (acc_cmd[i, 0] - kd * vax) * dt
        vel[i, 1] += (acc_cmd[i, 1] - kd * vay) * dt
        vel[i, 2] += (acc_cmd[i, 2] - kd * vaz) * dt
        for j in range(3):
            pos[i, j] += 0.5 * (v_old[j] + vel[i, j]) * dt  # trapezoidal
        # Ground: it stops a descent; a vehicle resting on it (not climbing, or motors off) stays
        # put.
        grounded = False
        if pos[i, 2] <= 0.0:
            pos[i, 2] = 0.0
            if vel[i, 2] < 0.0:
                vel[i, 2] = 0.0
            if v_ref[i, 2] <= 0.0 or not armed[i]:
                grounded = True
                for j in range(3):
                    vel[i, j] = 0.0
                    v_ref[i, j] = 0.0
                    a_ref[i, j] = 0.0
                    vel_int[i, j] = 0.0
        on_ground[i] = grounded
        for j in range(3):
            acc[i, j] = (vel[i, j] - v_old[j]) / dt
        # Heading: face the target (ArduPilot WP_YAW_BEHAVIOR 2), kept when close to it.
        if ex * ex + ey * ey > 1.0 and not grounded:
            turn = (math.atan2(ex, ey) - yaw[i] + math.pi) % (2.0 * math.pi) - math.pi
            step = c[_YAW_RATE] * dt
            yaw[i] = (yaw[i] + min(max(turn, -step), step) + math.pi) % (2.0 * math.pi) - math.pi
        # Power, then the battery that delivers it.
        if grounded or not armed[i]:
            p = rp[i, 7] + (c[_IDLE] if armed[i] else 0.0)
        else:
            r = rp[i]
            p = power_scalar(
                r[0],
                r[1],
                r[2],
                r[3],
                r[4],
                r[5],
                r[6],
                r[7],
                r[8],
                r[9],
                r[10],
                r[11],
                r[12],
                vel[i, 0] - wind[i, 0],
                vel[i, 1] - wind[i, 1],
                vel[i, 2] - wind[i, 2],
                acc[i, 0],
                acc[i, 1],
                acc[i, 2],
                vel[i, 0],
                vel[i, 1],
                vel[i, 2],
                mass[i],
                rho[i],
            )[7]
        # The polarisation branch's voltage lags the current (first order, time constant tau_pol).
        e = ocv_scalar(ocv_table, i, soc[i]) - v_pol[i]
        cur = current_scalar(p, e, r_int[i])
        power[i] = p
        current[i] = cur
        voltage[i] = e - cur * r_int[i]
        v_pol[i] += (cur * r_pol[i] - v_pol[i]) * (1.0 - math.exp(-dt / tau_pol[i]))
        charge[i] += cur * dt
        energy[i] += p * dt
        soc[i] = max(soc[i] - cur * dt / capacity_c[i], 0.0)
        empty[i] = soc[i] <= 0.0 or voltage[i] < v_empty[i]
        dx = target[i, 0] - (pos[i, 0] + est_err[i, 0])
        dy = target[i, 1] - (pos[i, 1] + est_err[i, 1])
        dz = target[i, 2] - (pos[i, 2] + est_err[i, 2])
        target_dist[i] = math.sqrt(dx * dx + dy * dy + dz * dz)
        speed[i] = math.sqrt(vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2)


class FleetModel:
    """True state of n vehicles (ENU m, m/s, m/s^2 from home) and their controllers' targets.

    ``estimate_error`` (n, 3) is each vehicle's navigation error, estimate minus true position
    (zero unless a world sets it: ``sim`` puts its GPS/baro estimate here every fix). Targets,
    ``target_dist``, ``stopping_point`` and the controller are all in the estimate's frame, as on
    a real autopilot; the dynamics, the ground and the power move the true state.
    """

    def __init__(
        self,
        types: Sequence[VehicleType | str],
        payload_kg=0.0,
        position=(0.0, 0.0, 0.0),
        air_density=1.225,
        soc=1.0,
        armed=True,
    ) -> None:
        self.types = [load_vehicle_type(t) for t in types]
        n = self.n = len(self.types)
        if n == 0:
            raise ValidationError("a fleet model needs at least one vehicle", "types")
        self.payload_kg = _per_vehicle(payload_kg, n, "payload_kg", 0.0, 1000.0)
        self.air_density = _per_vehicle(air_density, n, "air_density", 0.3, 2.0)
        self.soc = _per_vehicle(soc, n, "soc", 0.0, 1.0)
        for i, t in enumerate(self.types):
            if self.payload_kg[i] > t.max_payload_kg:
                raise ValidationError(
                    f"{self.payload_kg[i]} kg exceeds {t.name}'s max_payload_kg {t.max_payload_kg}",
                    "payload_kg",
                )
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
        self.r_pol = np.array([t.battery.polarization_ohm for t in self.types])
        self.tau_pol = np.array([t.battery.polarization_tau_s for t in self.types])
        self.v_pol = np.zeros(n)  # polarisation voltage, V
        self.capacity_c = np.array([t.battery.capacity_c for t in self.types])
        self.v_empty = np.array([t.battery.min_cell_v * t.battery.cells for t in self.types])
        self._rp = rotor_param_matrix([t.rotor for t in self.types])
        self._idle = np.array([t.rotor.idle_w for t in self.types])
        self._cp = np.zeros((n, _NC))
        self._cp[:, _POS_GAIN] = self.pos_gain
        self._cp[:, _VEL_GAIN] = self.vel_gain
        self._cp[:, _VEL_I_GAIN] = self.vel_i_gain
        self._cp[:, _INT_MAX] = self.vel_i_max / np.maximum(self.vel_i_gain, 1e-9)
        self._cp[:, _SHAPE_GAIN] = self.shape_gain
        self._cp[:, _ACCEL_H] = self.accel_h
        self._cp[:, _ACCEL_Z] = self.accel_z
        self._cp[:, _JERK] = self.jerk
        self._cp[:, _TILT_ACC] = G * np.tan(self.tilt_max)
        self._cp[:, _IDLE] = self._idle
        self._cp[:, _YAW_RATE] = np.radians(arr(L, "yaw_rate_deg_s"))
        self._jerk_limited = np.array([t.motion.jerk_limited_braking for t in self.types], bool)
        # how late a braking sets in: the shaped reference follows the demand as a first-order
        # lag of 1 / vel_shape_gain; an unshaped demand as fast as the jerk turns the acceleration
        unshaped = np.array([t.motion.unshaped_braking for t in self.types], bool)
        self.brake_lag = np.where(
            unshaped, 2.0 * self.accel_h / np.maximum(self.jerk, 1e-9), 1.0 / self.shape_gain
        )
        self._cp[:, _BRAKE_LAG] = np.where(self._jerk_limited, self.brake_lag, 0.0)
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
        self.estimate_error = np.zeros((n, 3))
        self.target = self.position.copy()
        self.speed_h = self.default_speed_h.copy()
        self.speed_up = self.default_speed_up.copy()
        self.speed_down = self.default_speed_down.copy()
        self.vel_ff = np.zeros((n, 3))  # the target's own velocity (a trajectory), ENU m/s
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
        self.target_dist = np.zeros(n)  # |target - position| after the last step
        self.speed = np.zeros(n)  # |velocity| after the last step

    def set_mass(self, payload_kg=None) -> None:
        """Change the payload (kg per vehicle) in flight, e.g. after a drop."""
        if payload_kg is not None:
            self.payload_kg = _per_vehicle(payload_kg, self.n, "payload_kg", 0.0, 1000.0)
        self.mass = self.mass0 + self.payload_kg
        tw = np.array([t.rotor.max_thrust_to_weight for t in self.types])
        self.climb_accel_max = tw * self.mass0 / self.mass * G - G
        self._cp[:, _CLIMB_ACC] = self.climb_accel_max
        self._cp[:, _K_DRAG] = 0.5 * self.air_density * self.rotor.drag_area_m2 / self.mass

    # --- commands (per vehicle index) -------------------------------------------
    def goto(
        self,
        i,
        target,
        speed_h=None,
        speed_up=None,
        speed_down=None,
        velocity=None,
        braked: bool | None = None,
    ) -> None:
        """Position-controller target for vehicle(s) ``i``; a speed of None is the vehicle's
        default. ``velocity`` (ENU m/s): the target moves so (a point of a trajectory): the
        controller flies that velocity plus its correction toward the target, at most the
        vehicle's maximum speed; None: a fixed target. ``braked``: True: brake for this target
        as a jerk-limited profile does (the horizontal demand capped as
        ``motion.jerk_limited_braking`` caps it: a corner flown through, ``corner.py``); None:
        as the vehicle type brakes."""
        t = np.asarray(target, float)
        if t.shape[-1:] != (3,) or not np.all(np.isfinite(t)):
            raise ValidationError(
                f"target must be 3 finite numbers (east, north, up), got {target!r}", "target"
            )
        if velocity is None:
            self.vel_ff[i] = 0.0
        else:
            v = np.asarray(velocity, float)
            if v.shape[-1:] != (3,) or not np.all(np.isfinite(v)):
                raise ValidationError(
                    f"velocity must be 3 finite numbers (east, north, up), got {velocity!r}",
                    "velocity",
                )
            self.vel_ff[i] = v
        self.target[i] = t
        self._set_braking(i, braked)
        self._refresh_dist()
        for arr, default, v, name in (
            (self.speed_h, self.default_speed_h, speed_h, "speed_h"),
            (self.speed_up, self.default_speed_up, speed_up, "speed_up"),
            (self.speed_down, self.default_speed_down, speed_down, "speed_down"),
        ):
            if v is None:
                arr[i] = default[i]
            else:
                v = check_number(v, name, lo=0, lo_open=True)  # m/s
                arr[i] = min(v, self.max_speed_h[i] if name == "speed_h" else v)

    @property
    def estimate(self) -> np.ndarray:
        """(n, 3) where the vehicles believe they are (true position + ``estimate_error``): what
        they fly."""
        return self.position + self.estimate_error

    def stopping_point(self, i) -> np.ndarray:
        """Where vehicle(s) ``i`` believe they come to rest braking from their reference velocity at
        full deceleration."""
        v = self.v_ref[i]
        ah = self.accel_h[i]
        az = self.accel_z[i]
        p = self.position[i] + self.estimate_error[i]
        p[..., :2] += v[..., :2] * (np.linalg.norm(v[..., :2], axis=-1) / (2.0 * ah))[..., None]
        p[..., 2] += v[..., 2] * np.abs(v[..., 2]) / (2.0 * az)
        p[..., 2] = np.maximum(p[..., 2], 0.0)
        return p

    def _set_braking(self, i, braked: bool | None) -> None:
        """The braking lag of vehicle(s) ``i`` toward their new target (see :meth:`goto`)."""
        on = self._jerk_limited[i] if braked is None else bool(braked)
        self._cp[i, _BRAKE_LAG] = np.where(on, self.brake_lag[i], 0.0)

    def hold(self, i) -> None:
        """Brake to a stop and hold there."""
        self.vel_ff[i] = 0.0
        self.target[i] = self.stopping_point(i)
        self._set_braking(i, None)
        self._refresh_dist()

    def land(self, i, speed=None) -> None:
        """Descend in place at the landing speed until the ground stops the vehicle."""
        if speed is not None:
            speed = check_number(speed, "land_speed", lo=0, lo_open=True)  # m/s
        self.vel_ff[i] = 0.0
        t = self.stopping_point(i)
        t[..., 2] = -1.0  # below the ground: the vehicle keeps descending until it touches down
        self.target[i] = t
        self._set_braking(i, None)
        self._refresh_dist()
        self.speed_down[i] = self.land_speed[i] if speed is None else speed

    def _refresh_dist(self) -> None:
        d = self.target - self.position - self.estimate_error
        self.target_dist = np.sqrt(np.einsum("ij,ij->i", d, d))

    # --- physics ---------------------------------------------------------------
    def step(self, dt: float, wind_enu=None) -> None:
        """Advance all vehicles by ``dt`` s in ``wind_enu`` (m/s the air moves toward, (3,) or (n,
        3))."""
        if not 0.0 < dt <= 1.0:
            raise ValidationError(f"a step must be in (0, 1] s, got {dt!r}", "dt")
        if wind_enu is None:
            self.wind[:] = 0.0
        else:
            try:
                self.wind[:] = wind_enu
            except (ValueError, TypeError):
                raise ValidationError(
                    f"wind must be (3,) or ({self.n}, 3) m/s, got {wind_enu!r}", "wind_enu"
                ) from None
        _step_fleet(
            dt,
            self._rp,
            self._cp,
            self.ocv_table,
            self.r_int,
            self.r_pol,
            self.tau_pol,
            self.v_pol,
            self.capacity_c,
            self.v_empty,
            self.armed,
            self.mass,
            self.air_density,
            self.target,
            self.speed_h,
            self.speed_up,
            self.speed_down,
            self.vel_ff,
            self.max_speed_h,
            self.wind,
            self.position,
            self.estimate_error,
            self.velocity,
            self.acceleration,
            self.accel_cmd,
            self.v_ref,
            self.a_ref,
            self.vel_int,
            self.yaw,
            self.on_ground,
            self.soc,
            self.power_w,
            self.voltage,
            self.current,
            self.energy_j,
            self.charge_used_c,
            self.battery_empty,
            self.target_dist,
            self.speed,
        )
        self.time_s += dt

    # --- derived ---------------------------------------------------------------
    def attitude(self) -> np.ndarray:
        """(n, 3) roll, pitch, yaw in rad (aviation: yaw from north clockwise, pitch nose up), from
        the thrust."""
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


__all__ = ["FleetModel"]
