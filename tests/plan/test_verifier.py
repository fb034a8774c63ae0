import numpy as np

from couav.plan.problem import PlanningProblem
from couav.plan.routes import Route, TimedRoutes
from couav.plan.verifier import check_connectivity, verify


def routes(*rows):
    return TimedRoutes(tuple(Route(np.array(r, float)) for r in rows))


def two_uav_problem(**kw):
    return PlanningProblem([[20.0, 0.0]], 2, 10.0, **kw)


def good_plan():
    # UAV 0 goes to the target and back, UAV 1 follows 8 m behind.
    return routes(
        [[0, 0, 0], [20, 20, 0], [40, 0, 0]],
        [[0, 0, 0], [12, 12, 0], [20, 12, 0], [32, 0, 0], [40, 0, 0]],
    )


def test_good_plan_passes():
    v = verify(two_uav_problem(), good_plan())
    assert v.ok, v.summary()


def test_disconnection_is_caught_with_time_and_uav():
    bad = routes(
        [[0, 0, 0], [20, 20, 0], [40, 0, 0]],
        [[0, 0, 0], [40, 0, 0]],  # UAV 1 stays at the depot: 20 m away at t=20
    )
    v = verify(two_uav_problem(), bad)
    conn = v.of_kind("connectivity")
    assert not v.ok and conn
    # distance 20 - t ... exceeds 10 m from t=10 to t=30
    assert abs(conn[0].time - 10.0) < 1e-6 and abs(conn[0].until - 30.0) < 1e-6
    assert conn[0].uavs in ((0,), (1,))


def test_skipped_target_is_caught():
    p = PlanningProblem([[20.0, 0.0], [0.0, 30.0]], 2, 10.0)
    v = verify(p, good_plan())
    cov = v.of_kind("coverage")
    assert [c.target for c in cov] == [1]


def test_target_within_tolerance_counts():
    p = PlanningProblem([[20.0, 0.4]], 2, 10.0, tolerance=0.5)
    assert verify(p, good_plan()).ok
    p = PlanningProblem([[20.0, 0.6]], 2, 10.0, tolerance=0.5)
    assert verify(p, good_plan()).of_kind("coverage")


def test_speed_violation_is_caught():
    fast = routes(
        [[0, 0, 0], [10, 20, 0], [40, 0, 0]],  # 20 m in 10 s at 1 m/s
        [[0, 0, 0], [12, 12, 0], [20, 12, 0], [32, 0, 0], [40, 0, 0]],
    )
    v = verify(two_uav_problem(), fast)
    sp = v.of_kind("speed")
    assert len(sp) == 1 and sp[0].uavs == (0,) and sp[0].time == 0.0


def test_start_and_end_are_checked():
    v = verify(
        two_uav_problem(), routes([[0, 1, 0], [20, 20, 0], [39, 1, 0]], [[0, 0, 0], [40, 0, 0]])
    )
    assert v.of_kind("start") and v.of_kind("end")


def test_switching_spanning_tree_is_not_a_false_alarm():
    # A and C fixed 8 m apart; B moves from A's side to C's side. No link holds at
    # both ends except A-C, but B is linked to A or C at every moment.
    r = routes([[0, 0, 0], [1, 0, 0]], [[0, -5, 3], [1, 13, 3]], [[0, 8, 0], [1, 8, 0]])
    assert check_connectivity(r, 10.0) == []


def test_gap_between_trees_is_found_exactly():
    # Same, but B flies 9.8 m off the line: linked to A while |x| <= 1.99, to C while |x-8| <= 1.99.
    r = routes([[0, 0, 0], [10, 0, 0]], [[0, -1, 9.8], [10, 9, 9.8]], [[0, 8, 0], [10, 8, 0]])
    out = check_connectivity(r, 10.0)
    assert len(out) == 1 and out[0].uavs == (1,)
    xa, xc = np.sqrt(100 - 9.8**2), 8 - np.sqrt(100 - 9.8**2)
    assert abs(out[0].time - (xa + 1)) < 1e-6 and abs(out[0].until - (xc + 1)) < 1e-6


def test_pairwise_mode_allows_two_pairs_apart():
    p = PlanningProblem([[0.0, 50.0], [50.0, 0.0]], 4, 10.0, connectivity="pairwise")
    r = routes(
        [[0, 0, 0], [51, 0, 50], [102, 0, 0]],
        [[0, 0, 0], [51, 5, 50], [102, 0, 0]],
        [[0, 0, 0], [51, 50, 0], [102, 0, 0]],
        [[0, 0, 0], [51, 50, 5], [102, 0, 0]],
    )
    assert verify(p, r).ok
    fleet = PlanningProblem(p.points, 4, 10.0)
    assert verify(fleet, r).of_kind("connectivity")
