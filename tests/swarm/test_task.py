"""Task documents: parsing, every validation error with its path, files, the JSON schema."""

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from couav.errors import ValidationError
from couav.swarm import task as task_mod
from couav.swarm.steps import assignments, barrier_count, split_steps
from couav.swarm.task_file import dump_task, load_task, read_document
from couav.swarm.validate import check_task, planned_positions, problems_of


def good_doc():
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
            {"kind": "goby", "uav": u, "step": 2, "sync": True, "north": 0.0, "east": 10.0},
            {"kind": "hold", "uav": u, "step": 3, "sync": True, "hold_s": 2},
            {"kind": "land", "uav": u, "step": 4, "sync": False},
        ]
    return {
        "version": 1,
        "name": "demo",
        "policy": "abort",
        "geofence": {
            "polygon": [[-100, -100], [100, -100], [100, 100], [-100, 100]],
            "max_alt": 50,
        },
        "actions": acts,
    }


def paths(doc):
    return [p.path for p in problems_of(doc)]


def test_good_task_parses_into_dataclasses():
    t = check_task(good_doc())
    assert t.uavs == ["alpha", "bravo"]
    assert t.actions[1].north == 20.0 and t.indexed()[1][0] == 1 and t.actions[1].speed == 5.0
    assert barrier_count(t) == 3
    steps = split_steps(t)
    assert [len(s.actions) for s in steps["alpha"]] == [1, 2, 1, 1]
    assert [s.barrier for s in steps["alpha"]] == [True, True, True, False]
    pos = planned_positions(t)
    assert pos[2] == (20.0, 20.0, 10.0)  # goto (10 east, 20 north) then goby 10 east
    assert pos[9] == (20.0, -20.0, 0.0)  # bravo lands where it is


def test_a_whole_float_step_is_read_as_an_int():
    doc = good_doc()
    doc["actions"][1]["step"] = 1.0  # JSON and YAML writers may give a whole number as a float
    step = check_task(doc).actions[1].step
    assert step == 1 and type(step) is int


def test_every_problem_is_reported_not_only_the_first():
    doc = good_doc()
    doc["actions"][1]["alt"] = "high"
    doc["actions"][3]["hold_s"] = -1
    doc["actions"][6]["colour"] = "red"
    del doc["actions"][8]["step"]
    got = paths(doc)
    assert got == ["actions[1].alt", "actions[3].hold_s", "actions[6].colour", "actions[8].step"]


@pytest.mark.parametrize("key", ["kind", "uav", "step", "sync"])
def test_missing_compulsory_key(key):
    doc = good_doc()
    del doc["actions"][2][key]
    problems = problems_of(doc)
    assert any(p.path == f"actions[2].{key}" and "missing" in p.message for p in problems)


def test_unknown_key():
    doc = good_doc()
    doc["actions"][4]["Alt"] = 3
    doc["extra"] = 1
    assert set(paths(doc)) == {"actions[4].Alt", "extra"}


@pytest.mark.parametrize(
    "key,value,word",
    [
        ("step", "1", "whole number"),
        ("step", True, "whole number"),
        ("step", -1, ">= 0"),
        ("sync", 1, "true or false"),
        ("kind", "fly", "one of"),
        ("uav", 7, "UAV id"),
        ("uav", "Alpha", "not a valid UAV id"),
        ("uav", "all", "reserved"),
        ("north", "10", "number"),
        ("speed", 0, "> 0"),
        ("alt", float("nan"), "number"),
    ],
)
def test_wrong_types_and_values(key, value, word):
    doc = good_doc()
    doc["actions"][1][key] = value
    problems = [p for p in problems_of(doc) if p.path == f"actions[1].{key}"]
    assert problems and word in problems[0].message


