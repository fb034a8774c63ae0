"""ArduCopter's sliding-target navigation, the commanded stops read back from a target, and the
airborne interval: the pieces the re-simulation of a field log rests on (docs/fidelity.md)."""

from __future__ import annotations

import numpy as np
import pytest

from couav.energy.logs.common import reconstruct_waypoints, simplify_3d
from couav.energy.metrics import airborne_interval, summarize_airborne
from couav.energy.model import WaypointMission, load_vehicle_type
from couav.energy.model.fly import fly
from couav.energy.model.leash import LeashNavigator, arducopter_overrides, leash_length
from couav.records import FlightRecord, RecordMeta


def test_leash_length_is_arducopters():
    # AC_PosControl::calc_leash_length: accel / (2 kP^2) + v^2 / (2 accel) beyond the linear range
    assert leash_length(5.0, 1.0, 1.0) == pytest.approx(13.0)
    assert leash_length(0.5, 1.0, 1.0) == pytest.approx(1.0)  # linear range, and the 1 m minimum
    assert leash_length(2.5, 1.0, 1.0) == pytest.approx(3.625)


def _fly(navigator, legs_m=(60.0,), speed=5.0):
    veh = load_vehicle_type("quad-3s")
    x = np.cumsum([0.0, *legs_m])
    wps = [[float(v), 0.0, 5.0] for v in x]
    m = WaypointMission(wps, speed_mps=speed, hold_s=[1.0] * len(wps))
    return fly([veh], [m], dt=0.05, max_time_s=300, navigator=navigator)


def test_sliding_target_lags_and_never_reaches_cruise_on_a_short_leg():
    from couav.energy.model.navigator import FleetNavigator

    direct, leash = _fly(FleetNavigator), _fly(LeashNavigator)
    v_direct = np.hypot(direct.velocity[:, 0, 0], direct.velocity[:, 0, 1])
    v_leash = np.hypot(leash.velocity[:, 0, 0], leash.velocity[:, 0, 1])
    assert v_direct.max() == pytest.approx(5.0, abs=0.1)
    assert 3.5 < v_leash.max() < 4.9  # 60 m at 5 m/s: the vehicle never catches up with the target
    assert leash.end_s[0] > direct.end_s[0] + 1.0  # about 1.6 s a leg, as in the field logs
    # the lag behind the sliding target follows the square-root law v = sqrt(2 a (e - 0.5)) at speed
    lag = np.linalg.norm(leash.target[:, 0, :2] - leash.position[:, 0, :2], axis=1)
    fast = (v_leash > 3.0) & (np.abs(np.gradient(v_leash, leash.t)) < 0.05)
    assert fast.any()
    assert np.median(lag[fast]) == pytest.approx(np.median(v_leash[fast] ** 2 / 2 + 0.5), rel=0.15)


def test_sliding_target_stops_at_every_waypoint_and_holds():
    tr = _fly(LeashNavigator, legs_m=(30.0, 30.0, 30.0))
    reached = [e for e in tr.events[0] if e.kind == "reached"]
    assert [e.item for e in reached] == [0, 1, 2, 3]
    v = np.hypot(tr.velocity[:, 0, 0], tr.velocity[:, 0, 1])
    for e in reached[1:]:
        k = int(np.searchsorted(tr.t, e.time_s))
        assert v[k] < 0.6  # arrived slow (the navigator's arrival speed), then held


