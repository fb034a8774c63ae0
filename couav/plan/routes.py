"""Timed routes: every UAV's waypoints with times on one shared clock.

Between two waypoints a UAV flies a straight segment at constant speed (at most
the nominal one); equal consecutive positions are a wait. Before its first
waypoint a UAV holds its first position, after its last it holds the last.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from couav.errors import ValidationError

if TYPE_CHECKING:
    from couav.plan.verifier import Verification


@dataclass(frozen=True, eq=False)
class Route:
    """One UAV's waypoints as rows ``[t, x, y]`` (s, m, m), t non-decreasing."""

    waypoints: np.ndarray

    def __post_init__(self) -> None:
        w = np.array(self.waypoints, dtype=float)
        if w.ndim != 2 or w.shape[1] != 3 or len(w) == 0:
            raise ValidationError(
                f"route waypoints must be rows [t, x, y], got shape {w.shape}", "waypoints"
            )
        if not np.isfinite(w).all():
            raise ValidationError("route waypoints must be finite", "waypoints")
        w.setflags(write=False)
        object.__setattr__(self, "waypoints", w)

    @property
    def times(self) -> np.ndarray:
        return self.waypoints[:, 0]

    @property
    def xy(self) -> np.ndarray:
        return self.waypoints[:, 1:]

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.xy, axis=0), axis=1).sum())

    @property
    def end_time(self) -> float:
        return float(self.waypoints[-1, 0])

    def position(self, t: np.ndarray | float) -> np.ndarray:
        """Positions at times ``t`` (held before the first and after the last waypoint)."""
        t = np.asarray(t, float)
        return np.stack(
            [np.interp(t, self.times, self.xy[:, 0]), np.interp(t, self.times, self.xy[:, 1])],
            axis=-1,
        )


@dataclass(frozen=True, eq=False)
class TimedRoutes:
    """The fleet's routes on one clock; index i is UAV i."""

    routes: tuple[Route, ...]

    def __post_init__(self) -> None:
        if not self.routes:
            raise ValidationError("need at least one route", "routes")
        object.__setattr__(self, "routes", tuple(self.routes))

    def __len__(self) -> int:
        return len(self.routes)

    def __getitem__(self, i: int) -> Route:
        return self.routes[i]

    def __iter__(self):
        return iter(self.routes)

    @property
    def lengths(self) -> np.ndarray:
        return np.array([r.length for r in self.routes])

    @property
    def longest_m(self) -> float:
        """The paper's objective: the longest distance any UAV flies."""
        return float(self.lengths.max())

    @property
    def duration_s(self) -> float:
        return max(r.end_time for r in self.routes)

    def breakpoints(self) -> np.ndarray:
        """Every time at which some UAV changes segment, sorted and unique."""
        return np.unique(np.concatenate([r.times for r in self.routes]))

    def positions(self, t: np.ndarray) -> np.ndarray:
        """Positions of all UAVs at times ``t``: shape (len(t), m, 2)."""
        return np.stack([r.position(t) for r in self.routes], axis=1)

    @classmethod
    def from_stations(cls, stations: np.ndarray, speed: float) -> TimedRoutes:
        """Synchronised steps: ``stations[s, j]`` is UAV j's position at step s.

        Every UAV leaves station s and reaches s+1 at the same moments; the step
        lasts as long as the longest move at ``speed`` and shorter moves are flown
        slower. Linear relative motion within a step is what makes the links
        checkable at the stations alone.
        """
        st = np.asarray(stations, float)
        if st.ndim != 3 or st.shape[2] != 2 or len(st) < 1:
            raise ValidationError(
                f"stations must have shape (steps, m, 2), got {st.shape}", "stations"
            )
        step = (
            np.linalg.norm(np.diff(st, axis=0), axis=2).max(axis=1) if len(st) > 1 else np.zeros(0)
        )
        t = np.concatenate([[0.0], np.cumsum(step / speed)])
        return cls(tuple(Route(np.column_stack([t, st[:, j, :]])) for j in range(st.shape[1])))

    def as_lists(self) -> list[list[list[float]]]:
        """For JSON: per UAV a list of [t, x, y]."""
        return [[[float(v) for v in row] for row in r.waypoints] for r in self.routes]


@dataclass(frozen=True, eq=False)
class Plan:
    """A planner's answer: routes, their verification, and the proved bound beside them."""

    algo: str
    routes: TimedRoutes
    verification: Verification
    lower_bound_m: float
    seconds: float = 0.0
    notes: dict = field(default_factory=dict)

    @property
    def verified(self) -> bool:
        return bool(self.verification.ok)

    @property
    def longest_route_m(self) -> float:
        return self.routes.longest_m

    @property
    def duration_s(self) -> float:
        return self.routes.duration_s
