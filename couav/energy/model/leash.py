"""Waypoint navigation the way ArduCopter 3.x's AC_WPNav flies it: a target that slides along each
leg.

:class:`FleetNavigator` hands the position controller the waypoint itself, so the vehicle
accelerates at its limit to the cruise speed (a trapezoid). ArduCopter (3.2-3.6, the "leash"
navigation) instead moves an intermediate target from the previous target toward the waypoint:
the target speeds up at twice WPNAV_ACCEL but never runs more than ``accel / kP`` ahead of a slow
vehicle nor farther than the leash ahead of it, slows down on the square-root law
``v = sqrt(4 a d)`` near a stop, and the vehicle follows with the square-root position
controller and no velocity feed-forward. The vehicle therefore lags the target by metres, takes
seconds longer to reach cruise speed, and on a leg of tens of metres never reaches it: the field
logs of the CoUAV platform (ArduCopter 3.3.3, WPNAV_SPEED 5 m/s) reach 4.7 m/s. See
docs/fidelity.md for the evidence.

The geometry and the rules follow AC_WPNav::set_wp_origin_and_destination, calculate_wp_leash_length
and advance_wp_target_along_track of ArduCopter 3.3 (re-derived, not copied); the vehicle's
dynamics are the flight model's.
"""

from __future__ import annotations

import math

import numpy as np

from couav.energy.model.fleet import FleetModel
from couav.energy.model.navigator import FleetNavigator, Phase

LEASH_MIN_M = 1.0  # POSCONTROL_LEASH_LENGTH_MIN
TRACK_SPEED_MIN_MPS = 0.5  # WPNAV_WP_TRACK_SPEED_MIN: the target never crawls slower near a stop


def leash_length(speed: float, accel: float, kp: float) -> float:
    """How far the target may run ahead of the vehicle (AC_PosControl::calc_leash_length)."""
    if accel <= 0 or kp <= 0:
        return LEASH_MIN_M
    if speed <= accel / kp:
        leash = speed / kp
    else:
        leash = accel / (2.0 * kp * kp) + speed * speed / (2.0 * accel)
    return max(leash, LEASH_MIN_M)


