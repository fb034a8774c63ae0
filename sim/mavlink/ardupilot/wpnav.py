"""How a simulated ArduCopter moves: AC_WPNav's leash legs and the behaviours built on them.

Every waypoint ArduCopter 4.0 flies (a GUIDED destination, an AUTO waypoint, the legs of RTL,
a take-off) is a leg of :class:`couav.energy.model.leash.LeashLeg`, the same sliding target the
flight model re-flies the field logs with: the target starts where the position controller's
target is, runs ahead of the vehicle on the leash at WPNAV_SPEED (WPNAV_SPEED_UP/DN
vertically) with WPNAV_ACCEL, and the vehicle follows with the square-root position
controller. A leg is reached when its target is at the end and the vehicle within
WPNAV_RADIUS, or, for a "fast" waypoint, as soon as the target is at the end.

Behaviours share :class:`sim.mavlink.autopilot.Behaviour`'s contract (``start``, ``update`` ->
done) with the PX4 logic; ``cop`` is the :class:`~sim.mavlink.ardupilot.copter.ArduCopter`.
"""

from __future__ import annotations

import math

import numpy as np

from couav.energy.model.leash import LeashLeg
from sim.mavlink.autopilot import Behaviour


class WpNav:
    """AC_WPNav's speeds for one vehicle: the WPNAV_* parameters, or what DO_CHANGE_SPEED set
    until the next mode that (re)initialises waypoint navigation."""

    def __init__(self, cop) -> None:
        self.cop = cop
        self.speed_h = cop.p("WPNAV_SPEED") / 100.0
        self.speed_up = cop.p("WPNAV_SPEED_UP") / 100.0
        self.speed_down = cop.p("WPNAV_SPEED_DN") / 100.0

    def init(self, speed_h: float | None = None) -> None:
        """wp_and_spline_init: back to the parameters (RTL may fly at its own speed)."""
        p = self.cop.p
        self.speed_h = speed_h if speed_h else p("WPNAV_SPEED") / 100.0
        self.speed_up = p("WPNAV_SPEED_UP") / 100.0
        self.speed_down = p("WPNAV_SPEED_DN") / 100.0

    def leg(self, dest, stop: bool = True) -> LeashLeg:
        cop, p = self.cop, self.cop.p
        return LeashLeg(
            cop.controller_target(),
            dest,
            cop.body.velocity,
            speed_h=max(self.speed_h, 0.2),  # AC_WPNav's WPNAV_WP_SPEED_MIN, 20 cm/s
            speed_up=max(self.speed_up, 0.1),
            speed_down=max(self.speed_down, 0.1),
            accel_h=max(p("WPNAV_ACCEL") / 100.0, 0.5),  # WPNAV_ACCEL_MIN, 50 cm/s/s
            accel_z=max(p("WPNAV_ACCEL_Z") / 100.0, 0.5),
            kp=max(p("PSC_POSXY_P"), 0.1),
            stop=stop,
        )

    def fly(self, target) -> None:
        """Hand the controller a target at the speeds of the leg being flown."""
        self.cop.body.goto(
            target, speed_h=self.speed_h, speed_up=self.speed_up, speed_down=self.speed_down
        )


class WpLeg(Behaviour):
    """Fly one leg to ``dest``; done when reached (see the module docstring)."""

    def __init__(self, dest, stop: bool = True) -> None:
        self.dest = np.asarray(dest, float)
        self.stop = stop
        self.leg: LeashLeg | None = None

    def start(self, cop) -> None:
        self.leg = cop.wpnav.leg(self.dest, self.stop)
        cop.wpnav.fly(self.leg.origin if self.leg.sliding else self.dest)

    def update(self, cop, dt) -> bool:
        leg = self.leg
        if leg.sliding:
            cop.wpnav.fly(leg.advance(cop.pos, cop.body.velocity, dt))
            return False
        if not self.stop:
            return True
        return float(np.linalg.norm(cop.pos - self.dest)) <= cop.p("WPNAV_RADIUS") / 100.0

    @property
    def target(self) -> np.ndarray:
        return self.dest


class Hover(Behaviour):
    """Hold position: at ``at``, or where braking ends; for ``seconds`` (None: until replaced)."""

    def __init__(self, at=None, seconds: float | None = None) -> None:
        self.at = None if at is None else np.asarray(at, float)
        self.seconds = seconds
        self.elapsed = 0.0

    def start(self, cop) -> None:
        if self.at is None:
            cop.body.hold()
        else:
            cop.wpnav.fly(self.at)

    def update(self, cop, dt) -> bool:
        self.elapsed += dt
        return self.seconds is not None and self.elapsed >= self.seconds


class CopterClimb(Behaviour):
    """A user take-off (LOITER, POSHOLD): straight up at PILOT_SPEED_UP to ``alt`` (local)."""

    def __init__(self, alt: float) -> None:
        self.alt = alt

    def start(self, cop) -> None:
        p = cop.pos
        self.top = np.array([p[0], p[1], self.alt])
        cop.body.goto(
            self.top,
            speed_h=cop.wpnav.speed_h,
            speed_up=max(cop.p("PILOT_SPEED_UP"), 10) / 100.0,
            speed_down=cop.wpnav.speed_down,
        )

    def update(self, cop, dt) -> bool:
        return abs(cop.pos[2] - self.alt) < 0.3

    @property
    def target(self) -> np.ndarray:
        return self.top


