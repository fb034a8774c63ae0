"""The planning problem, validated once so that every planner can trust it.

Positions are local ENU metres (x east, y north). The fleet starts at ``starts``
(default: every UAV at the depot) and, if ``return_to_depot``, ends at the depot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from couav.errors import Problem, ValidationError, check_number, number_or_problem

Connectivity = Literal["fleet", "pairwise"]
CONNECTIVITY_MODES: tuple[str, ...] = ("fleet", "pairwise")


@dataclass(frozen=True, eq=False)
class PlanningProblem:
    """m UAVs with range ``comm_range`` must pass within ``tolerance`` of every point.

    ``connectivity='fleet'``: at every moment the graph of UAV pairs closer than
    ``comm_range`` is connected (one network). ``'pairwise'``: the paper's wording,
    every UAV is within range of at least one other (the fleet may split in groups).
    ``free_start``: the planner chooses where the fleet starts (the paper's costing,
    which has no depot); ``starts`` is then ignored.
    """

    points: np.ndarray
    n_uavs: int
    comm_range: float
    depot: tuple[float, float] = (0.0, 0.0)
    return_to_depot: bool = True
    connectivity: Connectivity = "fleet"
    tolerance: float = 0.5
    speed: float = 1.0
    starts: np.ndarray | None = field(default=None)
    free_start: bool = False

    def __post_init__(self) -> None:
        issues: list[Problem] = []
        pts = _as_points(self.points, "points", issues)
        if pts is not None:
            if len(pts) == 0:
                issues.append(Problem("points", "no target points"))
            else:
                _check_duplicates(pts, "points", issues)
        n_uavs = number_or_problem(self.n_uavs, "n_uavs", issues, lo=1, integer=True)
        comm_range = number_or_problem(
            self.comm_range, "comm_range", issues, lo=0, lo_open=True
        )  # m
        depot = None
        try:
            depot = tuple(float(v) for v in self.depot)
            if len(depot) != 2 or not all(math.isfinite(v) for v in depot):
                raise ValueError
        except (TypeError, ValueError, OverflowError):
            issues.append(Problem("depot", f"must be two finite numbers x,y, got {self.depot!r}"))
            depot = None
        if self.connectivity not in CONNECTIVITY_MODES:
            issues.append(
                Problem(
                    "connectivity",
                    f"must be one of {', '.join(CONNECTIVITY_MODES)}, got {self.connectivity!r}",
                )
            )
        tolerance = number_or_problem(self.tolerance, "tolerance", issues, lo=0)  # m
        speed = number_or_problem(self.speed, "speed", issues, lo=0, lo_open=True)  # m/s
        if not isinstance(self.free_start, bool):
            issues.append(Problem("free_start", f"must be true or false, got {self.free_start!r}"))
        if not isinstance(self.return_to_depot, bool):
            issues.append(
                Problem("return_to_depot", f"must be true or false, got {self.return_to_depot!r}")
            )
        starts = None
        if self.starts is not None:
            starts = _as_points(self.starts, "starts", issues)
            if starts is not None and n_uavs is not None and len(starts) != n_uavs:
                issues.append(
                    Problem("starts", f"need one start per UAV ({n_uavs}), got {len(starts)}")
                )
        if not issues and self.connectivity == "pairwise" and n_uavs < 2:
            issues.append(Problem("connectivity", "pairwise connectivity needs at least two UAVs"))
        if issues:
            raise ValidationError(issues)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "depot", depot)
        object.__setattr__(self, "n_uavs", n_uavs)
        object.__setattr__(self, "comm_range", comm_range)
        object.__setattr__(self, "tolerance", tolerance)
        object.__setattr__(self, "speed", speed)
        if starts is None:
            starts = np.repeat(np.asarray(depot, float)[None, :], n_uavs, axis=0)
        starts.setflags(write=False)
        object.__setattr__(self, "starts", starts)

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def m(self) -> int:
        return self.n_uavs

    @property
    def depot_xy(self) -> np.ndarray:
        return np.asarray(self.depot, float)

    @property
    def starts_at_depot(self) -> bool:
        return not self.free_start and bool(np.all(self.starts == self.depot_xy[None, :]))

    @property
    def chain_width(self) -> float:
        """Largest extent of a connected fleet: (m-1) links of length ``comm_range``."""
        return (self.n_uavs - 1) * self.comm_range

    def with_points(self, points: np.ndarray, starts: np.ndarray | None = None) -> PlanningProblem:
        """The same fleet on other targets (used by replanning)."""
        return PlanningProblem(
            points=points,
            n_uavs=self.n_uavs,
            comm_range=self.comm_range,
            depot=self.depot,
            return_to_depot=self.return_to_depot,
            connectivity=self.connectivity,
            tolerance=self.tolerance,
            speed=self.speed,
            starts=starts,
        )

    def paper_setting(self) -> PlanningProblem:
        """The paper's costing: no depot, the fleet starts and ends where the planner likes."""
        return PlanningProblem(
            points=self.points,
            n_uavs=self.n_uavs,
            comm_range=self.comm_range,
            depot=self.depot,
            return_to_depot=False,
            connectivity=self.connectivity,
            tolerance=self.tolerance,
            speed=self.speed,
            free_start=True,
        )


def _as_points(value: object, path: str, issues: list[Problem]) -> np.ndarray | None:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        issues.append(Problem(path, "must be a list of [x, y] pairs of numbers"))
        return None
    if arr.size == 0:
        return arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        issues.append(Problem(path, f"must be a list of [x, y] pairs, got shape {arr.shape}"))
        return None
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    for i in bad[:10]:
        issues.append(Problem(f"{path}[{i}]", f"must be finite numbers, got {arr[i].tolist()}"))
    if len(bad) > 10:
        issues.append(Problem(path, f"{len(bad) - 10} more non-finite points"))
    if len(bad):
        return None
    arr.setflags(write=False)
    return arr


def _check_duplicates(pts: np.ndarray, path: str, issues: list[Problem]) -> None:
    _, first, counts = np.unique(pts, axis=0, return_index=True, return_counts=True)
    dup_rows = np.flatnonzero(counts > 1)
    for r in dup_rows[:10]:
        i = int(first[r])
        j = [int(k) for k in np.flatnonzero((pts == pts[i]).all(axis=1)) if k != i]
        issues.append(Problem(f"{path}[{j[0]}]", f"duplicates {path}[{i}] {pts[i].tolist()}"))


def random_points(n: int, side: float, seed: int) -> np.ndarray:
    """The paper's instances: n points uniform in [0, side]^2, numpy ``default_rng(seed)``."""
    n = check_number(n, "n_points", lo=1, integer=True)
    side = check_number(side, "area", lo=0, lo_open=True)  # m
    return np.random.default_rng(seed).uniform(0.0, side, (n, 2))
