"""Flyable trajectories: one time warp for the fleet (or one per UAV, verified), rounded corners,
the plan's formation kept, a lag made up within the vehicles' speed."""

import numpy as np
import pytest

from couav.errors import ValidationError
from couav.plan import PlanningProblem, plan, random_points
from couav.plan.handoff import flight_steps
from couav.plan.routes import Route, TimedRoutes
from couav.plan.trajectory import FlightLimits, alone_duration_s, flyable, with_return
from couav.plan.verifier import check_connectivity


def _pairwise(routes: TimedRoutes, t: np.ndarray) -> np.ndarray:
    p = routes.positions(t)
    return np.linalg.norm(p[:, :, None] - p[:, None, :], axis=3)


@pytest.fixture(scope="module")
def demo_plan():
    starts = np.array([[-2.5, -2.5], [2.5, -2.5], [-2.5, 2.5], [2.5, 2.5]])
    pr = PlanningProblem(
        points=random_points(30, 120.0, 4),
        n_uavs=4,
        comm_range=15.0,
        return_to_depot=False,
        starts=starts,
        speed=4.0,
    )
    return pr, plan(pr, "best").routes, starts


@pytest.fixture(scope="module")
def demo_like(demo_plan):
    pr, routes, starts = demo_plan
    return pr, flight_steps(pr, routes), starts


@pytest.fixture(scope="module")
def one_warp(demo_like):
    """The instant-turn schedule made flyable as the demo did before its schedule was timed."""
    pr, steps, starts = demo_like
    lim = FlightLimits(0.9, max_deviation_m=2.5, target_deviation_m=1.5)
    return flyable(with_return(steps.routes, starts, 4.0), lim, pr.points)


@pytest.mark.parametrize("catch_up", [None, 8.0])
def test_the_warp_keeps_the_formation_and_the_limits(demo_like, one_warp, catch_up):
    pr, steps, starts = demo_like
    lim = FlightLimits(0.9, max_deviation_m=2.5, target_deviation_m=1.5, speed_max_mps=catch_up)
    tj = (
        one_warp
        if catch_up is None
        else flyable(with_return(steps.routes, starts, 4.0), lim, pr.points)
    )
    assert tj.duration_s > tj.plan_duration_s  # slower than the plan's instant turns
    assert tj.max_accel_mps2 <= 1.2 * lim.accel_mps2  # within what the vehicles have (1 m/s^2)
    assert tj.max_deviation_m <= lim.max_deviation_m + 0.1
    assert check_connectivity(tj.routes, pr.comm_range) == []
    # the same formation as the plan at the same plan time (the warp is common), up to the
    # corners' rounding: every pairwise distance within twice the deviation of the plan's
    assert np.allclose(tj.plan_time, tj.plan_time[:, :1])  # one warp: one plan time for all
    warped = with_return(steps.routes, starts, 4.0).positions(tj.plan_time[:, 0])
    d_plan = np.linalg.norm(warped[:, :, None] - warped[:, None, :], axis=3)
    d_fly = _pairwise(tj.routes, tj.real_time)
    assert np.abs(d_fly - d_plan).max() <= 2 * lim.max_deviation_m + 0.1
    # starts and ends at rest, where the routes do
    for r, home in zip(tj.routes, starts):
        v = np.linalg.norm(np.diff(r.xy, axis=0), axis=1) / np.diff(r.times)
        assert v[0] < 0.2 and v[-1] < 0.2
        assert np.allclose(r.xy[-1], home, atol=1e-6)
    # every target passed within the target deviation (and the tracking's share of the radius)
    dense = np.linspace(0, tj.duration_s, 6000)
    track = tj.routes.positions(dense)
    gaps = np.linalg.norm(track[:, :, None, :] - pr.points[None, None], axis=3).min(axis=(0, 1))
    assert gaps.max() <= 1.6