def test_take_off_is_a_sliding_leg_that_slows_into_the_altitude():
    # GUIDED's take-off is a wp_nav leg (guided_takeoff_start -> set_wp_destination): the target
    # climbs at up to 2 x WPNAV_ACCEL_Z to WPNAV_SPEED_UP and slows on v = sqrt(4 a d) to the
    # altitude; the field logs' NTUN target climbs so (2.0 / 2.8 / 3.0 m at 0 / 0.5 / 1 s)
    from couav.energy.model.navigator import FleetNavigator

    veh = load_vehicle_type("quad-3s")
    m = WaypointMission([[0.0, 0.0, 10.0], [20.0, 0.0, 10.0]], speed_mps=4.0, hold_s=[0.1, 0.1])
    tr = fly([veh], [m], dt=0.05, max_time_s=120, navigator=LeashNavigator)
    direct = fly([veh], [m], dt=0.05, max_time_s=120, navigator=FleetNavigator)
    done = next(e.time_s for e in tr.events[0] if e.kind == "takeoff_done")
    up = tr.t < done
    tz = tr.target[up, 0, 2]
    rate = np.diff(tz) / np.diff(tr.t[up])
    assert tz[0] < 0.5 and tz[-1] == pytest.approx(10.0, abs=0.01)  # slid from the ground
    assert rate.max() == pytest.approx(veh.limits.speed_up_mps, rel=0.02)
    assert np.max(np.diff(rate)) / 0.05 <= 2.0 * veh.limits.accel_z_mps2 + 1e-6
    # near the top the target slows on the square-root law (never under 0.5 m/s)
    near = (10.0 - tz[:-1] < 1.0) & (10.0 - tz[:-1] > 0.1)
    to_go = 10.0 - tz[:-1][near]
    assert np.all(rate[near] <= np.sqrt(4.0 * veh.limits.accel_z_mps2 * to_go) + 0.1)
    # the vehicle that follows such a target takes longer to reach the altitude than one handed it
    d_done = next(e.time_s for e in direct.events[0] if e.kind == "takeoff_done")
    assert done > d_done + 0.3


def _past_stop_m(tr, x_stop: float) -> float:
    """How far past a stop at x = x_stop (flown eastward) the vehicle got before coming back."""
    x = tr.position[:, 0, 0]
    near = np.abs(x - x_stop) < 5.0
    return float(np.max(x[near]) - x_stop)


def test_arducopter_brakes_to_rest_at_the_point():
    # the field logs stop short of each point (-0.14 / -0.36 / -0.14 m by GPS); couav's shaped
    # reference, at the same accel as the sqrt law it follows, overshot 0.4-0.7 m
    params = {"WPNAV_ACCEL": 100.0, "WPNAV_SPEED": 500.0, "POS_XY_P": 1.0}
    over = arducopter_overrides(params)
    assert over["motion.jerk_limited_braking"] is True
    assert over["limits.accel_h_mps2"] == pytest.approx(1.0)
    veh = load_vehicle_type("quad-3s")
    m = WaypointMission([[0.0, 0.0, 5.0], [60.0, 0.0, 5.0]], speed_mps=5.0, hold_s=[1.0, 3.0])
    shaped = fly([veh], [m], dt=0.05, max_time_s=200, navigator=LeashNavigator)
    braked = fly([veh.with_overrides(over)], [m], dt=0.05, max_time_s=200, navigator=LeashNavigator)
    assert _past_stop_m(shaped, 60.0) > 0.5  # 1.06 m
    assert _past_stop_m(braked, 60.0) < 0.3  # 0.22 m
    # it comes in more slowly, so it meets the arrival rule later
    arrive = [
        next(e.time_s for e in t.events[0] if e.kind == "reached" and e.item == 1)
        for t in (shaped, braked)
    ]
    assert arrive[1] > arrive[0] + 0.1


def _target_path():
    """A target that slides 0 -> 40 m east, stands 2 s, slides on to 80 m along the same line (a
    stop a corner search cannot see), stands 2 s, then turns north to (80, 40)."""
    t = np.arange(0.0, 60.0, 0.1)
    x = np.interp(t, [0, 1, 9, 11, 19, 21, 29], [0, 0, 40, 40, 80, 80, 80])
    y = np.interp(t, [0, 21, 29], [0, 0, 40])
    return t, np.column_stack([x, y, np.full(len(t), 5.0)])


def test_collinear_stop_is_a_commanded_stop():
    t, p = _target_path()
    wps, holds = reconstruct_waypoints(t, p)
    xy = [tuple(np.round(w[:2])) for w in wps]
    assert (40.0, 0.0) in xy and (80.0, 0.0) in xy and (80.0, 40.0) in xy
    k = xy.index((40.0, 0.0))
    assert holds[k] == pytest.approx(
        2.0, abs=0.3
    )  # without positions: how long the target stood still


def test_hold_counts_from_the_vehicles_arrival():
    t, p = _target_path()
    lagged = np.column_stack(
        [np.interp(t - 1.5, t, p[:, k]) for k in range(3)]
    )  # 1.5 s behind the target
    wps, holds = reconstruct_waypoints(t, p, position=lagged)
    k = [tuple(np.round(w[:2])) for w in wps].index((40.0, 0.0))
    assert (
        holds[k] < 1.0
    )  # the vehicle arrived late: less of the stand-still is a hold after arrival


