"""The key scheme: ids cannot inject wildcards or separators, and keys parse back."""

from __future__ import annotations

import pytest

from couav.errors import ValidationError
from couav.transport import keys


@pytest.mark.parametrize(
    "bad",
    [
        "*",
        "**",
        "a/b",
        "a*",
        "$*",
        "uav 1",
        "Uav1",
        "1uav",
        "",
        "-a",
        "a" * 33,
        "sync",
        "alive",
        "gs",
        "all",
        "fleet",
        "status",
        None,
        7,
    ],
)
def test_bad_ids_are_rejected_with_their_name(bad):
    with pytest.raises(ValidationError) as e:
        keys.validate_uav_id(bad)
    assert e.value.path == "uav_id"
    if isinstance(bad, str) and bad:
        assert repr(bad) in str(e.value)
    with pytest.raises(ValidationError):
        keys.status(bad)
    with pytest.raises(ValidationError):
        keys.validate_task_id(bad)


@pytest.mark.parametrize("good", ["uav1", "a", "drone_7", "x-1", "a" * 32])
def test_good_ids(good):
    assert keys.validate_uav_id(good) == good


def test_keys_and_wildcards():
    assert keys.status("uav1") == "couav/uav1/status"
    assert keys.cmd("uav1") == "couav/uav1/cmd"
    assert keys.ack("uav1") == "couav/uav1/ack"
    assert keys.param("uav1") == "couav/uav1/param"
    assert keys.event("uav1") == "couav/uav1/event"
    assert keys.task("uav1") == "couav/uav1/task"
    assert keys.ping("uav1") == "couav/uav1/ping"
    assert keys.sync_msg("uav1") == "couav/uav1/syncmsg"
    assert keys.alive("uav1") == "couav/alive/uav1"
    assert keys.sync("t1", 3, "uav1") == "couav/sync/t1/3/uav1"
    assert keys.sync_step("t1", 3) == "couav/sync/t1/3/*"
    assert keys.all_status() == "couav/*/status"
    assert keys.all_alive() == "couav/alive/*"
    assert keys.gs_heartbeat() == "couav/gs/heartbeat"
    with pytest.raises(ValidationError):
        keys.sync("t1", -1, "uav1")
    with pytest.raises(ValidationError):
        keys.sync("t1", True, "uav1")


def test_wildcards_match_only_what_they_should():
    import zenoh

    status = zenoh.KeyExpr(keys.all_status())
    assert status.intersects(zenoh.KeyExpr(keys.status("uav1")))
    assert not status.intersects(zenoh.KeyExpr(keys.sync("t1", 0, "uav1")))
    assert not status.intersects(zenoh.KeyExpr(keys.alive("uav1")))
    assert zenoh.KeyExpr(keys.sync_step("t1", 2)).intersects(zenoh.KeyExpr(keys.sync("t1", 2, "b")))
    assert not zenoh.KeyExpr(keys.sync_step("t1", 2)).intersects(
        zenoh.KeyExpr(keys.sync("t1", 3, "b"))
    )


def test_parse_back():
    assert keys.parse_uav_id("couav/uav1/status", "status") == "uav1"
    assert keys.parse_uav_id("couav/alive/uav9", "alive") == "uav9"
    assert keys.parse_uav_id("couav/sync/t/2/uav3", "sync") == "uav3"
    assert keys.parse_sync("couav/sync/t/2/uav3") == ("t", 2, "uav3")
    for bad, kind in [
        ("couav/uav1/cmd", "status"),
        ("couav/sync/status", "status"),
        ("other/uav1/status", "status"),
        ("couav/alive/UAV", "alive"),
        ("couav/alive/a/b", "alive"),
    ]:
        with pytest.raises(ValidationError):
            keys.parse_uav_id(bad, kind)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=500, deadline=None)
@given(st.text(max_size=40) | st.text(alphabet="abyz09_-*/$?# A", min_size=1, max_size=34))
def test_no_accepted_id_can_change_the_shape_of_a_key(text):
    import zenoh

    try:
        uav_id = keys.validate_uav_id(text)
    except ValidationError:
        return
    for bad in "*/$?#\\ \n":
        assert bad not in uav_id
    key = keys.status(uav_id)
    assert zenoh.KeyExpr(key) and key.count("/") == 2  # a valid, concrete, 3-chunk key
    assert keys.parse_uav_id(key, "status") == uav_id
