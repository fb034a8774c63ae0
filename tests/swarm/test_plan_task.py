"""A plan's trajectories as a task: each UAV takes off to its layer and flies on it."""

import pytest

from couav.errors import ValidationError
from couav.geo import GeoPoint
from couav.plan.routes import Route, TimedRoutes
from couav.swarm.plan_task import task_from_trajectories

HOME = GeoPoint(47.397742, 8.545594, 488.0)


def test_every_uav_takes_off_to_its_layer_and_flies_its_trajectory_on_it():
    routes = TimedRoutes(
        tuple(Route([[0, 5 * j, 0], [4, 5 * j, 16], [8, 5 * j, 32]]) for j in range(3))
    )
    task = task_from_trajectories(routes, ["a", "b", "c"], HOME, alt_m=10.0, layer_m=2.0)
    for j, u in enumerate(["a", "b", "c"]):
        kinds = [(x.kind, x.step, x.sync) for x in task.actions_of(u)]
        assert kinds == [("takeoff", 0, True), ("trajectory", 1, False), ("land", 1, False)]
        takeoff, trajectory, _ = task.actions_of(u)
        # apart in altitude before anyone moves: the layers keep crossing routes apart
        assert takeoff.alt == trajectory.alt == 10.0 + 2.0 * j
        assert [list(p) for p in trajectory.points] == routes[j].waypoints.tolist()
    low = task_from_trajectories(
        routes, ["a", "b", "c"], HOME, alt_m=10.0, layer_m=2.0, climb_in_trajectory=True
    )
    for j, u in enumerate(["a", "b", "c"]):
        takeoff, trajectory, _ = low.actions_of(u)
        assert takeoff.alt == 10.0 and trajectory.alt == 10.0 + 2.0 * j  # climbs as it sets off
    with pytest.raises(ValidationError, match="uav_ids"):
        task_from_trajectories(routes, ["a", "b"], HOME)


def test_a_fleet_that_lands_together_meets_at_its_trajectories_ends_first():
    """Landing one by one, a UAV late on its timeline stayed high while its neighbour below
    descended out of range; a barrier at the trajectories' ends lands the stack as one."""
    routes = TimedRoutes(
        tuple(Route([[0, 5 * j, 0], [4, 5 * j, 16], [8, 5 * j, 32]]) for j in range(3))
    )
    task = task_from_trajectories(routes, ["a", "b", "c"], HOME, land_together=True)
    for u in ["a", "b", "c"]:
        kinds = [(x.kind, x.step, x.sync) for x in task.actions_of(u)]
        assert kinds == [("takeoff", 0, True), ("trajectory", 1, True), ("land", 2, False)]


def test_lower_layers_wait_on_the_ground_so_that_the_fleet_reaches_its_layers_together():
    from couav.energy.feasibility import routes_from_task

    routes = TimedRoutes(
        tuple(Route([[0, 5 * j, 0], [4, 5 * j, 16], [8, 5 * j, 32]]) for j in range(3))
    )
    task = task_from_trajectories(
        routes, ["a", "b", "c"], HOME, alt_m=10.0, layer_m=3.0, climb_speed_mps=2.5
    )
    waits = []
    for u in ["a", "b"]:
        meet, hold, takeoff, *_ = task.actions_of(u)
        # the fleet meets on the ground first, so that every wait counts from one moment
        assert (meet.kind, meet.step, meet.sync, meet.hold_s) == ("hold", 0, True, 0.0)
        assert (hold.kind, hold.step, hold.sync) == ("hold", 1, False)
        assert (takeoff.kind, takeoff.step, takeoff.sync) == ("takeoff", 1, True)
        waits.append(hold.hold_s)
    assert waits == [pytest.approx(6 / 2.5), pytest.approx(3 / 2.5)]
    # the highest takes off at once from the meeting
    assert [a.kind for a in task.actions_of("c")[:2]] == ["hold", "takeoff"]
    # the prediction flies the same: on the ground that long before the take-off
    grounds = [r.ground_s for r in routes_from_task(task, "quad-3s")]
    assert grounds == [pytest.approx(2.4), pytest.approx(1.2), 0.0]
    with pytest.raises(ValidationError, match="climb_speed_mps"):
        task_from_trajectories(routes, ["a", "b", "c"], HOME, climb_speed_mps=0.0)


def test_shared_alt_puts_every_layer_in_the_tasks_altitude_frame_not_above_each_home():
    """Homes are fixes taken at arming: above them, layers 3 m apart flew 1.9 m apart."""
    from couav.agent.commands import trajectory_frame

    routes = TimedRoutes(tuple(Route([[0, 5 * j, 0], [8, 5 * j, 32]]) for j in range(2)))
    own = task_from_trajectories(routes, ["a", "b"], HOME, alt_m=10.0, layer_m=3.0)
    shared = task_from_trajectories(
        routes, ["a", "b"], HOME, alt_m=10.0, layer_m=3.0, shared_alt=True
    )
    assert [own.actions_of(u)[1].origin_alt for u in "ab"] == [None, None]
    assert [shared.actions_of(u)[1].origin_alt for u in "ab"] == [488.0, 488.0]
    homes = {"a": GeoPoint(HOME.lat, HOME.lon, 488.7), "b": GeoPoint(HOME.lat, HOME.lon, 487.6)}
    up = {
        u: (
            trajectory_frame(own.actions_of(u)[1], homes[u]).point(0, 0, own.actions_of(u)[1].alt),
            trajectory_frame(shared.actions_of(u)[1], homes[u]).point(
                0, 0, shared.actions_of(u)[1].alt
            ),
        )
        for u in "ab"
    }
    assert up["b"][0].alt - up["a"][0].alt == pytest.approx(3.0 - 1.1)  # the homes' difference
    assert up["b"][1].alt - up["a"][1].alt == pytest.approx(3.0)  # one frame: the layer step
    assert up["a"][1].alt == pytest.approx(488.0 + 10.0)
