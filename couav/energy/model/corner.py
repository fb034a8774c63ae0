"""Flying through a waypoint as PX4's multicopter missions do: a corner speed, and a target beyond.

PX4 (FlightTaskAutoLineSmoothVel, TrajMath) does not stop at a waypoint without a hold: it plans to
pass it at a *corner speed*, the smallest of

- the speed of a turn on the circle tangent to both legs at the acceptance radius ``R`` from the
  corner, at a lateral acceleration of ``corner_accel_factor`` (MPC_XY_TRAJ_P) times the horizontal
  acceleration limit: ``sqrt(f a R tan(alpha / 2))``, ``alpha`` the angle between the two legs
  seen from the corner (``pi``: straight on, no limit; 0: a reversal, a stop);
- the speed from which the vehicle can still stop on the next leg, ``sqrt(2 a L_next)``;
- the speeds of the two legs;

and none at all (a stop) when the altitude changes at the corner. It switches to the next leg once
inside the acceptance radius.

couav's position controller flies a target with the square-root law, which brakes to a stop *at*
the target. To pass the waypoint at the corner speed ``v`` instead, the controller is given a target
on the leg's line beyond the waypoint, so far that its demand still asks for ``v`` where the turn
begins (``R`` before the waypoint): :func:`pass_target`. The demand toward such a target brakes as
PX4 plans a corner (computeMaxSpeedFromDistance with the corner speed as its final speed): no
faster than the speed from which a braking that sets in as late as the shaped reference follows it
(``lag`` = 1 / vel_shape_gain) reaches the target, ``v lag + v^2 / 2 a = d`` (the flight model's
``brake_lag``). With the square-root law alone the reference, lagging it, braked late: a
right-angle corner at 10 m/s was passed at 1.3-2.2 times the rule, hardly moved by the corner
factor. The navigator (``navigator.py``) and the simulator's PX4 personality
(``sim/mavlink/autopilot.py``) both fly waypoints this way, so a prediction follows what the
simulator flies. Both also switch when the vehicle has passed the
waypoint along its leg without coming inside the radius (a wide turn out of the previous corner),
where PX4 would keep chasing it.
"""

from __future__ import annotations

import math

import numpy as np

ALT_SAME_M = 0.8  # PX4's z acceptance: a corner whose altitude changes more than this is a stop


def turn_angle(prev, wp, nxt) -> float:
    """The angle (rad) between the legs into and out of ``wp``, seen from it: pi straight on."""
    a = np.asarray(prev, float)[:2] - np.asarray(wp, float)[:2]
    b = np.asarray(nxt, float)[:2] - np.asarray(wp, float)[:2]
    na, nb = float(np.hypot(*a)), float(np.hypot(*b))
    if na < 1e-9 or nb < 1e-9:
        return math.pi
    return math.acos(min(max(float(a @ b) / (na * nb), -1.0), 1.0))


def corner_speed(
    prev,
    wp,
    nxt,
    speed_in: float,
    speed_out: float,
    accel_h: float,
    radius: float,
    factor: float,
) -> float:
    """The speed (m/s) at which to pass ``wp`` on the way from ``prev`` to ``nxt`` (see above)."""
    wp = np.asarray(wp, float)
    nxt = np.asarray(nxt, float)
    if abs(float(nxt[2] - wp[2])) > ALT_SAME_M:
        return 0.0
    next_leg = float(np.hypot(*(nxt[:2] - wp[:2])))
    if next_leg < radius:  # PX4: the waypoints overlap, no corner to fly through
        return 0.0
    alpha = turn_angle(prev, wp, nxt)
    turn = (
        math.inf
        if alpha >= math.pi - 1e-6
        else math.sqrt(max(factor * accel_h * radius * math.tan(alpha / 2.0), 0.0))
    )
    return float(min(turn, math.sqrt(2.0 * accel_h * next_leg), speed_in, speed_out))


def lead_m(speed: float, accel: float, pos_gain: float, lag: float = 0.0) -> float:
    """How far from its target the controller asks for ``speed`` (its demand's inverse): the
    square-root law's, and with a braking ``lag`` > 0 (s) no nearer than ``v lag + v^2 / 2 a``."""
    linear = accel / pos_gain  # the speed where the linear part ends
    if speed <= linear:
        d = speed / pos_gain
    else:
        d = speed * speed / (2.0 * accel) + accel / (2.0 * pos_gain * pos_gain)
    if lag > 0.0:
        d = max(d, speed * lag + speed * speed / (2.0 * accel))
    return d


def pass_target(
    origin, wp, speed: float, radius: float, accel: float, pos_gain: float, lag: float = 0.0
):
    """The controller target that passes ``wp`` at ``speed``: on the line from ``origin`` through
    ``wp``, beyond it (or, for a slow corner, short of it by at most half the radius); ``wp`` itself
    when the corner speed is 0 or the leg has no horizontal length. ``lag``: the braking lag the
    controller flies this target with (see the module docstring)."""
    wp = np.asarray(wp, float)
    leg = wp[:2] - np.asarray(origin, float)[:2]
    n = float(np.hypot(*leg))
    if speed <= 0.0 or n < 1e-6:
        return wp.copy()
    s = max(lead_m(speed, accel, pos_gain, lag) - radius, -0.5 * radius)
    out = wp.copy()
    out[:2] += leg / n * s
    return out


def passed(origin, wp, position, radius: float) -> bool:
    """Whether ``position`` counts as through ``wp``: at its altitude and inside the radius
    horizontally, or beyond the waypoint along the leg from ``origin``."""
    wp = np.asarray(wp, float)
    p = np.asarray(position, float)
    d = p[:2] - wp[:2]
    if abs(float(p[2] - wp[2])) > max(ALT_SAME_M, radius):
        return False
    if float(np.hypot(*d)) < radius:
        return True
    leg = wp[:2] - np.asarray(origin, float)[:2]
    return bool(float(leg @ d) >= 0.0 and float(np.hypot(*leg)) > 1e-6)


__all__ = ["corner_speed", "turn_angle", "lead_m", "pass_target", "passed", "ALT_SAME_M"]
