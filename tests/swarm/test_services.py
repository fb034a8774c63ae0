"""Cooperation services: the pure logic (no bus, no simulator)."""

import numpy as np
import pytest

from couav.swarm.services.collision import closest_approach, may_resume, predict_conflicts, yielder
from couav.swarm.services.connectivity import (
    LinkLimits,
    LinkQuality,
    components,
    degraded_links,
    first_disconnection,
    is_connected,
    link_graph,
    may_release,
    runaways,
)
from couav.swarm.services.divergence import DivergenceTracker, deviation
from couav.swarm.services.state import Leg, UAVState


def P(*xs):
    return np.array(xs, float)


def uav(uid, pos, target=None, speed=5.0, vel=(0, 0, 0), held=False):
    pos = P(*pos, 10)[:3] if len(pos) == 2 else P(*pos)
    leg = Leg(pos.copy(), P(*target, pos[2]), speed) if target is not None else None
    return UAVState(uid, pos, P(*vel), leg, held)


def test_closest_approach_of_crossing_and_parallel_tracks():
    t, d = closest_approach(P(0, 0, 0), P(1, 0, 0), P(10, -10, 0), P(0, 1, 0), horizon=60)
    assert t == pytest.approx(10.0) and d == pytest.approx(0.0, abs=1e-9)  # both at (10, 0) at t=10
    t, d = closest_approach(P(0, 0, 0), P(1, 0, 0), P(0, 3, 0), P(1, 0, 0), horizon=60)
    assert t == 0.0 and d == pytest.approx(3.0)  # parallel, same speed: always 3 m apart
    t, d = closest_approach(P(0, 0, 0), P(-1, 0, 0), P(10, 0, 0), P(1, 0, 0), horizon=60)
    assert t == 0.0 and d == pytest.approx(10.0)  # moving apart: closest now
    t, d = closest_approach(P(0, 0, 0), P(1, 0, 0), P(100, 0, 0), P(-1, 0, 0), horizon=10)
    assert t == 10.0 and d == pytest.approx(80.0)  # beyond the horizon: judged at its end


def test_conflicts_and_the_fixed_priority_rule():
    a = uav("alpha", (0, -30), target=(0, 30))  # north at 5 m/s
    b = uav("bravo", (-30, 0), target=(30, 0))  # east at 5 m/s: they meet at (0, 0) at t = 6 s
    c = uav("charlie", (200, 200))
    conflicts = predict_conflicts([a, b, c], min_sep=5, horizon=10)
    assert (
        len(conflicts) == 1
        and conflicts[0].yielder == "bravo"
        and conflicts[0].t_cpa == pytest.approx(6.0)
    )
    assert predict_conflicts([a, b], min_sep=5, horizon=4) == []  # not within the look-ahead
    assert yielder("alpha", "bravo", priority=["bravo"]) == "alpha"
    assert yielder("u2", "u10") == "u2"  # same rank: the larger id (string order) yields
    # bravo holds; it may resume only once alpha has gone by
    held_b = UAVState("bravo", b.pos, P(0, 0, 0), b.leg, held=True)
    assert not may_resume(held_b, [a], min_sep=5, horizon=10)
    a_past = uav("alpha", (0, 20), target=(0, 30))
    assert may_resume(held_b, [a_past], min_sep=5, horizon=10)


def test_link_graph_range_and_measured_quality():
    pos = {"a": P(0, 0, 10), "b": P(40, 0, 10), "c": P(90, 0, 10)}
    lim = LinkLimits(comm_range=50)
    g = link_graph(pos, lim)
    assert g == {"a": {"b"}, "b": {"a", "c"}, "c": {"b"}} and is_connected(g)
    bad = {("b", "c"): LinkQuality(rtt_s=0.9, loss=0.0)}
    g2 = link_graph(pos, lim, bad)
    assert not is_connected(g2) and components(g2) == [{"a", "b"}, {"c"}]
    assert degraded_links(lim, bad) == [("b", "c")]
    assert degraded_links(lim, {("a", "b"): LinkQuality(rtt_s=0.01, loss=0.5)}) == [("a", "b")]


