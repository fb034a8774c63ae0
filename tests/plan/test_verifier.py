import numpy as np

from couav.plan.problem import PlanningProblem
from couav.plan.routes import Route, TimedRoutes
from couav.plan.verifier import check_connectivity, connected_throughout, verify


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


def _connected_by_sampling(r: TimedRoutes, w: float, n: int = 2001) -> bool:
    """The truth by another way: the fleet at n instants, reachability by powers of the
    adjacency matrix."""
    pos = r.positions(np.linspace(0.0, r.duration_s, n))  # (n, m, 2)
    m = pos.shape[1]
    adj = (np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=3) <= w - 1e-6).astype(float)
    reach = np.maximum(adj, np.eye(m))
    for _ in range(int(np.ceil(np.log2(m))) + 1):  # paths of up to 2^i links
        reach = np.minimum(reach @ reach, 1)
    return bool(reach.all())


def test_connected_throughout_answers_as_the_full_check_and_as_sampling():
    rng = np.random.default_rng(7)
    answers = []
    for _ in range(40):
        m, k = int(rng.integers(3, 7)), int(rng.integers(2, 6))
        times = np.concatenate([[0.0], np.cumsum(rng.uniform(1.0, 10.0, k - 1))])
        plan = routes(
            *(
                np.column_stack([times, np.cumsum(rng.normal(0.0, 6.0, (k, 2)), axis=0)])
                for _ in range(m)
            )
        )
        w = float(rng.uniform(6.0, 20.0))
        fast = connected_throughout(plan, w)
        assert fast == (check_connectivity(plan, w) == [])
        if not _connected_by_sampling(plan, w):
            assert not fast  # a cut the samples see is a cut
        answers.append(fast)
    assert 5 <= sum(answers) <= 35  # both answers were exercised


def test_a_spread_fleet_with_its_own_breakpoints_is_answered_as_by_sampling():
    # 30 UAVs in a strip 10x longer than the range, each with its own waypoint times: ~290
    # breakpoints, most pairs never in range (the verifier leaves those out by bounding boxes)
    rng = np.random.default_rng(11)
    answers = []
    for trial in range(8):
        m, w = 30, 10.0
        mode = "pairwise" if trial % 4 == 3 else "fleet"
        spacing = w * (0.35 + 0.01 * trial)
        base = np.column_stack([np.arange(m) * spacing, rng.uniform(-2.0, 2.0, m)])
        rows = []
        for j in range(m):
            k = int(rng.integers(8, 16))
            t = np.sort(rng.uniform(0.0, 100.0, k))
            t[0], t[-1] = 0.0, 100.0
            drift = np.cumsum(rng.normal(0.0, 0.6, (k, 2)), axis=0)
            rows.append(np.column_stack([t, base[j] + drift]))
        plan = routes(*rows)
        fast = connected_throughout(plan, w, mode)
        assert fast == (check_connectivity(plan, w, mode) == [])
        if mode == "fleet":
            assert fast == _connected_by_sampling(plan, w, 801), trial
        else:  # everyone has a partner at every sampled instant
            pos = plan.positions(np.linspace(0.0, plan.duration_s, 801))
            d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=3) + 1e9 * np.eye(m)
            assert fast == bool((d.min(axis=2) <= w).all()), trial
        answers.append(fast)
    assert 2 <= sum(answers) <= 6
