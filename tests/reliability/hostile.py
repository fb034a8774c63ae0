"""Hostile inputs for the fuzz tests and the live fuzz bench: valid examples of every payload the
agent takes, and hypothesis strategies that break them (malformed, truncated, oversized, wrongly
typed). Shared so the bench throws at a live agent exactly what the unit tests throw at the
decoders."""

from __future__ import annotations

import random
from collections.abc import Iterator

import msgpack
import msgspec.inspect
from hypothesis import strategies as st

from couav.transport import codec
from couav.transport import schemas as m
from couav.transport.actions import TaskGoto, TaskLand, TaskTakeoff
from couav.transport.actions import parse as parse_action

NOW = 1_765_000_000.0


def valid_examples() -> dict[str, list[codec.Message]]:
    """Valid messages, by KIND, of the payloads an agent receives (and a few it sends)."""
    return {
        "command": [
            m.Command(
                cmd_id="c1",
                action=parse_action(
                    "goto", {"lat": 47.3978, "lon": 8.5457, "alt": 12.0, "speed": 4.0}
                ),
                seq=7,
                t=NOW,
                sender="gs",
            ),
            m.Command(
                cmd_id="c2",
                action=parse_action(
                    "mission", {"items": [{"lat": 47.3978, "lon": 8.5457, "alt": 10.0}]}
                ),
                seq=8,
                t=NOW,
                sender="gs",
            ),
            m.Command(
                cmd_id="c3",
                action=parse_action("takeoff", {"alt": 10.0}),
                priority="high",
                seq=9,
                t=NOW,
                sender="gs",
            ),
        ],
        "param": [
            codec.convert(
                dict(
                    geofence={
                        "shape": "polygon",
                        "ceiling_m": 50,
                        "polygon": [[47.0, 8.0], [47.0, 8.01], [47.01, 8.01]],
                    },
                    default_speed=3.0,
                    seq=2,
                ),
                m.ParamSet,
            ),
            codec.convert(
                dict(
                    geofence={
                        "shape": "circle",
                        "ceiling_m": 80,
                        "lat": 47.39,
                        "lon": 8.54,
                        "radius_m": 300,
                    },
                    battery_warn_pct=30,
                    battery_crit_pct=15,
                    battery_crit_action="rtl",
                    status_rate_hz=5.0,
                ),
                m.ParamSet,
            ),
        ],
        "task": [
            m.TaskAssignment(
                task_id="t1",
                uav_id="uav1",
                members=("uav1", "uav2"),
                policy="abort",
                actions=(
                    TaskTakeoff(uav="uav1", step=0, sync=True, alt=10.0),
                    TaskGoto(
                        uav="uav1",
                        step=1,
                        sync=False,
                        lat=47.3979,
                        lon=8.5458,
                        alt=15.0,
                        speed=5.0,
                    ),
                    TaskLand(uav="uav1", step=2, sync=False),
                ),
                t=NOW,
            ),
        ],
        "syncmsg": [
            m.SyncMsg(info={"hello": [1, 2.5, "x", None, {"deep": True}]}, t=NOW, sender="uav2")
        ],
        "ping": [m.Ping(t=NOW, seq=3)],
    }


def _int64() -> st.SearchStrategy:
    return st.integers(min_value=-(2**63), max_value=2**64 - 1)


SCALARS = (
    st.none()
    | st.booleans()
    | _int64()
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=40)
    | st.binary(max_size=40)
)
WIRE_VALUES = st.recursive(
    SCALARS,
    lambda c: st.lists(c, max_size=5) | st.dictionaries(st.text(max_size=12), c, max_size=5),
    max_leaves=20,
)
"""Anything msgpack can carry (ints within 64 bits, NaN and inf, bytes)."""

JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=10**300, max_value=10**400)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=30),
    lambda c: st.lists(c, max_size=5) | st.dictionaries(st.text(max_size=12), c, max_size=5),
    max_leaves=20,
)
"""Anything a JSON/YAML document parses to (and Python ints of any size: JSON has no limit)."""


def field_names(cls) -> list[str]:
    return [f.encode_name for f in msgspec.inspect.type_info(cls).fields if f.encode_name != "_v"]


@st.composite
def wrong_fields(draw, cls) -> bytes:
    """A map with the right kind and version whose fields are anything (wrongly typed, out of
    range)."""
    names = field_names(cls)
    body = draw(
        st.dictionaries(st.sampled_from(names + ["_x", ""]), WIRE_VALUES, max_size=len(names) + 2)
    )
    kind, version = codec.kind_of(cls), codec.VERSION
    body["_k"] = draw(st.sampled_from([kind, kind, kind, "command", 1, None]))
    body["_v"] = draw(st.sampled_from([version, version, version + 1, "1", True, -1]))
    return msgpack.packb(body, use_bin_type=True)