def test_look_ahead_holds_the_runaway_until_it_would_stay_connected():
    lim = LinkLimits(comm_range=40)
    a = uav("a", (0, 0))
    b = uav("b", (20, 0), target=(100, 0))  # runs away east
    c = uav("c", (0, 20))
    assert first_disconnection([a, b, c], lim, horizon=20) == pytest.approx(
        4.5
    )  # b passes 40 m from a and c
    assert runaways([a, b, c], lim, horizon=20) == ["b"]
    held = [a, UAVState("b", b.pos, P(0, 0, 0), b.leg, held=True), c]
    assert not may_release("b", held, lim, horizon=20)
    # once a and c follow east, b may go
    a2, c2 = uav("a", (0, 0), target=(80, 0)), uav("c", (0, 20), target=(80, 20))
    assert may_release(
        "b", [a2, UAVState("b", b.pos, P(0, 0, 0), b.leg, held=True), c2], lim, horizon=20
    )
    # a fixed ground station counts as a node
    assert first_disconnection([a, c], lim, horizon=5, fixed={"gs": P(100, 100, 0)}) == 0.0


def test_divergence_reissues_then_asks_the_planner():
    leg = Leg(P(0, 0, 10), P(100, 0, 10), 5.0)
    assert deviation(P(50, 4, 10), leg) == pytest.approx(4.0)
    assert deviation(P(-3, 4, 10), leg) == pytest.approx(5.0)  # before the start: distance to it
    tr = DivergenceTracker(threshold=3.0, max_reissues=2, settle_s=3.0)
    # 6 m off and drifting north (pushed off, redirected): not on its way to the target
    s = UAVState("u", P(50, 6, 10), P(0.3, 2.0, 0), leg)
    assert [d.action for d in tr.decide([s], now=0.0)] == ["reissue"]
    assert tr.decide([s], now=1.0) == []  # settling
    assert [d.action for d in tr.decide([s], now=4.0)] == ["reissue"]
    assert [d.action for d in tr.decide([s], now=8.0)] == ["replan"]
    on_track = UAVState("u", P(60, 1, 10), P(5, 0, 0), leg)
    assert tr.decide([on_track], now=20.0) == []
    # 6 m off but flying to its target at speed: its autopilot is bringing it back, no re-issue
    homing = UAVState("v", P(50, 6, 10), P(4.9, -0.6, 0), leg)
    assert tr.decide([homing], now=30.0) == []


def test_a_close_pair_that_is_not_closing_in_is_no_conflict_and_a_resume_looks_along_the_legs():
    from couav.swarm.services.collision import min_separation_if_resumed

    # side by side 5 m apart, climbing (a takeoff): closer than 6 m, but a hold would not part them
    a = UAVState("a", P(0, 0, 5), P(0, 0, 1), Leg(P(0, 0, 5), P(0, 0, 10), 5.0))
    b = UAVState("b", P(5, 0, 5), P(0, 0, 1), Leg(P(5, 0, 5), P(5, 0, 10), 5.0))
    assert predict_conflicts([a, b], min_sep=6, horizon=10) == []
    # b waits; a hovers at its target 9 m beyond b's target on b's line: at constant velocity b
    # would fly on into a, along its leg it stops 9 m short
    a_hover = UAVState("a", P(0, 49, 10), P(0, 0, 0), Leg(P(0, 49, 10), P(0, 49, 10), 5.0))
    b_held = UAVState("b", P(0, 0, 10), P(0, 0, 0), Leg(P(0, 0, 10), P(0, 40, 10), 5.0), held=True)
    assert min_separation_if_resumed(b_held, [a_hover], 20.0) == pytest.approx(9.0, abs=0.01)
    assert may_resume(b_held, [a_hover], min_sep=6, horizon=20)


