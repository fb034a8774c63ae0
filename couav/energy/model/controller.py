"""A multirotor position controller (one vehicle, scalar maths compiled with numba).

Shaped like ArduPilot's and PX4's: a square-root controller turns the position error into a
velocity demand no faster than the vehicle can brake at its acceleration limit (so it slows down
before a target and speeds up after), the demand is shaped under acceleration and jerk limits
into a reference trajectory, and a PI velocity loop with a still-air drag feed-forward tracks that
reference against drag and wind. Equations: docs/simulator.md, "Controller".
"""

from __future__ import annotations

import math

import numba

from couav.energy.model.power import G


@numba.njit(cache=True)
def sqrt_controller(err, gain, limit, dt):
    """ArduPilot's sqrt controller on an error magnitude >= 0: linear near zero, sqrt(2 a d) far
    away.

    Never asks for more than closes the error in one step.
    """
    linear = limit / (gain * gain)
    out = math.sqrt(2.0 * limit * (err - 0.5 * linear)) if err > linear else gain * err
    return min(out, err / dt)


@numba.njit(cache=True)
def velocity_demand(
    ex, ey, ez, speed_h, speed_up, speed_down, gain, accel_h, accel_z, brake_lag, dt
):
    """Velocity demand toward the target from the position error (m, ENU).

    ``brake_lag`` > 0 (s): horizontally no faster than the speed from which a braking at
    ``accel_h`` that sets in that late stops at the target, ``v lag + v^2 / 2 a = d`` (the form of
    PX4's computeMaxSpeedFromDistance, whose lag is 2 a / jerk); the sqrt controller alone asks
    for a braking that the shaped reference, lagging it, follows late (0: as it)."""
    d = math.sqrt(ex * ex + ey * ey)
    vh = min(sqrt_controller(d, gain, accel_h, dt), speed_h)
    if brake_lag > 0.0:
        late = accel_h * brake_lag
        vh = min(vh, math.sqrt(late * late + 2.0 * accel_h * d) - late)
    s = vh / d if d > 1e-12 else 0.0
    if ez >= 0.0:
        vz = min(sqrt_controller(ez, gain, accel_z, dt), speed_up)
    else:
        vz = -min(sqrt_controller(-ez, gain, accel_z, dt), speed_down)
    return ex * s, ey * s, vz


@numba.njit(cache=True)
def shape_reference(vdx, vdy, vdz, v_ref, a_ref, gain, accel_h, accel_z, jerk, dt):
    """Move the reference velocity ``v_ref`` toward the demand under acceleration and jerk limits
    (in place).

    Horizontally as a vector, so a turn is limited like a change of speed.
    """
    ex = vdx - v_ref[0]
    ey = vdy - v_ref[1]
    ez = vdz - v_ref[2]
    eh = math.sqrt(ex * ex + ey * ey)
    ah = min(sqrt_controller(eh, gain, jerk, dt), accel_h)
    s = ah / eh if eh > 1e-12 else 0.0
    if ez >= 0.0:
        wz = min(sqrt_controller(ez, gain, jerk, dt), accel_z)
    else:
        wz = -min(sqrt_controller(-ez, gain, jerk, dt), accel_z)
    dx = ex * s - a_ref[0]
    dy = ey * s - a_ref[1]
    dz = wz - a_ref[2]
    dn = math.sqrt(dx * dx + dy * dy + dz * dz)
    k = min(dn, jerk * dt) / dn if dn > 1e-12 else 0.0
    # Trapezoidal: the acceleration ramps over the step (second order in dt, so the flight hardly
    # depends on the step size).
    v_ref[0] += (a_ref[0] + 0.5 * dx * k) * dt
    v_ref[1] += (a_ref[1] + 0.5 * dy * k) * dt
    v_ref[2] += (a_ref[2] + 0.5 * dz * k) * dt
    a_ref[0] += dx * k
    a_ref[1] += dy * k
    a_ref[2] += dz * k


@numba.njit(cache=True)
def tracking_accel(
    v_ref,
    a_ref,
    v,
    vel_int,
    k_drag,
    vel_gain,
    vel_i_gain,
    int_max,
    tilt_accel_max,
    climb_accel_max,
    dt,
    out,
):
    """Commanded acceleration into ``out``: reference + PI on velocity error + still-air drag
    feed-forward.

    Updates the integral in place (anti-windup: its norm stays below ``int_max``); the result
    respects the tilt limit and the thrust available.
    """
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    n2 = 0.0
    for j in range(3):
        vel_int[j] += (v_ref[j] - v[j]) * dt
        n2 += vel_int[j] * vel_int[j]
    n = math.sqrt(n2)
    if n > int_max:
        for j in range(3):
            vel_int[j] *= int_max / n
    for j in range(3):
        # The feed-forward assumes still air: the controller does not know the wind.
        out[j] = (
            a_ref[j]
            + vel_gain * (v_ref[j] - v[j])
            + vel_i_gain * vel_int[j]
            + k_drag * speed * v[j]
        )
    ah = math.sqrt(out[0] * out[0] + out[1] * out[1])
    if ah > tilt_accel_max:
        out[0] *= tilt_accel_max / ah
        out[1] *= tilt_accel_max / ah
    out[2] = min(max(out[2], -0.9 * G), climb_accel_max)


__all__ = ["sqrt_controller", "velocity_demand", "shape_reference", "tracking_accel"]