def test_a_sharp_corner_slows_the_whole_fleet_and_a_gentle_fleet_is_not():
    # UAV 0 turns 90 degrees at 4 m/s at t = 10 s; UAV 1 flies straight beside it
    turn = Route([[0, 0, 0], [10, 40, 0], [20, 40, 40]])
    straight = Route([[0, 0, 10], [20, 80, 10]])
    lim = FlightLimits(1.0, max_deviation_m=1.0)
    tj = flyable(TimedRoutes((turn, straight)), lim)
    plan_time = tj.plan_time[:, 0]
    rate = np.gradient(plan_time, tj.real_time)
    at_corner = rate[np.argmin(np.abs(plan_time - 10.0))]
    # at most what rounds the corner within 1 m (the refinement may slow it a little more)
    assert 0.25 < at_corner <= 1.05 * lim.corner_dv / (4 * np.sqrt(2))
    speed = np.linalg.norm(np.diff(tj.routes[1].xy, axis=0), axis=1) / np.diff(tj.real_time)
    k = np.argmin(np.abs(plan_time[1:] - 10.0))
    assert speed[k] < 0.6 * 4.0  # the straight UAV slows as much: it keeps beside the turning one
    gentle = flyable(TimedRoutes((straight,)), lim)
    # only the start and the stop cost time: from rest to 4 m/s at 1 m/s^2 and back, 4 s, and
    # the rounding of the ramps' ends
    assert 3.5 < gentle.duration_s - 20.0 < 6.0


def test_with_return_brings_everyone_home_together():
    a = Route([[0, 0, 0], [10, 40, 0]])
    b = Route([[0, 5, 0], [6, 5, 24]])
    back = with_return(TimedRoutes((a, b)), [[0, 0], [5, 0]], 4.0)
    assert back[0].end_time == back[1].end_time == pytest.approx(10 + 40 / 4)
    assert np.allclose(back[1].position(10.0), [5, 24])  # waited at its end for a's


def test_a_route_that_ends_early_sets_off_home_at_once_when_the_fleet_stays_connected():
    a = Route([[0, 0, 0], [10, 40, 0]])
    b = Route([[0, 5, 0], [6, 5, 24]])  # ends 4 s before a
    homes = [[0, 0], [5, 0]]
    early = with_return(TimedRoutes((a, b)), homes, 4.0, comm_range=100.0)
    assert early[0].end_time == early[1].end_time == pytest.approx(10 + 40 / 4)
    # b leaves its end at 6 s (slower than 4 m/s, to arrive with a): no hover at its end
    assert not np.allclose(early[1].position(8.0), [5, 24])
    v = np.linalg.norm(np.diff(early[1].xy, axis=0), axis=1) / np.diff(early[1].times)
    assert v[-1] < 4.0 and v.min() > 0.5
    assert check_connectivity(early, 100.0) == []
    # a route that ends together with the others but crawls its last 4 s within half a metre (a
    # handoff window) leaves as if it had ended there
    crawl = Route([[0, 5, 0], [6, 5, 24], [10, 5.3, 24.2]])
    left = with_return(TimedRoutes((a, crawl)), homes, 4.0, comm_range=100.0)
    assert np.allclose(left[1].waypoints[:-1], b.waypoints)
    # c flies to (40, 0), then slowly north; d ends beside it at 10 s and its home is 40 m
    # behind: leaving at once takes it out of a 12 m range of c, so it waits with c as planned
    c = Route([[0, 0, 0], [10, 40, 0], [20, 40, 10]])
    d = Route([[0, 0, 5], [10, 40, 5]])
    homes2 = [[0, 0], [0, 5]]
    routes = TimedRoutes((c, d))
    assert check_connectivity(with_return(routes, homes2, 4.0, comm_range=100.0), 12.0)
    kept = with_return(routes, homes2, 4.0, comm_range=12.0)
    assert np.allclose(kept[1].position(18.0), [40, 5])  # it hovered at its end
    assert np.allclose(kept[1].waypoints, with_return(routes, homes2, 4.0)[1].waypoints)
    # a route that does not end early is the same either way
    same = with_return(TimedRoutes((a, a)), homes, 4.0, comm_range=100.0)
    assert np.allclose(same[1].waypoints, with_return(TimedRoutes((a, a)), homes, 4.0)[1].waypoints)