def test_kind_specific_keys():
    doc = good_doc()
    doc["actions"][0].pop("alt")  # takeoff needs alt
    doc["actions"][1].pop("east")  # north without east
    doc["actions"][3]["north"] = 1.0  # hold takes no target
    doc["actions"][6]["lat"] = 1.0  # goto with lat and north
    doc["actions"][6]["lon"] = 1.0
    got = paths(doc)
    assert (
        "actions[0].alt" in got
        and "actions[1].east" in got
        and "actions[3].north" in got
        and "actions[6].lat" in got
    )


def test_first_action_must_be_takeoff():
    doc = good_doc()
    doc["actions"][5]["kind"] = "hold"
    doc["actions"][5]["hold_s"] = 1
    doc["actions"][5].pop("alt")
    problems = problems_of(doc)
    # a hold may wait on the ground before the take-off: the goto after it is what is named
    assert [(p.path, "first action must be takeoff" in p.message) for p in problems] == [
        ("actions[6].kind", True)
    ]
    doc["actions"][6]["kind"] = "takeoff"
    for k in ("east", "north"):
        doc["actions"][6].pop(k, None)
    doc["actions"][6]["alt"] = 10.0
    assert not [p for p in problems_of(doc) if "first action" in p.message]


def test_last_action_must_be_land_or_rtl():
    doc = good_doc()
    doc["actions"][4] = {"kind": "hold", "uav": "alpha", "step": 4, "sync": False, "hold_s": 1}
    problems = problems_of(doc)
    assert (
        len(problems) == 1
        and problems[0].path == "actions[4].kind"
        and "land or rtl" in problems[0].message
    )
    doc["actions"][4] = {"kind": "rtl", "uav": "alpha", "step": 4, "sync": False}
    assert problems_of(doc) == []


def test_different_numbers_of_synchronised_actions():
    doc = good_doc()
    doc["actions"][8]["sync"] = False  # bravo's hold no longer a barrier
    problems = problems_of(doc)
    assert len(problems) == 1
    assert (
        problems[0].path == "actions[7].sync"
        and "bravo has 2 synchronised actions but alpha has 3" in problems[0].message
    )


def test_targets_outside_the_geofence():
    doc = good_doc()
    doc["actions"][6]["north"] = -150.0  # bravo goto outside
    doc["actions"][2]["alt"] = 80.0  # alpha's goby above max_alt
    problems = problems_of(doc)
    assert [p.path for p in problems] == ["actions[2].alt", "actions[6].north", "actions[7].north"]
    assert "outside the geofence" in problems[1].message and "max_alt" in problems[0].message


def test_circle_geofence_and_lat_lon_targets():
    doc = good_doc()
    doc["geofence"] = {"center": {"east": 0, "north": 0}, "radius": 30}
    doc["origin"] = {"lat": 47.0, "lon": 8.0, "alt": 400}
    doc["actions"][6].pop("north")
    doc["actions"][6].pop("east")
    doc["actions"][6].update(lat=47.001, lon=8.0)  # ~111 m north: outside 30 m
    problems = problems_of(doc)
    assert "actions[6].lat" in [p.path for p in problems]
    del doc["origin"]
    assert any(p.path == "actions[6].lat" and "origin" in p.message for p in problems_of(doc))


def test_steps_out_of_order():
    doc = good_doc()
    doc["actions"][3]["step"] = 1
    problems = problems_of(doc)
    assert [p.path for p in problems] == ["actions[3].step"]
    assert (
        "out of order" in problems[0].message and "step 1 comes after step 2" in problems[0].message
    )


def test_synchronised_action_must_end_its_step():
    doc = good_doc()
    doc["actions"][1]["step"] = 0  # alpha's goto in step 0, after the takeoff barrier
    problems = problems_of(doc)
    assert [p.path for p in problems] == ["actions[1].step"] and "already ended" in problems[
        0
    ].message


