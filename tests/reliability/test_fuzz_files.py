"""Hostile files and documents: task files, parameter sets, plans, flight records and flight logs.

Each reader either returns a valid object or raises a CouavError (ValidationError) saying what is
wrong; never another exception, never a partial effect (a refused parameter set leaves the
parameters as they were; readers change nothing on disk).
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from couav.errors import CouavError
from tests.reliability.hostile import JSON_VALUES

RANDOM = os.environ.get("COUAV_FUZZ_RANDOM") == "1"
"""``make test`` replays the same examples every run (a new find must not turn main red at random);
``COUAV_FUZZ_RANDOM=1`` explores new ones (run it, then pin what it finds with an xfail test)."""
FUZZ = settings(
    max_examples=100,
    deadline=None,
    derandomize=not RANDOM,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
FILES = settings(FUZZ, max_examples=40)


KNOWN_BUGS: dict[str, tuple[tuple[type, str], ...]] = {
    # each would have its own strict xfail test below; the broad fuzz tests go on looking for others
}


def only_couav_errors(fn, *args, **kw):
    """``fn(*args)``; a CouavError is an allowed refusal (returns None), any other exception fails
    unless it is one of the :data:`KNOWN_BUGS` of ``fn`` (reported by their xfail tests)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return fn(*args, **kw)
    except CouavError as e:
        assert str(e), "a refusal must say what is wrong"
        return None
    except Exception as e:  # noqa: BLE001 - what the test looks for
        for kind, text in KNOWN_BUGS.get(getattr(fn, "__qualname__", ""), ()):
            if isinstance(e, kind) and text in str(e):
                return None
        pytest.fail(f"{getattr(fn, '__qualname__', fn)}: {type(e).__name__}: {str(e)[:300]}")


@st.composite
def edited(draw, doc):
    """``doc`` (plain data) with one value somewhere replaced, removed, or a key added."""
    doc = json.loads(json.dumps(doc))
    node = doc
    while True:
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        if not keys:
            return doc
        k = draw(st.sampled_from(keys))
        child = node[k]
        if isinstance(child, (dict, list)) and child and draw(st.booleans()):
            node = child
            continue
        how = draw(st.sampled_from(["replace", "replace", "remove", "add"]))
        if how == "replace":
            node[k] = draw(JSON_VALUES)
        elif how == "remove":
            del node[k]
        elif isinstance(node, dict):
            node[draw(st.text(max_size=10))] = draw(JSON_VALUES)
        else:
            node.append(draw(JSON_VALUES))
        return doc


@st.composite
def damaged_text(draw, text: str) -> str:
    how = draw(st.sampled_from(["truncate", "insert", "delete"]))
    i = draw(st.integers(0, max(0, len(text) - 1)))
    if how == "truncate":
        return text[:i]
    if how == "insert":
        return text[:i] + draw(st.text(max_size=12)) + text[i:]
    return text[:i] + text[i + draw(st.integers(1, 20)) :]


@st.composite
def damaged_bytes(draw, data: bytes) -> bytes:
    b = bytearray(data)
    how = draw(st.sampled_from(["truncate", "truncate", "flip", "splice"]))
    if how == "truncate":
        return bytes(b[: draw(st.integers(0, len(b)))])
    for _ in range(draw(st.integers(1, 16))):
        i = draw(st.integers(0, len(b) - 1))
        if how == "flip":
            b[i] ^= draw(st.integers(1, 255))
        else:
            b[i : i + 8] = draw(st.binary(max_size=12))
    return bytes(b)


# ---- task files ---------------------------------------------------------------------------------


