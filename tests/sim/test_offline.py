"""Offline mode: fleets of flights as flight records, measured and true, with per-flight
conditions."""

from __future__ import annotations

import numpy as np
import pytest

from couav.energy.model import WaypointMission
from couav.errors import ValidationError
from couav.records import read_record
from sim.offline import FlightSpec, simulate
from sim.sensors import Gps, GpsSpec
from sim.wind import WindField, WindSpec

SQUARE = WaypointMission(
    [[0, 0, 10], [80, 0, 10], [80, 80, 10], [0, 80, 10]], speed_mps=5.0, hold_s=[0, 2.0, 0, 0]
)


def test_flights_come_back_as_measured_and_true_records(tmp_path):
    flights = simulate(
        [
            FlightSpec(SQUARE, uav_id="a", wind=WindSpec(3, 90, 0.5)),
            FlightSpec(SQUARE, vehicle="hexa-6s", uav_id="b", payload_kg=1.0),
        ],
        seed=1,
    )
    assert [f.name for f in flights] == ["a", "b"]
    for f in flights:
        m, t = f.measured, f.truth
        assert len(m) == len(t) and np.array_equal(m.t, t.t)
        gaps = np.diff(m.t)
        assert (
            np.allclose(gaps[:-1], 0.2) and 0 < gaps[-1] <= 0.2
        )  # a row per 5 Hz GPS fix, and the landing
        err = np.linalg.norm(m.local_position() - t.local_position(), axis=1)
        assert 0.3 < np.mean(err) < 5.0  # GPS noise and bias, not a copy
        assert np.all(t["z"] >= 0) and t["z"].max() == pytest.approx(10.0, abs=0.3)
        assert m.meta.extra["position"] == "gps" and t.meta.extra["position"] == "true"
        assert m.meta.commanded.waypoints == SQUARE.waypoints and m.meta.commanded.hold_s == [
            0,
            2.0,
            0,
            0,
        ]
        assert "airspeed" in t and "airspeed" not in m and "wind_x" in t
        assert m["mode"][0] == "takeoff" and m["mode"][-1] == "landed"
        e = np.sum(m.power()[:-1] * np.diff(m.t))
        assert e == pytest.approx(
            f.energy_j, rel=0.03
        )  # the record's power integrates to the energy
        assert 60 < f.flight_time_s < 200
    assert (
        flights[1].measured.meta.uav_type == "hexa-6s"
        and flights[1].measured.meta.battery.cells == 6
    )
    kinds = [e.kind for e in flights[0].events]
    assert kinds.count("reached") == 4 and kinds[-1] == "landed"
    paths = flights[0].write(tmp_path)
    back = read_record(paths[0])
    truth = read_record(paths[1])
    assert back.meta.extra["position"] == "gps" and truth.meta.extra["position"] == "true"
    np.testing.assert_allclose(back["x"], flights[0].measured["x"], atol=1e-6)
    np.testing.assert_allclose(truth["airspeed"], flights[0].truth["airspeed"], atol=1e-6)


def test_per_flight_overrides_change_the_energy():
    base = FlightSpec(SQUARE, gps=GpsSpec.perfect())
    specs = [
        base,
        FlightSpec(SQUARE, gps=GpsSpec.perfect(), payload_kg=0.5),
        FlightSpec(SQUARE, gps=GpsSpec.perfect(), air_density=1.0),
        FlightSpec(SQUARE, gps=GpsSpec.perfect(), overrides={"rotor.drag_area_m2": 0.2}),
        FlightSpec(
            SQUARE, gps=GpsSpec.perfect(), overrides={"battery.internal_resistance_ohm": 0.2}
        ),
    ]
    e = [f.energy_j for f in simulate(specs)]
    assert e[1] > 1.1 * e[0] and e[2] > 1.05 * e[0] and e[3] > 1.01 * e[0]
    sag = simulate(specs)[4].measured
    assert np.min(sag["voltage"]) < np.min(simulate(specs[:1])[0].measured["voltage"]) - 1.0
    perfect = simulate([base])[0]
    # a perfect receiver measures the truth (to the float noise of a vehicle standing landed)
    np.testing.assert_allclose(perfect.measured["x"], perfect.truth["x"], rtol=0, atol=1e-6)


