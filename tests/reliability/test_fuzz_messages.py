"""Every bus decoder on hostile payloads: a DecodeError naming the problem, or a valid message;
never another exception. A decoded message is valid: it encodes again and decodes to itself."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from couav.errors import CouavError, DecodeError
from couav.transport import codec
from couav.transport import schemas as m
from tests.reliability.hostile import (
    WIRE_VALUES,
    field_swapped,
    mutated,
    valid_examples,
    wrong_fields,
)

KINDS = sorted(m.REGISTRY)
EXAMPLES = valid_examples()
RANDOM = os.environ.get("COUAV_FUZZ_RANDOM") == "1"
"""``make test`` replays the same examples every run (a new find must not turn main red at random);
``COUAV_FUZZ_RANDOM=1`` explores new ones (run it, then pin what it finds with an xfail test)."""
FUZZ = settings(
    max_examples=120,
    deadline=None,
    derandomize=not RANDOM,
    suppress_health_check=[HealthCheck.too_slow],
)
EACH_KIND = settings(FUZZ, max_examples=40)  # every registered kind, fewer examples each


def decode_or_error(cls, data: bytes):
    """The message, or None for a DecodeError; any other exception fails the test with its type."""
    try:
        msg = codec.decode(cls, data)
    except DecodeError as e:
        assert str(e), "a DecodeError must say what is wrong"
        return None
    except CouavError as e:  # pragma: no cover - the contract is DecodeError
        pytest.fail(f"{cls.__name__}: {type(e).__name__} instead of DecodeError: {e}")
    except Exception as e:  # noqa: BLE001 - this is what the test looks for
        pytest.fail(f"{cls.__name__}: {type(e).__name__} on {data[:80]!r}: {e}")
    assert isinstance(msg, cls)
    again = codec.decode(cls, codec.encode(msg))  # a decoded message is a valid one
    assert again == msg
    return msg


def test_every_registered_kind_is_covered():
    assert {"command", "param", "task", "syncmsg", "ping", "status"} <= set(KINDS)


@pytest.mark.parametrize("kind", KINDS)
@EACH_KIND
@given(data=st.data())
def test_random_bytes(kind, data):
    decode_or_error(m.REGISTRY[kind], data.draw(st.binary(max_size=200)))


@pytest.mark.parametrize("kind", KINDS)
@EACH_KIND
@given(data=st.data())
def test_wrongly_typed_fields(kind, data):
    cls = m.REGISTRY[kind]
    decode_or_error(cls, data.draw(wrong_fields(cls)))


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
@FUZZ
@given(data=st.data())
def test_mutated_and_truncated_valid_payloads(kind, data):
    msg = data.draw(st.sampled_from(EXAMPLES[kind]))
    decode_or_error(type(msg), data.draw(mutated(codec.encode(msg))))


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
@FUZZ
@given(data=st.data())
def test_one_field_replaced_by_anything(kind, data):
    msg = data.draw(st.sampled_from(EXAMPLES[kind]))
    decode_or_error(type(msg), data.draw(field_swapped(msg)))


@pytest.mark.parametrize("kind", ["command", "param", "task", "syncmsg"])
def test_oversized_and_deeply_nested(kind):
    cls = m.REGISTRY[kind]
    base = codec.encode(EXAMPLES[kind][0])
    assert decode_or_error(cls, base + b"\x00" * codec.MAX_PAYLOAD) is None
    import msgpack

    body = msgpack.unpackb(base)
    nest: object = 1
    for _ in range(500):
        nest = [nest]
    for name in [k for k in body if not k.startswith("_")]:
        assert (
            decode_or_error(cls, msgpack.packb({**body, name: nest})) is None or kind == "syncmsg"
        )


@FUZZ
@given(
    kind=st.sampled_from(["goto", "goby", "mission", "takeoff", "hold", "land", "x"]) | WIRE_VALUES,
    args=st.dictionaries(
        st.sampled_from(
            ["lat", "lon", "alt", "speed", "north", "east", "up", "hold_s", "items", "yaw", "x"]
        ),
        WIRE_VALUES,
        max_size=6,
    ),
)
def test_command_args_checked_on_decode(kind, args):
    import msgpack

    body = msgpack.unpackb(codec.encode(EXAMPLES["command"][0]))
    body["action"] = {**args, "kind": kind}
    decode_or_error(m.Command, msgpack.packb(body, use_bin_type=True))


@FUZZ
@given(data=st.data())
def test_peek_never_raises(data):
    payload = data.draw(st.binary(max_size=100) | wrong_fields(m.Command))
    codec.peek(payload, "cmd_id")  # the agent reads a bad command's id with it: it must not raise