@st.composite
def mutated(draw, valid: bytes) -> bytes:
    """``valid`` truncated, with bytes flipped, inserted, or deleted."""
    data = bytearray(valid)
    how = draw(st.sampled_from(["truncate", "flip", "insert", "delete", "splice"]))
    if how == "truncate":
        return bytes(data[: draw(st.integers(0, max(0, len(data) - 1)))])
    for _ in range(draw(st.integers(1, 8))):
        i = draw(st.integers(0, max(0, len(data) - 1)))
        if how == "flip" and data:
            data[i] ^= draw(st.integers(1, 255))
        elif how == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif how == "delete" and data:
            del data[i : i + draw(st.integers(1, 8))]
        elif how == "splice":
            data[i : i + 4] = draw(st.binary(max_size=16))
    return bytes(data)


@st.composite
def field_swapped(draw, msg: codec.Message) -> bytes:
    """A valid message's wire map with one field (possibly nested) replaced by anything."""
    body = msgpack.unpackb(codec.encode(msg), raw=False)
    target = body
    path = [k for k in body if k not in ("_k", "_v")]
    key = draw(st.sampled_from(path))
    while isinstance(target.get(key), dict) and target[key] and draw(st.booleans()):
        target = target[key]
        key = draw(st.sampled_from(list(target)))
    if isinstance(target.get(key), list) and target[key] and draw(st.booleans()):
        lst = target[key]
        lst[draw(st.integers(0, len(lst) - 1))] = draw(WIRE_VALUES)
    else:
        target[key] = draw(WIRE_VALUES)
    return msgpack.packb(body, use_bin_type=True)


# ---- a fast generator for the live fuzz bench (no hypothesis engine: 100k payloads in seconds) --


def random_payloads(rng: random.Random, valid: list[bytes], kind: str, cls) -> Iterator[bytes]:
    """An endless stream of bad payloads for ``cls``: every category in turn."""
    names = field_names(cls)

    def anything(depth: int = 0):
        r = rng.random()
        if depth > 2 or r < 0.5:
            return rng.choice(
                [
                    None,
                    True,
                    False,
                    rng.randint(-(2**63), 2**63 - 1),
                    rng.random() * 1e9,
                    float("nan"),
                    float("inf"),
                    -0.0,
                    "x" * rng.randint(0, 80),
                    b"\x00\xff",
                    rng.randint(-5, 5),
                    "../../etc",
                    "couav/**",
                ]
            )
        if r < 0.75:
            return [anything(depth + 1) for _ in range(rng.randint(0, 4))]
        return {
            rng.choice(names + ["_k", "zz"]): anything(depth + 1) for _ in range(rng.randint(0, 4))
        }

    while True:
        base = rng.choice(valid)
        c = rng.randrange(6)
        if c == 0:  # truncated
            yield base[: rng.randrange(len(base))]
        elif c == 1:  # bytes flipped
            b = bytearray(base)
            for _ in range(rng.randint(1, 6)):
                b[rng.randrange(len(b))] ^= rng.randint(1, 255)
            yield bytes(b)
        elif c == 2:  # oversized (over MAX_PAYLOAD), or a huge field under it
            if rng.random() < 0.5:
                yield base + b"\x00" * (codec.MAX_PAYLOAD + 1 - len(base) + rng.randrange(1000))
            else:
                body = msgpack.unpackb(base, raw=False)
                body[rng.choice(names)] = "A" * rng.randint(1000, codec.MAX_PAYLOAD - 200)
                yield msgpack.packb(body, use_bin_type=True)
        elif c == 3:  # wrongly typed field
            body = msgpack.unpackb(base, raw=False)
            body[rng.choice(names)] = anything()
            yield msgpack.packb(body, use_bin_type=True)
        elif c == 4:  # not msgpack, or msgpack that is not a map, or the wrong kind/version
            yield rng.choice(
                [
                    bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64))),
                    msgpack.packb([1, 2, 3]),
                    msgpack.packb("command"),
                    b"",
                    msgpack.packb({"_k": rng.choice(["status", "ack", kind + "x", None]), "_v": 1}),
                    msgpack.packb(
                        {**msgpack.unpackb(base, raw=False), "_v": rng.choice([0, 2, "1", None])}
                    ),
                    b"\xdd\xff\xff\xff\xff",
                    b"\xc1" * 8,
                ]
            )
        else:  # deep nesting
            nest: object = 1
            for _ in range(rng.randint(10, 200)):
                nest = [nest]
            body = msgpack.unpackb(base, raw=False)
            body[rng.choice(names)] = nest
            try:
                yield msgpack.packb(body, use_bin_type=True)
            except ValueError:
                yield base[:-1]
