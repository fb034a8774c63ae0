"""What the services see of a UAV: where it is, how it moves, where it was sent."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Leg:
    """A commanded straight move: from ``start`` to ``target`` (ENU m) at ``speed`` (m/s)."""

    start: np.ndarray
    target: np.ndarray
    speed: float

    def planned_velocity(self, pos: np.ndarray) -> np.ndarray:
        d = self.target - pos
        n = float(np.linalg.norm(d[:2]))
        if n < 0.5:
            return np.zeros(3)
        v = np.zeros(3)
        v[:2] = d[:2] / n * self.speed
        return v


@dataclass(frozen=True)
class UAVState:
    """One UAV now: position and velocity in the services' common ENU frame (m, m/s)."""

    uav_id: str
    pos: np.ndarray
    vel: np.ndarray
    leg: Leg | None = None  # the move it is commanded to make, if any
    held: bool = False  # the services hold it now
    vt: float | None = None  # vehicle time of this state, s (the autopilot's clock)

    def position_at(self, t: float, moving: bool = True) -> np.ndarray:
        """Where it will be after ``t`` s: along its leg (stopping at the target) if it has one,
        else straight on at its velocity; where it is when not ``moving``."""
        if not moving:
            return self.pos
        if self.leg is None:
            return self.pos + self.vel * t
        d = self.leg.target - self.pos
        dist = float(np.linalg.norm(d))
        if dist < 1e-9:
            return self.pos
        travel = min(dist, self.leg.speed * t)
        return self.pos + d / dist * travel

    @property
    def moving_velocity(self) -> np.ndarray:
        """The velocity it will have when moving: its leg's when it has one (a held UAV is at
        rest)."""
        return self.leg.planned_velocity(self.pos) if self.leg is not None else self.vel