class CopterTakeoff(Behaviour):
    """An autopilot take-off (GUIDED's NAV_TAKEOFF, AUTO's NAV_TAKEOFF item): a vertical leash
    leg to ``alt`` (local) over where the vehicle stands; it is taking off until reached."""

    def __init__(self, alt: float) -> None:
        self.alt = alt
        self.leg: WpLeg | None = None

    def start(self, cop) -> None:
        p = cop.pos
        self.leg = WpLeg(np.array([p[0], p[1], self.alt]))
        self.leg.start(cop)

    def update(self, cop, dt) -> bool:
        if not self.leg.update(cop, dt):
            return False
        cop.takeoff_done()
        return True

    @property
    def target(self) -> np.ndarray:
        return self.leg.dest


class CopterLand(Behaviour):
    """ArduCopter's landing (LAND, RTL, a mission's NAV_LAND): hold position while descending at
    LAND_SPEED_HIGH (0: WPNAV_SPEED_DN) above LAND_ALT_LOW, then at LAND_SPEED; done on the
    ground (the caller disarms)."""

    def __init__(self) -> None:
        self._high: bool | None = None

    def start(self, cop) -> None:
        cop.landing()
        self._retarget(cop)

    def _retarget(self, cop) -> None:
        p = cop.p
        high = cop.pos[2] - cop.home_local[2] > max(p("LAND_ALT_LOW"), 100) / 100.0
        if high != self._high:
            self._high = high
            fast = p("LAND_SPEED_HIGH") if p("LAND_SPEED_HIGH") > 0 else p("WPNAV_SPEED_DN")
            slow = max(abs(p("LAND_SPEED")), 30)  # LAND_SPEED's documented minimum, 30 cm/s
            cop.body.land(max(fast, slow) / 100.0 if high else slow / 100.0)

    def update(self, cop, dt) -> bool:
        if cop.body.on_ground:
            return True
        self._retarget(cop)
        return False


class VelocityTarget(Behaviour):
    """GUIDED's velocity control: a target kept ahead of the vehicle so the position controller
    flies at that velocity; stops (brakes to a hover) when no new target came for 3 s."""

    LOOKAHEAD_S = 2.0
    TIMEOUT_S = 3.0  # GUIDED_POSVEL_TIMEOUT_MS

    def __init__(self, velocity, wall: float) -> None:
        self.velocity = np.asarray(velocity, float)
        self.at_wall = wall
        self.stopped = False

    def start(self, cop) -> None:
        self.update(cop, 0.0)

    def update(self, cop, dt) -> bool:
        if self.stopped:
            return False
        if cop.wall() - self.at_wall > self.TIMEOUT_S:
            self.stopped = True
            cop.body.hold()
            return False
        v = self.velocity
        target = cop.pos + v * max(self.LOOKAHEAD_S, float(np.linalg.norm(v)))
        target[2] = max(target[2], cop.home_local[2] - 1.0)
        cop.body.goto(
            target,
            speed_h=max(math.hypot(v[0], v[1]), 0.05),
            speed_up=max(v[2], 0.05),
            speed_down=max(-v[2], 0.05),
        )
        return False


class PosVelTarget(Behaviour):
    """GUIDED's position-velocity control (ModeGuided::posvel_control_run, 4.0), a target with
    both set (a trajectory's point): between updates the position target moves on at the velocity
    target, which is also fed forward to the controller; with no new target for 3 s the velocity
    is zeroed and it holds the last position target."""

    TIMEOUT_S = 3.0  # GUIDED_POSVEL_TIMEOUT_MS

    def __init__(self, pos, velocity, wall: float) -> None:
        self.pos = np.asarray(pos, float)
        self.velocity = np.asarray(velocity, float)
        self.at_wall = wall

    def set(self, pos, velocity, wall: float) -> None:
        self.pos = np.asarray(pos, float)
        self.velocity = np.asarray(velocity, float)
        self.at_wall = wall

    def start(self, cop) -> None:
        self.update(cop, 0.0)

    def update(self, cop, dt) -> bool:
        if cop.wall() - self.at_wall > self.TIMEOUT_S:
            self.velocity = np.zeros(3)
        self.pos = self.pos + self.velocity * dt
        v = self.velocity
        cop.body.goto(
            self.pos,
            # the controller's limits are WPNAV's; a faster feed-forward is flown as it is
            speed_h=max(cop.wpnav.speed_h, math.hypot(v[0], v[1])),
            speed_up=max(cop.wpnav.speed_up, v[2]),
            speed_down=max(cop.wpnav.speed_down, -v[2]),
            velocity=v,
        )
        return False

    @property
    def target(self) -> np.ndarray:
        return self.pos


__all__ = [
    "WpNav",
    "WpLeg",
    "Hover",
    "CopterClimb",
    "CopterTakeoff",
    "CopterLand",
    "VelocityTarget",
    "PosVelTarget",
]