def good_task() -> dict:
    acts = []
    for u, side in (("alpha", 1.0), ("bravo", -1.0)):
        acts += [
            {"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": 10},
            {
                "kind": "goto",
                "uav": u,
                "step": 1,
                "sync": False,
                "north": 20.0 * side,
                "east": 10.0,
                "speed": 5,
            },
            {"kind": "hold", "uav": u, "step": 2, "sync": True, "hold_s": 2},
            {"kind": "land", "uav": u, "step": 3, "sync": False},
        ]
    return {
        "version": 1,
        "name": "demo",
        "policy": "abort",
        "origin": {"lat": 47.3977, "lon": 8.5456, "alt": 488},
        "geofence": {
            "polygon": [[-100, -100], [100, -100], [100, 100], [-100, 100]],
            "max_alt": 50,
        },
        "actions": acts,
    }


def test_the_good_task_is_good():
    from couav.swarm.validate import check_task

    assert len(check_task(good_task()).actions) == 8


@FUZZ
@given(doc=edited(good_task()))
def test_task_documents_edited_anywhere(doc):
    from couav.swarm.validate import check_task, problems_of

    only_couav_errors(check_task, doc)
    only_couav_errors(problems_of, doc)


@FUZZ
@given(doc=JSON_VALUES)
def test_task_documents_of_any_shape(doc):
    from couav.swarm.validate import check_task

    only_couav_errors(check_task, doc)


@FILES
@given(data=st.data())
def test_task_files_truncated_or_damaged(tmp_path_factory, data):
    from couav.swarm.task_file import load_task

    folder = tmp_path_factory.mktemp("task")
    for name, text in (
        ("t.json", json.dumps(good_task(), indent=1)),
        ("t.yaml", yaml.safe_dump(good_task())),
    ):
        p = folder / name
        p.write_text(data.draw(damaged_text(text)))
        only_couav_errors(load_task, p)


# ---- parameter sets ---------------------------------------------------------------------------

GOOD_PARAMS = {
    "geofence": {"shape": "circle", "ceiling_m": 80, "lat": 47.39, "lon": 8.54, "radius_m": 300},
    "battery_warn_pct": 30,
    "battery_crit_pct": 15,
    "battery_crit_action": "rtl",
    "default_speed": 4.0,
    "status_rate_hz": 5.0,
}


@FUZZ
@given(doc=edited(GOOD_PARAMS) | JSON_VALUES)
def test_parameter_sets_apply_whole_or_not_at_all(doc):
    from couav.agent.params import AgentParams, apply_param_set, param_set_from_mapping

    current = AgentParams()
    before = current.describe()
    ps = only_couav_errors(param_set_from_mapping, doc)
    if ps is not None:
        new = only_couav_errors(apply_param_set, current, ps)
        if new is None:
            assert current.describe() == before  # nothing half-applied
    assert current.describe() == before


@FILES
@given(data=st.data())
def test_parameter_files_truncated_or_damaged(tmp_path_factory, data):
    from couav.agent.params import load_params_file

    folder = tmp_path_factory.mktemp("params")
    for name, text in (
        ("p.json", json.dumps(GOOD_PARAMS)),
        ("p.yaml", yaml.safe_dump(GOOD_PARAMS)),
    ):
        p = folder / name
        p.write_text(data.draw(damaged_text(text)))
        only_couav_errors(load_params_file, p)


# ---- plans ------------------------------------------------------------------------------------

GOOD_PLAN = {
    "name": "p",
    "origin": {"lat": 47.39, "lon": 8.54, "alt": 488.0},
    "routes": [
        {"uav": "uav1", "points": [[0, 0, 10], [10, 0, 10]], "times": [0, 5], "energy_j": 100.0}
    ],
    "targets": [[1, 2], [3, 4]],
    "geofence": [[0, 0], [50, 0], [50, 50]],
    "comm_range_m": 100.0,
}


@FUZZ
@given(doc=edited(GOOD_PLAN))
def test_monitor_plans_edited_anywhere(doc):
    from couav.monitor.plan_view import PlanView

    plan = only_couav_errors(PlanView.from_json, doc)
    if plan is not None:
        json.dumps(plan.to_json(), allow_nan=False)  # what the monitor serves is valid JSON


