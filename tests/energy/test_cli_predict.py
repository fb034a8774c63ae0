"""Plan feasibility and the `couav energy` CLI (run as a real subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from couav.energy.estimators.physics import ModelWarning, PhysicsModel
from couav.energy.feasibility import UAVRoute, predict_plan, routes_from_document
from couav.errors import ValidationError
from couav.records import write_record

from .truth import records

SQUARE = [[60, 0, 10], [60, 60, 10], [0, 60, 10], [0, 0, 10]]


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    d = tmp_path_factory.mktemp("m")
    recs, _ = records("none", 21, d / "flights", flights=3)
    m = PhysicsModel.fit(recs, "quad-3s")
    return m, m.save(d / "quad.json"), [write_record(d / r.name, r) for r in recs]


def test_feasible_and_infeasible_routes(model):
    m, _, _ = model
    far = [[1500, 0, 10], [1500, 1500, 10], [0, 1500, 10], [0, 0, 10]]
    f = predict_plan(
        [UAVRoute("near", "quad-3s", SQUARE, 4.0), UAVRoute("far", "quad-3s", far, 4.0)], m
    )
    near, farv = f.uavs
    assert near.feasible and not farv.feasible and not f.feasible
    assert near.energy_sigma_j == pytest.approx(near.energy_j * m.energy_rel_sigma)
    assert 50 < near.battery_left_pct < 100 and near.battery_left_low_pct < near.battery_left_pct
    assert near.distance_m == pytest.approx(240, rel=0.1)
    assert farv.reason and any("bigger battery" in s or "more UAVs" in s for s in farv.suggestions)
    assert any(s.startswith("far: ") for s in f.suggestions)


def test_plan_for_a_vehicle_type_the_model_does_not_know(model):
    m, _, _ = model
    with pytest.raises(ValidationError, match="the model knows vehicle type.*not 'hexa-6s'"):
        predict_plan([UAVRoute("a", "hexa-6s", SQUARE, 4.0)], m)
    with pytest.raises(ValidationError, match="unknown vehicle type 'zeppelin'"):
        predict_plan([UAVRoute("a", "zeppelin", SQUARE, 4.0)])


def test_without_a_model_it_warns_what_is_missing():
    with pytest.warns(ModelWarning, match="no fitted model"):
        f = predict_plan([UAVRoute("a", "quad-3s", SQUARE, 4.0)])
    assert f.uavs[0].energy_sigma_j == pytest.approx(0.1 * f.uavs[0].energy_j)


def test_plan_documents():
    r = routes_from_document(
        {"vehicle_type": "quad-3s", "speed_mps": 5, "uavs": [{"id": "u1", "waypoints": SQUARE}]}
    )
    assert r[0].uav_id == "u1" and r[0].speed_mps == 5
    r = routes_from_document(
        {"speed": 4, "depot": [0, 0], "routes": [[[0, 0, 0], [10, 50, 0], [20, 50, 50]]]},
        default_type="quad-3s",
    )
    assert r[0].waypoints[-1] == [50.0, 50.0, 10.0]
    with pytest.raises(ValidationError, match="does not say the vehicle type"):
        routes_from_document({"routes": [[[0, 0, 0]]]})
    with pytest.raises(ValidationError, match=r"uavs\[0\]"):
        routes_from_document({"vehicle_type": "quad-3s", "uavs": [{"id": "x"}]})


def _cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "couav.cli.main", "energy", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=cwd,
    )


def test_cli_predict_and_diagnose_json(model, tmp_path):
    _, model_path, records = model
    plan = tmp_path / "plan.json"
    plan.write_text(
        json.dumps(
            {"vehicle_type": "quad-3s", "speed_mps": 4, "uavs": [{"id": "u1", "waypoints": SQUARE}]}
        )
    )
    p = _cli("predict", plan, "--model", model_path, "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["feasible"] and out["uavs"][0]["energy_sigma_j"] > 0
    p = _cli("diagnose", *records, "--model", model_path, "--json", "--report", tmp_path / "rep")
    assert p.returncode == 0, p.stderr
    j = json.loads(p.stdout)
    assert set(j) >= {"flights", "baseline", "extended", "causes", "gain"} and j["causes"] == []
    assert (tmp_path / "rep" / "report.md").exists() and list(
        (tmp_path / "rep").glob("flight-*.png")
    )


def test_a_spec_sheet_vehicle_is_diagnosed_then_calibrated(tmp_path):
    """The issue's new user: a commercial 6S quad, its vehicle type written from the maker's
    spec sheet (examples/vehicles/commercial-6s.json), its commanded paths only as the flown
    track. Diagnosed on 6 flights, the saved model predicts a seventh flight of the same quad,
    which the diagnosis never saw, far better than the spec sheet does (half the error or less).
    (A flight of another seed is another airframe: its motors' efficiency is drawn apart, which
    no calibration of this one can know; seed 32's flights were 7-11 % off for the calibrated
    model and 2-23 % for the spec sheet.)"""
    from couav.energy.calibration.effects import Effects
    from couav.energy.metrics import summarize_airborne
    from couav.energy.model import load_vehicle_type
    from couav.records import read_record

    from .truth import generate
    from .truth.scenarios import COMMERCIAL_SPEC

    flights, truth = generate("commercial", 31, tmp_path / "fit", flights=7)
    paths, unseen = flights[:6], flights[6]  # the first six are those of flights=6
    saved = tmp_path / "commercial.json"
    p = _cli("diagnose", *paths, "--vehicle-type", COMMERCIAL_SPEC, "--json", "--save-model", saved)
    assert p.returncode == 0, p.stderr
    j = json.loads(p.stdout)
    for part in ("baseline", "extended"):  # the keys users rely on, and the time/power split
        assert set(j[part]) >= {
            "energy_error_pct",
            "time_error_pct",
            "distance_error_pct",
            "power_rmse_w",
            "energy_power_part_pct",
            "energy_time_part_pct",
        }
    assert all(set(c) == {"name", "params", "evidence"} for c in j["causes"])
    assert "gain" in j and "unexplained" in j
    # the records say what each flight carried; the spec sheet's model does not fly it
    assert "payload" in [c["name"] for c in j["causes"]]
    assert j["extended"]["energy_power_part_pct"] < j["baseline"]["energy_power_part_pct"]
    # its motion: a cruise 5-10 % below the commanded speed and a landing twice the spec sheet's
    # speed cancel in a flight's time, so each fails the gate alone; they are named together
    named = {c["name"]: c["params"] for c in j["causes"]}
    assert {"cruise_speed", "landing"} <= set(named), named
    want = truth.params["cruise_speed_factor"]
    assert named["cruise_speed"]["cruise_speed_factor"] == pytest.approx(want, abs=0.03)
    assert j["extended"]["energy_time_part_pct"] < 0.5 * j["baseline"]["energy_time_part_pct"]
    model = PhysicsModel.load(saved)
    spec = PhysicsModel(load_vehicle_type(COMMERCIAL_SPEC), Effects())
    r = read_record(unseen)
    measured = summarize_airborne(r).energy_j
    calibrated = abs(model.predict_energy(r).value / measured - 1)
    nominal = abs(spec.predict_energy(r).value / measured - 1)
    assert calibrated < 0.10 and calibrated < 0.5 * nominal, (calibrated, nominal)


def test_cli_bad_input_is_one_line(tmp_path):
    bad = tmp_path / "m.json"
    bad.write_text(json.dumps({"format": "couav-energy-model", "version": 7}))
    plan = tmp_path / "plan.json"
    plan.write_text(
        json.dumps({"vehicle_type": "quad-3s", "uavs": [{"id": "u1", "waypoints": SQUARE}]})
    )
    p = _cli("predict", plan, "--model", bad)
    assert (
        p.returncode == 1
        and "version 7 is not supported" in p.stderr
        and "Traceback" not in p.stderr
    )
    junk = tmp_path / "junk.log"
    junk.write_text("not a log at all\n")
    p = _cli("convert", junk, tmp_path / "out")
    assert (
        p.returncode == 1
        and "not a flight log" in p.stderr
        and len(p.stderr.strip().splitlines()) == 1
    )


def test_cli_convert_field_log(shared_dir, tmp_path):
    p = _cli(
        "convert", shared_dir / "data" / "couav-field" / "d2p5_CID1_SPD4.log", tmp_path / "flight"
    )
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "flight.csv").exists() and (tmp_path / "flight.json").exists()
    assert "arming cycle" in p.stderr  # the warning says what was left out


TASK = """version: 1
name: survey
policy: abort
origin: {lat: 47.3977, lon: 8.5456, alt: 488}
start: {alpha: {east: 0, north: 0}, bravo: {east: 5, north: 0}}
actions:
  - {kind: takeoff, uav: alpha, step: 0, sync: true, alt: 10}
  - {kind: takeoff, uav: bravo, step: 0, sync: true, alt: 10}
  - {kind: goto, uav: alpha, step: 1, sync: false, north: 40, east: 0, speed: 5}
  - {kind: goby, uav: alpha, step: 2, sync: true, north: 0, east: 20}
  - {kind: goto, uav: bravo, step: 1, sync: true, lat: 47.3980, lon: 8.5460, alt: 15}
  - {kind: land, uav: alpha, step: 3, sync: false}
  - {kind: rtl, uav: bravo, step: 2, sync: false}
"""


def test_routes_from_a_swarm_task():
    import yaml

    from couav.energy.feasibility import routes_from_task
    from couav.swarm.task import parse_task

    task, problems = parse_task(yaml.safe_load(TASK))
    assert not problems
    alpha, bravo = routes_from_task(task, "quad-3s")
    assert alpha.waypoints == [
        [0.0, 0.0, 10.0],
        [0.0, 40.0, 10.0],
        [20.0, 40.0, 10.0],
    ]  # goby is relative
    assert alpha.speed_mps == 5.0
    assert bravo.waypoints[-1][:2] == [5.0, 0.0]  # rtl: back to start
    assert (
        bravo.waypoints[1][0] == pytest.approx(30.3, abs=0.5) and bravo.waypoints[1][2] == 15.0
    )  # lat/lon via origin


def test_cli_predict_task_file(tmp_path):
    p = tmp_path / "task.yaml"
    p.write_text(TASK)
    r = _cli("predict", p)
    assert r.returncode == 1 and "--vehicle-type" in r.stderr
    r = _cli("predict", p, "--vehicle-type", "quad-3s", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert [u["uav_id"] for u in out["uavs"]] == ["alpha", "bravo"] and out["feasible"]