def test_a_hovering_uav_never_yields_and_two_hovering_uavs_are_no_conflict():
    # bravo hovers (waiting at a barrier, say) on alpha's path: alpha yields, whatever the priority
    alpha = uav("alpha", (0, -30), target=(0, 30))
    bravo = UAVState("bravo", P(0, 0, 10), P(0.05, -0.1, 0), None)
    (c,) = predict_conflicts([alpha, bravo], min_sep=5, horizon=10)
    assert c.yielder == "alpha" and c.right_of_way == "bravo"
    (c,) = predict_conflicts([alpha, bravo], min_sep=5, horizon=10, priority=["alpha"])
    assert c.yielder == "alpha"  # holding bravo, at rest already, would change nothing
    # two hovering UAVs 4 m apart, their velocities GPS noise: a hold would not part them
    a = UAVState("a", P(0, 0, 10), P(0.1, 0, 0), None)
    b = UAVState("b", P(4, 0, 10), P(-0.1, 0, 0), None)
    assert predict_conflicts([a, b], min_sep=6, horizon=10) == []


def test_the_hold_margin_catches_a_near_miss_ahead_but_not_a_pair_already_that_close():
    # a near miss ahead: head-on on parallel tracks 6.5 m apart (minimum 6), 60 m away now
    a = uav("a", (0, -30), target=(0, 30))
    b = uav("b", (6.5, 30), target=(6.5, -30))
    assert predict_conflicts([a, b], min_sep=6, horizon=10) == []
    (c,) = predict_conflicts([a, b], min_sep=6, horizon=10, margin=1.0)
    assert c.d_cpa == pytest.approx(6.5, abs=0.05)
    # 6.8 m apart now, closest 6.7 m in a moment: inside min_sep + margin, but a hold would not
    # change that
    near = uav("a", (0, 0), target=(0, 30))
    other = UAVState("b", P(6.7, 1.0, 10), P(0, 0, 0), None)
    assert predict_conflicts([near, other], min_sep=6, horizon=10, margin=1.0) == []


def test_two_yielders_held_close_to_each_other_may_go_on_while_a_moving_one_needs_the_margin():
    a_held = uav("a", (0, 0), target=(0, 40), held=True)
    b_held = uav("b", (6.5, 0), target=(6.5, -40), held=True)
    assert may_resume(a_held, [b_held], min_sep=6, horizon=10, margin=1.5)  # b stays where it is
    b_moving = uav("b", (6.5, 0), target=(6.5, -40))
    assert not may_resume(a_held, [b_moving], min_sep=6, horizon=10, margin=1.5)


def test_a_bad_collision_config_names_its_field():
    from couav.errors import ValidationError
    from couav.swarm.services.runner import CollisionConfig

    with pytest.raises(ValidationError) as e:
        CollisionConfig(hold_margin=-1.0)
    assert e.value.path == "collision.hold_margin"
    with pytest.raises(ValidationError) as e:
        CollisionConfig(min_sep=0)
    assert e.value.path == "collision.min_sep"
    assert CollisionConfig(hold_margin=0.0).hold_margin == 0.0
    from couav.swarm.services.runner import CooperationServices

    with pytest.raises(ValidationError) as e:
        CooperationServices(object(), max_pause_s=-5)
    assert e.value.path == "max_pause_s"


def test_the_runaway_held_is_the_one_leaving_not_a_slow_follower():
    # uav2 starts south-east of the others and runs 60 m north at 5 m/s; the others follow 30 m at
    # 1.5 m/s. Seen from the others' centroid uav2 points *back* at first: yet only its hold helps.
    # (The positions and legs a run of the end-to-end test saw.)
    f = uav("uav1", (-1.2, -0.5), target=(-1.2, 29.2), speed=1.5)
    r = uav("uav2", (5.5, -2.2), target=(5.5, 57.8), speed=5.0)
    g = uav("uav3", (-0.6, 8.0), target=(-0.5, 37.9), speed=1.5)
    assert runaways([f, r, g], LinkLimits(comm_range=30), horizon=12.0) == ["uav2"]


