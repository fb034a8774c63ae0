"""The original platform's task files: the two shipped ones, conversion, bad input, the CLI."""

import json
import subprocess
import sys

import pytest

from couav.errors import ValidationError
from couav.swarm.legacy import convert_legacy, legacy_to_document
from couav.swarm.task_file import convert_file, legacy_problems, load_task
from couav.swarm.validate import check_task

PY = sys.executable


def _tasks(shared_dir):
    return shared_dir / "data" / "couav-tasks"


def _load(shared_dir, name):
    return json.loads((_tasks(shared_dir) / name).read_text())


def test_multiple_drones_validates_and_converts(shared_dir):
    doc = _load(shared_dir, "multiple-drones.json")
    assert legacy_problems(doc) == []
    task = check_task(legacy_to_document(doc, cid_map={1: "red", 2: "blue"}))
    assert task.uavs == ["red", "blue"] and len(task.actions) == 30
    red = task.actions_of("red")
    assert red[0].kind == "takeoff" and red[0].alt == 10 and red[0].sync
    assert (
        red[2].kind == "goby" and (red[2].north, red[2].east) == (30.0, 0.0) and red[2].speed == 6.0
    )  # 30 m in Time 5 s
    assert red[-1].kind == "land" and red[-1].lat is None  # Lat/Lon 0,0: land where it is
    assert sum(a.sync for a in red) == 2


def test_psa_fails_with_the_exact_reasons(shared_dir):
    problems = legacy_problems(_load(shared_dir, "PSA.json"))
    assert [p.path for p in problems] == [
        "actions[58].Step",
        "actions[59].Step",
        "actions[90].Step",
        "actions[91].Step",
        "actions[116].Action_type",
        "actions[117].Action_type",
    ]
    assert "step 3 comes after step 45" in problems[0].message
    assert "uav1's last action must be land or rtl, got goby" in problems[4].message


def test_psa_converts_when_repairs_are_asked_for(shared_dir, tmp_path):
    out = tmp_path / "psa.yaml"
    task = convert_file(
        _tasks(shared_dir) / "PSA.json",
        out,
        cid_map=["uav1", "uav2"],
        renumber_steps=True,
        finish="land",
    )
    assert load_task(out) == task
    a1 = task.actions_of("uav1")
    assert [a.step for a in a1] == list(range(len(a1))) and a1[-1].kind == "land"
    assert sum(a.sync for a in a1) == 14 and len(a1) == 60  # 59 in the file + the appended land


def test_cids_map_in_order_or_by_table():
    doc = [
        {"Action_type": 0, "CID": 5, "Alt": 5, "Step": 0, "Sync": False},
        {"Action_type": 0, "CID": 2, "Alt": 5, "Step": 0, "Sync": False},
        {"Action_type": 3, "CID": 5, "Lat": 0, "Lon": 0, "Step": 1, "Sync": False},
        {"Action_type": 3, "CID": 2, "Lat": 0, "Lon": 0, "Step": 1, "Sync": False},
    ]
    assert [a["uav"] for a in legacy_to_document(doc)["actions"]] == [
        "uav5",
        "uav2",
        "uav5",
        "uav2",
    ]
    assert [a["uav"] for a in legacy_to_document(doc, cid_map=["a", "b"])["actions"]] == [
        "b",
        "a",
        "b",
        "a",
    ]
    with pytest.raises(ValidationError, match="no UAV id for CID 5"):
        legacy_to_document(doc, cid_map={2: "a"})
    with pytest.raises(ValidationError, match="1 UAV ids for 2 CIDs"):
        legacy_to_document(doc, cid_map=["a"])
    with pytest.raises(ValidationError, match="same UAV id"):
        legacy_to_document(doc, cid_map={2: "a", 5: "a"})


def test_bad_legacy_actions_are_named_with_old_keys():
    doc = [
        {"Action_type": 7, "CID": 1, "Step": 0, "Sync": True},
        {"Action_type": 2, "CID": 0, "N": "x", "Step": 1, "Sync": "no", "Speed": 3},
        {"Action_type": 1, "CID": 1, "Lat": 30.0, "Lon": 120.0, "Step": 2, "Sync": False},
        {"CID": 1, "Step": 3},
    ]
    problems = convert_legacy(doc)[1]
    got = {p.path for p in problems}
    assert got >= {
        "actions[0].Action_type",
        "actions[1].CID",
        "actions[1].N",
        "actions[1].E",
        "actions[1].Sync",
        "actions[1].Speed",
        "actions[2].Lat",
        "actions[3].Action_type",
        "actions[3].Sync",
    }
    assert any("GCJ-02" in p.message for p in problems)
    _, problems = convert_legacy(doc[2:3], goto_datum="wgs84")
    assert problems == []


def _couav(*args, cwd=None):
    return subprocess.run(
        [PY, "-m", "couav.cli.main", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=cwd,
    )


def test_cli_validate_and_convert(shared_dir, tmp_path):
    ok = _couav("task", "validate", _tasks(shared_dir) / "multiple-drones.json")
    assert (
        ok.returncode == 0 and ok.stdout.startswith("ok: ") and "2 synchronised steps" in ok.stdout
    )
    bad = _couav("task", "validate", _tasks(shared_dir) / "PSA.json")
    assert bad.returncode == 1
    assert bad.stdout.splitlines()[0].startswith("actions[58].Step: steps out of order")
    assert len(bad.stdout.splitlines()) == 6 and "6 problems" in bad.stderr

    out = tmp_path / "psa.json"
    refused = _couav("task", "convert", _tasks(shared_dir) / "PSA.json", "-o", out)
    assert (
        refused.returncode == 1
        and not out.exists()
        and "--renumber-steps --finish land" in refused.stderr
    )
    done = _couav(
        "task",
        "convert",
        _tasks(shared_dir) / "PSA.json",
        "-o",
        out,
        "--renumber-steps",
        "--finish",
        "land",
        "--cid-map",
        "1=alpha,2=bravo",
    )
    assert done.returncode == 0, done.stderr
    assert _couav("task", "validate", out).returncode == 0
    assert json.loads(out.read_text())["actions"][0]["uav"] == "alpha"

    missing = _couav("task", "validate", tmp_path / "nope.json")
    assert (
        missing.returncode == 1
        and "no such file" in missing.stderr
        and "Traceback" not in missing.stderr
    )
    badarg = _couav("task", "convert", out, "-o", tmp_path / "x.json", "--cid-map", "one=alpha")
    assert badarg.returncode == 1 and "expected CID=ID" in badarg.stderr
