"""The mean-reach tour bound: why a connected fleet cannot do much better than ``best``.

**Theorem** (fleet mode, all UAVs start at one point d, or all start free;
proof in docs/planning.md). Let rho = tol + (m-1) w / 2 and, for an order
sigma of the targets, F_sigma(rho) the length of the shortest path that starts
at d, passes within rho of the targets in the order sigma, and (if the fleet
returns) ends at d. Then every feasible plan has

    longest route >= min over sigma of F_sigma(rho).

In words: one UAV flying a tour through disks of radius rho, the fleet's mean
reach, is at least as short as the longest route of any connected fleet.

The minimum over orders is a TSP with neighbourhoods; this module computes it
exactly for a few targets (``reach_tour_bound``, enumerating the orders: a
proved bound) and, for more, searches orders (``reach_tour_estimate``: an LKH
order improved by or-opt, each order costed exactly by a small SOCP). The
estimate is the length of a real tour, so it is *above* the bound it estimates:
it says how much room is left, it proves nothing.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from couav.plan.problem import PlanningProblem
from couav.plan.stations import solve_stations
from couav.plan.tour import visiting_order

EXACT_MAX_POINTS = 7  # 5040 orders, about 10 s; one SOCP each


def mean_reach(problem: PlanningProblem) -> float:
    """rho = tol + (m-1) w / 2: the mean over UAVs of their distance to a target when it is
    covered."""
    if problem.connectivity != "fleet":
        raise ValueError("the mean-reach bound needs fleet connectivity (pairs may be far apart)")
    return problem.tolerance + (problem.n_uavs - 1) * problem.comm_range / 2


def _ends(problem: PlanningProblem) -> tuple[np.ndarray | None, np.ndarray | None]:
    if problem.free_start:
        start = None
    elif problem.starts_at_depot:
        start = problem.depot_xy
    else:
        raise ValueError("the mean-reach bound needs one common start (the depot) or a free start")
    return start, (problem.depot_xy if problem.return_to_depot else None)


def reach_tour_length(problem: PlanningProblem, order: np.ndarray) -> float:
    """F_sigma(rho) for ``order``: a lower bound on every plan that covers the targets in that
    order."""
    start, end = _ends(problem)
    pts = problem.points[np.asarray(order, int)]
    st = solve_stations(
        None if start is None else start[None],
        pts,
        np.zeros(len(pts), int),
        [],
        1.0,
        mean_reach(problem),
        end,
        time_weight=0.0,
        n_uavs=1,
    ).stations[:, 0, :]
    return float(np.linalg.norm(np.diff(st, axis=0), axis=1).sum())


def reach_tour_bound(problem: PlanningProblem) -> float:
    """min over all orders of F_sigma(rho): proved, by enumeration (at most EXACT_MAX_POINTS
    targets)."""
    n = problem.n_points
    if n > EXACT_MAX_POINTS:
        raise ValueError(f"enumerating orders is for at most {EXACT_MAX_POINTS} targets, got {n}")
    best = np.inf
    reverse_is_same = (
        _ends(problem)[0] is None or problem.return_to_depot
    )  # a tour and its reverse cost the same
    for perm in itertools.permutations(range(n)):
        if reverse_is_same and n > 1 and perm[0] > perm[-1]:
            continue
        best = min(best, reach_tour_length(problem, np.array(perm)))
    return float(best)


@dataclass(frozen=True)
class ReachTourEstimate:
    length_m: float  # the shortest tour found: an upper estimate of the bound
    lkh_order_m: float  # the same with the LKH order of the targets themselves
    order: np.ndarray


def reach_tour_estimate(
    problem: PlanningProblem, passes: int = 2, kicks: int = 0, seed: int = 0
) -> ReachTourEstimate:
    """Search the orders for the bound: LKH's order of the targets, then moves costed exactly.

    ``kicks`` = 0: or-opt (move one target elsewhere), at most ``passes`` passes. ``kicks`` > 0: a
    stronger and much slower search for checking the first: 2-opt and or-opt to a local optimum,
    then that many double-bridge kicks, each followed by the same local search, the best kept.
    """
    start, end = _ends(problem)
    order = visiting_order(problem.points, start, end is not None)
    first = best = reach_tour_length(problem, order)
    if kicks <= 0:
        best, order = _or_opt(problem, order, best, passes)
        return ReachTourEstimate(best, first, order)
    best, order = _local_optimum(problem, order, best)
    rng = np.random.default_rng(seed)
    for _ in range(kicks):
        if len(order) < 4:
            break
        a, b, c = sorted(rng.choice(np.arange(1, len(order)), 3, replace=False))
        kicked = np.concatenate([order[:a], order[c:], order[b:c], order[a:b]])
        length, kicked = _local_optimum(problem, kicked, reach_tour_length(problem, kicked))
        if length < best - 1e-6:
            best, order = length, kicked
    return ReachTourEstimate(best, first, order)


def _or_opt(
    problem: PlanningProblem, order: np.ndarray, best: float, passes: int
) -> tuple[float, np.ndarray]:
    n = len(order)
    for _ in range(passes):
        improved = False
        for i in range(n):
            for j in range(n):
                if j in (i, i - 1):
                    continue
                cand = list(order)
                cand.insert(j, cand.pop(i))
                length = reach_tour_length(problem, np.array(cand))
                if length < best - 1e-6:
                    best, order, improved = length, np.array(cand), True
        if not improved:
            break
    return best, order


def _local_optimum(
    problem: PlanningProblem, order: np.ndarray, best: float
) -> tuple[float, np.ndarray]:
    """2-opt (reverse a stretch) then or-opt, repeated until neither helps."""
    n = len(order)
    while True:
        before = best
        for i in range(n - 1):
            for j in range(i + 2, n + 1):
                cand = np.concatenate([order[:i], order[i:j][::-1], order[j:]])
                length = reach_tour_length(problem, cand)
                if length < best - 1e-6:
                    best, order = length, cand
        best, order = _or_opt(problem, order, best, passes=n)
        if best >= before - 1e-6:
            return best, order
