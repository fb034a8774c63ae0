import numpy as np
import pytest

from couav.plan import PlanningProblem, plan
from couav.plan.lower_bound import lower_bound
from couav.plan.reach_tour import (
    mean_reach,
    reach_tour_bound,
    reach_tour_estimate,
    reach_tour_length,
)


def small(seed: int, n: int, m: int, **kw) -> PlanningProblem:
    rng = np.random.default_rng(seed)
    return PlanningProblem(rng.uniform(0, 120, (n, 2)), m, 10.0, **kw)


@pytest.mark.parametrize("seed,n,m", [(0, 5, 2), (1, 5, 3), (2, 5, 4), (3, 4, 6), (4, 6, 3)])
def test_bound_is_below_every_verified_plan(seed, n, m):
    pr = small(seed, n, m)
    for problem in (pr, pr.paper_setting()):
        b = reach_tour_bound(problem)
        for algo in ("best", "greedy"):
            p = plan(problem, algo)
            assert p.verified and b <= p.longest_route_m + 1e-6


def test_single_uav_bound_is_the_optimum():
    # m = 1: rho is the tolerance and the bound is the shortest tour itself, which best finds (exact
    # order for n <= 7), except that best aims 0.9 tol from each target: at most 2 n 0.1 tol longer
    pr = small(5, 5, 1)
    assert mean_reach(pr) == pr.tolerance
    b, flown = reach_tour_bound(pr), plan(pr, "best").longest_route_m
    assert b <= flown <= b + 2 * 5 * 0.1 * pr.tolerance


def test_on_a_ray_the_bound_is_out_to_d_minus_rho_and_back():
    pts = np.array([[16.0, 0.0], [40.0, 0.0], [80.0, 0.0]])
    pr = PlanningProblem(pts, 3, 10.0)  # rho = 0.5 + 10
    assert reach_tour_bound(pr) == pytest.approx(2 * (80.0 - 10.5), rel=1e-6)


def test_it_sharpens_the_proved_bound_for_few_targets():
    pr = small(6, 5, 4)
    lb = lower_bound(pr)
    assert lb.parts["mean_reach_tour"] >= lb.parts["mean_over_uavs"]
    assert lb.value_m == pytest.approx(reach_tour_bound(pr), rel=1e-5)


def test_estimate_is_a_real_tour_above_the_bound():
    pr = small(7, 5, 4)
    e = reach_tour_estimate(pr)
    assert e.length_m <= e.lkh_order_m + 1e-9
    assert e.length_m >= reach_tour_bound(pr) - 1e-6
    assert e.length_m == pytest.approx(reach_tour_length(pr, e.order), rel=1e-9)


def test_refuses_what_it_does_not_bound():
    with pytest.raises(ValueError, match="fleet connectivity"):
        mean_reach(small(0, 4, 4, connectivity="pairwise"))
    starts = np.array([[0.0, 0.0], [5.0, 0.0]])
    with pytest.raises(ValueError, match="common start"):
        reach_tour_length(small(0, 4, 2, starts=starts), np.arange(4))
    with pytest.raises(ValueError, match="at most"):
        reach_tour_bound(small(0, 8, 2))


def test_stronger_search_is_no_worse_and_still_above_the_bound():
    pr = small(8, 5, 3)
    quick, strong = reach_tour_estimate(pr), reach_tour_estimate(pr, kicks=1)
    assert strong.length_m <= quick.length_m + 1e-6
    assert strong.length_m >= reach_tour_bound(pr) - 1e-6
    assert sorted(strong.order) == list(range(5))
