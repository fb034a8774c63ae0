"""Typed pub/sub and wildcard fan-in between processes over 127.0.0.1."""

from __future__ import annotations

import threading
import time

from couav.transport import Bus, BusConfig, free_port, keys
from couav.transport import schemas as m


def test_typed_status_crosses_processes(spawn):
    port = free_port()
    got: list[tuple[str, m.Status]] = []
    done = threading.Event()
    with Bus(BusConfig.for_test(port)) as bus:

        def on_status(key: str, s: m.Status) -> None:
            got.append((key, s))
            if len(got) == 20:
                done.set()

        bus.subscribe(keys.status("uav1"), m.Status, on_status)
        child = spawn("status", BusConfig.for_test(None, [port]), "--id", "uav1", "--count", "20")
        child.expect("READY")
        assert done.wait(10), f"got {len(got)} of 20"
        child.expect("SENT")
    assert all(k == "couav/uav1/status" for k, _ in got)
    assert [s.queue_len for _, s in got] == list(range(20))  # in order, none lost
    s = got[0][1]
    assert (
        isinstance(s, m.Status) and s.id == "uav1" and s.battery_pct == 80.0 and s.battery_v is None
    )


def test_wildcard_fan_in_from_three_processes(spawn):
    port = free_port()
    seen: dict[str, int] = {}
    lock = threading.Lock()
    with Bus(BusConfig.for_test(port)) as bus:

        def on_status(key: str, s: m.Status) -> None:
            assert keys.parse_uav_id(key, "status") == s.id
            with lock:
                seen[s.id] = seen.get(s.id, 0) + 1

        bus.subscribe(keys.all_status(), m.Status, on_status)
        ids = ["uav-a", "uav-b", "uav-c"]
        children = [
            spawn("status", BusConfig.for_test(None, [port]), "--id", i, "--count", "30")
            for i in ids
        ]
        for c in children:
            c.expect("SENT", timeout=20)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and sum(seen.values()) < 90:
            time.sleep(0.05)
    assert seen == {i: 30 for i in ids}
    assert bus.rejected_total == 0
