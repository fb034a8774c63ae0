"""Message schemas: round trips, validation with field paths, size limits, tolerance of extras."""

from __future__ import annotations

import math
from typing import Any

import msgpack
import msgspec
import msgspec.inspect as mi
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from couav.errors import DecodeError, ValidationError
from couav.transport import actions, codec
from couav.transport import schemas as m
from couav.transport.keys import ID_PATTERN, RESERVED

# ---- strategies derived from the schemas themselves (so every registered message is covered) --

ids = st.from_regex(ID_PATTERN, fullmatch=True).filter(lambda s: s not in RESERVED)
free_data = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**63 - 1)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20)
    | st.binary(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


def _number(t: mi.IntType | mi.FloatType) -> st.SearchStrategy:
    lo = t.ge if t.ge is not None else t.gt
    hi = t.le if t.le is not None else t.lt
    if isinstance(t, mi.IntType):
        return st.integers(
            int(lo) + (t.gt is not None) if lo is not None else -(2**31),
            int(hi) - (t.lt is not None) if hi is not None else 2**31,
        )
    return st.floats(
        lo if lo is not None else -1e9,
        hi if hi is not None else 1e9,
        allow_nan=False,
        allow_infinity=False,
        exclude_min=t.gt is not None,
        exclude_max=t.lt is not None,
    )


def strategy(t: mi.Type, extra: dict | None = None) -> st.SearchStrategy:
    """Plain data that ``t`` accepts, field by field (what a peer puts on the wire)."""
    if isinstance(t, mi.Metadata):
        return strategy(t.type, t.extra)
    if isinstance(t, mi.UnionType):
        return st.one_of(*[strategy(m) for m in t.types])
    if isinstance(t, mi.NoneType):
        return st.none()
    if isinstance(t, mi.LiteralType):
        return st.sampled_from(t.values)
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        lo = t.min_length or 0
        return st.lists(
            strategy(t.item_type), min_size=lo, max_size=max(lo, min(t.max_length or 5, 5))
        )
    if isinstance(t, mi.TupleType):
        return st.tuples(*[strategy(i) for i in t.item_types]).map(list)
    if isinstance(t, mi.DictType):
        return st.dictionaries(st.text(max_size=8), free_data, max_size=5)
    if isinstance(t, mi.AnyType):
        return free_data
    if isinstance(t, mi.StructType):
        return record(t.cls)
    if isinstance(t, (mi.IntType, mi.FloatType)):
        return _number(t)
    if isinstance(t, mi.BoolType):
        return st.booleans()
    if isinstance(t, mi.StrType):
        if extra and extra.get("reserved"):
            return ids
        if t.pattern is not None:
            return st.from_regex(t.pattern, fullmatch=True)
        return st.text(min_size=t.min_length or 0, max_size=min(t.max_length or 40, 40))
    raise TypeError(t)


def _convert(cls: type):
    def make(body: dict) -> Any:
        try:
            return codec.convert(body, cls)
        except ValidationError:  # a rule across fields refused the draw
            return None

    return make


def record(cls: type) -> st.SearchStrategy:
    if cls is m.TaskAssignment:  # members must include uav_id: build it so
        return _task_assignments()
    info = mi.type_info(cls)
    fields = {f.encode_name: strategy(f.type) for f in info.fields}
    if info.tag_field:
        fields[info.tag_field] = st.just(info.tag)
    return st.fixed_dictionaries(fields).map(_convert(cls)).filter(lambda x: x is not None)


@st.composite
def _task_assignments(draw) -> m.TaskAssignment:
    uav = draw(ids)
    others = draw(st.lists(ids, max_size=4))
    steps = sorted(draw(st.lists(st.integers(0, 50), max_size=6)))
    actions = [
        {
            "kind": draw(st.sampled_from(["takeoff", "hold", "land", "rtl"])),
            "uav": uav,
            "step": s,
            "sync": draw(st.booleans()),
        }
        for s in steps
    ]
    for a in actions:
        if a["kind"] == "takeoff":
            a["alt"] = draw(st.none() | st.floats(1, 120))
    return codec.convert(
        {
            "task_id": draw(ids),
            "uav_id": uav,
            "members": list(dict.fromkeys([uav, *others])),
            "policy": draw(st.sampled_from(["abort", "continue"])),
            "actions": actions,
            "t": draw(st.floats(0, 2e9)),
        },
        m.TaskAssignment,
    )


any_message = st.sampled_from(sorted(m.REGISTRY.values(), key=codec.kind_of)).flatmap(record)


@settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)
@given(any_message)
def test_round_trip_every_message_type(msg):
    data = codec.encode(msg)
    assert len(data) <= codec.MAX_PAYLOAD
    assert codec.decode(type(msg), data) == msg


