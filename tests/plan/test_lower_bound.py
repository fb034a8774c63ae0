import itertools

import numpy as np
import pytest

from couav.plan.lower_bound import closed_bound, level_widths, lower_bound, width_constant
from couav.plan.problem import PlanningProblem


def tsp_brute(depot, pts):
    best = np.inf
    for perm in itertools.permutations(range(len(pts))):
        seq = np.vstack([depot, pts[list(perm)], depot])
        best = min(best, np.linalg.norm(np.diff(seq, axis=0), axis=1).sum())
    return best


@pytest.mark.parametrize("seed", range(12))
def test_never_exceeds_exact_optimum_single_uav(seed):
    # one UAV, zero tolerance: the optimum is the exact TSP tour from the depot
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 100, (int(rng.integers(1, 7)), 2))
    opt = tsp_brute(np.zeros(2), pts)
    lb = lower_bound(PlanningProblem(pts, 1, 10.0, tolerance=0.0)).value_m
    assert 0 < lb <= opt + 1e-9


@pytest.mark.parametrize("m", [2, 3, 5])
def test_never_exceeds_exact_optimum_on_a_line(m):
    # targets on a ray from the depot: the optimum is out to D - tol and back, the rest follow
    D, tol = 80.0, 0.5
    pts = np.array([[16.0, 0.0], [40.0, 0.0], [D, 0.0]])
    opt = 2 * (D - tol)
    lb = lower_bound(PlanningProblem(pts, m, 10.0, tolerance=tol)).value_m
    assert lb <= opt + 1e-9
    assert lb >= 0.6 * opt  # and it is not trivially weak


def test_width_constant_is_an_upper_bound_of_the_cosine_sum():
    n = 36
    a = np.random.default_rng(0).uniform(0, np.pi, 5000)
    s = np.abs(np.cos(a[:, None] - np.arange(n)[None, :] * np.pi / n)).sum(axis=1)
    assert s.max() <= width_constant(n)


def test_closed_bound_is_below_a_known_perimeter():
    # a square of side 100: perimeter 400; the discrete Cauchy bound must not exceed it
    sq = np.array([[0, 0], [100, 0], [100, 100], [0, 100]], float)
    w = level_widths(sq, 0.0, np.zeros((0, 2)))
    assert 399.0 < closed_bound(w) <= 400.0 + 1e-9


def test_pairwise_bound_is_weaker_than_fleet():
    pts = np.random.default_rng(3).uniform(0, 400, (30, 2))
    fleet = lower_bound(PlanningProblem(pts, 4, 10.0)).value_m
    pair = lower_bound(PlanningProblem(pts, 4, 10.0, connectivity="pairwise")).value_m
    assert pair < fleet