def test_a_pause_that_cannot_clear_is_lifted_with_its_cause():
    from couav.swarm.services.stall import stalled_pause

    members = {"uav1", "uav2", "uav3"}
    # uav2 is paused in step 1; uav1 has arrived at barrier 1, uav3 is still flying: it may clear
    assert stalled_pause("uav2", 1, members, {"uav1"}, 5.0, 60.0) is None
    # both others wait at barrier 1 for uav2: nobody will move before it does
    assert stalled_pause("uav2", 1, members, {"uav1", "uav3"}, 5.0, 60.0) == "deadlock"
    # uav2 itself has arrived: the move that was paused is over
    assert stalled_pause("uav2", 1, members, {"uav2"}, 5.0, 60.0) == "at_barrier"
    # longer than the bound, whatever the others do
    assert stalled_pause("uav2", 1, members, set(), 61.0, 60.0) == "timeout"
    assert stalled_pause("uav2", 1, members, set(), 61.0, None) is None
    # alone in its task (the others finished or were lost): no barrier partner to wait for
    assert stalled_pause("uav2", 1, {"uav2"}, set(), 5.0, 60.0) is None


def test_no_runaway_is_held_when_holding_would_not_reconnect_the_fleet():
    lim = LinkLimits(comm_range=30)
    apart = uav(
        "a", (0, 0), target=(0, 5), speed=1.0
    )  # 60 m from b already: no hold reconnects them
    b = uav("b", (0, 60))
    assert runaways([apart, b], lim, horizon=12.0) == []


def test_the_planner_hook_replans_the_unvisited_targets_from_the_current_positions():
    from couav.plan.problem import PlanningProblem
    from couav.swarm.services.divergence import PlanReplanner

    problem = PlanningProblem(
        points=np.array([[10.0, 0.0], [20.0, 0.0], [30.0, 5.0], [40.0, 0.0]]),
        n_uavs=2,
        comm_range=50.0,
    )
    visited = np.array([True, False, False, True])
    got = []
    hook = PlanReplanner(
        problem,
        lambda: visited,
        lambda plan, sub, idx: got.append((plan, sub, idx)) or "applied",
        algo="greedy",
    )
    assert hook({"b": np.array([15.0, 2.0, 10.0]), "a": np.array([12.0, 0.0, 10.0])}) == "applied"
    ((plan, sub, idx),) = got
    assert list(idx) == [1, 2]  # only the targets not visited yet
    assert np.allclose(
        sub.starts, [[12.0, 0.0], [15.0, 2.0]]
    )  # from where the UAVs are (in id order)
    assert plan is not None


def test_a_slow_uav_on_its_line_is_a_divergence_when_asked_for():
    leg = Leg(P(0, 0, 10), P(200, 0, 10), 5.0)

    def fly(tr, speed, t_end, held_between=None, dt=0.5):
        """Decisions for a UAV flying the leg at ``speed`` (vehicle time 0..t_end, one state per
        dt)."""
        out, x = [], 0.0
        for k in range(int(t_end / dt) + 1):
            t = k * dt
            held = held_between is not None and held_between[0] <= t < held_between[1]
            s = UAVState("u", P(x, 0.2, 10), P(0 if held else speed, 0, 0), leg, held=held, vt=t)
            out += [(t, d.action, d.slow) for d in tr.decide([s], now=t)]
            x += 0.0 if held else speed * dt
        return out

    # off by default: a crawl along the line is not judged
    assert fly(DivergenceTracker(), 1.0, 30.0) == []
    # at a fifth of the leg's speed: judged once it had time to speed up (5/1 + 5 s), re-issued
    # twice, then replan
    got = fly(DivergenceTracker(slow_fraction=0.5, slow_window_s=5.0, settle_s=3.0), 1.0, 30.0)
    actions = [a for _, a, _ in got]
    assert actions[:3] == ["reissue", "reissue", "replan"] and set(actions[3:]) <= {"replan"}
    assert got[0][0] >= 10.0 and all(slow for _, _, slow in got)
    assert got[1][0] - got[0][0] >= 3.0  # settling between tries
    # at the leg's speed: never
    assert fly(DivergenceTracker(slow_fraction=0.5), 5.0, 30.0) == []
    # held for a while (a collision yield), then flying at speed: the hold is no slowness
    assert fly(DivergenceTracker(slow_fraction=0.5), 5.0, 30.0, held_between=(5.0, 15.0)) == []
