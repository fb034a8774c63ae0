"""A proved lower bound on the longest route (proof in docs/planning.md).

Two facts carry it.

1. Reach. When target p is covered by UAV c (within tolerance tol), the link
   graph is connected, so ordering the UAVs by hop distance from c, the i-th
   one (i = 0..m-1) is within ``tol + i*w`` of p. In pairwise mode only
   i = 0 and i = 1 (c's partner) are guaranteed.
2. Widths. A closed curve is at least as long as the perimeter of its convex
   hull, and for a convex polygon K and N equally spaced directions
   ``sum_k 2*width_K(theta_k) <= C_N * perimeter(K)`` with
   ``C_N = max_a sum_k |cos(a - theta_k)|`` (each edge e contributes
   ``|e| * sum_k |cos(angle_e - theta_k)|`` to the left side). An open curve
   is at least half its hull's perimeter and at least every width.

A route through the depot f reaches, in direction u, at least
``max(f.u, max_p p.u - R)``, and at least as low as ``min(f.u, min_p p.u + R)``,
when it passes within R of every target; by fact 1, summing over UAVs, the
reaches in each direction are at least those of levels R_i = tol + i*w. The
bound on the sum of route lengths, divided by m, bounds the longest one.

For at most five targets the mean-reach tour bound (reach_tour.py) is added,
computed exactly by enumerating the orders.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from couav.plan.problem import PlanningProblem

N_DIRECTIONS = 720
REACH_TOUR_IN_BOUND_MAX_POINTS = 5  # 60 orders, a few tens of ms


@lru_cache(maxsize=8)
def width_constant(n_dir: int) -> float:
    """An upper bound on max_a sum_k |cos(a - k*pi/N)| (grid max plus its Lipschitz margin)."""
    grid = 4000
    a = np.linspace(0.0, math.pi / n_dir, grid + 1)
    theta = np.arange(n_dir) * math.pi / n_dir
    s = np.abs(np.cos(a[:, None] - theta[None, :])).sum(axis=1)
    # d/da of the sum is at most n_dir in magnitude; grid step is pi/(n_dir*grid)
    return float(s.max() + n_dir * (math.pi / (n_dir * grid)) / 2)


def _directions(n_dir: int) -> np.ndarray:
    theta = np.arange(n_dir) * math.pi / n_dir
    return np.column_stack([np.cos(theta), np.sin(theta)])


def level_widths(
    points: np.ndarray, radius: float, fixed: np.ndarray, n_dir: int = N_DIRECTIONS
) -> np.ndarray:
    """Least width, per direction, of a curve through every ``fixed`` point passing within
    ``radius`` of every point."""
    u = _directions(n_dir)
    proj = points @ u.T  # (n, N)
    hi, lo = proj.max(axis=0) - radius, proj.min(axis=0) + radius
    if len(fixed):
        f = fixed @ u.T
        return np.maximum(f.max(axis=0), hi) - np.minimum(f.min(axis=0), lo)
    return np.maximum(hi - lo, 0.0)


def closed_bound(widths: np.ndarray) -> float:
    """Least length of a closed curve with at least these widths."""
    return float(2.0 * widths.sum() / width_constant(len(widths)))


def open_bound(widths: np.ndarray) -> float:
    """Least length of an open curve with at least these widths."""
    return float(max(widths.sum() / width_constant(len(widths)), widths.max(initial=0.0)))


def reach_levels(problem: PlanningProblem) -> list[float]:
    """Fact 1: how close the i-th nearest UAV is guaranteed to come to each target."""
    tol, w, m = problem.tolerance, problem.comm_range, problem.n_uavs
    if problem.connectivity == "pairwise":
        return [tol, tol + w]
    return [tol + i * w for i in range(m)]


@dataclass(frozen=True)
class LowerBound:
    value_m: float
    parts: dict = field(default_factory=dict)


def lower_bound(problem: PlanningProblem, n_dir: int = N_DIRECTIONS) -> LowerBound:
    """Largest of the proved bounds that apply to ``problem``; see the module docstring."""
    pts, m, d = problem.points, problem.n_uavs, problem.depot_xy
    parts: dict[str, float] = {}
    at_depot = problem.starts_at_depot
    closed = problem.return_to_depot and at_depot
    levels = reach_levels(problem)
    # Bound A: sum over UAVs of the reaches by level, divided by m.
    if problem.return_to_depot or at_depot:  # every route goes through the depot
        total_w = sum(level_widths(pts, r, d[None, :], n_dir) for r in levels)
    else:  # no common point: widths add up without clamping per level
        u = _directions(n_dir)
        proj = pts @ u.T
        spread = proj.max(axis=0) - proj.min(axis=0)
        total_w = np.maximum(sum(spread - 2 * r for r in levels), 0.0)
    if closed:
        total = closed_bound(total_w)
    else:
        total = open_bound(total_w)
        if problem.return_to_depot and not problem.free_start:
            detour = float(np.linalg.norm(problem.starts - d[None, :], axis=1).sum())
            total = max(total, closed_bound(total_w) - detour)
    parts["mean_over_uavs"] = total / m
    # Bound B (fleet mode): every single route passes within (m-1)w + tol of every target.
    if problem.connectivity == "fleet":
        radius = problem.chain_width + problem.tolerance
        best = 0.0
        starts = [None] if problem.free_start else list(np.unique(problem.starts, axis=0))
        for s in starts:
            fixed = [p for p in (s, d if problem.return_to_depot else None) if p is not None]
            wd = level_widths(pts, radius, np.array(fixed, float).reshape(-1, 2), n_dir)
            closed_j = s is not None and problem.return_to_depot and bool(np.allclose(s, d))
            b = closed_bound(wd) if closed_j else open_bound(wd)
            if s is not None and problem.return_to_depot and not closed_j:
                b = max(b, closed_bound(wd) - float(np.linalg.norm(s - d)))
            best = max(best, b)
        parts["every_uav"] = best
    # Bound C (fleet mode, one common start or a free start, few targets): the mean-reach tour,
    # exact by enumerating the orders (reach_tour.py); less a relative 1e-6 for the solver's
    # accuracy.
    if (
        problem.connectivity == "fleet"
        and (at_depot or problem.free_start)
        and problem.n_points <= REACH_TOUR_IN_BOUND_MAX_POINTS
    ):
        from couav.plan.reach_tour import reach_tour_bound
        from couav.plan.stations import PlanningFailed

        try:
            parts["mean_reach_tour"] = reach_tour_bound(problem) * (1 - 1e-6)
        except PlanningFailed:
            pass
    value = max(parts.values(), default=0.0)
    return LowerBound(max(0.0, value), parts)
