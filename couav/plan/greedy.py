"""The paper's baseline: nearest target first, the fleet as one rigid line.

The paper only says "nearest-neighbour-first strategy to guide the route of
the UAV fleet". Resolved here as: the fleet keeps a line formation (spacing
w, east-west); at each step, among the unvisited targets and the UAVs, the
closest (target, UAV) pair is chosen and the whole line translates so that
this UAV lands on the target. A rigid translation keeps every link, so the
plan is connected by construction. Targets passed on the way count as visited.
"""

from __future__ import annotations

import numpy as np

from couav.plan.base import Planner
from couav.plan.problem import PlanningProblem
from couav.plan.routes import TimedRoutes


def line_offsets(m: int, w: float) -> np.ndarray:
    return np.column_stack([(np.arange(m) - (m - 1) / 2) * w, np.zeros(m)])


def _passed(pts: np.ndarray, a: np.ndarray, b: np.ndarray, tol: float) -> np.ndarray:
    """Which points lie within tol of some segment a[j]-b[j]."""
    ab = b - a
    L2 = np.maximum((ab * ab).sum(axis=1), 1e-18)
    t = np.clip(((pts[:, None, :] - a[None]) * ab[None]).sum(axis=2) / L2[None], 0, 1)
    near = a[None] + t[..., None] * ab[None]
    return (np.linalg.norm(pts[:, None, :] - near, axis=2) <= tol).any(axis=1)


class GreedyPlanner(Planner):
    name = "greedy"

    def routes(self, problem: PlanningProblem) -> TimedRoutes:
        m, w, pts = problem.n_uavs, problem.comm_range, problem.points
        off = line_offsets(m, w * (1 - 1e-9))
        tol = problem.tolerance * 0.999
        unvisited = np.ones(len(pts), bool)
        if problem.free_start:
            first = int(np.argmin(np.linalg.norm(pts - problem.depot_xy, axis=1)))
            ref = pts[first] - off[0]
            stations = [ref + off]
        else:
            stations = [problem.starts.copy()]
            ref = problem.starts.mean(axis=0)
            stations.append(ref + off)
        while unvisited.any():
            here = ref + off
            idx = np.flatnonzero(unvisited)
            d = np.linalg.norm(pts[idx, None, :] - here[None], axis=2)
            i, j = np.unravel_index(np.argmin(d), d.shape)
            new_ref = pts[idx[i]] - off[j]
            unvisited[idx[_passed(pts[idx], here, new_ref + off, tol)]] = False
            unvisited[idx[i]] = False
            ref = new_ref
            stations.append(ref + off)
        if problem.return_to_depot:
            stations.append(np.repeat(problem.depot_xy[None], m, axis=0))
        return TimedRoutes.from_stations(np.array(stations), problem.speed)