@FUZZ
@given(doc=JSON_VALUES)
def test_monitor_plans_of_any_shape(doc):
    from couav.monitor.plan_view import PlanView

    only_couav_errors(PlanView.from_json, doc)


@FUZZ
@given(
    kw=st.fixed_dictionaries(
        {},
        optional={
            "points": JSON_VALUES
            | st.lists(st.lists(st.floats(), min_size=0, max_size=3), max_size=5),
            "n_uavs": JSON_VALUES,
            "comm_range": JSON_VALUES,
            "depot": JSON_VALUES,
            "return_to_depot": JSON_VALUES,
            "connectivity": JSON_VALUES,
            "tolerance": JSON_VALUES,
            "speed": JSON_VALUES,
            "starts": JSON_VALUES,
            "free_start": JSON_VALUES,
        },
    )
)
def test_planning_problems(kw):
    from couav.plan import PlanningProblem

    kw.setdefault("points", [[0, 0], [10, 0]])
    kw.setdefault("n_uavs", 2)
    kw.setdefault("comm_range", 50.0)
    only_couav_errors(PlanningProblem, **kw)


# ---- flight records -----------------------------------------------------------------------------


def good_record_files(folder: Path) -> Path:
    from couav.records import Battery, FlightRecord, RecordMeta, write_record

    n = 30
    t = np.arange(n) * 0.1
    rec = FlightRecord(
        {
            "t": t,
            "x": t,
            "y": 2 * t,
            "z": np.full(n, 10.0),
            "voltage": np.full(n, 16.0),
            "current": np.full(n, 12.0),
            "mode": np.array(["MISSION"] * n, dtype=object),
        },
        RecordMeta(uav_id="uav1", source="sim", battery=Battery(4, 5000.0)),
        "flight",
    )
    return write_record(folder / "flight", rec)


@FILES
@given(data=st.data())
def test_flight_records_truncated_or_damaged(tmp_path_factory, data):
    from couav.records import read_record

    folder = tmp_path_factory.mktemp("rec")
    csv_path = good_record_files(folder)
    csv_path = csv_path if csv_path.suffix == ".csv" else csv_path.with_suffix(".csv")
    json_path = csv_path.with_suffix(".json")
    target = data.draw(st.sampled_from([csv_path, json_path]))
    target.write_bytes(data.draw(damaged_bytes(target.read_bytes())))
    rec = only_couav_errors(read_record, csv_path)
    if rec is not None:
        assert np.all(np.diff(rec.t) > 0) and np.all(np.isfinite(rec.t))


@FUZZ
@given(
    meta=edited(
        {
            "version": 1,
            "uav_id": "uav1",
            "source": "sim",
            "battery": {"cells": 4, "capacity_mah": 5000},
            "origin": {"lat": 47.0, "lon": 8.0, "alt": 400.0},
            "commanded": {
                "speed_mps": 5.0,
                "waypoints": [[0, 0, 10], [10, 0, 10]],
                "hold_s": [0, 1],
            },
        }
    )
)
def test_record_metadata_edited_anywhere(meta):
    from couav.records import RecordMeta

    only_couav_errors(RecordMeta.from_json, meta)


@pytest.mark.parametrize("bad", [None, [1, 2], 5])
def test_record_metadata_with_bad_waypoints_is_a_validation_error(bad):
    from couav.records import RecordMeta

    strict(RecordMeta.from_json, {"version": 1, "commanded": {"waypoints": bad}})


def test_record_metadata_with_text_waypoints_is_a_validation_error():
    from couav.records import RecordMeta

    strict(RecordMeta.from_json, {"version": 1, "commanded": {"waypoints": [["a", 1, 2]]}})


def strict(fn, *args, **kw):
    """Like :func:`only_couav_errors`, without the known-bug allowance (for the xfail tests)."""
    try:
        return fn(*args, **kw)
    except CouavError:
        return None


