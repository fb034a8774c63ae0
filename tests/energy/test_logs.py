"""Log readers on the paper's real field logs, on binary and telemetry forms, and on bad input."""

from __future__ import annotations

import copy
import json
import warnings

import numpy as np
import pytest

from couav.energy.logs import LogWarning, log_format, read_flight, read_flights
from couav.errors import ValidationError
from couav.records import FlightRecord, write_record

from . import logfiles


def _energy_j(r: FlightRecord) -> float:
    p = r.power()
    ok = np.isfinite(p)
    return float(np.trapezoid(p[ok], r.t[ok]))


def _distance_m(r: FlightRecord) -> float:
    p = r.local_position()[:, :2]
    ok = np.all(np.isfinite(p), axis=1)
    return float(np.sum(np.linalg.norm(np.diff(p[ok], axis=0), axis=1)))


@pytest.fixture(scope="module")
def field(shared_dir):
    return shared_dir / "data" / "couav-field"


_READ: dict = {}


def _field_flight(field, name: str) -> FlightRecord:
    """A field log read once per module, as a copy (a test may change it): parsing a log is most
    of these tests' time."""
    if name not in _READ:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LogWarning)
            _READ[name] = read_flight(field / name)
    return copy.deepcopy(_READ[name])


# Figures the field README states (~ by GPS): duration s, distance m, energy kJ.
README = {"d2p5-single_CID1_SPD4.log": (127, 370, 17), "d2p5-single_CID2_SPD4.log": (163, 420, 22)}


@pytest.mark.parametrize("name", sorted(README))
def test_field_log_matches_readme(field, name):
    with warnings.catch_warnings():
        warnings.simplefilter("error", LogWarning)  # a clean log loads without warnings
        r = read_flight(field / name)
    dur, dist, kj = README[name]
    assert abs(r.t[-1] - dur) < 3
    assert abs(_distance_m(r) - dist) / dist < 0.03
    assert abs(_energy_j(r) / 1000 - kj) / kj < 0.05
    v, i = r["voltage"], r["current"]
    assert 9.5 < np.nanmin(v) and np.nanmax(v) < 12.7  # a 3S pack, in volts (log: centivolts)
    assert 5 < np.nanmedian(i[r["z"] > 2]) < 60  # amps in hover/cruise (log: centiamps)
    assert r.meta.battery.cells == 3 and r.meta.battery.capacity_mah == 5200
    # the commanded speed (WPNAV_SPEED) is the speed the controller's target slid at along the legs;
    # note: both "SPD4" single logs were flown at 5 m/s, the d2p5 log at 4 m/s
    ok = np.isfinite(r["tx"])
    tt = np.arange(r.t[ok][0], r.t[ok][-1], 0.5)
    tgt = np.column_stack(
        [np.interp(tt, r.t[ok], r["tx"][ok]), np.interp(tt, r.t[ok], r["ty"][ok])]
    )
    plateau = np.percentile(np.linalg.norm(np.diff(tgt, axis=0), axis=1) / 0.5, 90)
    assert r.meta.commanded.speed_mps == pytest.approx(plateau, rel=0.03)
    # the commanded points: the task's stops plus home, the top of the take-off and the landing
    # point
    assert 5 <= len(r.meta.commanded.waypoints) <= 14
    assert r.meta.origin is not None and {"tx", "ty", "tz"} <= set(r.columns)


def test_commanded_path_is_what_the_vehicle_flew(field):
    r = _field_flight(field, "d2p5-single_CID1_SPD4.log")
    pos = r.local_position()
    wps = np.array(r.meta.commanded.waypoints)
    # every commanded corner was visited within a few metres (the leash of WPNAV is ~8 m at 4 m/s)
    for w in wps[1:-1]:
        assert np.nanmin(np.linalg.norm(pos[:, :2] - w[:2], axis=1)) < 3.0
    # a stop on the straight line between two others is a stop too (a corner search misses it)
    stops = [k for k in range(1, len(wps) - 1) if r.meta.commanded.hold_s[k] > 0]
    off_line = []
    for k in stops:
        a, b, c = wps[k - 1, :2], wps[k, :2], wps[k + 1, :2]
        off_line.append(abs(np.cross(c - a, b - a)) / np.linalg.norm(c - a))
    assert min(off_line) < 1.0 and len(stops) >= 6