@settings(max_examples=500, deadline=None)
@given(st.sampled_from(list(m.REGISTRY.values())), st.binary(max_size=300))
def test_decode_random_bytes_raises_only_decode_error(cls, data):
    try:
        codec.decode(cls, data)
    except DecodeError:
        pass


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(list(m.REGISTRY.values())),
    st.dictionaries(st.text(max_size=10), free_data, max_size=8),
)
def test_decode_random_maps_raises_only_decode_error(cls, body):
    body = {**body, "_k": codec.kind_of(cls), "_v": codec.VERSION}
    try:
        codec.decode(cls, msgpack.packb(body))
    except DecodeError:
        pass


# ---- examples ---------------------------------------------------------------------------------


def status(**kw: Any) -> m.Status:
    base = dict(
        id="uav1",
        t=1.7e9,
        vt=12.5,
        lat=47.0,
        lon=8.0,
        alt=500.0,
        rel_alt=10.0,
        vx=1.0,
        vy=0.0,
        vz=0.0,
        heading=90.0,
        armed=True,
        mode="HOLD",
        in_air=True,
    )
    base.update(kw)
    return codec.convert(base, m.Status)  # validated, as a decoded one


def wire(msg: codec.Message, **changes: Any) -> bytes:
    body = msgpack.unpackb(codec.encode(msg))
    body.update(changes)
    return msgpack.packb(body)


@pytest.mark.parametrize(
    "field,value,path",
    [
        ("lat", float("nan"), "lat"),
        ("lat", 91.0, "lat"),
        ("lon", -181.0, "lon"),
        ("alt", math.inf, "alt"),
        ("heading", 360.5, "heading"),
        ("heading", -0.1, "heading"),
        ("battery_pct", 101.0, "battery_pct"),
        ("armed", 1, "armed"),
        ("id", "UAV", "id"),
        ("id", "*", "id"),
        ("step", 1.5, "step"),
        ("step", True, "step"),
        ("mode", 7, "mode"),
    ],
)
def test_bad_status_field_names_its_path(field, value, path):
    with pytest.raises(ValidationError) as e:
        status(**{field: value})
    assert e.value.path == path
    with pytest.raises(DecodeError) as e:
        codec.decode(m.Status, wire(status(), **{field: value}))
    assert e.value.path == path


def test_nested_path_of_a_task_action():
    ta = codec.convert(
        dict(
            task_id="t1",
            uav_id="a",
            members=["a", "b"],
            policy="abort",
            actions=[{"kind": "takeoff", "uav": "a", "step": 0, "sync": True, "alt": 10}] * 4,
        ),
        m.TaskAssignment,
    )
    body = msgpack.unpackb(codec.encode(ta))
    body["actions"][3]["alt"] = "high"
    with pytest.raises(DecodeError) as e:
        codec.decode(m.TaskAssignment, msgpack.packb(body))
    assert e.value.path == "actions[3].alt" and "must be a number, got string 'high'" in str(
        e.value
    )


def test_missing_field_wrong_kind_version_and_shape():
    body = msgpack.unpackb(codec.encode(status()))
    del body["lat"]
    with pytest.raises(DecodeError, match="lat: is missing"):
        codec.decode(m.Status, msgpack.packb(body))
    with pytest.raises(DecodeError) as e:
        codec.decode(m.Command, codec.encode(status()))
    assert e.value.path == "_k"
    with pytest.raises(DecodeError) as e:
        codec.decode(m.Status, wire(status(), _v=99))
    assert e.value.path == "_v"
    for data in (
        b"",
        b"\xc1",
        msgpack.packb([1, 2]),
        msgpack.packb("status"),
        codec.encode(status()) + b"x",
    ):
        with pytest.raises(DecodeError):
            codec.decode(m.Status, data)
    with pytest.raises(DecodeError, match="exceeds"):
        codec.decode(m.Status, b"\x00" * (codec.MAX_PAYLOAD + 1))