class LeashNavigator(FleetNavigator):
    """A :class:`FleetNavigator` whose mission legs are flown with ArduCopter's sliding target.

    Arrival and holds are the base navigator's: once the target has reached a stop, the vehicle
    must come inside the acceptance radius and slow down, then it holds."""

    def __init__(self, fleet: FleetModel, disarm_on_land: bool = True, vehicles=None) -> None:
        """``vehicles``: indices (or a mask) of the vehicles flown this way, the others as the base
        navigator flies them (a fleet of mixed autopilots); None: all."""
        super().__init__(fleet, disarm_on_land)
        n = fleet.n
        if vehicles is None:
            self._use = np.ones(n, bool)
        else:
            self._use = np.zeros(n, bool)
            self._use[np.asarray(vehicles)] = True
        self._origin = np.zeros((n, 3))
        self._unit = np.zeros((n, 3))
        self._length = np.zeros(n)
        self._desired = np.zeros(n)  # how far along the leg the target is
        self._limited = np.zeros(n)  # the target's speed along the leg
        self._track = np.zeros((n, 4))  # speed, accel, leash, slow-down distance along the leg
        self._slowing = np.zeros(n, bool)
        self._sliding = np.zeros(n, bool)  # a leg whose target has not reached its end

    def _goto_item(self, i: int, k: int) -> None:
        if not self._use[i]:
            super()._goto_item(i, k)
            return
        plan = self._plans[i]
        f = self.fleet
        self.item[i] = k
        self._set_phase(i, Phase.MISSION)
        t = f.types[i]
        origin = f.target[i].copy()  # the controller's current target, as AC_WPNav takes it
        dest = plan.wps[k]
        d = dest - origin
        length = float(np.linalg.norm(d))
        u = d / length if length > 0 else np.zeros(3)
        speed_h = float(plan.speeds[k])
        kp = t.controller.pos_gain
        a_h, a_z = t.limits.accel_h_mps2, t.limits.accel_z_mps2
        up = d[2] >= 0
        speed_z = t.limits.speed_up_mps if up else t.limits.speed_down_mps
        leash_xy = leash_length(speed_h, a_h, kp)
        leash_z = leash_length(speed_z, a_z, kp)
        uxy, uz = math.hypot(u[0], u[1]), abs(u[2])
        cand = []
        if uxy > 1e-9:
            cand.append((speed_h / uxy, a_h / uxy, leash_xy / uxy))
        if uz > 1e-9:
            cand.append((speed_z / uz, a_z / uz, leash_z / uz))
        if cand:
            speed, accel, leash = (min(c[j] for c in cand) for j in range(3))
        else:
            speed, accel, leash = 0.0, 0.0, LEASH_MIN_M
        slow = speed * speed / (4.0 * accel) if accel > 0 else 0.0
        self._origin[i], self._unit[i], self._length[i] = origin, u, length
        self._desired[i] = 0.0
        v = f.velocity[i]
        self._limited[i] = min(max(float(v @ u), 0.0), speed)
        self._track[i] = (speed, accel, leash, slow)
        self._slowing[i] = False
        self._sliding[i] = length > 0
        f.goto(i, origin, speed_h=speed_h)
        if length == 0:
            f.goto(i, dest, speed_h=speed_h)

    def _advance(self, i: int, dt: float) -> None:
        f = self.fleet
        t = f.types[i]
        plan = self._plans[i]
        k = int(self.item[i])
        speed, accel, track_leash, slow_dist = self._track[i]
        u, origin, length = self._unit[i], self._origin[i], self._length[i]
        kp = t.controller.pos_gain
        pos = f.position[i] + f.estimate_error[i]
        delta = pos - origin
        covered = float(delta @ u)
        err = delta - u * covered
        err_xy, err_z = math.hypot(err[0], err[1]), abs(err[2])
        leash_xy = leash_length(float(plan.speeds[k]), t.limits.accel_h_mps2, kp)
        leash_z = leash_length(
            t.limits.speed_up_mps if err[2] >= 0 else t.limits.speed_down_mps,
            t.limits.accel_z_mps2,
            kp,
        )
        slack = min(
            track_leash * (leash_z - err_z) / leash_z, track_leash * (leash_xy - err_xy) / leash_xy
        )
        desired_max = covered if slack < 0 else covered + slack
        at_leash = self._desired[i] > desired_max
        along = float(f.velocity[i] @ u)
        linear = accel / kp if kp > 0 else speed
        lim = self._limited[i]
        if along < -linear:
            lim = 0.0
        else:
            if not at_leash:
                lim += 2.0 * accel * dt
            lim = min(max(lim, 0.0), speed)
            if plan.stop[k]:
                to_go = length - self._desired[i]
                if not self._slowing[i] and to_go <= slow_dist:
                    self._slowing[i] = True
                if self._slowing[i]:
                    lim = min(
                        lim, max(math.sqrt(max(4.0 * to_go * accel, 0.0)), TRACK_SPEED_MIN_MPS)
                    )
            if abs(along) < linear:
                lim = min(max(lim, along - linear), along + linear)
        if not at_leash:
            self._desired[i] += lim * dt
            if self._desired[i] > desired_max:
                self._desired[i] = desired_max
                lim = max(lim - 2.0 * accel * dt, 0.0)
        self._desired[i] = min(max(self._desired[i], 0.0), length)
        self._limited[i] = lim
        target = origin + u * self._desired[i]
        if self._desired[i] >= length:
            target = plan.wps[k].copy()
            self._sliding[i] = False
        f.goto(i, target, speed_h=float(plan.speeds[k]))

    def step(self, dt: float) -> bool:
        mission = np.flatnonzero(self._sliding & (self.phase == int(Phase.MISSION)))
        for i in mission:
            self._advance(int(i), dt)
        return super().step(dt)

    def _step_one(self, i: int, dist: float, speed: float, dt: float) -> None:
        if self.phase[i] == Phase.MISSION and self._sliding[i]:
            return  # the target is still on its way to the waypoint
        super()._step_one(i, dist, speed, dt)


def leash_navigator(vehicles) -> callable:
    """A navigator factory for ``fly(..., navigator=)`` that flies only ``vehicles`` (indices) on a
    leash."""
    return lambda fleet: LeashNavigator(fleet, vehicles=vehicles)


__all__ = ["LeashNavigator", "leash_length", "leash_navigator"]