def test_bad_flight_specs_are_refused():
    with pytest.raises(ValidationError, match="rotor.nope"):
        simulate([FlightSpec(SQUARE, overrides={"rotor.nope": 1.0})])
    with pytest.raises(ValidationError, match="mass_kg"):
        simulate([FlightSpec(SQUARE, overrides={"mass_kg": -2})])
    with pytest.raises(ValidationError, match="air_density"):
        simulate([FlightSpec(SQUARE, air_density=0.0)])
    with pytest.raises(ValidationError, match="wind.gust_std_mps"):
        WindSpec(3, 0, -1)
    with pytest.raises(ValidationError, match="gps.rate_hz"):
        simulate([FlightSpec(SQUARE), FlightSpec(SQUARE, gps=GpsSpec(rate_hz=10))])
    with pytest.raises(ValidationError, match="unknown vehicle type"):
        simulate([FlightSpec(SQUARE, vehicle="octo-12s")])
    with pytest.raises(ValidationError) as e:
        simulate([FlightSpec(SQUARE), FlightSpec([[0, 0, 1]], wind="calm")], dt=2.0)
    assert {"flights[1].mission", "flights[1].wind", "dt"} <= {p.path for p in e.value.problems}


def test_series_of_the_world_equal_its_steps():
    """Offline draws gusts and GPS fixes in bulk; they are the values a stepped world would draw."""
    a, b = WindField(WindSpec(5, 30, 1.0, 3.0), 1, 4), WindField(WindSpec(5, 30, 1.0, 3.0), 1, 4)
    stepped = np.array([a.step(0.1) for _ in range(300)])
    np.testing.assert_array_equal(stepped, b.series(0.1, 300))
    assert np.std(stepped[:, 0, 0]) > 0.3
    t = np.arange(0, 30, 0.2)
    pos = np.random.default_rng(0).normal(size=(len(t), 1, 3))
    g1, g2 = Gps(GpsSpec(), 1, 9), Gps(GpsSpec(), 1, 9)
    fixes = []
    for k, tk in enumerate(t):
        g1.update(tk, pos[k], pos[k])
        fixes.append(g1.position.copy())
    np.testing.assert_array_equal(np.array(fixes), g2.series(t, pos, pos)[0])


def test_twenty_uavs_fly_ten_minutes():
    """The fleet the bench times (bench/scale.py: its wall time against today's): every flight
    gets its ten minutes."""
    rng = np.random.default_rng(2)
    specs = [
        FlightSpec(
            WaypointMission(
                np.column_stack([rng.uniform(-300, 300, (30, 2)), np.full(30, 15.0)]).tolist(),
                speed_mps=5.0,
            ),
            wind=WindSpec(3, 270, 0.7),
        )
        for _ in range(20)
    ]
    out = simulate(specs, max_time_s=600)
    assert len(out) == 20 and all(f.measured.t[-1] == pytest.approx(600, abs=0.2) for f in out)
    assert all(f.truth.t[-1] == pytest.approx(600, abs=0.2) for f in out)


