"""Message schemas: round trips, validation with field paths, size limits, tolerance of extras."""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass as dc
from typing import Any, ClassVar, Literal

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from couav.errors import DecodeError, ValidationError
from couav.transport import messages as m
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


def _number(meta: dict, integer: bool) -> st.SearchStrategy:
    lo, hi = meta.get("lo"), meta.get("hi")
    if integer:
        return st.integers(
            int(lo) if lo is not None else -(2**31), int(hi) if hi is not None else 2**31
        )
    return st.floats(
        lo if lo is not None else -1e9,
        hi if hi is not None else 1e9,
        allow_nan=False,
        allow_infinity=False,
        exclude_max=bool(meta.get("hi_open")),
    )


def strategy(tp: Any, meta: dict) -> st.SearchStrategy:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return st.one_of(
            *[st.none() if a is type(None) else strategy(a, meta) for a in typing.get_args(tp)]
        )
    if origin is Literal:
        return st.sampled_from(typing.get_args(tp))
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return st.lists(strategy(args[0], meta), max_size=min(meta.get("max_len") or 5, 5)).map(
                tuple
            )
        return st.tuples(*[strategy(a, {}) for a in args])
    if origin is dict:
        return st.dictionaries(st.text(max_size=8), free_data, max_size=5)
    if tp is Any:
        return free_data
    if dataclasses.is_dataclass(tp):
        return record(tp)
    if tp is float:
        return _number(meta, False)
    if tp is int:
        return _number(meta, True)
    if tp is bool:
        return st.booleans()
    if tp is str:
        if meta.get("uav_id"):
            return ids
        if meta.get("pattern") is not None:
            return st.from_regex(meta["pattern"], fullmatch=True)
        return st.text(max_size=min(meta.get("max_len") or 40, 40))
    raise TypeError(tp)


def record(cls: type) -> st.SearchStrategy:
    hints = typing.get_type_hints(cls)
    fields = {f.name: strategy(hints[f.name], dict(f.metadata)) for f in dataclasses.fields(cls)}
    if cls is m.Command:  # free-form args: keep the typed ones in range
        fields["args"] = st.dictionaries(
            st.sampled_from(["alt", "speed", "hold_s", "note"]), st.floats(0, 100), max_size=3
        )
    if cls is m.TaskAssignment:  # members must include uav_id: build it so
        return _task_assignments()
    return st.builds(_try(cls), **fields).filter(lambda x: x is not None)


def _try(cls: type):
    def make(**kw: Any):
        try:
            return cls(**kw)
        except ValidationError:
            return None

    return make


@st.composite
def _task_assignments(draw) -> m.TaskAssignment:
    uav = draw(ids)
    others = draw(st.lists(ids, max_size=4))
    steps = sorted(draw(st.lists(st.integers(0, 50), max_size=6)))
    actions = [
        m.TaskAction(
            kind=draw(st.sampled_from(m.TASK_ACTION_KINDS)),
            step=s,
            sync=draw(st.booleans()),
            alt=draw(st.none() | st.floats(0, 120)),
        )
        for s in steps
    ]
    return m.TaskAssignment(
        task_id=draw(ids),
        uav_id=uav,
        members=tuple(dict.fromkeys([uav, *others])),
        policy=draw(st.sampled_from(["abort", "continue"])),
        actions=actions,
        t=draw(st.floats(0, 2e9)),
    )


any_message = st.sampled_from(sorted(m.REGISTRY.values(), key=lambda c: c.KIND)).flatmap(record)


@settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)
@given(any_message)
def test_round_trip_every_message_type(msg):
    data = m.encode(msg)
    assert len(data) <= m.MAX_PAYLOAD
    assert m.decode(type(msg), data) == msg


@settings(max_examples=500, deadline=None)
@given(st.sampled_from(list(m.REGISTRY.values())), st.binary(max_size=300))
def test_decode_random_bytes_raises_only_decode_error(cls, data):
    try:
        m.decode(cls, data)
    except DecodeError:
        pass


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(list(m.REGISTRY.values())),
    st.dictionaries(st.text(max_size=10), free_data, max_size=8),
)
def test_decode_random_maps_raises_only_decode_error(cls, body):
    body = {**body, "_k": cls.KIND, "_v": cls.VERSION}
    try:
        m.decode(cls, msgpack.packb(body))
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
    return m.Status(**base)


def wire(msg: m.Record, **changes: Any) -> bytes:
    body = msgpack.unpackb(m.encode(msg))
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
        m.decode(m.Status, wire(status(), **{field: value}))
    assert e.value.path == path