def _legs(record, still_mps=1.0):
    """How many times the vehicle sped up beyond ``still_mps`` (one per leg flown between stops)."""
    from couav.energy.calibration.effects import sample

    s = sample(record)
    moving = np.hypot(s.vel[:, 0], s.vel[:, 1]) > still_mps
    return int(np.sum(moving[1:] & ~moving[:-1]))


@pytest.mark.parametrize("name", ["d2p5-single_CID1_SPD4.log", "d2p5_CID1_SPD4.log"])
def test_resimulation_stops_where_the_vehicle_stopped(field, name):
    """The re-simulated flight (ArduCopter's sliding target, from the log's WPNAV parameters) makes
    as many legs as the measured one, and its flying time is within 4 %."""
    from couav.energy.calibration.effects import Effects
    from couav.energy.calibration.resim import resimulate
    from couav.energy.metrics import summarize_airborne
    from couav.energy.model import load_vehicle_type

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        r = _field_flight(field, name)
    assert r.meta.extra["autopilot"]["navigation"] == "leash"
    assert r.meta.extra["autopilot"]["params"]["WPNAV_ACCEL"] == 100
    sim = resimulate(r, load_vehicle_type("quad-3s"), Effects())
    assert _legs(sim) == _legs(r)
    t_meas, t_sim = summarize_airborne(r).time_s, summarize_airborne(sim).time_s
    assert abs(t_sim / t_meas - 1) < 0.04


def test_several_arming_cycles_and_gaps_warn_not_crash(field):
    path = field / "d2p5_CID1_SPD4.log"
    with pytest.warns(LogWarning, match="arming cycle"):
        flights = read_flights(path)
    assert len(flights) == 1  # two cycles lasted under 0.2 s: no flight
    r = flights[0]
    assert r.meta.extra["log"]["cycles"] == 3 and r.meta.extra["log"]["cycle"] == 3
    assert 130 < r.t[-1] < 150 and abs(_distance_m(r) - 370) < 15


def test_binary_dataflash_reads_like_text(field, tmp_path):
    text = field / "d2p5-single_CID1_SPD4.log"
    binary = logfiles.text_log_to_bin(text, tmp_path / "f.bin")
    assert log_format(binary) == "dataflash-bin"
    a, b = read_flight(text), read_flight(binary)
    assert abs(a.t[-1] - b.t[-1]) < 0.01
    assert _energy_j(a) == pytest.approx(_energy_j(b), rel=1e-3)
    assert _distance_m(a) == pytest.approx(_distance_m(b), rel=1e-3)


def test_units_come_from_fmtu_not_position(tmp_path):
    # Curr is declared as A with multiplier 0.01 (centiamps) and comes before Volt in the FMT
    r = read_flight(logfiles.modern_bin(tmp_path / "m.bin"))
    assert np.nanmedian(r["current"]) == pytest.approx(200 / 12, rel=1e-3)
    assert np.nanmedian(r["voltage"]) == pytest.approx(12.0)
    assert _energy_j(r) == pytest.approx(200 * 25, rel=0.03)
    assert _distance_m(r) == pytest.approx(100, rel=0.02)


def test_log_without_battery_warns_and_keeps_positions(tmp_path):
    with pytest.warns(LogWarning, match="no battery data"):
        r = read_flight(logfiles.modern_bin(tmp_path / "nobat.bin", with_battery=False))
    assert "voltage" not in r and np.all(np.isnan(r.power()))
    assert _distance_m(r) == pytest.approx(100, rel=0.02)


def test_tlog_with_gap(tmp_path):
    path = logfiles.tlog(tmp_path / "f.tlog", gap=(10.0, 14.0))
    assert log_format(path) == "tlog"
    with pytest.warns(LogWarning, match="gap"):
        r = read_flight(path)
    assert np.nanmedian(r["voltage"]) == pytest.approx(12.0) and np.nanmedian(
        r["current"]
    ) == pytest.approx(15.0)
    assert r.meta.commanded is not None and len(r.meta.commanded.waypoints) >= 1
    x = r["x"]
    assert np.nanmax(x) > 100  # flew east
    # nothing invented inside the gap: no rows there
    assert np.max(np.diff(r.t)) == pytest.approx(4.2, abs=0.05)


def test_record_files_round_trip(tmp_path, field):
    r = _field_flight(field, "d2p5-single_CID2_SPD4.log")
    p = write_record(tmp_path / "cid2", r)
    back = read_flights(p)[0]
    assert _energy_j(back) == pytest.approx(_energy_j(r), rel=1e-6)
    assert (
        json.loads(p.with_suffix(".json").read_text())["commanded"]["speed_mps"]
        == r.meta.commanded.speed_mps
    )


