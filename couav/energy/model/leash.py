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
from couav.errors import is_number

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


# ArduCopter parameter -> (vehicle-type field, factor to SI): what AC_WPNav and its position
# controller fly with, by the 3.x names the field logs carry and their 3.6+ successors.
WPNAV_FIELDS: dict[str, tuple[str, float]] = {
    "WPNAV_ACCEL": ("limits.accel_h_mps2", 0.01),
    "WPNAV_ACCEL_Z": ("limits.accel_z_mps2", 0.01),
    "WPNAV_SPEED_UP": ("limits.speed_up_mps", 0.01),
    "WPNAV_SPEED_DN": ("limits.speed_down_mps", 0.01),
    "WPNAV_RADIUS": ("nav.acceptance_radius_m", 0.01),
    "LAND_SPEED": ("limits.land_speed_mps", 0.01),
    "POS_XY_P": ("controller.pos_gain", 1.0),
    "VEL_XY_P": ("controller.vel_gain", 1.0),
    "VEL_XY_I": ("controller.vel_i_gain", 1.0),
    "PSC_POSXY_P": ("controller.pos_gain", 1.0),
    "PSC_VELXY_P": ("controller.vel_gain", 1.0),
    "PSC_VELXY_I": ("controller.vel_i_gain", 1.0),
}


def wpnav_overrides(params) -> dict[str, float]:
    """Vehicle-type overrides (dotted fields, SI) from ArduCopter parameters (a name -> value
    mapping in ArduPilot's units); parameters that are missing, not numbers or not positive are
    left to the type."""
    over = {}
    for name, (path, factor) in WPNAV_FIELDS.items():
        v = params.get(name)
        if is_number(v) and v > 0:
            over[path] = float(v) * factor
    return over


# How ArduCopter's position controller brakes for a stopped target, in couav's flight model: it
# follows its square-root law with no shaping of the velocity demand, so it comes to rest at the
# point (the field logs: -0.14 / -0.36 / -0.14 m past it by GPS); couav's reference, shaped at the
# same WPNAV_ACCEL as that law, cannot follow its last metres and overshoots 0.4-0.7 m and meets the
# arrival rule early. Braking within the jerk-limited envelope stops it at the point as the logs do,
# set in as late as the jerk turns its acceleration (no shaped reference: motion.unshaped_braking).
ARDUCOPTER_BRAKING: dict[str, bool] = {
    "motion.jerk_limited_braking": True,
    "motion.unshaped_braking": True,
}


def arducopter_overrides(params) -> dict:
    """Every vehicle-type override an ArduCopter flight flown by AC_WPNav gets: its logged
    navigation parameters (:func:`wpnav_overrides`) and how it brakes for a stop."""
    return wpnav_overrides(params) | ARDUCOPTER_BRAKING


class LeashLeg:
    """One leg of AC_WPNav: the intermediate target sliding from ``origin`` to ``dest``.

    ``origin`` is where the position controller's target is when the leg starts (AC_WPNav takes
    it from the controller). :meth:`advance` moves the target along the leg for one step and
    returns it; the vehicle flies to it with the square-root position controller. With ``stop``
    the target slows on ``v = sqrt(4 a d)`` to end at rest on ``dest`` (a waypoint with a hold,
    the last one, a GUIDED destination); without it, it runs into the end at speed (a "fast"
    waypoint that the next leg continues from)."""

    def __init__(
        self,
        origin,
        dest,
        velocity,
        *,
        speed_h: float,
        speed_up: float,
        speed_down: float,
        accel_h: float,
        accel_z: float,
        kp: float,
        stop: bool = True,
    ) -> None:
        self.origin = np.array(origin, float)
        self.dest = np.array(dest, float)
        d = self.dest - self.origin
        self.length = float(np.linalg.norm(d))
        self.unit = d / self.length if self.length > 0 else np.zeros(3)
        self.speed_h, self.speed_up, self.speed_down = speed_h, speed_up, speed_down
        self.accel_h, self.accel_z, self.kp = accel_h, accel_z, kp
        self.stop = bool(stop)
        speed_z = speed_up if d[2] >= 0 else speed_down
        leash_xy = leash_length(speed_h, accel_h, kp)
        leash_z = leash_length(speed_z, accel_z, kp)
        u = self.unit
        uxy, uz = math.hypot(u[0], u[1]), abs(u[2])
        cand = []
        if uxy > 1e-9:
            cand.append((speed_h / uxy, accel_h / uxy, leash_xy / uxy))
        if uz > 1e-9:
            cand.append((speed_z / uz, accel_z / uz, leash_z / uz))
        if cand:
            self.speed, self.accel, self.leash = (min(c[j] for c in cand) for j in range(3))
        else:
            self.speed, self.accel, self.leash = 0.0, 0.0, LEASH_MIN_M
        self.slow_dist = self.speed**2 / (4.0 * self.accel) if self.accel > 0 else 0.0
        self.desired = 0.0  # how far along the leg the target is
        self.limited = min(max(float(np.asarray(velocity, float) @ u), 0.0), self.speed)
        self.slowing = False
        self.sliding = self.length > 0  # False once the target has reached the end

    def advance(self, position, velocity, dt: float) -> np.ndarray:
        """The target after one step of ``dt`` s, from the vehicle's estimated ``position`` and
        its ``velocity`` (AC_WPNav::advance_wp_target_along_track)."""
        u, kp = self.unit, self.kp
        delta = np.asarray(position, float) - self.origin
        covered = float(delta @ u)
        err = delta - u * covered
        err_xy, err_z = math.hypot(err[0], err[1]), abs(err[2])
        leash_xy = leash_length(self.speed_h, self.accel_h, kp)
        leash_z = leash_length(self.speed_up if err[2] >= 0 else self.speed_down, self.accel_z, kp)
        slack = min(
            self.leash * (leash_z - err_z) / leash_z,
            self.leash * (leash_xy - err_xy) / leash_xy,
        )
        desired_max = covered if slack < 0 else covered + slack
        at_leash = self.desired > desired_max
        along = float(np.asarray(velocity, float) @ u)
        accel, speed = self.accel, self.speed
        linear = accel / kp if kp > 0 else speed
        lim = self.limited
        if along < -linear:
            lim = 0.0
        else:
            if not at_leash:
                lim += 2.0 * accel * dt
            lim = min(max(lim, 0.0), speed)
            if self.stop:
                to_go = self.length - self.desired
                if not self.slowing and to_go <= self.slow_dist:
                    self.slowing = True
                if self.slowing:
                    lim = min(
                        lim,
                        max(
                            math.sqrt(max(4.0 * to_go * accel, 0.0)),
                            TRACK_SPEED_MIN_MPS,
                        ),
                    )
            if abs(along) < linear:
                lim = min(max(lim, along - linear), along + linear)
        if not at_leash:
            self.desired += lim * dt
            if self.desired > desired_max:
                self.desired = desired_max
                lim = max(lim - 2.0 * accel * dt, 0.0)
        self.desired = min(max(self.desired, 0.0), self.length)
        self.limited = lim
        if self.desired >= self.length:
            self.sliding = False
            return self.dest.copy()
        return self.origin + u * self.desired

    @property
    def target(self) -> np.ndarray:
        """Where the target is now."""
        return self.dest.copy() if not self.sliding else self.origin + self.unit * self.desired