def test_nested_path_of_a_task_action():
    ta = m.TaskAssignment(
        task_id="t1",
        uav_id="a",
        members=["a", "b"],
        policy="abort",
        actions=[{"kind": "takeoff", "step": 0, "sync": True, "alt": 10}] * 4,
    )
    body = msgpack.unpackb(m.encode(ta))
    body["actions"][3]["alt"] = "high"
    with pytest.raises(DecodeError) as e:
        m.decode(m.TaskAssignment, msgpack.packb(body))
    assert e.value.path == "actions[3].alt" and "must be a number, got string 'high'" in str(
        e.value
    )


def test_missing_field_wrong_kind_version_and_shape():
    body = msgpack.unpackb(m.encode(status()))
    del body["lat"]
    with pytest.raises(DecodeError, match="lat: is missing"):
        m.decode(m.Status, msgpack.packb(body))
    with pytest.raises(DecodeError) as e:
        m.decode(m.Command, m.encode(status()))
    assert e.value.path == "_k"
    with pytest.raises(DecodeError) as e:
        m.decode(m.Status, wire(status(), _v=99))
    assert e.value.path == "_v"
    for data in (
        b"",
        b"\xc1",
        msgpack.packb([1, 2]),
        msgpack.packb("status"),
        m.encode(status()) + b"x",
    ):
        with pytest.raises(DecodeError):
            m.decode(m.Status, data)
    with pytest.raises(DecodeError, match="exceeds"):
        m.decode(m.Status, b"\x00" * (m.MAX_PAYLOAD + 1))


def test_unknown_extra_fields_are_tolerated():
    s = status()
    assert m.decode(m.Status, wire(s, newer_field={"x": [1, 2]}, wind=3.5)) == s


def test_nan_is_rejected_in_command_args_and_oversized_messages_are_not_encoded():
    with pytest.raises(ValidationError) as e:
        m.Command(cmd_id="c1", kind="goto", args={"lat": float("nan"), "lon": 8.0})
    assert e.value.path == "args.lat"
    with pytest.raises(ValidationError) as e:
        m.Command(cmd_id="c1", kind="goto", args={"alt": "high"})
    assert e.value.path == "args.alt"
    with pytest.raises(ValidationError, match="exceeds"):
        m.encode(
            m.Event(
                id="uav1",
                t=1.0,
                severity="info",
                kind="x",
                data={"blob": "x" * (m.MAX_PAYLOAD + 10)},
            )
        )


def test_param_set_is_validated_as_a_whole():
    with pytest.raises(ValidationError) as e:
        m.ParamSet(geofence={"shape": "circle", "ceiling_m": 100}, default_speed=float("nan"))
    paths = {p.path for p in e.value.problems}
    assert {"geofence.lat", "geofence.lon", "geofence.radius_m", "default_speed"} <= paths
    with pytest.raises(ValidationError, match="battery_crit_pct"):
        m.ParamSet(battery_warn_pct=20, battery_crit_pct=30)
    with pytest.raises(ValidationError, match="simple polygon"):
        m.ParamSet(
            geofence={
                "shape": "polygon",
                "ceiling_m": 50,
                "polygon": [[0, 0], [1, 1], [0, 1], [1, 0]],
            }
        )
    p = m.ParamSet(
        geofence={
            "shape": "polygon",
            "ceiling_m": 50,
            "polygon": [[47, 8], [47, 8.01], [47.01, 8.01]],
        },
        battery_warn_pct=30,
        battery_crit_pct=15,
        battery_crit_action="rtl",
    )
    assert m.decode(m.ParamSet, m.encode(p)) == p
    assert isinstance(p.geofence, m.Geofence) and p.geofence.polygon[0] == (47.0, 8.0)


def test_peek_reads_cmd_id_of_an_invalid_command():
    body = msgpack.unpackb(m.encode(m.Command(cmd_id="c42", kind="goto", args={"alt": 10})))
    body["args"] = {"alt": "x"}
    data = msgpack.packb(body)
    with pytest.raises(DecodeError):
        m.decode(m.Command, data)
    assert m.peek(data, "cmd_id") == "c42"
    assert m.peek(b"\xc1garbage", "cmd_id") is None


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


def test_registering_an_identical_schema_returns_the_registered_class_and_a_different_one_fails():
    @m.message
    @dc(frozen=True)
    class MonitorHello(m.Record):
        """A monitor's query for the specs and plan that were published before it started."""

        KIND: ClassVar[str] = "monitor_hello"
        VERSION: ClassVar[int] = 1

        t: float = m.fld(0.0, lo=0.0)

    assert MonitorHello is m.MonitorHello
    with pytest.raises(TypeError, match="already registered"):

        @m.message
        @dc(frozen=True)
        class Status(m.Record):
            KIND: ClassVar[str] = "status"
            VERSION: ClassVar[int] = 1

            id: str = m.fld()
