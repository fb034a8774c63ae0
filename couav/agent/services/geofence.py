"""Geofence keeping in flight: hold at the boundary, then the fence action.

The fences are the agent's own (its ``geofence`` parameter) and the running task's (sent with
the task). A target outside, or a straight leg that crosses outside, is refused before it flies
(:func:`couav.agent.commands.check_target`); this service watches what actually happens in
flight, whatever moves the UAV (an avoidance sidestep, the wind, a pilot's stick, a second
ground station): when the point where the UAV would stop, if told to now, lies outside a fence
(its velocity carried on for the agent's reaction time, then braked at ``accel_mps2``), it holds
there, inside. Once stopped, the fence action decides: ``resume`` (default) goes on with the
command when its straight way from here stays inside, else keeps holding; ``hold`` stays;
``land`` and ``rtl`` hand the UAV to that manoeuvre. A UAV already outside is the exception
monitor's: it brings it back inside (``geofence_breach``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from couav.agent.fence import Fence
from couav.agent.services.base import GO, Decision, Intent, Own, Peers
from couav.agent.services.config import GeofenceConfig
from couav.geo import LocalFrame

STOPPED_MPS = 0.5


class FenceKeeping:
    """The service (see the module docstring). ``fences()`` gives the fences in force and
    ``frame()`` the agent's frame (to turn positions into fence coordinates)."""

    name = "geofence"

    def __init__(
        self,
        config: GeofenceConfig,
        fences: Callable[[], Sequence[Fence]],
        frame: Callable[[], LocalFrame | None],
        accel_mps2: float,
    ) -> None:
        self.config = config
        self.fences = fences
        self.frame = frame
        self.accel = accel_mps2
        self.holding = False
        self.acted = False

    def _outside(
        self, frame: LocalFrame, p: np.ndarray, home_alt: float
    ) -> tuple[Fence, str] | None:
        lat, lon, alt = frame.to_geodetic(float(p[0]), float(p[1]), float(p[2]))
        rel = float(alt) - home_alt
        for f in self.fences():
            m = f.margin(float(lat), float(lon))
            if m < 0:
                return f, f"{-m:.1f} m beyond its edge"
            if rel > f.ceiling_m:
                return f, f"{rel - f.ceiling_m:.1f} m above its ceiling {f.ceiling_m:g} m"
        return None

    def stopping_point(self, own: Own, intent: Intent | None = None) -> np.ndarray:
        """Where the UAV would stop if it were told at the next look: its velocity carried on
        for that reaction time (and the speed it may still gain in it), then braked. What its
        own command asks does not count: the command's way is inside (checked when it was
        accepted) and ends where the command does. So a go-to's
        look-ahead along its leg stops at its target (a UAV heading for a target near the
        fence's edge is not held short of it), and of a trajectory's only what goes beyond its
        velocity counts (the trajectory slows to its end itself); what carries the UAV off its
        command (a sidestep, the wind, a push) is braked in full."""
        # a hold decided now must do until the next decision could act: two status periods
        # (this one and the next look) and the command's way to the autopilot
        react = 2.0 * own.period_s + own.command_lag_s
        v = own.vel.copy()
        moving = intent is not None and intent.moving and intent.target is not None
        if moving and intent.kind == "follow" and intent.velocity is not None:
            w = np.asarray(intent.velocity[:2], float)
            ws = math.hypot(w[0], w[1])
            along = float(v[:2] @ w) / ws if ws > STOPPED_MPS else 0.0
            if along > 0.0:  # the part along its trajectory is the trajectory's own
                v[:2] -= w / ws * min(along, ws)
        out = own.pos + v * react
        vh = math.hypot(v[0], v[1])
        if vh > 1e-6:
            # it may still be gaining speed for a reaction time before the hold reaches it
            vb = vh + self.accel * react
            out[:2] += (
                v[:2] / vh * (self.accel * react * react / 2.0 + vb * vb / (2.0 * self.accel))
            )
        if abs(v[2]) > 1e-6:
            out[2] += math.copysign(v[2] * v[2] / (2.0 * self.accel), v[2])
        if moving and intent.kind == "goto":
            leg = intent.target[:2] - own.pos[:2]
            dist = math.hypot(leg[0], leg[1])
            if dist > 1e-6:
                u = leg / dist
                off = out[:2] - own.pos[:2]
                along = float(off @ u)
                if along > dist:  # its position controller arrives: the stop is the target
                    out[:2] = own.pos[:2] + (off - along * u) + dist * u
        return out

    def decide(self, own: Own, peers: Peers, intent: Intent, now: float) -> Decision:
        frame = self.frame()
        if not own.in_air or frame is None or not self.fences() or not intent.steerable:
            self.holding = False
            return GO
        home_alt = frame.origin.alt
        if self._outside(frame, own.pos, home_alt) is not None:
            self.holding = False
            return GO  # outside already: the exception monitor brings it back
        stop = self.stopping_point(own, intent)
        out = self._outside(frame, stop, home_alt)
        if out is not None and not self.holding:
            self.holding, self.acted = True, False
            fence, how = out
            return Decision(
                "hold",
                self.name,
                f"it would stop {how} ({fence.describe()}): holding inside",
                point=own.pos.copy(),
                data={"fence": fence.describe()},
            )
        if not self.holding:
            return GO
        if math.hypot(own.vel[0], own.vel[1]) > STOPPED_MPS:
            return Decision("hold", self.name, "braking inside the geofence", point=own.pos.copy())
        action = self.config.action
        way_in = intent.target is not None and self._way_inside(frame, own.pos, intent.target)
        if action == "resume" and way_in:
            self.holding = False
            return GO
        if action in ("land", "rtl") and not self.acted:
            self.acted = True
            return Decision(
                "fence", self.name, f"held at the geofence: {action}", data={"action": action}
            )
        if not way_in:  # the command can never go on: it ends (refused), the UAV stays inside
            return Decision(
                "hold",
                self.name,
                "held at the geofence: its command leads outside",
                point=own.pos.copy(),
                data={"final": True},
            )
        return Decision(
            "hold",
            self.name,
            "held at the geofence (the fence action is hold)",
            point=own.pos.copy(),
        )

    def _way_inside(self, frame: LocalFrame, a: np.ndarray, b: np.ndarray) -> bool:
        pa = frame.point(float(a[0]), float(a[1]), float(a[2]))
        pb = frame.point(float(b[0]), float(b[1]), float(b[2]))
        home_alt = frame.origin.alt
        return all(f.leg_inside(pa, pb) and pb.alt - home_alt <= f.ceiling_m for f in self.fences())
