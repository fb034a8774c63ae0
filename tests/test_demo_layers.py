"""The demo's plan keeps what its agents really keep at the demo's speed-up: layer-mates out of
the collision service's radius and of the phase gap the soft sync allows, the geofence beyond
the fence service's look-ahead."""

import numpy as np
import pytest

from couav.agent.flight import TRAJECTORY_TOLERANCE_S
from couav.agent.services.base import Intent, Own, Peers
from couav.agent.services.collision import CollisionAvoidance
from couav.agent.services.config import CollisionConfig, GeofenceConfig
from couav.agent.services.geofence import FenceKeeping
from couav.agent.trajectory import ReferenceClock
from couav.demo.search import FENCE_MARGIN_M, fence_margin, layer_separation
from couav.plan.layers import BAND_M, SLACK_S, conflicts
from couav.plan.routes import Route, TimedRoutes

SPEED = 4.0  # the demo's cruise speed, m/s
STATUS_S = 0.1  # wall s between two statuses (10 Hz)


def _east_bound(speedup: float) -> Own:
    """A UAV east-bound at SPEED, timed as the agents are at ``speedup`` (a status period and a
    command's latency of wall time, in vehicle s)."""
    return Own(
        "a",
        np.array([0.0, 0.0, 10.0]),
        np.array([SPEED, 0.0, 0.0]),
        True,
        0.0,
        speedup,
        period_s=STATUS_S * speedup,
        command_lag_s=0.05 * speedup,
    )


def _head_on(offset_m: float, speedup: float):
    """What the collision service of a UAV east-bound at SPEED decides about a layer-mate
    west-bound on a parallel track ``offset_m`` to its north, 40 m ahead, timed as the agents
    are at ``speedup`` (a status period and a command's latency of wall time, in vehicle s)."""
    period = STATUS_S * speedup
    own = _east_bound(speedup)
    peer = Peers(
        ("b",),
        np.array([[40.0, offset_m, 10.0]]),
        np.array([[-SPEED, 0.0, 0.0]]),
        np.array([[-200.0, offset_m, 10.0]]),
        np.array([SPEED]),
        np.array([period]),
        np.ones(1, bool),
        np.ones(1, bool),
        np.zeros(1, bool),
    )
    goto = Intent("goto", np.array([200.0, 0.0, 10.0]), SPEED, None, None, "goto", -100.0)
    return CollisionAvoidance(CollisionConfig()).decide(own, peer, goto, 0.0)


@pytest.mark.parametrize("speedup", [1.0, 10.0])
def test_a_layer_mate_outside_the_demos_band_is_no_conflict_for_the_agents(speedup):
    band, _ = layer_separation(SPEED, speedup)
    assert _head_on(band + 0.5, speedup).go


def test_at_10x_the_agents_sidestep_a_layer_mate_the_default_band_calls_apart():
    # 12 m (BAND_M) is clear of the agents' radius at 1x, not at 10x: the seed-4 sidesteps
    assert _head_on(BAND_M + 0.5, 1.0).go
    assert _head_on(BAND_M + 0.5, 10.0).verdict == "sidestep"
    band, _ = layer_separation(SPEED, 10.0)
    assert band > BAND_M + 5.0
    a = [[0, -60, 0], [30, 60, 0]]  # east-bound, through x = 0 at t = 15
    b = [[0, 60, BAND_M + 2.0], [30, -60, BAND_M + 2.0]]  # west-bound, 14 m north
    routes = TimedRoutes((Route(np.array(a, float)), Route(np.array(b, float))))
    assert not conflicts(routes)[0, 1]
    assert conflicts(routes, band_m=band)[0, 1]


def test_the_slack_covers_a_member_as_far_behind_as_the_soft_sync_flies_on():
    clock = ReferenceClock(TRAJECTORY_TOLERANCE_S)
    behind = 2.0 * TRAJECTORY_TOLERANCE_S - 0.1
    assert clock.rate_for([behind]) > 0.0  # the fleet's reference still moves: it flies on
    _, slack = layer_separation(SPEED, 10.0)
    assert slack > behind > SLACK_S
    # crossing at the origin 9 s apart at 5 m/s: within the band (12 m) of each other's
    # positions 6.25 s apart, never 5
    a = [[0, -50, 0], [20, 50, 0]]  # at the origin at t = 10
    b = [[0, 0, -95], [20, 0, 5]]  # there at t = 19
    routes = TimedRoutes((Route(np.array(a, float)), Route(np.array(b, float))))
    assert not conflicts(routes)[0, 1]
    assert conflicts(routes, slack_s=slack)[0, 1]


@pytest.mark.parametrize("speedup", [1.0, 10.0])
def test_the_fence_stands_beyond_where_the_agents_fence_look_ahead_would_stop_a_uav(speedup):
    """A UAV off its command at the cruise speed (a corner: its trajectory's velocity turned
    away from its own) is held where its stopping point would be outside: at 10x, with a
    reaction of two status periods in vehicle s, that is beyond FENCE_MARGIN_M."""
    own = _east_bound(speedup)
    keeper = FenceKeeping(GeofenceConfig(), list, lambda: None, CollisionConfig().accel_mps2)
    reach = float(keeper.stopping_point(own)[0])
    assert reach <= fence_margin(SPEED, speedup) + 1e-9
    assert (reach > FENCE_MARGIN_M) == (speedup > 1.0)


def test_offline_the_layers_and_fence_are_those_of_no_late_reaction():
    """Offline no agent flies the task (the simulator follows the timelines): its layers and fence
    take no reaction time at the speed-up (at 10x the 100-UAV demo's 21 m band gave 23 layers
    where 16 keep it apart, and its layers took 40 s of its minute)."""
    from couav.demo.search import DemoOptions

    offline, live = DemoOptions(offline=True, speedup=10.0), DemoOptions(speedup=10.0)
    assert offline.layer_separation() == (BAND_M, SLACK_S)
    assert offline.fence_margin() == FENCE_MARGIN_M
    assert live.layer_separation() == layer_separation(SPEED, 10.0)
    assert live.layer_separation()[0] > BAND_M and live.fence_margin() > FENCE_MARGIN_M
