"""Physics of the flight model: limits, waypoints, wind, battery, power, reproducibility, bad
input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from couav.energy.model import (
    FleetModel,
    Multirotor,
    Navigator,
    WaypointMission,
    hover_power_w,
    load_vehicle_type,
    power_terms,
    power_w,
)
from couav.energy.model.fly import fly
from couav.errors import ValidationError
from sim.offline import FlightSpec, simulate
from sim.wind import WindSpec

QUAD = load_vehicle_type("quad-3s")


def _hspeed(v):
    return np.hypot(v[..., 0], v[..., 1])


def test_speed_acceleration_and_jerk_limits_hold():
    m = WaypointMission([[0, 0, 20], [200, 0, 20], [200, 150, 5]], speed_mps=4.0)
    tr = fly([QUAD], [m], dt=0.05)
    lim = QUAD.limits
    v, a = tr.velocity[:, 0], tr.acceleration[:, 0]
    assert _hspeed(v).max() == pytest.approx(
        lim.speed_h_mps, abs=0.05
    )  # cruises at the commanded speed
    assert _hspeed(v).max() <= lim.speed_h_mps + 0.05
    assert v[:, 2].max() <= lim.speed_up_mps + 0.05
    assert v[:, 2].min() >= -lim.speed_down_mps - 0.05
    assert _hspeed(a).max() <= 1.15 * lim.accel_h_mps2
    airborne = tr.position[1:, 0, 2] > 0.2
    jerk = np.linalg.norm(np.diff(a, axis=0), axis=1) / np.diff(tr.t)
    assert np.percentile(jerk[airborne], 99) <= 1.5 * lim.jerk_mps3
    assert tr.events[0][-1].kind == "landed"


def test_commanded_speed_is_clipped_to_vehicle_maximum():
    tr = fly([QUAD], [WaypointMission([[0, 0, 10], [600, 0, 10]], speed_mps=40.0)], dt=0.1)
    assert _hspeed(tr.velocity[:, 0]).max() <= QUAD.limits.max_speed_h_mps + 0.05


def _zigzag(n_legs: int, length: float, alt: float = 10.0) -> list[list[float]]:
    """``n_legs`` legs of equal length, total ``length``, turning 90 degrees at each waypoint."""
    leg = length / n_legs
    pts, p, d = [[0.0, 0.0, alt]], np.zeros(2), np.array([1.0, 0.0])
    for k in range(n_legs):
        p = p + leg * d
        pts.append([p[0], p[1], alt])
        d = np.array([d[1], d[0]]) if k % 2 == 0 else np.array([d[1], d[0]])
    return pts


def test_more_waypoints_at_same_length_take_longer():
    times = []
    for legs in (1, 4, 12):
        wps = _zigzag(legs, 360.0)
        assert WaypointMission(wps).path_length_m() == pytest.approx(360.0)
        tr = fly([QUAD], [WaypointMission(wps, speed_mps=4.0)], dt=0.1)
        times.append(tr.end_s[0])
    assert times[0] < times[1] < times[2]
    assert times[2] - times[0] > 11 * 2.0  # every extra stop-and-go waypoint costs seconds


def test_flying_time_against_speed_bends_like_the_field_tests(shared_dir):
    """Time falls with speed, but less than 1/speed: acceleration at every waypoint (paper, speed
    sweep)."""
    rows = np.loadtxt(
        shared_dir / "data/couav-paper/speed_sweep_flying_time.csv", delimiter=",", skiprows=1
    )
    rng = np.random.default_rng(3)
    wps = np.column_stack([rng.uniform(0, 120, (30, 2)), np.full(30, 10.0)]).tolist()
    speeds = rows[:, 0]
    t = np.array(
        [fly([QUAD], [WaypointMission(wps, speed_mps=float(s))], dt=0.1).end_s[0] for s in speeds]
    )
    assert np.all(np.diff(t) < 0)
    ratio_sim, ratio_field = t[0] / t[-1], rows[0, 1] / rows[-1, 1]
    assert ratio_sim < 0.75 * speeds[-1] / speeds[0]  # far from time ~ 1 / speed
    assert abs(ratio_sim - ratio_field) < 0.5 * ratio_field  # the field's bend, qualitatively


def test_crosswind_drift_is_corrected_and_airspeed_differs_from_ground_speed():
    # Wind from the north at 6 m/s with gusts while flying east along y = 0.
    spec = FlightSpec(
        WaypointMission([[0, 0, 15], [250, 0, 15]], speed_mps=5.0, land=False),
        wind=WindSpec(6.0, 0.0, gust_std_mps=1.0),
        seed=11,
    )
    f = simulate([spec])[0]
    tr = f.truth
    cruise = (tr["x"] > 20) & (tr["x"] < 230)
    cross = np.abs(tr["y"][cruise])
    assert cross.max() > 0.05  # the wind pushes it off the line
    assert cross.max() < 3.0  # and the controller pulls it back
    assert np.abs(tr["y"][-1]) < 1.0 and abs(tr["x"][-1] - 250) < 2.0
    ground = np.hypot(tr["vx"], tr["vy"])[cruise]
    assert np.mean(np.abs(tr["airspeed"][cruise] - ground)) > 1.0
    assert np.mean(tr["wind_y"][cruise]) == pytest.approx(-6.0, abs=0.6)  # the air moves south


def test_hover_holds_position_in_steady_wind():
    m = Multirotor(QUAD, position=(0, 0, 10))
    m.goto((0, 0, 10))
    for _ in range(600):
        m.step(0.05, wind_enu=(4.0, -3.0, 0.0))
    assert np.linalg.norm(m.position - (0, 0, 10)) < 0.2
    assert m.airspeed == pytest.approx(5.0, abs=0.2)
    roll, pitch, _ = m.attitude
    assert abs(roll) + abs(pitch) > 0.02  # it leans into the wind


def test_voltage_sags_under_load_and_over_the_flight():
    m = Multirotor(QUAD)
    m.step(0.1)  # armed on the ground: idle
    v_idle, i_idle = m.battery.voltage, m.battery.current
    m.goto((0, 0, 30), speed_up=2.5)
    for _ in range(40):
        m.step(0.1)
    v_climb, i_climb = m.battery.voltage, m.battery.current
    assert i_climb > 5 * i_idle and v_climb < v_idle - 0.3
    assert m.battery.voltage * m.battery.current == pytest.approx(m.power_w, rel=1e-9)
    r = QUAD.battery.internal_resistance_ohm
    assert v_idle - v_climb == pytest.approx(
        (i_climb - i_idle) * r, rel=0.1
    )  # sag = I R (soc barely moved)
    tr = fly(
        [QUAD],
        [WaypointMission([[0, 0, 10], [300, 0, 10], [0, 0, 10], [300, 0, 10]], speed_mps=5)],
        dt=0.1,
    )
    cruise = (tr.phase[:, 0] == 2) & (np.abs(tr.power_w[:, 0] - np.median(tr.power_w[:, 0])) < 3)
    v = tr.voltage[cruise, 0]
    assert v[-1] < v[0] - 0.05  # same power, lower voltage later: the charge went down
    assert tr.current[cruise, 0][-1] > tr.current[cruise, 0][0]  # so the current rises
    assert np.all(np.diff(tr.soc[:, 0]) <= 0)


def test_power_from_rotor_physics():
    hover = hover_power_w(QUAD.rotor, QUAD.mass_kg)
    assert 130 <= hover <= 180  # the field logs: ~17 kJ over ~127 s
    more = hover_power_w(QUAD.rotor, QUAD.mass_kg + 0.5)
    ideal = lambda m: m**1.5  # noqa: E731  momentum theory
    assert (more - QUAD.rotor.avionics_w) / (hover - QUAD.rotor.avionics_w) == pytest.approx(
        ideal(QUAD.mass_kg + 0.5) / ideal(QUAD.mass_kg), rel=1e-6
    )
    assert hover_power_w(QUAD.rotor, QUAD.mass_kg, 1.0) > hover  # thinner air costs more
    z = np.zeros(3)
    speeds = np.array([[s, 0.0, 0.0] for s in (0, 4, 8, 16)])
    p = power_w(QUAD.rotor, speeds, np.zeros((4, 3)), speeds, QUAD.mass_kg, 1.225)
    assert p[1] < p[0] and p[3] > p[1]  # the bucket: induced falls, parasitic + profile grow
    climb = power_terms(QUAD.rotor, z, z, (0, 0, 2.0), QUAD.mass_kg, 1.225)
    assert climb.climb_w == pytest.approx(QUAD.mass_kg * 9.80665 * 2.0)
    acc = power_terms(QUAD.rotor, (3, 0, 0), (1, 0, 0), (3, 0, 0), QUAD.mass_kg, 1.225)
    assert acc.accel_w == pytest.approx(QUAD.mass_kg * 3.0)
    off = QUAD.with_overrides({"rotor.accel_factor": 0.0, "rotor.climb_factor": 0.0})
    assert (
        power_terms(off.rotor, (3, 0, 0), (1, 0, 0), (3, 0, 0), QUAD.mass_kg, 1.225).accel_w == 0.0
    )
    from couav.energy.model import air_density

    assert air_density(0.0) == pytest.approx(1.225, abs=0.001)
    assert air_density(2000.0) == pytest.approx(1.007, abs=0.002)
    assert air_density(0.0, temperature_c=35.0) == pytest.approx(1.146, abs=0.002)
    # Broadcasting: per-sample masses and rotor fields as arrays.
    pw = power_w(
        QUAD.rotor,
        np.zeros((5, 3)),
        np.zeros((5, 3)),
        np.zeros((5, 3)),
        np.linspace(1.4, 1.8, 5),
        1.225,
    )
    assert pw.shape == (5,) and np.all(np.diff(pw) > 0)


def test_power_w_along_a_recorded_flight_is_the_simulators_power():
    tr = fly(
        [QUAD],
        [WaypointMission([[0, 0, 10], [80, 0, 14], [80, 60, 8]], speed_mps=5)],
        dt=0.1,
        wind=(2.0, 1.0, 0.0),
        payload_kg=0.3,
    )
    fl = (tr.phase[:, 0] >= 1) & (tr.phase[:, 0] <= 3) & (tr.position[:, 0, 2] > 0.1)
    p = power_w(
        QUAD.rotor,
        tr.velocity[fl, 0] - tr.wind[fl, 0],
        tr.acceleration[fl, 0],
        tr.velocity[fl, 0],
        QUAD.mass_kg + 0.3,
        1.225,
    )
    np.testing.assert_allclose(p, tr.power_w[fl, 0], rtol=1e-12)


def test_multirotor_flies_the_same_physics_as_the_fleet():
    mission = WaypointMission(
        [[0, 0, 10], [60, 20, 10], [0, 40, 12]], speed_mps=4.0, hold_s=[0, 3.0, 0]
    )
    m = Multirotor(QUAD, payload_kg=0.2)
    nav = Navigator(m)
    nav.start(mission)
    pos = []
    while not nav.done:
        m.step(0.1, wind_enu=(1.0, 0.5, 0.0))
        nav.step(0.1)
        pos.append(m.position)
        assert len(pos) < 5000
    tr = fly(
        [QUAD, "hexa-6s"], [mission, mission], dt=0.1, payload_kg=[0.2, 0.0], wind=(1.0, 0.5, 0.0)
    )
    n = len(pos)
    np.testing.assert_array_equal(np.array(pos), tr.position[1 : n + 1, 0])
    kinds = [e.kind for e in nav.events]
    assert kinds == ["takeoff_done", "reached", "reached", "reached", "mission_done", "landed"]


def test_ground_contact_goto_hold_land_and_disarm():
    m = Multirotor(QUAD)
    assert m.on_ground
    m.goto((0, 0, -5))  # cannot go below the ground
    for _ in range(20):
        m.step(0.1)
    assert m.position[2] == 0.0 and m.on_ground
    m.goto((30, 0, 10))
    for _ in range(150):
        m.step(0.1)
    assert not m.on_ground and m.position[2] > 5
    m.hold()
    held = m.target
    for _ in range(150):
        m.step(0.1)
    assert m.arrived(0.5) and np.linalg.norm(m.position - held) < 0.5
    assert np.linalg.norm(held[:2] - (30, 0)) < 15
    m.land()
    for _ in range(400):
        m.step(0.1)
        if m.on_ground:
            break
    assert m.on_ground and m.position[2] == 0.0 and m.arrived()
    m.goto((0, 0, 10))
    m.armed = False  # disarmed: no thrust, no lift, avionics only
    for _ in range(10):
        m.step(0.1)
    assert m.on_ground and m.power_w == pytest.approx(QUAD.rotor.avionics_w)
    flying = Multirotor(QUAD, position=(0, 0, 20))
    flying.armed = False
    for _ in range(50):
        flying.step(0.1)
    assert flying.on_ground  # falls


def test_attitude_follows_acceleration_and_heading():
    m = Multirotor(QUAD, position=(0, 0, 10))
    m.goto((0, 100, 10))  # north: heading 0, accelerating forward = nose down
    for _ in range(10):
        m.step(0.1)
    roll, pitch, yaw = m.attitude
    assert yaw == pytest.approx(0.0, abs=1e-6) and pitch < -0.02 and abs(roll) < 0.01
    m2 = Multirotor(QUAD, position=(0, 0, 10))
    m2.goto((100, 0, 10))  # east: heading +90 degrees, turning at the yaw-rate limit
    yaws = []
    for _ in range(15):
        m2.step(0.1)
        yaws.append(m2.attitude[2])
    assert np.max(np.diff(yaws)) <= np.radians(QUAD.limits.yaw_rate_deg_s) * 0.1 + 1e-9
    assert yaws[-1] == pytest.approx(np.pi / 2, abs=1e-6) and m2.attitude[1] < -0.02


def test_same_seed_same_flight_and_independent_of_companions():
    mission = WaypointMission([[0, 0, 10], [100, 40, 10], [20, 80, 10]], speed_mps=5)
    spec = lambda seed: FlightSpec(mission, wind=WindSpec(4, 200, 1.5), seed=seed)  # noqa: E731
    a = simulate([spec(5)])[0]
    b = simulate([FlightSpec(WaypointMission([[0, 0, 5], [10, 0, 5]])), spec(5)])[1]
    for col in ("x", "y", "z", "power", "voltage"):
        np.testing.assert_array_equal(a.measured[col], b.measured[col])
        np.testing.assert_array_equal(a.truth[col], b.truth[col])
    c = simulate([spec(6)])[0]
    assert not np.array_equal(a.truth["x"][: len(c.truth)], c.truth["x"][: len(a.truth)])


# --- bad input ------------------------------------------------------------------


def test_unknown_vehicle_type_is_refused_naming_it():
    with pytest.raises(ValidationError, match="quad-9s"):
        load_vehicle_type("quad-9s")
    with pytest.raises(ValidationError, match="quad-9s"):
        FleetModel(["quad-9s"])


def test_malformed_vehicle_file_is_refused_naming_the_file(tmp_path):
    bad = tmp_path / "mine.json"
    bad.write_text('{"name": "mine", "mass_kg": 1.2,,}')
    with pytest.raises(ValidationError, match="mine.json is not valid JSON"):
        load_vehicle_type(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(ValidationError, match="must be a JSON object"):
        load_vehicle_type(bad)


@pytest.mark.parametrize(
    "change, field",
    [
        ({"mass_kg": -1.0}, "mass_kg"),
        ({"battery": {"capacity_mah": 0}}, "battery.capacity_mah"),
        ({"battery": {"cells": 2.5}}, "battery.cells"),
        ({"rotor": {"figure_of_merit": 1.4}}, "rotor.figure_of_merit"),
        ({"rotor": {"rotor_radius_m": "big"}}, "rotor.rotor_radius_m"),
        ({"limits": {"accel_h_mps2": 0}}, "limits.accel_h_mps2"),
        ({"limits": {"sped_h_mps": 4}}, "limits.sped_h_mps"),
        ({"battery": {"ocv_curve": [[0, 4.2], [1, 3.0]]}}, "battery.ocv_curve"),
        ({"name": ""}, "name"),
    ],
)
def test_impossible_parameter_is_refused_naming_the_field(tmp_path, change, field):
    d = QUAD.to_json()
    for k, v in change.items():
        if isinstance(v, dict):
            d[k].update(v)
        else:
            d[k] = v
    p = tmp_path / "v.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ValidationError) as e:
        load_vehicle_type(p)
    assert field in [pr.path for pr in e.value.problems]
    assert field in str(e.value)


def test_user_vehicle_file_is_loaded(tmp_path):
    d = QUAD.to_json()
    d.update(name="heavy-quad", mass_kg=2.2)
    p = tmp_path / "heavy.json"
    p.write_text(json.dumps(d))
    vt = load_vehicle_type(str(p))
    assert vt.name == "heavy-quad" and hover_power_w(vt.rotor, vt.mass_kg) > hover_power_w(
        QUAD.rotor, QUAD.mass_kg
    )
    assert load_vehicle_type("hexa-6s").battery.cells == 6


def test_bad_commands_and_missions_are_refused():
    m = Multirotor(QUAD)
    with pytest.raises(ValidationError, match="target"):
        m.goto((0, float("nan"), 3))
    with pytest.raises(ValidationError, match="speed_h"):
        m.goto((0, 0, 3), speed_h=-2)
    with pytest.raises(ValidationError, match="payload_kg"):
        Multirotor(QUAD, payload_kg=5.0)
    with pytest.raises(ValidationError, match="wind"):
        m.step(0.1, wind_enu=(1.0, 2.0))
    with pytest.raises(ValidationError, match="dt"):
        m.step(0.0)
    with pytest.raises(ValidationError) as e:
        WaypointMission([[0, 0, 10], [5, 5, -3]], hold_s=[1.0])
    paths = [p.path for p in e.value.problems]
    assert "waypoints[1].z" in paths and "hold_s" in paths
    with pytest.raises(ValidationError, match="no field"):
        QUAD.with_overrides({"rotor.nope": 1})


# --- the mission sequencer ---------------------------------------------------------


def _run(m: Multirotor, nav: Navigator, dt: float = 0.1, limit_s: float = 600.0, until=None):
    events = []
    t = 0.0
    while not nav.done and t < limit_s:
        m.step(dt)
        events += nav.step(dt)
        t += dt
        if until is not None and until(events):
            break
    return events


def test_hold_time_stop_at_waypoints_and_return_home():
    m = Multirotor(QUAD)
    nav = Navigator(m)
    wps = [[0, 0, 10], [40, 0, 10], [40, 40, 10]]
    nav.start(WaypointMission(wps, speed_mps=4, hold_s=[0, 6.0, 0], return_home=True))
    ev = _run(m, nav)
    reached = {e.item: e.time_s for e in ev if e.kind == "reached"}
    assert sorted(reached) == [0, 1, 2]
    landed = [e for e in ev if e.kind == "landed"][0]
    assert (
        np.linalg.norm(m.position[:2]) < 2.5 and m.on_ground and not m.armed
    )  # back home, landed, disarmed
    assert landed.time_s > reached[2] + 40 / 4
    plain = Multirotor(QUAD)
    nav2 = Navigator(plain)
    nav2.start(WaypointMission(wps, speed_mps=4))
    r2 = {e.item: e.time_s for e in _run(plain, nav2) if e.kind == "reached"}
    assert reached[2] - reached[1] > 6.0 + 40 / 4  # held 6 s, then 40 m from rest
    assert reached[2] > r2[2] + 6.0 + 1.0  # the hold, and the stop before it
    stop = Multirotor(QUAD)
    nav3 = Navigator(stop)
    nav3.start(WaypointMission(_zigzag(6, 120.0), speed_mps=4, stop_at_waypoints=True))
    free = fly([QUAD], [WaypointMission(_zigzag(6, 120.0), speed_mps=4)], dt=0.1).end_s[0]
    ev3 = _run(stop, nav3)
    assert (
        ev3[-1].time_s > free + 5 * 0.5
    )  # a full stop at each of the 5 corners costs more than passing


def test_pause_resume_and_change_speed():
    m = Multirotor(QUAD)
    nav = Navigator(m)
    nav.start(WaypointMission([[0, 0, 10], [300, 0, 10]], speed_mps=4))
    _run(m, nav, limit_s=30)
    assert _hspeed(m.velocity) == pytest.approx(4.0, abs=0.05)
    nav.pause()
    assert nav.phase.name == "PAUSED"
    for _ in range(100):
        m.step(0.1)
        nav.step(0.1)
    assert _hspeed(m.velocity) < 0.05
    x_paused = m.position[0]
    assert nav.current == 1
    nav.resume()
    nav.set_speed(8.0)
    _run(m, nav, limit_s=25)
    assert _hspeed(m.velocity) == pytest.approx(8.0, abs=0.1) and m.position[0] > x_paused + 100
    ev = _run(m, nav)
    assert ev[-1].kind == "landed" and abs(m.position[0] - 300) < 2.5
    with pytest.raises(ValidationError, match="item"):
        nav.start(WaypointMission([[0, 0, 10]]), item=3)
    with pytest.raises(ValidationError, match="speed_mps"):
        nav.set_speed(-1.0)
    nav.start(
        WaypointMission([[300, 0, 5], [300, 10, 5]])
    )  # a second mission on the same navigator: its events
    ev2 = _run(m, nav)
    assert [e.kind for e in ev2][:2] == ["takeoff_done", "reached"] and ev2[-1].kind == "landed"


def test_battery_polarisation_builds_up_under_load():
    """The optional RC branch: at constant load the sag grows with its time constant, then
    settles."""
    vt = QUAD.with_overrides({"battery.polarization_ohm": 0.04, "battery.polarization_tau_s": 20.0})
    plain, pol = Multirotor(QUAD, position=(0, 0, 10)), Multirotor(vt, position=(0, 0, 10))
    for m in (plain, pol):
        m.goto((0, 0, 10))
    gap, vpol = [], []
    for k in range(1200):
        plain.step(0.1)
        pol.step(0.1)
        if k in (10, 200, 1199):
            gap.append(plain.battery.voltage - pol.battery.voltage)
            vpol.append(float(pol.fleet.v_pol[0]))
    i = pol.battery.current
    assert vpol[0] < 0.1 * 0.04 * i  # little at first
    assert vpol[1] == pytest.approx(0.04 * i * (1 - np.exp(-20.1 / 20.0)), rel=0.1)
    assert vpol[2] == pytest.approx(0.04 * i, rel=0.02)  # settled at I * R_pol
    # The terminal voltage sags by that, and a little more: a lower voltage draws more current.
    assert all(g >= v for g, v in zip(gap, vpol)) and gap[2] < vpol[2] * 1.2
    assert pol.battery.voltage * pol.battery.current == pytest.approx(pol.power_w, rel=1e-9)


# --- the vehicle flies its navigation estimate, as a real autopilot does -------------------------


def _hover_at(target, seed: int, wait_s: float = 40.0):
    """A SimulatedUAV armed and sent to ``target``: estimate, truth, estimate error, GPS bias over
    the last 5 s."""
    from sim.world import SimulatedUAV, UAVConfig

    u = SimulatedUAV(UAVConfig(seed=seed))
    u.model.armed = True
    u.model.goto(target)
    rows = []
    for k in range(int(wait_s / 0.02)):
        u.step(0.02)
        if k * 0.02 > wait_s - 5.0:  # settled
            rows.append(
                (u.estimated_position, u.true_position, u.estimate_error, u.gps.bias[0].copy())
            )
    est, true, err, bias = (np.array(c) for c in zip(*rows))
    return est, true, err, bias, u


@pytest.mark.parametrize("seed", [0, 3, 10])
def test_reported_position_converges_on_the_target_and_the_truth_carries_the_gps_bias(seed):
    target = np.array([30.0, 20.0, 10.0])
    est, true, err, bias, u = _hover_at(target, seed)
    assert (
        np.linalg.norm(err.mean(axis=0)[:2]) > 0.8
    )  # a GPS bias big enough to tell the frames apart
    # What the vehicle reports (the estimate) is on the target, as PX4's controller puts it there
    # ...
    assert np.linalg.norm(est.mean(axis=0) - target) < 0.3
    assert np.percentile(np.linalg.norm(est - target, axis=1), 95) < 0.5
    # ... the true vehicle is off by the estimate's error, which horizontally is the GPS's slow
    # bias,
    np.testing.assert_allclose(true.mean(axis=0), (target - err).mean(axis=0), atol=0.3)
    assert np.linalg.norm((true - (target - bias)).mean(axis=0)[:2]) < 0.5
    # and the raw GPS fix (GPS_RAW_INT, the measured record) is true + bias + white noise.
    np.testing.assert_allclose(
        u.measured_position - u.gps.bias[0], u.true_position, atol=4 * 0.6 + 0.5
    )


def test_estimate_is_the_gps_bias_with_smoothed_noise_and_baro_height():
    from sim.sensors import EstimateSpec, Gps, GpsSpec, NavEstimator

    spec = GpsSpec(noise_h_m=0.3, bias_h_m=1.0, bias_tau_s=60.0, bias_v_m=1.5)
    t = np.arange(0, 20_000, 0.2)
    gerr, _ = Gps(spec, 1, 5).error_series(t)
    e = NavEstimator(EstimateSpec(gps_tau_s=1.0, baro_std_m=0.3, baro_tau_s=120.0), 1, 6).series(
        t, gerr
    )[:, 0]
    g = gerr[:, 0]
    # Horizontally: the bias stays (std ~1 m), fix-to-fix jitter is a fraction of the GPS's.
    assert np.std(e[:, 0]) == pytest.approx(1.0, rel=0.2)
    assert np.std(np.diff(e[:, 0])) < 0.3 * np.std(np.diff(g[:, 0]))
    assert np.std(e[:, 0] - g[:, 0]) == pytest.approx(
        0.3, rel=0.2
    )  # the white noise is what it drops
    # Vertically: the baro's drift, not the GPS's 1.5 m.
    assert np.std(e[:, 2]) == pytest.approx(0.3, rel=0.25)
    assert np.std(e[:, 2] - g[:, 2]) > 1.2


def test_estimator_series_equals_stepping_and_a_lost_gps_holds_the_error():
    from sim.sensors import EstimateSpec, NavEstimator

    t = np.arange(0, 60, 0.2)
    g = np.random.default_rng(1).normal(size=(len(t), 2, 3))
    a, b = NavEstimator(EstimateSpec(), 2, 9), NavEstimator(EstimateSpec(), 2, 9)
    ser = a.series(t, g)
    stepped = []
    for k, tk in enumerate(t):
        b.update(tk, np.ones(2, bool), g[k])
        stepped.append(b.error.copy())
    np.testing.assert_allclose(np.array(stepped), ser, atol=1e-12)
    held = b.error[:, :2].copy()
    b.update(60.0, np.ones(2, bool), g[-1] + 5.0, gps_ok=np.array([False, True]))
    np.testing.assert_array_equal(
        b.error[0, :2], held[0]
    )  # GPS lost: dead reckoning keeps the error
    assert np.all(np.abs(b.error[1, :2] - held[1]) > 0.5)  # GPS fine: it takes the (jumped) fix


def test_offline_flights_fly_the_estimate_and_keep_true_and_measured(tmp_path):
    m = WaypointMission(
        [[0, 0, 10], [40, 0, 10], [40, 30, 12]], speed_mps=4.0, hold_s=[0, 0, 5], land=False
    )
    f = simulate([FlightSpec(m, seed=4)], dt=0.1)[0]
    last = np.array(m.waypoints[-1])
    hover = f.truth.t >= f.truth.t[-1] - 3.0  # holding at the last waypoint
    est = f.estimate[hover]
    true = f.truth.local_position()[hover]
    meas = f.measured.local_position()[hover]
    assert np.linalg.norm(est.mean(axis=0) - last) < 0.3  # reported: on the target
    off = np.linalg.norm(true.mean(axis=0)[:2] - last[:2])
    assert off > 0.1 and off == pytest.approx(
        np.linalg.norm((est - true).mean(axis=0)[:2]), abs=0.3
    )
    # The measured record is the raw GPS: the energy diagnosis's gps_noise effect (distance inflated
    # by the white noise) is still there.
    dist = lambda p: np.sum(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1))  # noqa: E731
    all_meas, all_true = f.measured.local_position(), f.truth.local_position()
    assert dist(all_meas) > 1.1 * dist(all_true) and dist(f.estimate) < 1.05 * dist(all_true)
    assert np.std(meas[:, 0] - true[:, 0]) > 0.2  # hovering, the GPS still jitters
    assert (
        f.measured.meta.extra["position"] == "gps"
        and f.measured.meta.extra["estimate"]["gps_tau_s"] == 1.0
    )


def test_landed_vehicle_does_not_hop_when_its_estimate_drifts():
    from sim.sensors import EstimateSpec
    from sim.world import SimulatedUAV, UAVConfig

    # A large baro drift while armed on the ground: the vehicle stays on it (PX4's takeoff trigger
    # and setpoint reset while landed).
    u = SimulatedUAV(UAVConfig(seed=2, estimate=EstimateSpec(baro_std_m=1.0, baro_tau_s=300.0)))
    u.model.armed = True
    z0 = u.estimated_position[2]
    zs, ests = [], []
    for _ in range(int(60 / 0.02)):
        u.step(0.02)
        zs.append(u.true_position[2])
        ests.append(u.estimated_position[2])
    assert z0 - min(ests) > 0.3  # the estimate drifted down: a fixed height setpoint would lift it
    assert max(zs) == 0.0 and u.model.on_ground
    u.model.goto(u.estimated_position + np.array([0.0, 0.0, 5.0]))  # a real takeoff still lifts it
    for _ in range(int(10 / 0.02)):
        u.step(0.02)
    assert u.true_position[2] > 3.0


@pytest.mark.slow
def test_mavsdk_sees_the_vehicle_on_its_target_while_the_truth_carries_the_bias(tmp_path):
    """Through couav sim and real MAVSDK: the reported position settles on a go-to target (an
    agent's 1 m arrival check passes with room to spare); the true record sits off by the GPS
    bias."""
    import asyncio
    import time

    from couav.geo import GeoPoint, LocalFrame
    from couav.records import read_record

    from .mavsdk_harness import connect, home_frame, local_position, run, start_sim, take_off

    reported = []
    with start_sim(uavs=1, speedup=10.0, extra=["--record", str(tmp_path)]) as s:

        async def body():
            async with connect(s.url(1)) as v:
                await take_off(v, 5.0, in_hold=False)
                frame = await home_frame(v)
                goal = np.array([12.0, 8.0, 6.0])
                lat, lon, alt = frame.to_geodetic(*goal)
                await v.action.goto_location(float(lat), float(lon), float(alt), 0.0)

                async def near():
                    return np.linalg.norm((await local_position(v, frame))[:2] - goal[:2]) < 1.0

                await v.until(near, 60, what="arrival within 1 m (reported)")
                time.sleep(0.5)  # 5 s of vehicle time to settle
                t_end = time.monotonic() + 0.8
                while time.monotonic() < t_end:
                    reported.append(await local_position(v, frame))
                    await asyncio.sleep(0.05)
                return float(lat), float(lon), float(alt)

        goal_geo = run(body())
    est = np.array(reported)
    goal = np.array([12.0, 8.0, 6.0])
    assert len(est) > 5 and np.linalg.norm(est.mean(axis=0)[:2] - goal[:2]) < 0.3
    truth, meas = read_record(tmp_path / "uav1.truth.csv"), read_record(tmp_path / "uav1.csv")
    origin = truth.meta.origin
    goal_rec = np.array(
        LocalFrame(GeoPoint(origin["lat"], origin["lon"], origin["alt"])).to_enu(*goal_geo), float
    )
    window = truth.t >= truth.t[-1] - 6.0  # the hover at the goal, vehicle time
    true_h = truth.local_position()[window, :2].mean(axis=0)
    gps_h = meas.local_position()[meas.t >= meas.t[-1] - 6.0, :2].mean(axis=0)
    assert np.linalg.norm(true_h - goal_rec[:2]) > 0.3  # truly off the target, by the GPS error ...
    assert np.linalg.norm(gps_h - goal_rec[:2]) < 0.5  # ... that the GPS sees as being on it


def test_bad_estimate_parameters_are_refused_naming_them():
    from sim.sensors import EstimateSpec

    with pytest.raises(ValidationError, match="estimate.baro_std_m"):
        EstimateSpec(baro_std_m=-0.1)
    with pytest.raises(ValidationError, match="estimate.gps_tau_s"):
        EstimateSpec(gps_tau_s=0.0)
    with pytest.raises(ValidationError, match=r"flights\[0\].estimate"):
        simulate([FlightSpec(WaypointMission([[0, 0, 5]]), estimate={"gps_tau_s": 1.0})])
    with pytest.raises(ValidationError, match="estimate_error"):
        fly([QUAD], [WaypointMission([[0, 0, 5]])], estimate_error=np.zeros((10, 2, 3)))
