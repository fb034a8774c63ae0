"""A task of steps flown as the agents fly it: every UAV hovers at a barrier until the slowest."""

import numpy as np
import pytest

from couav.energy.feasibility import UAVRoute, predict_plan
from couav.energy.model import WaypointMission, hover_power_w, load_vehicle_type
from couav.energy.model.fly import fly
from couav.energy.model.steps import AgentRule, step_navigator
from couav.errors import ValidationError

QUAD = load_vehicle_type("quad-3s")
DT = 0.05


def _solo_leg_time(length: float, speed: float = 4.0) -> float:
    """One UAV alone, hovering at 10 m, flying one go-to of ``length`` to its agent's arrival (1 m):
    the plain navigator, no barrier."""
    tr = fly(
        [QUAD],
        [WaypointMission([[0, 0, 10], [length, 0, 10]], speed_mps=speed, acceptance_radius_m=1.0)],
        dt=DT,
    )
    ev = {(e.kind, e.item): e.time_s for e in tr.events[0]}
    return ev[("reached", 1)] - ev[("reached", 0)]


def _two(short: float, long: float, rule=None, **kw):
    missions = [
        WaypointMission([[0, 0, 10], [short, 0, 10], [short, 20, 10]], speed_mps=4.0),
        WaypointMission([[5, 0, 12], [5 + long, 0, 12], [5 + long, 20, 12]], speed_mps=4.0),
    ]
    sync = [[True, True, True], [True, True, True]]
    return fly(
        [QUAD, QUAD],
        missions,
        dt=DT,
        start=[[0, 0, 0], [5, 0, 0]],
        navigator=step_navigator(sync, rule),
        **kw,
    )


def _events(tr, i, kind):
    return [e.time_s for e in tr.events[i] if e.kind == kind]


def test_the_short_leg_waits_for_the_long_one_at_each_barrier():
    tr = _two(10.0, 40.0)
    rel0, rel1 = _events(tr, 0, "released"), _events(tr, 1, "released")
    assert len(rel0) == len(rel1) == 3 and rel0 == rel1  # everyone leaves a barrier together
    arrived0, arrived1 = _events(tr, 0, "reached"), _events(tr, 1, "reached")
    # step 1 (the legs east): the barrier releases when the long leg has arrived
    assert rel0[1] == pytest.approx(arrived1[1], abs=2 * DT)
    hover = rel0[1] - arrived0[1]
    assert hover == pytest.approx(_solo_leg_time(40.0) - _solo_leg_time(10.0), abs=0.5)
    # the hover costs the short UAV energy it would not spend alone
    alone = fly(
        [QUAD],
        [WaypointMission([[0, 0, 10], [10, 0, 10], [10, 20, 10]], speed_mps=4.0)],
        dt=DT,
        navigator=step_navigator([[True, True, True]]),
    )
    extra = float(tr.energy_j[0] - alone.energy_j[0])
    assert extra == pytest.approx(hover * hover_power_w(QUAD.rotor, QUAD.mass_kg, 1.225), rel=0.15)


def test_a_barrier_releases_its_latency_after_the_last_arrival():
    base, slow = _two(10.0, 40.0), _two(10.0, 40.0, AgentRule(barrier_latency_s=1.5))
    released = _events(slow, 0, "released")
    last = [max(a, b) for a, b in zip(_events(slow, 0, "reached"), _events(slow, 1, "reached"))]
    take_off_done = max(_events(slow, 0, "takeoff_done") + _events(slow, 1, "takeoff_done"))
    assert released[0] == pytest.approx(max(take_off_done, last[0]) + 1.5, abs=2 * DT)
    for r, a in zip(released[1:], last[1:]):
        assert r == pytest.approx(a + 1.5, abs=2 * DT)
    # the whole fleet pays it (less what the vehicles spend braking onto their targets anyway)
    for i in (0, 1):
        assert 2.5 < slow.end_s[i] - base.end_s[i] < 4.6


def test_landing_is_two_stage_and_stays_armed_before_disarming():
    tr = _two(10.0, 10.0, AgentRule(disarm_after_s=4.0))
    landed = _events(tr, 1, "landed")[0]
    assert tr.end_s[1] == pytest.approx(landed + 4.0, abs=2 * DT)
    k = np.searchsorted(tr.t, landed + 1.0)
    assert tr.armed[k, 1] and tr.power_w[k, 1] == pytest.approx(
        QUAD.rotor.avionics_w + QUAD.rotor.idle_w
    )
    # from 12 m: 2 m at 1.5 m/s, then 10 m at 0.5 m/s (the type's two-stage landing)
    start = _events(tr, 1, "mission_done")[0]
    assert landed - start == pytest.approx(2 / 1.5 + 10 / 0.5, abs=2.5)


def test_members_need_the_same_number_of_barriers():
    with pytest.raises(ValidationError, match="same number of barriers"):
        fly(
            [QUAD, QUAD],
            [WaypointMission([[0, 0, 10], [9, 0, 10]]), WaypointMission([[5, 0, 10], [9, 5, 10]])],
            start=[[0, 0, 0], [5, 0, 0]],
            navigator=step_navigator([[True, True], [True, False]]),
        )