class LeashNavigator(FleetNavigator):
    """A :class:`FleetNavigator` whose mission legs are flown with ArduCopter's sliding target.

    Arrival and holds are the base navigator's: once the target has reached a stop, the vehicle
    must come inside the acceptance radius and slow down, then it holds. The take-off is such a
    leg too, straight up (GUIDED's take-off sets a wp_nav destination): it is done once the
    target has reached the altitude and the vehicle is within 0.5 m of it."""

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
        self._legs: list[LeashLeg | None] = [None] * n
        self._sliding = np.zeros(n, bool)  # a leg whose target has not reached its end

    def start(self, i: int, mission, item: int = 0) -> None:
        super().start(i, mission, item)
        if self._use[i] and self.phase[i] == Phase.TAKEOFF:
            # GUIDED's take-off is a wp_nav leg too (guided_takeoff_start: set_wp_destination to
            # the take-off altitude): the target climbs at WPNAV_SPEED_UP and slows on the
            # square-root law into the altitude, and the vehicle follows it
            f = self.fleet
            t = f.types[i]
            climb = t.motion.takeoff_speed_mps or t.limits.speed_up_mps
            ground = f.position[i] + f.estimate_error[i]
            self._start_leg(
                i, ground, f.target[i].copy(), float(f.default_speed_h[i]), speed_up=climb
            )

    def _start_leg(
        self, i: int, origin, dest, speed_h: float, stop: bool = True, speed_up=None
    ) -> None:
        f = self.fleet
        lim = f.types[i].limits
        leg = LeashLeg(
            origin,
            dest,
            f.velocity[i],
            speed_h=speed_h,
            speed_up=speed_up or lim.speed_up_mps,
            speed_down=lim.speed_down_mps,
            accel_h=lim.accel_h_mps2,
            accel_z=lim.accel_z_mps2,
            kp=f.types[i].controller.pos_gain,
            stop=stop,
        )
        self._legs[i] = leg
        self._sliding[i] = leg.sliding
        f.goto(i, leg.origin, speed_h=speed_h)
        if not leg.sliding:
            f.goto(i, leg.dest, speed_h=speed_h)

    def _goto_item(self, i: int, k: int) -> None:
        if not self._use[i]:
            super()._goto_item(i, k)
            return
        plan = self._plans[i]
        f = self.fleet
        self.item[i] = k
        self._set_phase(i, Phase.MISSION)
        # the controller's current target is the leg's origin, as AC_WPNav takes it
        self._start_leg(
            i, f.target[i].copy(), plan.wps[k], float(plan.speeds[k]), stop=bool(plan.stop[k])
        )

    def _advance(self, i: int, dt: float) -> None:
        f = self.fleet
        leg = self._legs[i]
        target = leg.advance(f.position[i] + f.estimate_error[i], f.velocity[i], dt)
        self._sliding[i] = leg.sliding
        climb = leg.speed_up if self.phase[i] == Phase.TAKEOFF else None
        f.goto(i, target, speed_h=float(self._plans[i].speeds[int(self.item[i])]), speed_up=climb)

    def step(self, dt: float) -> bool:
        flying = (self.phase == int(Phase.MISSION)) | (self.phase == int(Phase.TAKEOFF))
        mission = np.flatnonzero(self._sliding & flying)
        for i in mission:
            self._advance(int(i), dt)
        return super().step(dt)

    def _step_one(self, i: int, dist: float, speed: float, dt: float) -> None:
        if self.phase[i] in (Phase.MISSION, Phase.TAKEOFF) and self._sliding[i]:
            return  # the target is still on its way to the waypoint or the altitude
        super()._step_one(i, dist, speed, dt)


def leash_navigator(vehicles) -> callable:
    """A navigator factory for ``fly(..., navigator=)`` that flies only ``vehicles`` (indices) on a
    leash."""
    return lambda fleet: LeashNavigator(fleet, vehicles=vehicles)


__all__ = [
    "ARDUCOPTER_BRAKING",
    "LeashLeg",
    "LeashNavigator",
    "WPNAV_FIELDS",
    "arducopter_overrides",
    "leash_length",
    "leash_navigator",
    "wpnav_overrides",
]
