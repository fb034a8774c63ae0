import numpy as np
import pytest

from couav.errors import ValidationError
from couav.plan import plan
from couav.plan.problem import PlanningProblem, random_points
from couav.plan.verifier import verify

CASES = [(1, 6, 0), (2, 7, 1), (3, 8, 2), (4, 12, 3), (5, 9, 4)]


@pytest.mark.parametrize("algo", ["greedy", "psa", "best"])
@pytest.mark.parametrize("m,n,seed", CASES)
def test_each_algorithm_returns_verified_plans(algo, m, n, seed):
    pr = PlanningProblem(random_points(n, 200.0, seed), m, 10.0)
    p = plan(pr, algo)
    assert p.verified and verify(pr, p.routes).ok
    assert p.lower_bound_m <= p.longest_route_m + 1e-6
    assert len(p.routes) == m
    # starts and ends at the depot, on one clock from t=0
    for r in p.routes:
        assert np.allclose(r.xy[0], 0) and np.allclose(r.xy[-1], 0) and r.times[0] == 0


@pytest.mark.parametrize("seed", range(4))
def test_best_beats_the_baselines_and_respects_the_bound(seed):
    pr = PlanningProblem(random_points(20, 400.0, seed), 4, 10.0)
    best = plan(pr, "best")
    assert best.longest_route_m <= plan(pr, "psa").longest_route_m
    assert best.longest_route_m <= plan(pr, "greedy").longest_route_m
    assert best.lower_bound_m <= best.longest_route_m


def test_literal_psa_breaks_links_at_corners_and_the_verifier_says_so():
    pr = PlanningProblem(random_points(15, 400.0, 5), 4, 10.0)
    with pytest.raises(Exception, match="connectivity"):
        plan(pr, "psa-paper")
    p = plan(pr, "psa-paper", require_verified=False)
    assert not p.verified and p.verification.of_kind("connectivity")


def test_pairwise_option_is_verified_and_no_longer_than_fleet():
    pts = random_points(24, 400.0, 11)
    fleet = plan(PlanningProblem(pts, 4, 10.0), "best")
    pair = plan(PlanningProblem(pts, 4, 10.0, connectivity="pairwise"), "best")
    assert pair.verified
    assert pair.longest_route_m <= fleet.longest_route_m + 1e-6


def test_paper_setting_free_start_open_end():
    pr = PlanningProblem(random_points(15, 400.0, 2), 3, 10.0).paper_setting()
    for algo in ("greedy", "psa", "best"):
        assert plan(pr, algo).verified


def test_unknown_algorithm():
    with pytest.raises(ValidationError, match="unknown algorithm"):
        plan(PlanningProblem([[1.0, 2.0]], 2, 10.0), "nope")


def test_single_target_and_collinear_targets():
    for pts in ([[30.0, 40.0]], [[10.0, 10.0], [20.0, 20.0], [30.0, 30.0]]):
        for algo in ("greedy", "psa", "best"):
            assert plan(PlanningProblem(pts, 3, 10.0), algo).verified


def test_sweep_is_connected_by_construction_on_dense_targets():
    from couav.plan.routes import TimedRoutes
    from couav.plan.sweep import sweep_stations

    pr = PlanningProblem(random_points(400, 200.0, 9), 8, 10.0)
    for narrow in (False, True):
        for axis in (0, 1):
            st = sweep_stations(pr, axis, False, False, narrow)
            v = verify(pr, TimedRoutes.from_stations(st, pr.speed))
            assert v.ok, v.summary()


def test_lower_bound_below_every_verified_plan_in_varied_settings():
    rng = np.random.default_rng(123)
    for _ in range(25):
        n, m = int(rng.integers(1, 15)), int(rng.integers(1, 6))
        side = float(rng.uniform(20, 300))
        kw = dict(
            depot=tuple(rng.uniform(-50, side + 50, 2)),
            return_to_depot=bool(rng.integers(0, 2)),
            tolerance=float(rng.uniform(0, 3)),
        )
        mode = int(rng.integers(0, 3))
        if mode == 1 and m >= 2:
            kw["connectivity"] = "pairwise"
        pr = PlanningProblem(rng.uniform(0, side, (n, 2)), m, float(rng.uniform(3, 40)), **kw)
        if mode == 2:
            pr = pr.paper_setting()
        p = plan(pr, "best")
        assert p.verified and p.lower_bound_m <= p.longest_route_m + 1e-6


def test_pairwise_with_fewer_targets_than_pairs():
    p = plan(PlanningProblem([[50.0, 40.0]], 6, 10.0, connectivity="pairwise"), "best")
    assert p.verified


def _six_from_a_line() -> PlanningProblem:
    starts = np.array([[5.0 * i, 0.0] for i in range(6)])
    return PlanningProblem(
        random_points(20, 200.0, 0), 6, 20.0, starts=starts, return_to_depot=False
    )


def test_best_plans_the_same_on_a_slow_or_loaded_machine(monkeypatch):
    """The owner search is bounded in work, not wall clock: a clock that runs 100 s per reading
    (a machine starved by others) gets the plan a quiet one gets (a wall-clock budget would have
    cut the search at its first target)."""
    import time

    from couav.plan.best import BestPlanner

    pr = _six_from_a_line()
    quiet = BestPlanner().routes(pr)
    unpolished = BestPlanner(polish_trials=0).routes(pr)
    assert quiet.longest_m < unpolished.longest_m - 10.0  # the search matters on this problem
    ticks = iter(range(0, 10**9, 100))
    monkeypatch.setattr(time, "perf_counter", lambda: float(next(ticks)))
    monkeypatch.setattr(time, "monotonic", lambda: float(next(ticks)))
    starved = BestPlanner().routes(pr)
    assert [r.waypoints.tolist() for r in starved] == [r.waypoints.tolist() for r in quiet]


def test_best_owner_search_stops_at_its_trial_budget(monkeypatch):
    import couav.plan.best as best

    windows = []
    solve = best.solve_stations

    def counted(*args, **kwargs):
        if "route_offsets" in kwargs:  # a trial of the owner search (a window of the plan)
            windows.append(1)
        return solve(*args, **kwargs)

    monkeypatch.setattr(best, "solve_stations", counted)
    best.BestPlanner().routes(_six_from_a_line())
    unbounded = len(windows)
    windows.clear()
    best.BestPlanner(polish_trials=20).routes(_six_from_a_line())
    assert unbounded > 20 and len(windows) == 20
