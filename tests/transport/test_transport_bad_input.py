"""A malformed, oversized or wrongly typed payload is rejected, counted and logged; the receiver
runs on."""

from __future__ import annotations

import logging

import msgpack
from transport_peer import status  # noqa: E402  (tests/transport is on sys.path: rootdir-relative import)

from couav.transport import Bus, BusConfig, codec, free_port, keys
from couav.transport import schemas as m


def test_receiving_process_rejects_bad_payloads_and_keeps_running(spawn):
    port = free_port()
    child = spawn("listen", BusConfig.for_test(port))
    child.expect("READY")
    good = codec.encode(status("uav1", 7))
    wrong_type = msgpack.unpackb(good)
    wrong_type["lat"] = "north"
    bad = [
        b"\xc1\xc1\xc1",  # not msgpack
        b"\x93\x01\x02\x03",  # msgpack, not a map
        msgpack.packb({**msgpack.unpackb(good), "lat": float("nan")}),
        msgpack.packb(wrong_type),  # wrongly typed field
        codec.encode(m.Ack(cmd_id="c1", state="done")),  # another message kind on a status key
        b"\x80" * (codec.MAX_PAYLOAD + 1),  # oversized
    ]
    with Bus(BusConfig.for_test(None, [port])) as bus:
        assert bus.wait_matching(keys.status("uav1"), 10)
        for payload in bad:
            bus.put_raw(keys.status("uav1"), payload)
        bus.put(keys.status("uav1"), status("uav1", 7))
        line = child.expect("STATUS", timeout=10)
    assert line == "STATUS uav1 7"
    rejected = [s for s in child.seen if s.startswith("REJECTED")]
    assert len(rejected) == len(bad)
    assert rejected[-1].split()[2] == str(len(bad))
    paths = [r.split()[3] for r in rejected]
    assert paths[2] == "lat" and paths[3] == "lat" and paths[4] == "_k"
    assert any("rejected payload on couav/uav1/status" in e for e in child.stderr_lines)
    assert child.proc.poll() is None  # still running


def test_rejections_are_counted_per_key_and_reason(caplog):
    port = free_port()
    with Bus(BusConfig.for_test(port)) as rx, Bus(BusConfig.for_test(None, [port])) as tx:
        got = []
        errors = []
        rx.subscribe(
            keys.all_status(),
            m.Status,
            lambda k, s: got.append(s),
            on_reject=lambda k, data, e: errors.append((k, e.path)),
        )
        assert tx.wait_matching(keys.status("a"), 5)
        with caplog.at_level(logging.WARNING, logger="couav.transport.bus"):
            tx.put_raw(keys.status("a"), b"junk")
            tx.put_raw(keys.status("a"), b"junk")
            tx.put_raw(keys.status("b"), b"\x00" * (codec.MAX_PAYLOAD + 5))
            tx.put(keys.status("b"), status("b", 1))
            import time

            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and not got:
                time.sleep(0.02)
    assert [s.id for s in got] == ["b"]
    assert rx.rejected[("couav/a/status", "malformed")] == 2
    assert rx.rejected[("couav/b/status", "oversized")] == 1
    assert rx.rejected_total == 3 and len(errors) == 3
    # logged once per (key, reason) at WARNING, not once per packet
    assert sum("rejected payload on couav/a/status" in r.message for r in caplog.records) == 1


def test_a_failing_callback_is_logged_not_raised_into_zenoh():
    port = free_port()
    with Bus(BusConfig.for_test(port)) as rx, Bus(BusConfig.for_test(None, [port])) as tx:
        seen = []

        def boom(key, s):
            seen.append(s.queue_len)
            raise RuntimeError("application bug")

        rx.subscribe(keys.all_status(), m.Status, boom)
        assert tx.wait_matching(keys.status("a"), 5)
        for i in range(3):
            tx.put(keys.status("a"), status("a", i))
        import time

        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(seen) < 3:
            time.sleep(0.02)
    assert seen == [0, 1, 2] and rx.callback_errors == 3