def test_prediction_of_a_task_of_steps_flies_the_barriers():
    routes = [
        UAVRoute("a", "quad-3s", [[0, 0, 10], [10, 0, 10]], 4.0, start=[0, 0, 0], sync=[1, 1]),
        UAVRoute("b", "quad-3s", [[5, 0, 12], [45, 0, 12]], 4.0, start=[5, 0, 0], sync=[1, 1]),
    ]
    with pytest.warns(Warning):
        steps = predict_plan(routes)
    for r in routes:
        r.sync = None
    with pytest.warns(Warning):
        alone = predict_plan(routes)
    a_steps, a_alone = steps.uavs[0], alone.uavs[0]
    assert a_steps.flight_time_s > a_alone.flight_time_s + 5  # it hovered while b flew 40 m
    assert a_steps.energy_j > a_alone.energy_j
    assert steps.uavs[1].flight_time_s == pytest.approx(alone.uavs[1].flight_time_s, abs=3.0)


def test_a_trajectory_is_flown_on_its_timeline():
    from couav.energy.model.trajectory import Timeline

    # 60 m east at 3 m/s after a smooth start, then 30 m north at 2 m/s, stopping at the end
    pts = [[0, 0, 0, 10]]
    for t in np.arange(0.5, 4.01, 0.5):  # 0 -> 3 m/s at 0.75 m/s^2
        pts.append([t, 0.375 * t * t, 0, 10])
    x4 = pts[-1][1]
    pts += [[4 + (60 - x4) / 3, 60, 0, 10], [4 + (60 - x4) / 3 + 15, 60, 30, 10]]
    tl = Timeline(pts)
    tr = fly(
        [QUAD],
        [WaypointMission([[0, 0, 10], [60, 30, 10]], speed_mps=4.0)],
        dt=DT,
        navigator=step_navigator([[True, False]], AgentRule(), [{1: tl}]),
    )
    start = _events(tr, 0, "released")[0] + AgentRule().trajectory_lead_s  # the lead after it
    corner = pts[-2][0]
    on = (tr.t > start) & (tr.t < start + corner)  # the smooth start and the east leg
    ref = np.array([tl.at(t - start)[0] for t in tr.t[on]])
    err = np.linalg.norm(tr.position[on, 0] - ref, axis=1)
    assert err.max() < 0.5  # on its timeline (the instant corner after it is no one's to keep)
    reached = _events(tr, 0, "reached")[-1]
    assert reached == pytest.approx(start + tl.duration_s, abs=2.0)
    with pytest.raises(ValidationError, match="backwards"):
        Timeline([[0, 0, 0, 10], [-1, 5, 0, 10]])


def test_a_lower_layer_waits_on_the_ground_and_reaches_its_altitude_with_the_highest():
    # take-offs to 10 and 19 m, a barrier after them; at 2.5 m/s the lower one starts 3.6 s late
    missions = [
        WaypointMission([[0, 0, 10], [0, 20, 10]], speed_mps=4.0),
        WaypointMission([[5, 0, 19], [5, 20, 19]], speed_mps=4.0),
    ]
    sync = [[True, False], [True, False]]

    def flown(ground):
        return fly(
            [QUAD, QUAD],
            missions,
            dt=DT,
            start=[[0, 0, 0], [5, 0, 0]],
            navigator=step_navigator(sync, ground_s=ground),
        )

    together, waits = flown([0.0, 0.0]), flown([9.0 / QUAD.limits.speed_up_mps, 0.0])
    up = [_events(waits, i, "takeoff_done")[0] for i in range(2)]
    assert abs(up[0] - up[1]) < 0.6  # at their layers together
    assert up[1] - _events(together, 0, "takeoff_done")[0] > 3.0  # instead of 3.6 s apart
    released = _events(waits, 0, "released")[0]
    assert released - up[0] < 0.6  # next to no hover at the barrier
    # the fleet leaves no later than by the climbs' own ramps
    assert _events(waits, 1, "released")[0] == pytest.approx(
        _events(together, 1, "released")[0], abs=0.5
    )
    # on the ground disarmed while it waits: less energy than hovering for the highest
    assert not waits.armed[waits.t < 3.0, 0].any() and waits.armed[waits.t < 3.0, 1].all()
    assert waits.energy_j[0] < together.energy_j[0] - 0.8 * 3.6 * hover_power_w(
        QUAD.rotor, QUAD.mass_kg, 1.225
    )
    with pytest.raises(ValidationError, match="ground_s"):
        flown([-1.0, 0.0])


def test_the_predictions_agent_rule_is_the_agents_own():
    """couav.energy may not import the agent, so AgentRule restates its rules: the prediction
    flies what the fleet flies only while the two agree."""
    from couav.agent.flight import READY_LEAD_S
    from couav.agent.params import AgentParams

    rule = AgentRule()
    assert rule.trajectory_lead_s == READY_LEAD_S
    assert rule.arrive_radius_m == AgentParams().acceptance_radius_m
