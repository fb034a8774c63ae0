"""A timed trajectory: where a UAV should be at each instant of its fleet's clock.

A plan is timed routes (``couav.plan``: ``[t, x, y]`` per UAV, checked for connectivity at every
instant if every UAV keeps to its timeline). Flown as a trajectory, the UAV's position controller
is given, at every instant, the point of its timeline and the timeline's velocity there (fed
forward: ``FleetModel.goto(..., velocity=)``), as the agent streams them to its autopilot. Between
points the timeline is a straight segment at constant speed; before its first point it waits at
it, after its last it stays at it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from couav.errors import ValidationError


@dataclass(frozen=True, eq=False)
class Timeline:
    """Rows ``[t, east, north, up]`` (s from the trajectory's start, ENU m), t non-decreasing."""

    points: np.ndarray

    def __post_init__(self) -> None:
        p = np.array(self.points, dtype=float)
        if p.ndim != 2 or p.shape[1] != 4 or len(p) == 0:
            raise ValidationError(
                f"a timeline is rows [t, east, north, up], got shape {p.shape}", "points"
            )
        if not np.isfinite(p).all():
            raise ValidationError("a timeline's numbers must be finite", "points")
        if np.any(np.diff(p[:, 0]) < 0):
            raise ValidationError("a timeline's times must not go backwards", "points")
        p.setflags(write=False)
        object.__setattr__(self, "points", p)

    @property
    def duration_s(self) -> float:
        return float(self.points[-1, 0] - self.points[0, 0])

    @property
    def start(self) -> np.ndarray:
        return self.points[0, 1:].copy()

    @property
    def end(self) -> np.ndarray:
        return self.points[-1, 1:].copy()

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The point and the velocity (ENU m, m/s) at time ``t`` of the timeline."""
        p = self.points
        if t <= p[0, 0] or len(p) == 1:
            return p[0, 1:].copy(), np.zeros(3)
        if t >= p[-1, 0]:
            return p[-1, 1:].copy(), np.zeros(3)
        k = int(np.searchsorted(p[:, 0], t, side="right")) - 1
        a, b = p[k], p[k + 1]
        dt = b[0] - a[0]
        if dt <= 0:
            return b[1:].copy(), np.zeros(3)
        v = (b[1:] - a[1:]) / dt
        return a[1:] + v * (t - a[0]), v


__all__ = ["Timeline"]