def test_flight_record_with_a_binary_json_sidecar_is_a_validation_error(tmp_path):
    from couav.records import read_record

    csv_path = good_record_files(tmp_path)
    csv_path = csv_path if csv_path.suffix == ".csv" else csv_path.with_suffix(".csv")
    csv_path.with_suffix(".json").write_bytes(b"\xfb{}")
    strict(read_record, csv_path)


def test_record_metadata_with_a_huge_capacity_is_a_validation_error():
    from couav.records import RecordMeta

    strict(RecordMeta.from_json, {"version": 1, "battery": {"cells": 4, "capacity_mah": 10**400}})


def test_planning_problem_with_a_huge_integer_is_a_validation_error():
    from couav.plan import PlanningProblem

    strict(PlanningProblem, points=[[0, 0], [10, 0]], n_uavs=2, comm_range=50.0, tolerance=10**400)


# ---- flight logs --------------------------------------------------------------------------------

_LOGS: dict[str, bytes] = {}


def logs() -> dict[str, bytes]:
    """One binary DataFlash, one tlog and one ULog, made once (tests/energy/logfiles)."""
    if not _LOGS:
        import tempfile

        from tests.energy import logfiles

        with tempfile.TemporaryDirectory() as d:
            folder = Path(d)
            made = {
                "bin": logfiles.modern_bin(folder / "f.bin"),
                "tlog": logfiles.tlog(folder / "f.tlog", seconds=20.0),
                "ulg": logfiles.ulog(folder / "f.ulg", seconds=20.0),
            }
            _LOGS.update({k: Path(p).read_bytes() for k, p in made.items()})
    return _LOGS


@settings(FILES, max_examples=25)
@given(data=st.data())
def test_flight_logs_truncated_or_damaged(tmp_path_factory, data):
    from couav.energy.logs import read_flights

    kind = data.draw(st.sampled_from(sorted(logs())))
    p = tmp_path_factory.mktemp("log") / f"f.{kind}"
    p.write_bytes(data.draw(damaged_bytes(logs()[kind])))
    flights = only_couav_errors(read_flights, p)
    for r in flights or ():
        assert np.all(np.diff(r.t) > 0)


def test_each_undamaged_log_reads(tmp_path):
    from couav.energy.logs import read_flights

    for kind, data in logs().items():
        p = tmp_path / f"f.{kind}"
        p.write_bytes(data)
        assert only_couav_errors(read_flights, p), kind


@pytest.mark.parametrize(
    "old, new", [(b"timestamp;", b"timestamx;"), (b"latitude_deg;", b"latitudexdeg;")]
)
def test_ulog_with_a_renamed_gps_field_is_a_validation_error(tmp_path, old, new):
    from couav.energy.logs import read_flights

    data = logs()["ulg"]
    at = data.find(old, data.find(b"vehicle_gps_position:"))
    assert at > 0
    p = tmp_path / "f.ulg"
    p.write_bytes(data[:at] + new + data[at + len(old) :])
    strict(read_flights, p)


def test_monitor_plan_with_a_huge_integer_is_a_validation_error():
    from couav.monitor.plan_view import PlanView

    strict(PlanView.from_json, {**GOOD_PLAN, "targets": [[10**400, 1.0]]})


@pytest.mark.parametrize(
    "old, new",
    [(b"TimeUS,Id\x00", b"TimeUS,Ix\x00"), (b"TimeUS,I,Status,Lat,", b"TimeUS,I,Status,Lax,")],
)
def test_dataflash_with_a_renamed_column_is_a_validation_error(tmp_path, old, new):
    from couav.energy.logs import read_flights

    data = logs()["bin"]
    at = data.find(old)
    assert at > 0
    p = tmp_path / "f.bin"
    p.write_bytes(data[:at] + new + data[at + len(old) :])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        strict(read_flights, p)


def test_parameter_file_with_a_huge_integer_is_a_validation_error(tmp_path):
    from couav.agent.params import load_params_file

    p = tmp_path / "p.json"
    p.write_text('{"battery_warn_pct": ' + "9" * 400 + "}")
    strict(load_params_file, p)
