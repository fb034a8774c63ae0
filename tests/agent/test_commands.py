"""Command validation: every bad input is named, nothing half-accepted."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from couav.agent import commands as c
from couav.agent.params import AgentParams, apply_param_set
from couav.errors import ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.transport.messages import Command, Geofence, ParamSet, TaskAction

HOME = GeoPoint(47.397742, 8.545594, 488.0)
F = LocalFrame(HOME)
P = AgentParams()
FENCED = apply_param_set(
    P,
    ParamSet(
        geofence=Geofence(
            shape="circle", lat=HOME.lat, lon=HOME.lon, radius_m=100.0, ceiling_m=50.0
        )
    ),
)


def test_typed_actions():
    assert c.parse_action("goto", {"lat": 47.4, "lon": 8.5, "alt": 20, "speed": 4}, P) == c.Goto(
        47.4, 8.5, 20.0, 4.0
    )
    assert c.parse_action("takeoff", {}, P) == c.Takeoff(P.takeoff_alt_m)
    assert c.parse_action("goby", {"north": 10, "east": -5}, P) == c.Goby(10.0, -5.0)
    assert c.parse_action("hold", {"hold_s": 3}, P) == c.Hold(3.0)
    m = c.parse_action("mission", {"items": [{"lat": 47.4, "lon": 8.5, "alt": 10}]}, P)
    assert m.items[0].alt == 10.0


def test_unknown_kind():
    with pytest.raises(ValidationError) as e:
        c.parse_action("teleport", {}, P)
    assert e.value.path == "kind" and "unknown command kind 'teleport'" in str(e.value)


@pytest.mark.parametrize(
    "args, path, words",
    [
        ({"lat": "47.4", "lon": 8.5}, "args.lat", "must be a number, got string '47.4'"),
        ({"lat": True, "lon": 8.5}, "args.lat", "must be a number, got boolean True"),
        ({"lat": math.nan, "lon": 8.5}, "args.lat", "must be a finite number, got nan"),
        ({"lat": 47.4, "lon": math.inf}, "args.lon", "must be a finite number, got inf"),
        ({"lat": 95.0, "lon": 8.5}, "args.lat", "must be >= -90 and <= 90, got 95"),
        ({"lon": 8.5}, "args.lat", "is required"),
        ({"lat": 47.4, "lon": 8.5, "latt": 1}, "args.latt", "is not an argument of goto"),
        ({"lat": 47.4, "lon": 8.5, "speed": 0}, "args.speed", "outside (0, 20]"),
        ({"lat": 47.4, "lon": 8.5, "alt": 0.2}, "args.alt", "below the minimum flight altitude"),
    ],
)
def test_bad_goto_args(args, path, words):
    with pytest.raises(ValidationError) as e:
        c.parse_action("goto", args, P)
    assert any(p.path == path and words in p.message for p in e.value.problems), e.value.problems


def test_every_problem_reported():
    with pytest.raises(ValidationError) as e:
        c.parse_action("goby", {"north": "x", "east": math.nan, "foo": 1}, P)
    assert {p.path for p in e.value.problems} == {"args.north", "args.east", "args.foo"}


def test_mission_item_problems_are_indexed():
    with pytest.raises(ValidationError) as e:
        c.parse_action(
            "mission",
            {"items": [{"lat": 47.4, "lon": 8.5, "alt": 10}, {"lat": 47.4, "alt": "high"}]},
            P,
        )
    paths = {p.path for p in e.value.problems}
    assert paths == {"args.items[1].lon", "args.items[1].alt"}


def test_target_outside_geofence_says_where():
    out = F.point(0, 150, 0)
    a = c.parse_action("goto", {"lat": out.lat, "lon": out.lon, "alt": 20}, FENCED)
    with pytest.raises(ValidationError) as e:
        c.check_target(a, HOME, HOME, FENCED)
    msg = str(e.value)
    assert "outside the geofence" in msg and f"{out.lat:.6f}" in msg and "50.0 m beyond" in msg


def test_goby_checked_from_planned_start_and_ceiling():
    start = F.point(0, 80, 20)
    with pytest.raises(ValidationError, match="outside the geofence"):
        c.check_target(c.Goby(30.0, 0.0), start, HOME, FENCED)
    assert c.check_target(c.Goby(-30.0, 0.0), start, HOME, FENCED) is not None
    with pytest.raises(ValidationError, match="above the geofence ceiling 50"):
        c.check_target(c.Takeoff(60.0), HOME, HOME, FENCED)


def test_unknown_position_refuses_relative_motion():
    with pytest.raises(ValidationError, match="not known yet"):
        c.check_target(c.Goby(1.0, 1.0), None, None, P)


def test_high_priority():
    assert c.is_high_priority(Command(cmd_id="a", kind="hold", args={}))
    assert c.is_high_priority(Command(cmd_id="a", kind="goto", args={}, priority="high"))
    assert not c.is_high_priority(Command(cmd_id="a", kind="goto", args={}))


def test_task_action():
    a = TaskAction(kind="goto", step=1, sync=True, lat=47.4, lon=8.5, alt=15.0)
    assert c.action_from_task(a, 3, P) == c.Goto(47.4, 8.5, 15.0)
    bad = TaskAction(kind="land", step=2, sync=False, lat=47.4)
    with pytest.raises(ValidationError) as e:
        c.action_from_task(bad, 4, P)
    assert e.value.path == "actions[4].lat"


def test_set_autopilot_param():
    assert c.parse_action(
        "set_autopilot_param", {"name": "SIM_BAT_SOC", "value": 0.1}, P
    ) == c.SetAutopilotParam("SIM_BAT_SOC", 0.1)
    with pytest.raises(ValidationError) as e:
        c.parse_action("set_autopilot_param", {"name": "sim bat; rm", "value": "x"}, P)
    assert {p.path for p in e.value.problems} == {"args.name", "args.value"}


_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


@settings(max_examples=300, deadline=None)
@given(
    kind=st.sampled_from(sorted(c._SCHEMA)) | st.text(max_size=10),
    args=st.dictionaries(
        st.sampled_from(
            [
                "lat",
                "lon",
                "alt",
                "north",
                "east",
                "up",
                "speed",
                "hold_s",
                "items",
                "name",
                "value",
                "x",
            ]
        ),
        _values,
        max_size=5,
    ),
)
def test_any_input_is_an_action_or_a_validation_error(kind, args):
    try:
        action = c.parse_action(kind, args, FENCED)
    except ValidationError as e:
        assert e.problems and all(p.message for p in e.problems)
        return
    for name in ("lat", "lon", "alt", "north", "east", "up", "speed", "hold_s"):
        v = getattr(action, name, None)
        assert v is None or math.isfinite(v)
    if action.kind in ("goto", "goby", "takeoff"):
        try:
            c.check_target(action, HOME, HOME, FENCED)
        except ValidationError:
            pass