def test_unknown_extra_fields_are_tolerated():
    s = status()
    assert codec.decode(m.Status, wire(s, newer_field={"x": [1, 2]}, wind=3.5)) == s


def test_nan_is_rejected_in_command_args_and_oversized_messages_are_not_encoded():
    with pytest.raises(ValidationError) as e:
        codec.encode(m.Command(cmd_id="c1", action=actions.Goto(lat=float("nan"), lon=8.0)))
    assert e.value.path == "action.lat"
    with pytest.raises(ValidationError) as e:
        actions.parse("goto", {"lat": 47.0, "lon": 8.0, "alt": "high"})
    assert e.value.path == "action.alt"
    with pytest.raises(ValidationError) as e:  # an action is typed: a typo in kind never travels
        actions.parse("gotoo", {"lat": 47.0, "lon": 8.0})
    assert e.value.path == "action.kind" and "got string 'gotoo'" in str(e.value)
    with pytest.raises(ValidationError, match="exceeds"):
        codec.encode(
            m.Event(
                id="uav1",
                t=1.0,
                severity="info",
                kind="x",
                data={"blob": "x" * (codec.MAX_PAYLOAD + 10)},
            )
        )


def test_param_set_is_validated_as_a_whole():
    def param_set(**kw: Any) -> m.ParamSet:
        return codec.convert(kw, m.ParamSet)

    with pytest.raises(ValidationError) as e:
        param_set(geofence={"shape": "circle", "ceiling_m": 100}, default_speed=float("nan"))
    paths = {p.path for p in e.value.problems}
    assert {"geofence.lat", "geofence.lon", "geofence.radius_m", "default_speed"} <= paths
    with pytest.raises(ValidationError, match="battery_crit_pct"):
        param_set(battery_warn_pct=20, battery_crit_pct=30)
    with pytest.raises(ValidationError, match="simple polygon"):
        param_set(
            geofence={
                "shape": "polygon",
                "ceiling_m": 50,
                "polygon": [[0, 0], [1, 1], [0, 1], [1, 0]],
            }
        )
    p = param_set(
        geofence={
            "shape": "polygon",
            "ceiling_m": 50,
            "polygon": [[47, 8], [47, 8.01], [47.01, 8.01]],
        },
        battery_warn_pct=30,
        battery_crit_pct=15,
        battery_crit_action="rtl",
    )
    assert codec.decode(m.ParamSet, codec.encode(p)) == p
    assert isinstance(p.geofence, m.Geofence) and p.geofence.polygon[0] == (47.0, 8.0)


def test_peek_reads_cmd_id_of_an_invalid_command():
    cmd = m.Command(cmd_id="c42", action=actions.Takeoff(alt=10))
    body = msgpack.unpackb(codec.encode(cmd))
    body["action"] = {"kind": "takeoff", "alt": "x"}
    data = msgpack.packb(body)
    with pytest.raises(DecodeError):
        codec.decode(m.Command, data)
    assert codec.peek(data, "cmd_id") == "c42"
    assert codec.peek(b"\xc1garbage", "cmd_id") is None


def test_registry_is_complete():
    kinds = set(m.REGISTRY)
    assert {
        "status",
        "command",
        "ack",
        "event",
        "param",
        "task",
        "sync",
        "gs_heartbeat",
        "ping",
        "pong",
        "syncmsg",
        "syncmsg_reply",
    } <= kinds


def test_an_invalid_message_built_in_code_is_never_sent():
    good = status()
    bad = msgspec.structs.replace(good, lat=95.0, heading=float("inf"))  # no check on building
    with pytest.raises(ValidationError) as e:
        codec.encode(bad)
    assert [(p.path, p.message) for p in e.value.problems] == [
        ("lat", "must be >= -90 and <= 90, got 95"),
        ("heading", "must be a finite number, got inf"),
    ]
