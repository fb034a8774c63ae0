"""How a vehicle type flies a commanded path: the part of its motion that is not a controller limit.

A vehicle's motion is what a simulation gets wrong first (where and how fast it flies), so it is a
model with parameters that the energy diagnosis measures on flights and the re-simulation flies.
Those parameters live in three groups of the vehicle type, each where the code that flies it reads
it; :data:`MOTION_FIELDS` names them all (the diagnosis fits them, a model file carries them):

- ``limits``: the position controller's limits: ``accel_h_mps2`` (horizontal acceleration),
  ``accel_z_mps2`` (vertical), ``speed_up_mps`` / ``speed_down_mps`` (climb and descent speeds),
  ``land_speed_mps`` (the last part of a landing).
- ``nav``: ``acceptance_radius_m`` (a waypoint counts as reached inside it).
- ``motion`` (:class:`MotionProfile`, below): what the navigator adds on top of the controller.

The interface the navigator honours (``couav.energy.model.navigator``):

- ``cruise_speed_factor``: every leg is flown at its commanded speed (or the type's
  ``limits.speed_h_mps`` when none is commanded) times this, clipped to ``limits.max_speed_h_mps``:
  what an autopilot really reaches (ArduCopter's WPNAV_SPEED is a ceiling it rarely meets).
- ``dwell_s``: added to the hold of every stop (a waypoint with a hold, the last one, or every
  waypoint when not passing through): how long a vehicle really stays after it has arrived.
- ``pass_through``: True: a waypoint without a hold is flown through, turning at a corner speed
  that the horizontal acceleration limit allows (PX4 and ArduCopter missions); False: the vehicle
  stops at every waypoint (a go-to per point, as an agent flying one action at a time commands).
- ``corner_accel_factor``: the share of the horizontal acceleration limit a turn through a
  waypoint may use sideways (PX4's MPC_XY_TRAJ_P): the corner speed is
  ``sqrt(factor * accel_h * acceptance_radius * tan(alpha / 2))`` (``corner.py``).
- ``jerk_limited_braking``: False: a stop is braked for with the square-root controller on the
  distance alone (ArduPilot's sqrt_controller at ``accel_h``), which the jerk-limited reference
  follows late: the vehicle passes the point at 1-2.5 m/s, overshoots it by 0.7-3 m at 4-10 m/s
  and comes back when that is outside the acceptance radius. True: no faster than the speed from
  which a braking at ``accel_h`` that sets in as late as the jerk-limited reference follows
  (``1 / controller.vel_shape_gain``) stops at the point, ``v lag + v^2 / 2 a = d`` (the form of
  PX4's ``computeMaxSpeedFromDistance``): it stops there, as a trajectory planned to rest does.
- ``unshaped_braking``: True: that braking sets in as late as an acceleration limited by
  ``limits.jerk_mps3`` turns, ``2 accel_h / jerk`` (PX4's own form of the lag), for an autopilot
  whose velocity demand is not shaped (ArduCopter's AC_PosControl, ``leash.py``); False: as late
  as couav's shaped reference follows. The cap holds against the target, and a leash-flown
  target slides only a leash ahead, so the lag also sets an ArduCopter leg's speed: the field logs
  re-flown with 1 / vel_shape_gain (0.5 s) took 1.1-1.4 % longer than flown, with 2 a / jerk
  (0.4 s) 0.2-0.3 % (bench/fidelity.py).
- ``takeoff_speed_mps``: climb speed of the take-off (None: ``limits.speed_up_mps``).
- ``land_speed_high_mps`` above ``land_alt_low_m``: a two-stage landing (ArduCopter LAND_SPEED_HIGH
  and LAND_ALT_LOW, PX4 MPC_LAND_ALT1); None: the whole descent at ``limits.land_speed_mps``.

The defaults fly as couav always has: commanded speed, no dwell, through waypoints without a hold,
take-off at the climb limit, landing at ``land_speed_mps``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MotionProfile:
    """The navigator's part of a vehicle type's motion (see the module docstring)."""

    cruise_speed_factor: float = 1.0  # flown cruise speed / commanded speed
    dwell_s: float = 0.0  # s: added to the hold of every stop
    pass_through: bool = True  # a waypoint without a hold is flown through (False: stop at it)
    corner_accel_factor: float = 0.5  # lateral acceleration in a turn / accel_h (MPC_XY_TRAJ_P)
    jerk_limited_braking: bool = False  # brake for a stop as a jerk-limited profile (no overshoot)
    unshaped_braking: bool = False  # that braking's lag 2 accel_h / jerk, not 1 / vel_shape_gain
    takeoff_speed_mps: float | None = None  # None: limits.speed_up_mps
    land_speed_high_mps: float | None = None  # above land_alt_low_m; None: limits.land_speed_mps
    land_alt_low_m: float = 10.0


# every vehicle-type field (dotted path) that is part of the motion: what the diagnosis may fit
MOTION_FIELDS = (
    "motion.cruise_speed_factor",
    "motion.dwell_s",
    "motion.pass_through",
    "motion.corner_accel_factor",
    "motion.jerk_limited_braking",
    "motion.unshaped_braking",
    "motion.takeoff_speed_mps",
    "motion.land_speed_high_mps",
    "motion.land_alt_low_m",
    "limits.accel_h_mps2",
    "limits.accel_z_mps2",
    "limits.speed_up_mps",
    "limits.speed_down_mps",
    "limits.land_speed_mps",
    "nav.acceptance_radius_m",
)

__all__ = ["MotionProfile", "MOTION_FIELDS"]
