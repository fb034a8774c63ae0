"""Command validation: every bad input is named, nothing half-accepted."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from couav.agent import commands as c
from couav.agent.params import AgentParams, apply_param_set
from couav.errors import ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.transport import actions as act
from couav.transport import codec, fields
from couav.transport.actions import KINDS, TaskGoto, TaskLand
from couav.transport.schemas import Command, Geofence, ParamSet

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


def action(kind, args, params=P):
    return c.parse_action({**args, "kind": kind}, params)


def test_typed_actions():
    assert action("goto", {"lat": 47.4, "lon": 8.5, "alt": 20, "speed": 4}) == act.Goto(
        lat=47.4, lon=8.5, alt=20.0, speed=4.0
    )
    assert action("takeoff", {}) == act.Takeoff(alt=P.takeoff_alt_m)
    assert action("goby", {"north": 10, "east": -5}) == act.Goby(north=10.0, east=-5.0)
    assert action("hold", {"hold_s": 3}) == act.Hold(hold_s=3.0)
    m = action("mission", {"items": [{"lat": 47.4, "lon": 8.5, "alt": 10}]})
    assert m.items[0].alt == 10.0


def test_unknown_kind():
    with pytest.raises(ValidationError) as e:
        action("teleport", {})
    assert e.value.path == "action.kind" and "got string 'teleport'" in str(e.value)


@pytest.mark.parametrize(
    "args, path, words",
    [
        ({"lat": "47.4", "lon": 8.5}, "action.lat", "must be a number, got string '47.4'"),
        ({"lat": True, "lon": 8.5}, "action.lat", "must be a number, got boolean True"),
        ({"lat": math.nan, "lon": 8.5}, "action.lat", "must be a finite number, got nan"),
        ({"lat": 47.4, "lon": math.inf}, "action.lon", "must be a finite number, got inf"),
        ({"lat": 95.0, "lon": 8.5}, "action.lat", "must be >= -90 and <= 90, got 95"),
        ({"lon": 8.5}, "action.lat", "is missing: lat and lon go together"),
        ({"lat": 47.4, "lon": 8.5, "latt": 1}, "action.latt", "is not a field of goto"),
        ({"lat": 47.4, "lon": 8.5, "speed": 0}, "action.speed", "must be > 0 and <= 100, got 0"),
        ({"lat": 47.4, "lon": 8.5, "speed": 30}, "action.speed", "30 m/s is outside (0, 20]"),
        ({"lat": 47.4, "lon": 8.5, "alt": 0.2}, "action.alt", "must be >= 1 and <= 10000, got 0.2"),
    ],
)
def test_bad_goto_args(args, path, words):
    with pytest.raises(ValidationError) as e:
        action("goto", args)
    assert any(p.path == path and words in p.message for p in e.value.problems), e.value.problems


def test_every_problem_reported():
    with pytest.raises(ValidationError) as e:
        action("goby", {"north": "x", "east": math.nan, "foo": 1})
    assert {p.path for p in e.value.problems} == {"action.north", "action.east", "action.foo"}


def test_mission_item_problems_are_indexed():
    with pytest.raises(ValidationError) as e:
        action(
            "mission",
            {"items": [{"lat": 47.4, "lon": 8.5, "alt": 10}, {"lat": 47.4, "alt": "high"}]},
        )
    paths = {p.path for p in e.value.problems}
    assert paths == {"action.items[1].lon", "action.items[1].alt"}


def test_target_outside_geofence_says_where():
    out = F.point(0, 150, 0)
    a = action("goto", {"lat": out.lat, "lon": out.lon, "alt": 20}, FENCED)
    with pytest.raises(ValidationError) as e:
        c.check_target(a, HOME, HOME, FENCED)
    msg = str(e.value)
    assert "outside the geofence" in msg and f"{out.lat:.6f}" in msg and "50.0 m beyond" in msg


def test_goby_checked_from_planned_start_and_ceiling():
    start = F.point(0, 80, 20)
    with pytest.raises(ValidationError, match="outside the geofence"):
        c.check_target(act.Goby(north=30.0, east=0.0), start, HOME, FENCED)
    assert c.check_target(act.Goby(north=-30.0, east=0.0), start, HOME, FENCED) is not None
    with pytest.raises(ValidationError, match="above the geofence ceiling 50"):
        c.check_target(act.Takeoff(alt=60.0), HOME, HOME, FENCED)


def test_a_motion_that_ends_beyond_the_vocabularys_altitudes_is_refused():
    """A goby's ``up`` is a relative range: where it ends is checked against the absolute one."""
    start = F.point(0, 0, 20)
    for up in (fields.MIN_TARGET_ALT - 21.0, fields.MAX_FLIGHT_ALT - 19.0):
        with pytest.raises(ValidationError, match="not plausible") as e:
            c.check_target(act.Goby(north=0.0, east=0.0, up=up), start, HOME, P)
        assert e.value.problems[0].path == "action.north"
    for up in (fields.MIN_TARGET_ALT - 19.0, fields.MAX_FLIGHT_ALT - 21.0):
        assert c.check_target(act.Goby(north=0.0, east=0.0, up=up), start, HOME, P) is not None


