"""Flying through waypoints as PX4 does: the corner speed, and the flight model passing corners."""

import math

import numpy as np
import pytest

from couav.energy.model import WaypointMission, load_vehicle_type
from couav.energy.model.corner import corner_speed, lead_m, pass_target, passed
from couav.energy.model.fly import fly

QUAD = load_vehicle_type("quad-3s")


def _tangent_circle_speed(turn_deg: float, accel: float, radius: float) -> float:
    """The speed on the circle tangent to both legs ``radius`` from the corner, at ``accel``
    sideways (geometry apart from corner.py: the circle's radius from the heading change)."""
    heading_change = math.radians(turn_deg)
    r = radius / math.tan(heading_change / 2)  # tangent length = r * tan(change / 2)
    return math.sqrt(accel * r)


@pytest.mark.parametrize("turn_deg", [30, 60, 90, 135])
def test_corner_speed_is_the_tangent_circles(turn_deg):
    h = math.radians(turn_deg)
    prev, wp, nxt = [-50, 0, 10], [0, 0, 10], [50 * math.cos(h), 50 * math.sin(h), 10]
    v = corner_speed(prev, wp, nxt, 15, 15, accel_h=2.0, radius=3.0, factor=0.5)
    assert v == pytest.approx(_tangent_circle_speed(turn_deg, 0.5 * 2.0, 3.0), rel=1e-6)


def test_corner_speed_limits():
    a = dict(accel_h=1.0, radius=2.0, factor=0.5)
    # straight on: the legs' speeds and stopping within the next leg are all that limit it
    assert corner_speed([0, 0, 5], [10, 0, 5], [50, 0, 5], 4, 6, **a) == 4
    assert corner_speed([0, 0, 5], [10, 0, 5], [12.5, 0, 5], 9, 9, **a) == pytest.approx(
        math.sqrt(2 * 1.0 * 2.5)
    )
    assert corner_speed([0, 0, 5], [10, 0, 5], [0, 0, 5], 4, 4, **a) == 0  # a reversal
    assert corner_speed([0, 0, 5], [10, 0, 5], [20, 0, 8], 4, 4, **a) == 0  # altitude changes
    assert corner_speed([0, 0, 5], [10, 0, 5], [11, 0, 5], 4, 4, **a) == 0  # overlapping points


def test_pass_target_makes_the_sqrt_law_ask_for_the_corner_speed_at_the_radius():
    accel, gain, radius = 1.0, 1.0, 2.0
    for v in (1.5, 3.0, 4.0):
        t = pass_target([0, 0, 10], [30, 0, 10], v, radius, accel, gain)
        err = t[0] - (30 - radius)  # from the point where the turn begins
        demand = math.sqrt(2 * accel * (err - accel / (2 * gain**2)))
        assert demand == pytest.approx(v) and t[1] == 0 and t[2] == 10
        assert lead_m(v, accel, gain) == pytest.approx(err)
    assert np.allclose(pass_target([0, 0, 10], [30, 0, 10], 0.0, radius, accel, gain), [30, 0, 10])
    # a slow corner: the target stays short of the waypoint, never before the circle's middle
    assert pass_target([0, 0, 10], [30, 0, 10], 0.3, radius, accel, gain)[0] == 29


def test_passed_inside_the_radius_or_beyond_along_the_leg():
    o, wp = [0, 0, 10], [20, 0, 10]
    assert passed(o, wp, [18.5, 1.0, 10], 2.0)
    assert not passed(o, wp, [17.0, 0.0, 10], 2.0)
    assert passed(o, wp, [20.5, 6.0, 10], 2.0)  # wide, but past the waypoint
    assert not passed(o, wp, [19.5, 0.0, 13], 2.0)  # not at its altitude yet


def test_collinear_waypoints_are_flown_at_cruise_and_stops_cost_time():
    wps = [[x, 0, 10] for x in range(10, 101, 10)]
    flown = {}
    for through in (True, False):
        v = QUAD.with_overrides({"motion.pass_through": through})
        tr = fly([v], [WaypointMission(wps, speed_mps=4)], dt=0.05)
        speed = np.linalg.norm(tr.velocity[:, 0, :2], axis=1)
        middle = (tr.position[:, 0, 0] > 20) & (tr.position[:, 0, 0] < 80)
        flown[through] = (float(tr.end_s[0]), float(tr.energy_j[0]), float(speed[middle].min()))
    assert flown[True][2] > 3.9  # never slows down between the points
    assert flown[False][2] < 0.6  # stops at each
    assert flown[True][0] < 0.75 * flown[False][0] and flown[True][1] < 0.75 * flown[False][1]
    one_leg = fly([QUAD], [WaypointMission([[100, 0, 10]], speed_mps=4)], dt=0.05)
    assert flown[True][0] == pytest.approx(float(one_leg.end_s[0]), abs=1.0)


def test_square_corners_are_flown_through_close_to_each_corner():
    sq = [[40, 0, 10], [40, 40, 10], [0, 40, 10], [0, 0, 10]]
    tr = fly([QUAD], [WaypointMission(sq, speed_mps=4)], dt=0.05)
    reached = [e for e in tr.events[0] if e.kind == "reached"]
    assert [e.item for e in reached] == [0, 1, 2, 3]
    for e in reached[:3]:  # the corners: through them without stopping
        k = int(np.searchsorted(tr.t, e.time_s))
        assert float(np.linalg.norm(tr.velocity[k, 0, :2])) > 1.0
    track = tr.position[:, 0, :2]
    for c in sq[:3]:
        assert float(np.min(np.linalg.norm(track - np.array(c[:2]), axis=1))) < 2.0
    stopped = fly(
        [QUAD.with_overrides({"motion.pass_through": False})], [WaypointMission(sq, speed_mps=4)]
    )
    assert tr.end_s[0] < stopped.end_s[0] - 3


@pytest.mark.parametrize("speed", [5.0, 10.0])
def test_a_corner_flown_through_follows_its_rule_and_its_factor(speed):
    # the demand brakes toward the corner speed as PX4 plans it: the right-angle corner is passed
    # at its rule (a little above, the reference's last lag), and the factor moves it; with the
    # square-root braking alone a corner at 10 m/s was passed at 2.8-3.8 m/s for any factor
    accel = 2.5
    wps = [[0, 0, 10], [120, 0, 10], [120, 120, 10]]
    flown = {}
    for f in (0.3, 1.0):
        v = QUAD.with_overrides({"limits.accel_h_mps2": accel, "motion.corner_accel_factor": f})
        tr = fly([v], [WaypointMission(wps, speed_mps=speed)], dt=0.05)
        near = np.linalg.norm(tr.position[:, 0, :2] - np.array([120.0, 0.0]), axis=1) < 10
        slowest = float(np.linalg.norm(tr.velocity[near, 0, :2], axis=1).min())
        rule = corner_speed(*wps, speed, speed, accel, v.nav.acceptance_radius_m, f)
        assert rule <= slowest <= rule + 0.6, (f, slowest, rule)
        flown[f] = slowest
    assert flown[1.0] > 1.3 * flown[0.3]