def test_bad_limits_are_refused_naming_them():
    with pytest.raises(ValidationError, match="accel_mps2"):
        FlightLimits(0.0)
    with pytest.raises(ValidationError, match="target_deviation_m"):
        FlightLimits(1.0, max_deviation_m=1.0, target_deviation_m=2.0)
    with pytest.raises(ValidationError, match="speed_max_mps"):
        FlightLimits(1.0, speed_max_mps=0.0)
    with pytest.raises(ValidationError, match="cruise_min_mps"):
        FlightLimits(1.0, cruise_min_mps=0.0)


def test_the_formation_costs_beyond_each_route_alone():
    # two UAVs each turning once at 4 m/s, at different times: together the fleet slows at both
    a = Route([[0, 0, 0], [10, 40, 0], [20, 40, 40]])
    b = Route([[0, 0, 10], [5, 20, 10], [20, 20, 70]])
    lim = FlightLimits(1.0, max_deviation_m=1.0)
    both = TimedRoutes((a, b))
    alone = alone_duration_s(both, lim)
    assert alone == pytest.approx(max(flyable(TimedRoutes((r,)), lim).duration_s for r in (a, b)))
    assert 20.0 < alone < flyable(both, lim).duration_s - 1.0


def _speeds(r: Route) -> np.ndarray:
    return np.linalg.norm(np.diff(r.xy, axis=0), axis=1) / np.diff(r.times)


def test_a_lag_is_made_up_within_the_speed_limit():
    # a U-turn at 4 m/s at t = 10 s, then 60 s straight: slowed at the turn, the UAV flies faster
    # than the plan afterwards until it is back on the schedule, never above speed_max_mps
    turn = Route([[0, 0, 0], [10, 40, 0], [12, 40, 8], [72, -200, 8]])
    slow = flyable(TimedRoutes((turn,)), FlightLimits(1.0, max_deviation_m=1.0))
    fast = flyable(TimedRoutes((turn,)), FlightLimits(1.0, max_deviation_m=1.0, speed_max_mps=6.0))
    plan = 72.0
    assert slow.duration_s - plan > 8.0  # every second lost at the turn is lost for good
    # made up: what is left is the stop at the end (4 m/s to rest at 1 m/s^2, rounded)
    assert fast.duration_s - plan < 4.0
    lag = fast.lag_s()[:, 0]
    after = (fast.real_time > 40.0) & (fast.real_time < 65.0)
    assert lag.max() > 2.0 and np.abs(lag[after]).max() < 0.3  # behind at the turn, then on time
    assert lag.min() > -0.3  # never ahead of the schedule
    v = _speeds(fast.routes[0])
    assert v.max() <= 6.0 + 0.1 and v.max() > 4.5
    assert fast.max_accel_mps2 <= 1.2  # as the one warp: the refinement bounds it at 5-20 % over


def test_own_timing_slows_each_uav_at_its_own_corners_where_the_links_allow():
    # UAV 0 turns 90 degrees at 4 m/s at t = 10 s; UAV 1 flies a straight diagonal (no corner):
    # timed per UAV, the straight one keeps its pace while the other slows and catches up
    turn = Route([[0, 0, 0], [10, 40, 0], [20, 40, 40]])
    diagonal = Route([[0, 0, 10], [20, 40, 50]])
    lim = FlightLimits(1.0, max_deviation_m=1.0, speed_max_mps=6.0)
    routes = TimedRoutes((turn, diagonal))
    free = flyable(routes, lim, comm_range=200.0)
    assert free.verified and free.coupled_s == 0.0
    k = np.argmin(np.abs(free.real_time - 11.0))
    lag = free.lag_s()[k]
    assert abs(lag[1]) < 0.5  # the straight one back on schedule after its start from rest
    assert lag[0] > lag[1] + 0.5  # the turning one behind it
    # the plan keeps them within 36.1 m, one warp within 35.3 m (its corner cut inside); flown
    # apart after the corner they are 38 m apart: at 36.5 m the fleet flies one warp there
    assert check_connectivity(free.routes, 36.5)
    assert check_connectivity(flyable(routes, lim).routes, 36.5) == []
    tight = flyable(routes, lim, comm_range=36.5)
    assert tight.verified and 0.0 < tight.coupled_s < 20.0
    assert check_connectivity(tight.routes, 36.5) == []