def test_unknown_position_refuses_relative_motion():
    with pytest.raises(ValidationError, match="not known yet"):
        c.check_target(act.Goby(north=1.0, east=1.0), None, None, P)


def test_high_priority():
    assert c.is_high_priority(Command(cmd_id="a", action=act.Hold()))
    goto = act.Goto(lat=47.4, lon=8.5)
    assert c.is_high_priority(Command(cmd_id="a", action=goto, priority="high"))
    assert not c.is_high_priority(Command(cmd_id="a", action=goto))


def test_task_action():
    a = TaskGoto(uav="u1", step=1, sync=True, lat=47.4, lon=8.5, alt=15.0)
    assert c.action_from_task(a, 3, P) == act.Goto(lat=47.4, lon=8.5, alt=15.0)
    fast = TaskGoto(uav="u1", step=1, sync=True, lat=47.4, lon=8.5, speed=30.0)
    with pytest.raises(ValidationError) as e:  # above this agent's maximum speed
        c.action_from_task(fast, 4, P)
    assert e.value.path == "actions[4].speed"
    with pytest.raises(ValidationError) as e:  # a task's land at a target needs lat and lon
        codec.convert(
            {"kind": "land", "uav": "u1", "step": 2, "sync": False, "lat": 47.4},
            TaskLand,
            "actions[4]",
        )
    assert e.value.path == "actions[4].lon"


def test_set_autopilot_param():
    assert action("set_autopilot_param", {"name": "SIM_BAT_SOC", "value": 0.1}) == (
        act.SetAutopilotParam(name="SIM_BAT_SOC", value=0.1)
    )
    assert type(action("set_autopilot_param", {"name": "SIM_GPS_FAIL", "value": 1}).value) is int
    with pytest.raises(ValidationError) as e:
        action("set_autopilot_param", {"name": "sim bat; rm", "value": "x"})
    assert {p.path for p in e.value.problems} == {"action.name", "action.value"}


_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


@settings(max_examples=300, deadline=None)
@given(
    kind=st.sampled_from(sorted(KINDS)) | st.text(max_size=10),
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
        got = action(kind, args, FENCED)
    except ValidationError as e:
        assert e.problems and all(p.message for p in e.problems)
        return
    for name in ("lat", "lon", "alt", "north", "east", "up", "speed", "hold_s"):
        v = getattr(got, name, None)
        assert v is None or math.isfinite(v)
    if got.kind in ("goto", "goby", "takeoff"):
        try:
            c.check_target(got, HOME, HOME, FENCED)
        except ValidationError:
            pass