@pytest.mark.parametrize(
    "content", [b"", b"hello, this is a text file\n", bytes(range(256)) * 10, b"%PDF-1.4 not a log"]
)
def test_not_a_log_is_refused_with_a_message(tmp_path, content):
    p = tmp_path / "thing.log"
    p.write_bytes(content)
    with pytest.raises(ValidationError, match="not a flight log|is empty"):
        read_flights(p)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ValidationError, match="no such file"):
        read_flights(tmp_path / "nope.log")
    with pytest.raises(ValidationError, match="directory"):
        read_flights(tmp_path)


def test_text_log_without_flight_messages(tmp_path):
    p = tmp_path / "params.log"
    p.write_text(
        "FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns\n"
        "FMT, 129, 31, PARM, QNf, TimeUS,Name,Value\nPARM, 1, FOO, 1\n"
    )
    with pytest.raises(ValidationError, match="not a flight log"):
        read_flights(p)


def test_torn_text_log_loads_what_is_there(field, tmp_path):
    text = (field / "d2p5-single_CID1_SPD4.log").read_bytes()
    p = tmp_path / "torn.log"
    p.write_bytes(text[: len(text) // 2] + b"GPS, 12")
    r = read_flight(p)
    assert 40 < r.t[-1] < 120


def test_ulog(tmp_path):
    path = logfiles.ulog(tmp_path / "f.ulg")
    assert log_format(path) == "ulog"
    r = read_flight(path)
    assert np.nanmedian(r["voltage"]) == pytest.approx(12.0) and np.nanmedian(
        r["current"]
    ) == pytest.approx(15.0)
    assert _distance_m(r) == pytest.approx(5.0 * (r.t[-1] - 1.8), rel=0.1)
    assert r.meta.commanded is not None and r.meta.commanded.waypoints[-1][:2] == pytest.approx(
        [0.0, 150.0], abs=0.5
    )


def test_missing_message_types_warn_what_is_left_out(tmp_path):
    # no NTUN/CTUN/CMD in this log: no commanded path, said in a warning; the rest loads
    with pytest.warns(LogWarning, match="no commanded path"):
        r = read_flight(logfiles.modern_bin(tmp_path / "m.bin"))
    assert r.meta.commanded is None and "voltage" in r


def test_commanded_path_from_mission_items(tmp_path):
    # no position targets (NTUN/PSCN) but mission items: the commanded path is the mission, in ENU
    # from home
    r = read_flight(logfiles.modern_bin(tmp_path / "m.bin", mission=[(50.0, 10.0), (100.0, 10.0)]))
    wps = np.array(r.meta.commanded.waypoints)
    assert wps.shape == (2, 3)
    assert np.allclose(wps[:, 1], [50.0, 100.0], atol=0.5) and np.allclose(wps[:, 0], 0.0, atol=0.5)
    assert np.allclose(wps[:, 2], 10.0)


def test_commanded_path_from_target_columns(field):
    from couav.energy.calibration.resim import commanded_of

    r = _field_flight(field, "d2p5-single_CID1_SPD4.log")
    from_meta = commanded_of(r)
    r.meta.commanded = None  # only the tx, ty, tz columns are left
    from_cols = commanded_of(r)
    assert len(from_cols.waypoints) == len(from_meta.waypoints)
    assert np.allclose(from_cols.waypoints, from_meta.waypoints, atol=0.5)


def _flown_in_wind(wind_en, headings_deg, speed=4.5, k_quad=0.05, leg_s=15.0):
    """Legs at ``speed`` in still-air-free conditions, and the attitude a vehicle with *quadratic*
    drag (D/m = k |v_air| v_air, not the estimator's linear law) holds in ``wind_en``."""
    dt = 0.1
    t, v = [], []
    for i, h in enumerate(headings_deg):
        tt = np.arange(0, leg_s, dt)
        ramp = np.clip(np.minimum(tt, leg_s - tt) / 3.0, 0, 1)  # accelerate, cruise, brake
        d = np.array([np.sin(np.radians(h)), np.cos(np.radians(h))])
        t.append(tt + i * leg_s)
        v.append(np.outer(speed * ramp, d))
    t, v = np.concatenate(t), np.concatenate(v)
    a = np.gradient(v, dt, axis=0)
    va = v - np.asarray(wind_en)
    f = a + k_quad * np.linalg.norm(va, axis=1)[:, None] * va  # east, north specific force
    yaw = np.radians(30.0) * np.ones(len(t))  # the nose held at 30 deg: roll and pitch both act
    # invert thrust_tilt_ne: the force along the nose (north-east rotated) and across it
    fwd = f[:, 1] * np.cos(yaw) + f[:, 0] * np.sin(yaw)
    right = -f[:, 1] * np.sin(yaw) + f[:, 0] * np.cos(yaw)
    pitch = -np.arctan(fwd / 9.80665)
    roll = np.arctan(right * np.cos(pitch) / 9.80665)
    return t, v, roll, pitch, yaw


@pytest.mark.parametrize("wind", [(-2.0, 1.2), (3.0, 0.0), (0.0, 0.0)])
def test_wind_from_attitude_recovers_a_steady_wind(wind):
    from couav.energy.logs.wind import wind_from_attitude

    rng = np.random.default_rng(7)
    t, v, roll, pitch, yaw = _flown_in_wind(wind, [160, 55, 0, 258, 290, 110])
    noisy = [x + rng.normal(0, np.radians(0.5), len(x)) for x in (roll, pitch)]
    est = wind_from_attitude(t, v, np.ones(len(t), bool), t, *noisy, yaw)
    assert est is not None
    assert abs(est.east_mps - wind[0]) < 0.5 and abs(est.north_mps - wind[1]) < 0.5, est


def test_wind_from_attitude_refuses_a_flight_along_one_line():
    from couav.energy.logs.wind import wind_from_attitude

    t, v, roll, pitch, yaw = _flown_in_wind((2.0, 0.0), [90, 90, 90, 90])
    assert wind_from_attitude(t, v, np.ones(len(t), bool), t, roll, pitch, yaw) is None


@pytest.fixture(scope="module")
def field_records(field):
    """The three field flights, for the tests of what they measure."""
    return [_field_flight(field, n) for n in sorted(README) + ["d2p5_CID1_SPD4.log"]]


def test_field_logs_measure_one_wind(field_records):
    """The three flights of one afternoon measure the same wind from their attitude (toward
    ~300 deg, 1.5-3 m/s), and the records carry it as the spec's measured wind columns."""
    recs = field_records
    toward = []
    for r in recs:
        w = r.meta.extra["wind_from_attitude"]
        assert 1.2 < np.hypot(w["east_mps"], w["north_mps"]) < 3.5, w
        assert 0.1 < w["drag_per_s"] < 0.5, w
        toward.append(np.degrees(np.arctan2(w["east_mps"], w["north_mps"])) % 360)
        assert np.allclose(r["wind_x"], w["east_mps"], atol=1e-3)
        assert np.allclose(r["wind_y"], w["north_mps"], atol=1e-3)
    assert max(toward) - min(toward) < 15, toward


def test_field_logs_weigh_themselves_in_hover(field_records):
    """The hover thrust demand (throttle x voltage^2 where the vehicle stood in the air) compares
    the take-off weights: UAV 1's flight on the partly used pack needs more than its other flight,
    and every mass stays within a few per cent of the type's. Records are copied, not changed;
    a record that says its mass, or one without the demand, leaves every mass alone."""
    from couav.energy.calibration.effects import with_hover_masses
    from couav.energy.model import load_vehicle_type

    recs = field_records  # copies: the test removes a demand below
    for r in recs:
        d = r.meta.extra["hover_thrust_demand"]
        assert d["seconds"] >= 3.0 and 35.0 < d["throttle_v2"] < 55.0, d
    quad = load_vehicle_type("quad-3s")
    weighed = with_hover_masses(recs, quad)
    masses = [r.meta.mass_kg for r in weighed]
    assert all(abs(m / quad.mass_kg - 1) < 0.03 for m in masses), masses
    assert np.isclose(np.mean(masses), quad.mass_kg)
    assert masses[2] > masses[0]  # UAV 1: the second flight (low pack) heavier than the first
    assert all(r.meta.mass_kg is None for r in recs)
    said = [recs[0]] + [weighed[1]] + [recs[2]]
    assert with_hover_masses(said, quad) is said
    del recs[1].meta.extra["hover_thrust_demand"]
    assert with_hover_masses(recs, quad) is recs
