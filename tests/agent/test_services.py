"""The agent's safety services: the pure logic (no bus, no simulator).

The closed-loop tests fly the collision service on point masses written here, apart from the
simulator: an acceleration-limited position controller that flies to the last point it was
sent, statuses that reach the others a status period late, commands that take a while to land,
and a GPS bias per UAV; the separation is measured on the true positions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from couav.agent.services import orca
from couav.agent.services.base import Intent, Own, Peers
from couav.agent.services.collision import CollisionAvoidance, min_separation
from couav.agent.services.config import (
    CollisionConfig,
    ConnectivityConfig,
    DivergenceConfig,
    services_from_mapping,
)
from couav.agent.services.connectivity import (
    ConnectivityMaintenance,
    components,
    connected,
    first_disconnection,
    runaways,
)
from couav.agent.services.divergence import DivergenceWatch, deviation
from couav.errors import ValidationError


def P(*xs):
    return np.array(xs, float)


def peers(ids, pos, vel=None, target=None, speed=None, avoids=True, held=None, age=0.0):
    n = len(ids)
    pos = np.array([np.r_[p, 10.0][:3] if len(p) == 2 else p for p in pos], float)
    vel = np.zeros((n, 3)) if vel is None else np.array([np.r_[v, 0.0][:3] for v in vel], float)
    tgt = np.full((n, 3), np.nan)
    if target is not None:
        for i, t in enumerate(target):
            if t is not None:
                tgt[i] = np.r_[t, 10.0][:3]
    spd = np.full(n, np.nan) if speed is None else np.array(speed, float)
    return Peers(
        tuple(ids),
        pos,
        vel,
        tgt,
        spd,
        np.full(n, age),
        np.ones(n, bool),
        np.full(n, avoids, bool),
        np.zeros(n, bool) if held is None else np.array(held, bool),
    )


def own(pos, vel=(0, 0), uid="me", period=0.25, lag=0.05):
    return Own(uid, np.r_[pos, 10.0], np.r_[vel, 0.0], True, 0.0, 1.0, period, lag)


def goto(target, speed=5.0, start=None, since=-100.0):
    t = np.r_[target, 10.0]
    s = None if start is None else np.r_[start, 10.0]
    return Intent("goto", t, speed, None, s, "goto", since)


# ---- the rule: the same side for both of a pair, from mirrored inputs --------------------------


def test_a_head_on_pair_takes_the_same_side_and_each_keeps_the_other_on_its_left():
    # a east-bound at (0, 0), b west-bound at (30, 0): mirror images of each other
    la, side_a = orca.pair_line((30, 0), (10, 0), (5, 0), 8.0, 0.5, 2.0)
    lb, side_b = orca.pair_line((-30, 0), (-10, 0), (-5, 0), 8.0, 0.5, 2.0)
    assert side_a == side_b == "right"
    va = orca.solve([la], (5, 0), 5.0)
    vb = orca.solve([lb], (-5, 0), 5.0)
    assert va[1] < -0.5 and vb[1] > 0.5  # a turns south (its right), b north (its right)
    assert va == pytest.approx(-vb)  # mirror images: neither decides for the other


def test_the_side_does_not_hang_on_noise_near_the_line_between_them():
    sides = {orca.pair_line((30, e), (10, 0), (5, 0), 8.0, 0.5, 2.0)[1] for e in (-0.3, 0, 0.3)}
    assert sides == {"right"}
    # a pair already passing clear on its left keeps that side
    _, side = orca.pair_line((30, -12), (10, 0), (5, 0), 8.0, 0.5, 2.0)
    assert side == "left"


def test_a_pair_hovering_inside_the_radius_stays_put_and_one_too_close_gets_apart():
    line, side = orca.pair_line((7, 0), (0, 0), (0, 0), 8.0, 0.5, 2.0, hard_radius=5.0)
    assert side == "keep" and not orca.violates(line, 0.0, 0.0)  # hovering is fine
    assert orca.violates(line, 1.0, 0.0)  # closing in is not
    line, side = orca.pair_line((3, 0), (0, 0), (0, 0), 8.0, 0.5, 2.0, hard_radius=5.0)
    assert side == "apart" and orca.violates(line, 0.0, 0.0)


def test_closest_approach_of_crossing_and_parallel_tracks():
    t, d = orca.closest_approach((10, -10), (1, -1), horizon=60)  # both at (10, 0) at t=10
    assert t == pytest.approx(10.0) and d == pytest.approx(0.0, abs=1e-9)
    t, d = orca.closest_approach((0, 3), (0, 0), horizon=60)
    assert t == 0.0 and d == pytest.approx(3.0)
    t, d = orca.closest_approach((100, 0), (2, 0), horizon=10)
    assert t == 10.0 and d == pytest.approx(80.0)


# ---- the service -------------------------------------------------------------------------------


def test_a_clear_way_goes_on_and_a_conflict_is_a_sidestep_to_the_right():
    svc = CollisionAvoidance(CollisionConfig(min_sep_m=5.0))
    far = peers(["b"], [(0, 200)])
    assert svc.decide(own((0, 0)), far, goto((40, 0)), 0.0).go
    b = peers(["b"], [(34, 0)], vel=[(-5, 0)])
    d = svc.decide(own((0, 0), (5, 0)), b, goto((40, 0)), 0.0)
    assert d.verdict == "sidestep" and d.by == "collision" and "b" in d.reason
    assert d.point[1] < 0 and d.point[0] > 0  # ahead, to its right (south of an east-bound)
    assert d.data["sides"] == ["right"]
    assert d.data["radius_m"] > 5.0 + 3.5  # min_sep + the position uncertainty + the reaction


def test_a_neighbour_on_the_ground_or_far_above_is_no_conflict():
    svc = CollisionAvoidance(CollisionConfig())
    b = peers(["b"], [(20, 0, 10)], vel=[(-5, 0)])
    grounded = Peers(
        *(b.ids, b.pos, b.vel, b.target, b.speed, b.age_s), np.zeros(1, bool), b.avoids, b.held
    )
    assert svc.decide(own((0, 0), (5, 0)), grounded, goto((40, 0)), 0.0).go
    high = peers(["b"], [(20, 0, 40)], vel=[(-5, 0)])
    assert svc.decide(own((0, 0), (5, 0)), high, goto((40, 0)), 0.0).go


def test_altitude_layers_clear_of_the_band_never_conflict_and_a_climb_through_one_does():
    # the demo's plan: crossing routes on layers 3 m apart; the band is vertical_sep_m (1) +
    # altitude_uncertainty_m (1) = 2 m
    svc = CollisionAvoidance(CollisionConfig())
    me = Own("me", P(0, 0, 10), P(5, 0, 0), True, 0.0, 1.0, 0.25, 0.05)
    east = Intent("goto", P(40, 0, 10), 5.0, None, P(0, 0, 10), "goto", -100.0)
    up, level = P(20, 0, 13), P(20, 0, 11)
    for where, conflict in ((up, False), (level, True)):
        b = peers(["b"], [where], vel=[(-5, 0)], target=[(-20, 0, where[2])])
        assert svc.decide(me, b, east, 0.0).go is not conflict, where
    # a peer at 13 m climbing to 20 m is no conflict; one descending to land through 10 m is
    b = peers(["b"], [up], vel=[(-5, 0)], target=[(-20, 0, 20.0)])
    assert svc.decide(me, b, east, 0.0).go
    b = peers(["b"], [up], vel=[(-5, 0)], target=[(-20, 0, 0.0)])
    assert not svc.decide(me, b, east, 0.0).go
    # so is one without a target sinking fast (a landing): its vertical speed carries it down
    sinking = peers(["b"], [up], vel=[(-5, 0)])
    sinking.vel[0, 2] = -2.0
    assert not svc.decide(me, sinking, east, 0.0).go
    # and our own climb through its layer
    climb = Intent("goto", P(40, 0, 16), 5.0, None, P(0, 0, 10), "goto", -100.0)
    b = peers(["b"], [up], vel=[(-5, 0)], target=[(-20, 0, 13.0)])
    assert not svc.decide(me, b, climb, 0.0).go


def test_the_fence_look_ahead_lets_a_uav_stop_at_its_target_near_the_edge_not_drift_past_it():
    from couav.agent.fence import Fence
    from couav.agent.services.config import GeofenceConfig
    from couav.agent.services.geofence import FenceKeeping
    from couav.geo import GeoPoint, LocalFrame
    from couav.transport.schemas import Geofence

    frame = LocalFrame(GeoPoint(47.0, 8.0, 500.0))
    corners = [
        frame.point(e, n, 0.0) for e, n in ((-100, -100), (10, -100), (10, 100), (-100, 100))
    ]
    spec = Geofence(shape="polygon", ceiling_m=40.0, polygon=tuple((c.lat, c.lon) for c in corners))
    fence = Fence.from_spec(spec)
    svc = FenceKeeping(GeofenceConfig(), lambda: [fence], lambda: frame, 1.0)
    # 3 m short of a target 2 m inside the east edge, at 5 m/s (braking: 12.5 m): it arrives
    me = Own("me", P(5, 0, 10), P(5, 0, 0), True, 0.0, 10.0, 1.0, 0.2)
    home = Intent("goto", P(8, 0, 10), 5.0, None, P(-50, 0, 10), "goto", -100.0)
    assert svc.decide(me, Peers.none(), home, 0.0).go
    # pushed sideways toward the edge while its command goes north: held inside
    fresh = FenceKeeping(GeofenceConfig(), lambda: [fence], lambda: frame, 1.0)
    pushed = Own("me", P(3, 0, 10), P(4, 3, 0), True, 0.0, 10.0, 1.0, 0.2)
    north = Intent("goto", P(3, 60, 10), 3.0, None, P(3, -50, 10), "goto", -100.0)
    d = fresh.decide(pushed, Peers.none(), north, 0.0)
    assert d.verdict == "hold" and d.by == "geofence"
    # a trajectory toward the edge at its own speed, or lagging far behind its point: it goes on
    fast = Own("me", P(0, 0, 10), P(4, 0, 0), True, 0.0, 10.0, 1.0, 0.2)
    slow = Own("me", P(0, 0, 10), P(0.2, 0, 0), True, 0.0, 10.0, 1.0, 0.2)
    for me in (fast, slow):
        fresh = FenceKeeping(GeofenceConfig(), lambda: [fence], lambda: frame, 1.0)
        point = Intent("follow", P(8, 0, 10), 4.0, P(4, 0, 0), None, "trajectory", -100.0)
        assert fresh.decide(me, Peers.none(), point, 0.0).go
    # faster than its trajectory toward the edge (pushed): held
    fresh = FenceKeeping(GeofenceConfig(), lambda: [fence], lambda: frame, 1.0)
    point = Intent("follow", P(4, 0, 10), 1.0, P(1, 0, 0), None, "trajectory", -100.0)
    ahead = Own("me", P(3, 0, 10), P(4, 0, 0), True, 0.0, 10.0, 1.0, 0.2)
    assert fresh.decide(ahead, Peers.none(), point, 0.0).verdict == "hold"


def test_the_radius_grows_with_reaction_time_and_status_age_not_with_a_test():
    svc = CollisionAvoidance(CollisionConfig(min_sep_m=5.0, position_uncertainty_m=2.0))
    fast, slow = own((0, 0), period=1.0, lag=0.2), own((0, 0), period=0.1, lag=0.02)
    r_fast = svc.radius(fast, np.array([10.0]), np.array([1.0]))[0]
    r_slow = svc.radius(slow, np.array([10.0]), np.array([0.1]))[0]
    assert r_slow == pytest.approx(5 + 2 + 10 * 0.12 + 0.5 * 0.01)
    assert r_fast == pytest.approx(5 + 2 + 10 * 1.2 + 0.5 * 1.0)


def test_a_neighbour_that_does_not_avoid_is_cleared_alone():
    svc = CollisionAvoidance(CollisionConfig())
    coop = svc.decide(own((0, 0), (5, 0)), peers(["b"], [(30, 0)], [(-5, 0)]), goto((60, 0)), 0)
    alone = svc.decide(
        own((0, 0), (5, 0)), peers(["b"], [(30, 0)], [(-5, 0)], avoids=False), goto((60, 0)), 0
    )
    assert alone.point[1] < coop.point[1] < 0  # the whole avoidance, not half: farther right


# ---- closed loop on point masses ---------------------------------------------------------------


def fly(starts, targets, *, hover=(), period=0.5, lag=0.2, gps=1.0, seed=0, speed=5.0, a=1.0):
    """Fly point masses to their targets with every agent's collision service deciding at its
    status period; returns (the smallest true separation, when all were within 1 m of their
    targets, or None, how many times any UAV went from steering to its command and back)."""
    rng = np.random.default_rng(seed)
    n, dt = len(starts), 0.05
    p, v = np.array(starts, float), np.zeros((len(starts), 2))
    tgt = np.array(targets, float)
    aim, aim_speed = tgt.copy(), np.full(n, speed)
    svc = [CollisionAvoidance(CollisionConfig(min_sep_m=5.0, accel_mps2=a)) for _ in range(n)]
    bias = rng.normal(0.0, gps, (n, 2))
    seen = (p.copy(), v.copy(), 0.0)  # the statuses every agent has of the others
    pending: list[tuple[float, int, np.ndarray, float]] = []
    t, next_decision, d_min, flips = 0.0, 0.0, math.inf, 0
    was = [False] * n
    while t < 120.0:
        if t >= next_decision:
            next_decision += period
            sp, sv, st = seen
            for i in range(n):
                it = (
                    Intent("hold", np.r_[tgt[i], 10.0], None, None, None, "hover")
                    if i in hover
                    else goto(tgt[i], speed)
                )
                others = [j for j in range(n) if j != i]
                age = t - st
                pe = peers(
                    [f"u{j}" for j in others],
                    [sp[j] + bias[j] + sv[j] * age for j in others],
                    [sv[j] for j in others],
                    age=age,
                )
                me = Own(
                    f"u{i}",
                    np.r_[p[i] + bias[i], 10.0],
                    np.r_[v[i], 0.0],
                    True,
                    t,
                    1.0,
                    period,
                    lag,
                )
                d = svc[i].decide(me, pe, it, t)
                steering = not d.go
                flips += steering != was[i] and not steering
                was[i] = steering
                point = tgt[i] if d.go else (p[i] if d.verdict == "hold" else d.point[:2] - bias[i])
                pending.append((t + lag, i, np.array(point, float), d.speed or speed))
            seen = (p.copy(), v.copy(), t)
        for item in [x for x in pending if x[0] <= t]:
            aim[item[1]], aim_speed[item[1]] = item[2], item[3]
        pending = [x for x in pending if x[0] > t]
        for i in range(n):  # a position controller: fly to the aim, brake to arrive, accel-limited
            d = aim[i] - p[i]
            dist = float(np.linalg.norm(d))
            want = d / dist * min(aim_speed[i], math.sqrt(2 * a * dist), dist) if dist > 1e-6 else 0
            dv = want - v[i]
            ndv = float(np.linalg.norm(dv))
            v[i] += dv * min(1.0, a * dt / ndv) if ndv > 0 else 0
        p += v * dt
        t += dt
        d_min = min(d_min, min_separation(p))
        if (np.linalg.norm(p - tgt, axis=1) < 1.0).all():
            return d_min, t, flips
    return d_min, None, flips


SCENARIOS = {
    "head-on": ([(0, 30), (34, 30)], [(40, 30), (-6, 30)], ()),  # the deadlock
    "crossing": ([(-30, 0), (0, -30)], [(30, 0), (0, 30)], ()),
    "overtaking": ([(0, 0), (12, 0)], [(80, 0), (40, 0)], ()),
    "four through the centre": (
        [(0, 0), (40, 0), (40, 40), (0, 40)],
        [(40, 40), (0, 40), (0, 0), (40, 0)],
        (),
    ),
    "hovering on the path": ([(0, 0), (30, 0)], [(60, 0), (30, 0)], (1,)),
}


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("period,lag", [(0.25, 0.05), (1.0, 0.3)])
def test_every_encounter_keeps_the_minimum_and_everyone_arrives(name, period, lag):
    starts, targets, hover = SCENARIOS[name]
    d_min, arrived, flips = fly(starts, targets, hover=hover, period=period, lag=lag)
    assert arrived is not None and arrived < 60.0, (name, d_min)
    assert d_min >= 5.0, (name, d_min)
    assert flips <= 2 * len(starts), (name, flips)  # no oscillation between steering and going


def test_without_the_service_the_same_moves_collide():
    """The scenarios are real conflicts: flown straight, each comes closer than the minimum."""
    for name, (starts, targets, hover) in SCENARIOS.items():
        p, t = np.array(starts, float), np.array(targets, float)
        s = np.linspace(0.0, 1.0, 400)[:, None, None]
        track = p[None] + (t - p)[None] * s  # straight lines, the same pace (hover: stays)
        for i in hover:
            track[:, i] = p[i]
        assert min(min_separation(q) for q in track) < 5.0, name


# ---- connectivity ------------------------------------------------------------------------------


def test_link_graph_components_and_the_look_ahead():
    pos = np.array([[0, 0], [40, 0], [90, 0]], float)
    assert connected(pos, 50.0) and not connected(pos, 45.0)
    assert components(np.linalg.norm(pos[:, None] - pos[None], axis=-1) <= 45) == [[0, 1], [2]]
    target = np.array([[np.nan, np.nan], [100, 0], [np.nan, np.nan]])
    speed = np.array([0, 5, 0], float)
    held = np.zeros(3, bool)
    pos3 = np.array([[0, 0], [20, 0], [0, 20]], float)
    t = first_disconnection(pos3, target, speed, held, 40.0, 20.0)
    assert t == pytest.approx(4.5)  # b passes 40 m from a and c
    assert runaways(("a", "b", "c"), pos3, target, speed, held, 40.0, 20.0) == ["b"]


def test_a_move_that_would_disconnect_is_refused_or_held_and_released_when_followed():
    svc = ConnectivityMaintenance(ConnectivityConfig(comm_range_m=40.0))
    others = peers(["a", "c"], [(0, 0), (0, 20)])
    me = own((20, 0))
    refused = svc.admit(me, others, goto((100, 0)))
    assert refused.verdict == "refuse" and "beyond the communication range 40 m" in refused.reason
    assert svc.admit(me, others, goto((30, 0))).go
    assert svc.decide(me, others, goto((100, 0)), 0.0).verdict == "hold"
    following = peers(["a", "c"], [(0, 0), (0, 20)], target=[(80, 0), (80, 20)], speed=[5, 5])
    assert svc.decide(me, following, goto((100, 0)), 1.0).go
    svc.comm_range = None  # no range: the service is off
    assert svc.decide(me, others, goto((100, 0)), 2.0).go


def fly_linked(moves, comm, horizon=10.0, period=0.5, t_max=200.0):
    """Point masses flying straight at their speeds, each agent's connectivity service deciding
    at its status period from the others' last statuses (a held peer reported standing, a paced
    one at its pace, as :class:`PeerTable` reads them). Returns (when all were at their targets,
    or None; whether the link graph held at every step; the verdicts seen)."""
    ids = list(moves)
    p = np.array([moves[u][0] for u in ids], float)
    tgt = np.array([moves[u][1] for u in ids], float)
    want = np.array([moves[u][2] for u in ids], float)
    svc = {u: ConnectivityMaintenance(ConnectivityConfig(comm_range_m=comm, horizon_s=horizon))
           for u in ids}  # fmt: skip
    fly_at, held = want.copy(), np.zeros(len(ids), bool)
    seen_verdicts, linked, t, dt = set(), True, 0.0, 0.05
    next_decision = 0.0
    while t < t_max:
        if t >= next_decision:
            next_decision += period
            status = (p.copy(), fly_at.copy(), held.copy())
            for i, u in enumerate(ids):
                others = [j for j in range(len(ids)) if j != i]
                sp, ss, sh = status
                pe = peers([ids[j] for j in others], [sp[j] for j in others],
                           target=[tgt[j] for j in others], speed=[ss[j] for j in others],
                           held=[sh[j] for j in others])  # fmt: skip
                d = svc[u].decide(own(p[i]), pe, goto(tgt[i], want[i]), t)
                seen_verdicts.add(d.verdict)
                held[i] = d.verdict == "hold"
                fly_at[i] = 0.0 if held[i] else (d.speed if d.verdict == "pace" else want[i])
        step = tgt - p
        dist = np.linalg.norm(step, axis=1)
        move = np.minimum(dist, fly_at * dt)
        p += (
            np.where(dist[:, None] > 1e-9, step / np.maximum(dist, 1e-9)[:, None], 0)
            * move[:, None]
        )
        linked &= connected(p, comm)
        t += dt
        if (dist < 0.5).all():
            return t, linked, seen_verdicts
    return None, linked, seen_verdicts


def test_a_uav_sent_ahead_of_those_it_must_keep_in_range_is_paced_with_them_not_deadlocked():
    """The planned move of tests/swarm/test_cooperation_sim.py: three UAVs 20 m apart in a line,
    range 30 m; the middle one is sent 45 m north at 5 m/s, its neighbours 30 m at 1.5 m/s (where
    they end, its target is 25 m from each). Held, it waited for them while they, projecting it
    standing, waited for it; paced, it flies with them and everyone arrives, linked throughout."""
    moves = {
        "uav1": ((-30, -40), (-30, -10), 1.5),
        "uav2": ((-10, -40), (-10, 5), 5.0),
        "uav3": ((10, -40), (10, -10), 1.5),
    }
    arrived, linked, verdicts = fly_linked(moves, 30.0)
    assert arrived is not None and arrived < 45.0, verdicts
    assert linked and "pace" in verdicts
    # holds alone (no pace): the deadlock this replaced
    import couav.agent.services.connectivity as con

    paces, con.PACES = con.PACES, ()
    try:
        arrived, linked, verdicts = fly_linked(moves, 30.0, t_max=120.0)
    finally:
        con.PACES = paces
    assert arrived is None and "hold" in verdicts


def test_a_fleet_already_apart_is_not_frozen():
    svc = ConnectivityMaintenance(ConnectivityConfig(comm_range_m=40.0))
    assert svc.decide(own((0, 0)), peers(["a"], [(100, 0)]), goto((200, 0)), 0.0).go


# ---- divergence --------------------------------------------------------------------------------


def test_divergence_reissues_then_gives_up():
    assert deviation(P(50, 4), P(0, 0), P(100, 0)) == pytest.approx(4.0)
    assert deviation(P(-3, 4), P(0, 0), P(100, 0)) == pytest.approx(5.0)
    svc = DivergenceWatch(DivergenceConfig(threshold_m=3.0, max_reissues=2, settle_s=3.0))
    leg = goto((100, 0), start=(0, 0))
    pushed = own((50, 6), (0.3, 2.0))
    # a re-issued move gets the time to turn onto it: speed / accel (5 s at 5 m/s and 1 m/s^2)
    assert svc.decide(pushed, Peers.none(), leg, 0.0).verdict == "reissue"
    assert svc.decide(pushed, Peers.none(), leg, 4.0).go  # turning onto it
    assert svc.decide(pushed, Peers.none(), leg, 6.0).verdict == "reissue"
    assert svc.decide(pushed, Peers.none(), leg, 12.0).verdict == "unrecoverable"
    homing = own((50, 6), (4.9, -0.6))  # off its segment but flying to its target at speed
    assert DivergenceWatch(DivergenceConfig()).decide(homing, Peers.none(), leg, 0.0).go
    # just after a sidestep across its leg the UAV still drifts: not judged while it turns
    fresh = goto((100, 0), start=(50, 0), since=0.0)
    drifting = own((50, 6), (0.0, 4.0))
    assert DivergenceWatch(DivergenceConfig()).decide(drifting, Peers.none(), fresh, 3.0).go


# ---- configuration -----------------------------------------------------------------------------


def test_the_services_table_defaults_shorthands_and_errors():
    c = services_from_mapping(None)
    assert c.collision.enabled and c.collision.min_sep_m == 5.0
    assert c.connectivity.enabled and c.connectivity.comm_range_m is None
    c = services_from_mapping({"collision": False, "connectivity": {"comm_range_m": 80}})
    assert not c.collision.enabled and c.connectivity.comm_range_m == 80
    with pytest.raises(ValidationError, match="services.collision.min_sep_m"):
        services_from_mapping({"collision": {"min_sep_m": -1}})
    with pytest.raises(ValidationError, match="min_sepp"):
        services_from_mapping({"collision": {"min_sepp": 3}})


# ---- the guard's commands against the autopilot's own manoeuvres --------------------------------


def test_a_landing_is_never_cut_short_by_a_sidestep_the_guard_had_not_yet_sent():
    """The demo's landing that never ended: a sidestep decided a tick before the landing reached
    the autopilot after it, and the UAV hovered. A manoeuvre waits for the guard's command under
    way and voids the one not yet sent."""
    import asyncio

    from couav.agent.autopilot import Telemetry
    from couav.agent.services.config import ServicesConfig
    from couav.agent.services.guard import Guard, GuardedAutopilot
    from couav.geo import GeoPoint, LocalFrame

    calls: list[str] = []

    class Autopilot:
        def telemetry(self):
            return Telemetry()

        async def goto(self, *a, **k):
            calls.append("goto start")
            await asyncio.sleep(0.05)  # a command takes a while to be acknowledged
            calls.append("goto done")

        async def land(self):
            calls.append("land")

    async def go():
        ap = Autopilot()
        guard = Guard("me", ap, ServicesConfig(), lambda: [], lambda *a, **k: None)
        guard._frame = LocalFrame(GeoPoint(47.0, 8.0, 500.0))
        guard._send("sidestep", P(5, 0, 10), 2.0, 0.0)  # under way
        await asyncio.sleep(0.01)
        guard._send("sidestep", P(6, 0, 10), 2.0, 0.1)  # decided, not yet sent
        await GuardedAutopilot(ap, guard).land()
        await asyncio.sleep(0.1)
        await guard.close()

    asyncio.run(go())
    assert calls == ["goto start", "goto done", "land"], calls