def test_simplify_3d_keeps_a_climbs_corner():
    pts = np.array([[0, 0, 0], [0, 0, 5], [30, 0, 8], [60, 0, 11]], float)
    kept = simplify_3d(pts, 1.0)
    assert [list(map(float, k)) for k in kept] == [[0, 0, 0], [0, 0, 5], [60, 0, 11]]


def test_airborne_interval_against_each_ends_ground():
    # a barometer that drifts 1 m low over the flight: take-off and landing each at 0.5 m above
    # their own ground
    t = np.arange(0.0, 100.0, 0.1)
    z_true = np.interp(t, [0, 10, 12, 88, 90, 100], [0, 0, 3, 3, 0, 0])
    drift = -t / 100.0
    rec = FlightRecord(
        {"t": t, "x": np.zeros_like(t), "y": np.zeros_like(t), "z": z_true + drift},
        RecordMeta(),
        "drift",
    )
    t0, t1 = airborne_interval(rec)
    assert t0 == pytest.approx(10 + 0.5 / 1.5, abs=0.2)
    assert t1 == pytest.approx(90 - 0.5 / 1.5, abs=0.3)
    assert summarize_airborne(rec).time_s == pytest.approx(t1 - t0, abs=0.11)


def test_airborne_interval_with_one_row_on_the_ground_at_each_end():
    # a slow take-off and landing (0.5 m/s) with a single row on the ground at each end: the 2nd
    # percentile of a third is a climbing row, 0.1 m up
    t = np.arange(0.0, 100.0, 0.1)
    z = np.interp(t, [0, 10, 90, 99.9], [0, 5, 5, 0])
    rec = FlightRecord(
        {"t": t, "x": np.zeros_like(t), "y": np.zeros_like(t), "z": z}, RecordMeta(), "few"
    )
    t0, t1 = airborne_interval(rec)
    assert t0 == pytest.approx(1.0, abs=0.11) and t1 == pytest.approx(98.9, abs=0.11), (t0, t1)


