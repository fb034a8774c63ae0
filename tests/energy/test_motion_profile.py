"""The vehicle type's motion profile is flown: cruise speed factor, dwell, stopping at every
waypoint, take-off and two-stage landing speeds; bad values are refused by name."""

from __future__ import annotations

import numpy as np
import pytest

from couav.energy.model import MOTION_FIELDS, WaypointMission, load_vehicle_type
from couav.energy.model.fly import fly
from couav.errors import ValidationError

QUAD = load_vehicle_type("quad-3s")
SQUARE = [[0.0, 0.0, 10.0], [60.0, 0.0, 10.0], [60.0, 60.0, 10.0], [0.0, 60.0, 10.0]]


def _fly(overrides: dict, hold=None, speed=4.0):
    veh = QUAD.with_overrides(overrides) if overrides else QUAD
    m = WaypointMission(SQUARE, speed_mps=speed, hold_s=hold)
    return fly([veh], [m], dt=0.1, max_time_s=900, record_every=2)


def test_cruise_speed_factor_is_the_speed_flown():
    tr = _fly({"motion.cruise_speed_factor": 0.75})
    v = np.hypot(tr.velocity[:, 0, 0], tr.velocity[:, 0, 1])
    assert v.max() == pytest.approx(3.0, abs=0.1)  # 0.75 x 4 m/s
    assert tr.end_s[0] > _fly({}).end_s[0] + 10.0


def test_dwell_adds_to_every_stop_and_stopping_replaces_passing():
    passing = _fly({})
    stopping = _fly({"motion.pass_through": False})
    dwelling = _fly({"motion.pass_through": False, "motion.dwell_s": 3.0})
    # two corners and the last point become stops: braking and accelerating costs time
    assert stopping.end_s[0] > passing.end_s[0] + 2.0
    # 3 s at each of the 4 stops (the first point, two corners, the last)
    assert dwelling.end_s[0] - stopping.end_s[0] == pytest.approx(12.0, abs=1.0)


def test_takeoff_and_two_stage_landing_speeds():
    slow_up = _fly({"motion.takeoff_speed_mps": 1.0})
    fast_down = _fly({"motion.land_speed_high_mps": 1.5, "motion.land_alt_low_m": 2.0})
    base = _fly({})
    climb = np.max(slow_up.velocity[: len(slow_up.t) // 4, 0, 2])
    assert climb == pytest.approx(1.0, abs=0.1)
    # 10 m at 0.5 m/s (20 s) against 8 m at 1.5 m/s and 2 m at 0.5 m/s (about 9.5 s)
    assert base.end_s[0] - fast_down.end_s[0] == pytest.approx(10.0, abs=2.5)
    assert slow_up.end_s[0] > base.end_s[0] + 4.0


@pytest.mark.parametrize("speed", [4.0, 10.0])
def test_jerk_limited_braking_stops_at_the_point_where_the_sqrt_controller_overshoots(speed):
    # a stop 100 m out and on: how far past it the vehicle goes before it turns to the next leg
    def fly_stop(overrides):
        veh = QUAD.with_overrides({"motion.pass_through": False, **overrides})
        m = WaypointMission([[0.0, 0.0, 15.0], [100.0, 0.0, 15.0], [100.0, 100.0, 15.0]], speed)
        tr = fly([veh], [m], dt=0.1, start=[[0.0, 0.0, 15.0]], max_time_s=300)
        left = [e.time_s for e in tr.events[0] if e.kind == "reached" and e.item == 1][0]
        x = tr.position[:, 0, 0][tr.t <= left + 1.0]
        return float(x.max() - 100.0), left

    sqrt_past, sqrt_t = fly_stop({})
    jerk_past, jerk_t = fly_stop({"motion.jerk_limited_braking": True})
    assert 0.5 < sqrt_past < 3.5  # passes the point at 1-2.5 m/s (0.7 m at 4 m/s, 3 m at 10)
    assert jerk_past < 0.4  # let go of at 0.5 m/s half a metre short, it drifts on as it turns
    # a trapezoid at 1 m/s^2 to rest at the point takes 100 / v + v s; the jerk ramps and the
    # acceptance radius take a little off and on; overshooting past the radius costs ~3 s
    assert jerk_t == pytest.approx(100.0 / speed + speed, abs=0.8)
    if sqrt_past > 2.0:
        assert sqrt_t > jerk_t + 2.0


def test_every_motion_field_is_a_vehicle_type_field_and_bad_values_are_named():
    for path in MOTION_FIELDS:
        group, name = path.split(".")
        assert hasattr(getattr(QUAD, group), name), path
    with pytest.raises(ValidationError, match="motion.pass_through.*true or false"):
        QUAD.with_overrides({"motion.pass_through": "yes"})
    with pytest.raises(ValidationError, match="motion.jerk_limited_braking.*true or false"):
        QUAD.with_overrides({"motion.jerk_limited_braking": 1.5})
    with pytest.raises(ValidationError, match="motion.cruise_speed_factor"):
        QUAD.with_overrides({"motion.cruise_speed_factor": 0.0})
    with pytest.raises(ValidationError, match="motion.dwell_s"):
        QUAD.with_overrides({"motion.dwell_s": -1.0})
    assert QUAD.with_overrides({"motion.takeoff_speed_mps": None}).motion.takeoff_speed_mps is None
