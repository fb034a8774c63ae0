"""One vocabulary: every place that reads an action gives each field the same range.

The ranges are read back from what each reader really decodes with (msgspec's JSON schema of
the bus ``Command`` and ``TaskAssignment``, of the task file's ``Task``, and of the agent
parser's type), never from a second table written here.
"""

from __future__ import annotations

import ast
import copy
from pathlib import Path

import msgspec
from hypothesis import given
from hypothesis import strategies as st

from couav.agent import commands
from couav.errors import ValidationError
from couav.swarm.task import Task
from couav.transport import codec, fields, keys
from couav.transport.schemas import Command, TaskAssignment

ROOT = Path(__file__).resolve().parents[2]
RANGE_KEYS = (
    "minimum",
    "maximum",
    "exclusiveMinimum",
    "exclusiveMaximum",
    "pattern",
    "minLength",
    "maxLength",
    "minItems",
    "maxItems",
)


def _constraints(node: dict, defs: dict) -> dict:
    """The range keys of one property schema, through ``anyOf: [..., null]`` and arrays."""
    if "anyOf" in node:
        out: dict = {}
        for alt in node["anyOf"]:
            if alt.get("type") != "null":
                out.update(_constraints(alt, defs))
        return out
    out = {k: node[k] for k in RANGE_KEYS if k in node}
    if node.get("type") == "array":
        for i, item in enumerate(node.get("prefixItems", [])):
            out[f"[{i}]"] = _constraints(item, defs)
        if isinstance(node.get("items"), dict) and "$ref" not in node["items"]:
            out["[]"] = _constraints(node["items"], defs)
    return out


def action_ranges(type_) -> dict[tuple[str, str], dict]:
    """``(kind, field) -> constraints`` of every action struct reachable from ``type_``."""
    schema = msgspec.json.schema(type_)
    defs = schema.get("$defs", {})
    out = {}
    for d in defs.values():
        kind = d.get("properties", {}).get("kind", {}).get("enum")
        if not kind:
            continue
        for name, prop in d["properties"].items():
            if name != "kind":
                out[(kind[0], name)] = _constraints(prop, defs)
        for name, prop in _waypoint_fields(d, defs).items():
            out[(f"{kind[0]}.items", name)] = prop
    return out


def _waypoint_fields(d: dict, defs: dict) -> dict:
    items = d["properties"].get("items", {}).get("items", {})
    ref = items.get("$ref", "").rsplit("/", 1)[-1]
    return {n: _constraints(p, defs) for n, p in defs.get(ref, {}).get("properties", {}).items()}


READERS = {
    "bus command": Command,
    "bus task assignment": TaskAssignment,
    "task file": Task,
    "agent parser": commands.ACTION_TYPE,
}


def differences(readers: dict[str, dict]) -> list[str]:
    """Every (kind, field) two readers both know but give different ranges; and every field
    name whose range differs between kinds (``speed`` is ``speed`` in a goto and in an rtl)."""
    out = []
    names = list(readers)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            for key in readers[a].keys() & readers[b].keys():
                if readers[a][key] != readers[b][key]:
                    out.append(f"{key}: {a} {readers[a][key]} != {b} {readers[b][key]}")
    by_name: dict[str, dict] = {}
    for ranges in readers.values():
        for (kind, name), c in ranges.items():
            if kind.endswith(".items") or name in ("uav", "step", "sync", "time_limit_s"):
                continue  # mission items and the task's own fields are checked by kind above
            first = by_name.setdefault(name, c)
            if first != c:
                out.append(f"{name}: {kind} has {c}, another kind has {first}")
    return out


def test_every_reader_gives_every_action_field_the_same_range():
    readers = {name: action_ranges(t) for name, t in READERS.items()}
    # each reader really knows the actions it reads (the walk found them)
    assert ("goto", "alt") in readers["bus command"] and ("goto", "alt") in readers["task file"]
    assert ("goto", "time_limit_s") in readers["bus task assignment"]
    assert ("mission.items", "alt") in readers["agent parser"]
    assert readers["bus command"][("goto", "lat")] == {"minimum": -90.0, "maximum": 90.0}
    assert differences(readers) == []
    # the check can fail: one reader with another range for one field is found
    wrong = copy.deepcopy(readers)
    wrong["task file"][("goto", "alt")] = {"minimum": 0.0, "maximum": 10_000.0}
    assert any("('goto', 'alt')" in d for d in differences(wrong))


def test_a_mission_waypoint_flies_at_the_altitudes_a_goto_does():
    ranges = action_ranges(Command)
    assert ranges[("mission.items", "alt")] == ranges[("goto", "alt")]
    assert ranges[("mission.items", "speed")] == ranges[("goto", "speed")]


def test_the_key_scheme_and_the_schemas_share_one_id_rule():
    assert keys.ID_PATTERN is fields.ID_PATTERN and keys.RESERVED is fields.RESERVED
    schema = msgspec.json.schema(TaskAssignment)["$defs"]["TaskAssignment"]["properties"]
    assert schema["task_id"]["pattern"] == schema["uav_id"]["pattern"] == fields.ID_REGEX


@given(st.text(max_size=40) | st.sampled_from(sorted(fields.RESERVED)))
def test_an_id_the_keys_take_is_an_id_the_messages_take(value):
    def takes(check) -> bool:
        try:
            check(value)
        except ValidationError:
            return False
        return True

    by_keys = takes(keys.validate_task_id)
    by_schema = takes(lambda v: codec.convert({"task_id": v}, _TaskIdOnly))
    assert by_keys == by_schema


class _TaskIdOnly(msgspec.Struct):
    task_id: fields.TaskId


def test_no_module_but_fields_writes_a_range():
    """A ``msgspec.Meta`` with a bound outside ``couav/transport/fields.py`` would be a second
    table of ranges."""
    bad = []
    for path in (ROOT / "couav").rglob("*.py"):
        if path == ROOT / "couav/transport/fields.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call):
                f = node.func
                name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
                if name == "Meta":
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert bad == []


def test_a_trajectory_is_checked_like_every_action():
    from couav.transport.actions import Trajectory, parse, task_action

    ok = parse("trajectory", {"points": [[0, 0, 0], [10, 40, 0]], "alt": 12})
    assert isinstance(ok, Trajectory) and ok.duration_s == 10
    for args, needle in (
        ({"points": [[0, 0, 0], [-1, 5, 0]], "alt": 12}, "action.points[1]"),
        ({"points": [[0, 0, 0]], "alt": 12}, "action.points"),
        ({"points": [[0, 0, 0], [1, 1e9, 0]], "alt": 12}, "action.points"),
        ({"points": [[0, 0, 0], [1, 1, 0]], "alt": 12, "origin_lat": 47.0}, "origin_lon"),
        ({"points": [[0, 0, 0], [1, 1, 0]]}, "alt"),
        ({"points": [[0, 0, 0], [1, 1, 0]], "alt": 12, "tolerance_s": 0}, "tolerance_s"),
    ):
        try:
            parse("trajectory", args)
        except ValidationError as e:
            assert needle in str(e), (args, str(e))
        else:
            raise AssertionError(f"accepted {args}")
    t = task_action("trajectory", uav="a", step=1, sync=False, points=[[0, 0, 0], [5, 5, 5]], alt=9)
    assert isinstance(t, Trajectory) and codec.convert(codec.plain(t), type(t)) == t
