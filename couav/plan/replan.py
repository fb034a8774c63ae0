"""Replanning in flight: from where the UAVs are to the targets not yet visited."""

from __future__ import annotations

import numpy as np
import shapely

from couav.errors import ValidationError
from couav.plan.planners import plan
from couav.plan.problem import PlanningProblem
from couav.plan.routes import Plan, TimedRoutes


def visited_by(problem: PlanningProblem, routes: TimedRoutes, t: float) -> np.ndarray:
    """Which targets the routes have passed (within tolerance) by time ``t``."""
    pts = shapely.points(problem.points)
    seen = np.zeros(problem.n_points, bool)
    for r in routes:
        k = int(np.searchsorted(r.times, t, side="right"))
        xy = np.vstack([r.xy[:k], r.position(t)[None]]) if k else r.position(t)[None]
        geom = shapely.Point(xy[0]) if len(xy) == 1 else shapely.LineString(xy)
        seen |= shapely.distance(pts, geom) <= problem.tolerance * (1 + 1e-9) + 1e-9
    return seen


def replan(
    problem: PlanningProblem, positions: np.ndarray, visited: np.ndarray, algo: str = "best"
) -> tuple[Plan, PlanningProblem, np.ndarray]:
    """A new verified plan from ``positions`` (m, 2) over the unvisited targets.

    Returns the plan, the sub-problem it solves, and the original indices of
    its targets. The UAVs must be connected where they are (fleet mode) or the
    plan fails with a clear error.
    """
    visited = np.asarray(visited, bool)
    if visited.shape != (problem.n_points,):
        raise ValidationError(
            f"need one visited flag per target ({problem.n_points}), got shape {visited.shape}",
            "visited",
        )
    left = np.flatnonzero(~visited)
    if len(left) == 0:
        raise ValidationError("every target has been visited; nothing to replan", "visited")
    pos = np.asarray(positions, float)
    if pos.shape != (problem.n_uavs, 2) or not np.isfinite(pos).all():
        raise ValidationError(
            f"need finite [x, y] for each of the {problem.n_uavs} UAVs, got shape {pos.shape}",
            "positions",
        )
    if problem.connectivity == "fleet" and problem.n_uavs > 1:
        from couav.plan.best import tree_links

        if tree_links(pos, problem.comm_range) is None:
            raise ValidationError(
                "the UAVs are not connected where they are; regroup before replanning", "positions"
            )
    sub = problem.with_points(problem.points[left], starts=np.asarray(positions, float))
    return plan(sub, algo), sub, left