def test_a_schedule_timed_by_the_vehicles_is_flown_as_planned(demo_plan, demo_like, one_warp):
    """The handoff's schedule timed with each UAV's own motion (its acceleration, its corners):
    verified as it is, every UAV at every sync point together, and ``flyable`` has (nearly)
    nothing left to slow, where the instant-turn schedule of the same plan is slowed by a third."""
    pr, instant, starts = demo_like
    lim = FlightLimits(0.9, max_deviation_m=2.5, target_deviation_m=1.5)
    steps = flight_steps(pr, demo_plan[1], lim)
    assert check_connectivity(steps.routes, pr.comm_range) == []
    assert steps.sync_points[0] == 0 and steps.sync_points[-1] == len(steps.waypoints[0]) - 1
    assert steps.instant_duration_s < steps.duration_s  # the vehicles cannot turn instantly
    # every UAV at each sync point's station at the same moment, on both schedules
    for fs in (steps, instant):
        assert len(fs.sync_times_s) == len(fs.sync_points)
        for r, w in zip(fs.routes, fs.waypoints):
            assert np.allclose(r.position(np.array(fs.sync_times_s)), w[fs.sync_points, 1:])
        for j, (r, w) in enumerate(zip(fs.routes, fs.waypoints)):  # and at every waypoint
            assert np.allclose(r.position(fs.station_times_s[:, j]), w[:, 1:], atol=1e-6)
    timed = with_return(steps.routes, starts, 4.0)
    tj = flyable(timed, lim, pr.points)
    old = one_warp
    assert tj.duration_s <= 1.08 * timed.duration_s
    assert old.duration_s >= 1.2 * with_return(instant.routes, starts, 4.0).duration_s
    assert tj.lag_s_max < 0.3 * old.lag_s_max
    assert check_connectivity(tj.routes, pr.comm_range) == []


def test_a_uav_with_time_to_spare_cruises_to_its_sync_point_and_waits_there():
    """A UAV whose leg is short beside another's long one in the same sync window flies it at
    ``cruise_min_mps`` or faster and stands at the sync point for the rest, instead of crawling
    the whole window (the vehicles fly a crawl slower still, under a hover's 0.3 m/s)."""
    pr = PlanningProblem(
        points=np.array([[40.0, 0.0], [0.0, 8.0]]),
        n_uavs=2,
        comm_range=100.0,
        return_to_depot=False,
        starts=np.array([[0.0, 0.0], [0.0, 3.0]]),
        speed=4.0,
    )
    routes = TimedRoutes(
        (Route(np.array([[0, 0, 0], [10, 40, 0]])), Route(np.array([[0, 0, 3], [10, 0, 8]])))
    )

    def short_leg(cruise_min):
        lim = FlightLimits(0.9, 2.5, target_deviation_m=1.5, cruise_min_mps=cruise_min)
        fs = flight_steps(pr, routes, lim)
        assert fs.sync_points == (0, 1)
        r = fs.routes[1]
        dt = np.diff(r.times)
        v = np.linalg.norm(np.diff(r.xy, axis=0), axis=1) / np.maximum(dt, 1e-12)
        assert np.allclose(r.position(np.array(fs.sync_times_s)), [[0, 3], [0, 8]])
        return dt[(v > 0.3) & (v < 0.9)].sum(), dt[v <= 0.3].sum(), v.max()

    crawl, still, fastest = short_leg(1.0)
    assert crawl < 3.0 and still > 9.0  # 5 m: the ramps, then the wait at the sync point
    assert fastest == pytest.approx(1.0, abs=0.01)
    crawl, still, fastest = short_leg(0.05)  # a floor that lets it crawl: the whole window
    assert crawl > 12.0 and fastest < 0.35
