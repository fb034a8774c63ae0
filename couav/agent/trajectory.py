"""Flying a timed trajectory on the fleet's clock: where to be now, how the fleet keeps together.

A trajectory is a UAV's timed route (``[t, east, north]`` rows, seconds from its start, at one
altitude). Every member of a task starts its own at the same moment (the step barrier before it
releases them together) and, at every tick, streams the point and velocity of its timeline at the
fleet's *reference time* to its autopilot (:meth:`couav.agent.autopilot.Autopilot.follow`).

Soft synchronisation, without a coordinator: each member measures its own *lag* (how many seconds
of its timeline it is behind the reference, from its position along the timeline's direction).
Its :class:`ReferenceClock` runs with the clock while the lag is within ``tolerance_s`` and slows
beyond it (stopping at twice the tolerance) until its UAV has caught up; and no member's reference
runs ahead of another's (:class:`couav.agent.step_sync.TimelineSync`), so when one slows, all do.
The formation is the plan's at every reference time, so slowing all together keeps it; only the
whole fleet arrives later.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from couav.errors import ValidationError

SLOW_SPEED = 0.3  # m/s: a timeline slower than this here gives no lag (a wait has no direction)
LAG_SPEED = 1.0  # m/s: a gap on a slower timeline counts as at this speed (metres matter there)


class TimedPath:
    """One UAV's trajectory: rows ``[t, east, north]`` in home's ENU frame, flown at ``alt``."""

    def __init__(self, points, alt: float) -> None:
        p = np.asarray(points, float)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
            raise ValidationError("a trajectory needs at least two rows [t, east, north]", "points")
        if not np.isfinite(p).all() or np.any(np.diff(p[:, 0]) < 0):
            raise ValidationError("a trajectory's rows must be finite, in time order", "points")
        self.t = p[:, 0] - p[0, 0]
        self.xy = p[:, 1:]
        self.alt = float(alt)

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    @property
    def end(self) -> np.ndarray:
        return np.array([*self.xy[-1], self.alt])

    def at(self, s: float, mean_over_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Point (east, north, up) and velocity at ``s`` seconds of the timeline: the instant's
        velocity, or with ``mean_over_s`` > 0 the one that carries the point straight to where the
        timeline is that much later. A setpoint carries the latter when the autopilot runs it on
        at its velocity until the next comes: into a stand the instant's, run on for the 2-7
        vehicle s between setpoints of a starved agent at 10x, carried the target metres past."""
        point = self._point(s)
        if mean_over_s > 1e-6:
            return point, (self._point(s + mean_over_s) - point) / mean_over_s
        s = min(max(s, 0.0), self.duration_s)
        k = min(int(np.searchsorted(self.t, s, side="right")), len(self.t) - 1)
        span = self.t[k] - self.t[k - 1] if k > 0 else 0.0
        v = (self.xy[k] - self.xy[k - 1]) / span if span > 1e-9 and s < self.duration_s else (0, 0)
        return point, np.array([v[0], v[1], 0.0])

    def _point(self, s: float) -> np.ndarray:
        s = min(max(s, 0.0), self.duration_s)
        return np.array(
            [np.interp(s, self.t, self.xy[:, 0]), np.interp(s, self.t, self.xy[:, 1]), self.alt]
        )

    def lag_s(self, s: float, position) -> float:
        """How far behind its timeline at ``s`` a UAV at ``position`` (ENU m) is, in seconds (< 0:
        ahead); 0 where the timeline hardly moves, and on a slow one the gap at ``LAG_SPEED`` (a
        metre behind at 0.3 m/s is not three seconds that matter)."""
        point, v = self.at(s)
        speed = math.hypot(v[0], v[1])
        if speed < SLOW_SPEED:
            return 0.0
        gap = point[:2] - np.asarray(position, float)[:2]
        return float(gap @ v[:2]) / (speed * max(speed, LAG_SPEED))


class ReferenceClock:
    """The fleet's reference time on a trajectory, from the members' lags (module docstring)."""

    def __init__(self, tolerance_s: float = 2.0) -> None:
        if not tolerance_s > 0:
            raise ValidationError(f"must be > 0, got {tolerance_s!r}", "tolerance_s")
        self.tolerance_s = tolerance_s
        self.s = 0.0  # reference time, s of the timeline
        self.rate = 1.0  # what the reference ran at in the last advance, others' bounds applied
        self.wanted = 1.0  # ... and what this member's own lag asked of it (what it publishes)
        self.held_s = 0.0  # how far the reference has fallen behind the clock
        self._last = 0.0  # the reference before the last advance (hold_to never goes below it)

    def rate_for(self, lags: Iterable[float]) -> float:
        worst = max(lags, default=0.0)
        return min(max(1.0 - (worst - self.tolerance_s) / self.tolerance_s, 0.0), 1.0)

    def hold_to(self, bound: float, elapsed: float) -> None:
        """Never beyond ``bound`` (another member's reference), never back; ``elapsed``: clock
        seconds since the start (what the reference would be had nothing slowed it). A cut
        reference slows ``rate`` by as much: the velocity fed forward at the old rate ran the UAV
        on past its held reference (twenty members at 10x: lags of -0.66 s, median)."""
        ran = self.s - self._last
        self.s = max(min(self.s, bound), self._last)
        if ran > 1e-9:
            self.rate *= (self.s - self._last) / ran
        self.held_s = max(elapsed - self.s, 0.0)

    def advance(self, dt: float, lags: Iterable[float]) -> float:
        """Move the reference on by ``dt`` clock seconds at the rate the worst lag allows."""
        self._last = self.s
        self.rate = self.wanted = self.rate_for(lags)
        self.s += self.rate * dt
        self.held_s += (1.0 - self.rate) * dt
        return self.s


__all__ = ["TimedPath", "ReferenceClock"]