def test_simulated_uav_keeps_true_and_measured_and_writes_both(tmp_path):
    from couav.records import RecordWriter
    from sim.fleet import RECORD_COLUMNS, TRUTH_COLUMNS
    from sim.world import SimulatedUAV, UAVConfig

    u = SimulatedUAV(UAVConfig(uav_id="7", wind=WindSpec(4, 45, 0.8), seed=3))
    assert u.model.on_ground and not u.model.armed
    u.start_mission(WaypointMission([[0, 0, 10], [60, 0, 10]], speed_mps=5))
    cols = RECORD_COLUMNS  # what couav sim records, measured (the truth adds TRUTH_COLUMNS)
    with (
        RecordWriter(tmp_path / "m.csv", cols, u.record_meta()) as wm,
        RecordWriter(tmp_path / "t.csv", cols + TRUTH_COLUMNS, u.record_meta()) as wt,
    ):
        for k in range(2000):
            u.step(0.05)
            if k % 4 == 3:
                wm.write_row(u.record_row())
                wt.write_row(u.record_row(truth=True))
            if u.navigator.done:
                break
    assert u.navigator.done and u.model.on_ground
    m, t = read_record(tmp_path / "m.csv"), read_record(tmp_path / "t.csv")
    err = np.linalg.norm(m.local_position() - t.local_position(), axis=1)
    assert 0.3 < err.mean() < 5 and np.all(t["z"] >= 0)
    assert (
        m.meta.uav_id == "7"
        and m.meta.source == "sim"
        and m.meta.origin["lat"] == pytest.approx(31.887)
    )
    assert np.isfinite(t["airspeed"]).all() and np.mean(np.abs(t["wind_x"])) > 1.0
    g = u.measured_geodetic()
    assert g.lat == pytest.approx(31.887, abs=0.01)
    # Same config, same seed: the same world.
    u2 = SimulatedUAV(UAVConfig(uav_id="7", wind=WindSpec(4, 45, 0.8), seed=3))
    u2.start_mission(WaypointMission([[0, 0, 10], [60, 0, 10]], speed_mps=5))
    for _ in range(k + 1):
        u2.step(0.05)
    np.testing.assert_array_equal(u2.true_position, u.true_position)
    np.testing.assert_array_equal(u2.measured_position, u.measured_position)


def test_gust_and_gps_statistics_match_their_specs():
    w = WindField(WindSpec(0.0, 0.0, gust_std_mps=1.5, gust_tau_s=4.0), 1, 1).series(0.1, 200_000)[
        :, 0
    ]
    assert np.std(w[:, 0]) == pytest.approx(1.5, rel=0.1) and np.std(w[:, 2]) == pytest.approx(
        0.75, rel=0.1
    )
    x = w[:, 0] - w[:, 0].mean()
    lag = int(4.0 / 0.1)
    rho = np.dot(x[:-lag], x[lag:]) / np.dot(x, x)
    assert rho == pytest.approx(np.exp(-1.0), abs=0.08)  # correlation time 4 s
    spec = GpsSpec(noise_h_m=0.3, bias_h_m=1.0, bias_tau_s=30.0)
    t = np.arange(0, 20_000, 0.2)
    zero = np.zeros((len(t), 1, 3))
    pos, _ = Gps(spec, 1, 2).series(t, zero, zero)
    e = pos[:, 0, 0]
    assert np.std(e) == pytest.approx(np.hypot(0.3, 1.0), rel=0.15)
    assert np.std(np.diff(e)) == pytest.approx(
        0.3 * np.sqrt(2), rel=0.1
    )  # fix to fix: the white noise


def test_offline_flight_equals_the_stepped_world_with_the_same_seed():
    """Offline mode and a SimulatedUAV (what a MAVLink vehicle wraps) are one world: same seed, same
    flight."""
    from sim.world import SimulatedUAV, UAVConfig

    mission = WaypointMission(
        [[0, 0, 10], [70, 30, 12], [10, 60, 10]], speed_mps=5, hold_s=[0, 2, 0]
    )
    wind = WindSpec(4, 120, 1.0)
    off = simulate([FlightSpec(mission, wind=wind, seed=21, payload_kg=0.2)], dt=0.1)[0]
    u = SimulatedUAV(UAVConfig(wind=wind, seed=21, payload_kg=0.2))
    u.start_mission(mission)
    true, meas = [u.true_position], [u.measured_position]
    while not u.navigator.done:
        u.step(0.1)
        if len(true) < len(off.truth) and abs(u.time_s - off.truth.t[len(true)]) < 1e-6:
            true.append(u.true_position)
            meas.append(u.measured_position)
        assert u.time_s < 400
    n = len(true)
    assert n > 0.9 * len(off.truth)
    np.testing.assert_allclose(np.array(true), off.truth.local_position()[:n], atol=1e-9)
    np.testing.assert_allclose(np.array(meas), off.measured.local_position()[:n], atol=1e-9)