def test_airborne_interval_with_a_noisy_gps_altitude():
    """A simulator's GPS altitude jumps by a metre from fix to fix: on the ground before and
    after, the record read as airborne from end to end (couav's trajectory demo records)."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 100.0, 0.2)
    z = np.interp(t, [0, 20, 30, 70, 80, 100], [0, 0, 10, 10, 0, 0])
    armed = ((t >= 18) & (t <= 84)).astype(float)
    rec = FlightRecord(
        {
            "t": t,
            "x": np.zeros_like(t),
            "y": np.zeros_like(t),
            "z": z + rng.normal(0.0, 0.6, len(t)),
            "armed": armed,
        },
        RecordMeta(),
        "noisy",
    )
    t0, t1 = airborne_interval(rec)
    # a second's median of 0.6 m noise still crosses half a metre now and then: +-2 s
    assert 18.5 < t0 < 22.5 and 77.5 < t1 < 82.5, (t0, t1)


def test_a_commanded_path_that_is_not_what_was_flown_gives_way_to_the_track():
    """A record whose commanded block holds the end of a trajectory only (the agent commanded the
    trajectory, the recorder saw its end): re-simulated along the flown track, with a warning,
    and its stop with the time stood there."""
    import warnings as w

    from couav.energy.calibration.resim import TrackWarning, commanded_of
    from couav.records import Commanded

    t = np.arange(0.0, 100.0, 0.2)
    # up, east 100 m, stand 6 s, north 60 m, home, down
    k = [0, 5, 10, 35, 41, 56, 80, 90, 100]
    x = np.interp(t, k, [0, 0, 0, 100, 100, 100, 0, 0, 0])
    y = np.interp(t, k, [0, 0, 0, 0, 0, 60, 0, 0, 0])
    z = np.interp(t, [0, 5, 10, 80, 90, 100], [0, 0, 10, 10, 0, 0])
    meta = RecordMeta(commanded=Commanded(4.0, [[0, 0, 10], [1, 1, 10], [1, 1, 0]]))
    rec = FlightRecord({"t": t, "x": x, "y": y, "z": z}, meta, "trajectory")
    with w.catch_warnings(record=True) as seen:
        w.simplefilter("always")
        cmd = commanded_of(rec)
    assert any(issubclass(s.category, TrackWarning) for s in seen)
    wps = np.array(cmd.waypoints)
    corner = int(np.argmin(np.hypot(wps[:, 0] - 100, wps[:, 1])))
    assert np.hypot(wps[corner, 0] - 100, wps[corner, 1]) < 2.0
    assert cmd.hold_s[corner] == pytest.approx(6.0, abs=1.5)
    # a commanded path that does describe the flight is kept as it is
    meta.commanded = Commanded(
        4.0, [[0, 0, 10], [100, 0, 10], [100, 60, 10], [0, 0, 10], [0, 0, 0]]
    )
    with w.catch_warnings(record=True) as seen:
        w.simplefilter("always")
        assert commanded_of(rec) is meta.commanded
    assert not any(issubclass(s.category, TrackWarning) for s in seen)


def test_a_climbing_leg_is_flown_on_its_line_and_its_corner_is_a_stop():
    """A mission leg that descends 20 m over 40 m is flown straight, as PX4 and ArduCopter fly
    one (the descent speed sets the pace, the horizontal is slowed to arrive with it), not
    horizontal first and the descent finished standing; the waypoint before the next climb is a
    stop (its corner speed is 0)."""
    from couav.energy.model.navigator import FleetNavigator

    veh = load_vehicle_type("quad-3s")  # 4 m/s horizontal, 1.5 m/s down, 2.5 m/s up
    m = WaypointMission([[0.0, 0.0, 30.0], [40.0, 0.0, 10.0], [80.0, 0.0, 30.0]], speed_mps=4.0)
    tr = fly([veh], [m], dt=0.05, max_time_s=300, navigator=FleetNavigator)
    p, v = tr.position[:, 0], tr.velocity[:, 0]
    down = (p[:, 0] > 8.0) & (p[:, 0] < 32.0)  # the middle of the descending leg
    assert down.any()
    # on the line: the height where the leg's line has it, and 1.5 m/s down with 3 m/s east
    line_z = 30.0 - 20.0 * p[down, 0] / 40.0
    assert np.max(np.abs(p[down, 2] - line_z)) < 1.5
    assert np.median(v[down, 0]) == pytest.approx(3.0, abs=0.2)
    assert np.median(-v[down, 2]) == pytest.approx(1.5, abs=0.1)
    reached = next(e for e in tr.events[0] if e.kind == "reached" and e.item == 1)
    k = int(np.searchsorted(tr.t, reached.time_s))
    assert np.linalg.norm(v[k]) < 0.6  # stopped at the corner before the climb


def test_arducopter_braking_sets_in_as_its_jerk_turns_the_acceleration():
    # the braking cap holds against the target, which AC_WPNav slides only a leash ahead (8.5 m
    # at 4 m/s, 1 m/s^2), so its lag sets the legs' speed: v lag + v^2 / 2 a = leash. With the
    # shaped reference's 1 / vel_shape_gain (0.5 s: 3.65 m/s) the field logs were re-flown
    # 1.1-1.4 % long; an unshaped demand's 2 a / jerk (0.4 s at quad-3s's 5 m/s^3) 0.2-0.3 %
    params = {"WPNAV_ACCEL": 100.0, "WPNAV_SPEED": 400.0, "POS_XY_P": 1.0}
    over = arducopter_overrides(params)
    assert over["motion.unshaped_braking"] is True
    veh = load_vehicle_type("quad-3s").with_overrides(over)
    m = WaypointMission([[0.0, 0.0, 5.0], [120.0, 0.0, 5.0]], speed_mps=4.0, hold_s=[1.0, 1.0])
    tr = fly([veh], [m], dt=0.05, max_time_s=300, navigator=LeashNavigator)
    top = float(np.max(np.hypot(tr.velocity[:, 0, 0], tr.velocity[:, 0, 1])))
    lag = 2.0 * 1.0 / veh.limits.jerk_mps3
    cap = -lag + np.sqrt(lag * lag + 2.0 * leash_length(4.0, 1.0, 1.0))
    assert top == pytest.approx(cap, abs=0.03)  # 3.74 m/s