def test_top_level_problems():
    assert paths({"actions": "x"}) == ["actions"]
    assert paths({"name": "x"}) == ["actions"]
    assert paths("hello") == [""]
    doc = good_doc()
    doc["policy"] = "retry"
    doc["version"] = 2
    doc["geofence"] = {"polygon": [[0, 0], [1, 1]], "max_alt": -1}
    # in the order the file says them (not sorted by their text)
    assert paths(doc) == ["version", "policy", "geofence.polygon", "geofence.max_alt"]


def test_check_task_raises_with_all_problems():
    doc = good_doc()
    doc["actions"][0]["alt"] = "x"
    doc["actions"][9]["kind"] = "hover"
    with pytest.raises(ValidationError) as e:
        check_task(doc)
    assert [p.path for p in e.value.problems] == ["actions[0].alt", "actions[9].kind"]


def test_json_and_yaml_files_round_trip(tmp_path):
    t = check_task(good_doc())
    for name in ("t.json", "t.yaml"):
        dump_task(t, tmp_path / name)
        assert load_task(tmp_path / name) == t
    (tmp_path / "bad.yaml").write_text("actions: [\n")
    with pytest.raises(ValidationError, match="not valid YAML at line"):
        read_document(tmp_path / "bad.yaml")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValidationError, match="not valid JSON"):
        read_document(tmp_path / "bad.json")
    with pytest.raises(ValidationError, match="no such file"):
        read_document(tmp_path / "none.json")


def test_assignments_carry_each_uavs_own_actions():
    doc = good_doc()
    doc["origin"] = {"lat": 47.0, "lon": 8.0, "alt": 400.0}
    t = check_task(doc)
    a = assignments(t, task_id="demo-1")
    assert set(a) == {"alpha", "bravo"} and a["alpha"].members == ("alpha", "bravo")
    goto = a["alpha"].actions[1]
    assert goto.north is None and abs(goto.lat - 47.00018) < 1e-5  # 20 m north as lat/lon
    assert (
        a["alpha"].actions[2].north == 0.0 and a["alpha"].actions[2].east == 10.0
    )  # goby stays relative
    assert [x.sync for x in a["bravo"].actions] == [True, False, True, True, False]


def test_schema_names_the_same_keys_and_kinds_as_the_code():
    from importlib.resources import files

    schema = json.loads(files("couav.swarm").joinpath("task_schema.json").read_text())
    defs = schema["$defs"]
    assert set(defs["Task"]["properties"]) == set(task_mod.TOP_LEVEL)
    kinds = {}
    for ref in defs["Task"]["properties"]["actions"]["items"]["anyOf"]:
        d = defs[ref["$ref"].rsplit("/", 1)[1]]
        kinds[d["properties"]["kind"]["enum"][0]] = d
    assert list(kinds) == list(task_mod.KINDS)
    for kind, d in kinds.items():
        assert set(d["properties"]) == set(task_mod.COMPULSORY) | task_mod.ALLOWED[kind]
        assert set(task_mod.COMPULSORY) <= set(d["required"])
        assert d["additionalProperties"] is False


_junk = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-5, 10**7)
    | st.floats(allow_nan=True)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=6,
)


@settings(max_examples=80, deadline=None)
@given(
    index=st.integers(0, 9),
    key=st.sampled_from(task_mod.COMPULSORY + task_mod.OPTIONAL + ("zzz",)),
    value=_junk,
)
def test_any_bad_value_is_a_problem_with_a_path_never_a_crash(index, key, value):
    doc = good_doc()
    doc["actions"][index][key] = value
    problems = problems_of(doc)  # never raises
    if problems:
        assert all(p.path and p.message for p in problems)
        with pytest.raises(ValidationError):
            check_task(doc)
    else:
        check_task(doc)  # what passes validation builds a task


@settings(max_examples=40, deadline=None)
@given(doc=_junk)
def test_any_document_at_all_gives_problems_not_a_crash(doc):
    problems = problems_of(doc)
    assert problems  # nothing random is a valid task
