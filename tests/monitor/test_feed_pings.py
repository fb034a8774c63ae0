"""The ground link's pings (pure logic against a silent bus): UAVs that never answer cost one
timeout per round, not one each, so every live UAV is still pinged every period."""

from __future__ import annotations

import threading
import time

from couav.monitor import feed as feed_mod
from couav.monitor.feed import MonitorFeed
from couav.monitor.state import MonitorState
from couav.transport import keys


class SilentBus:
    """Every ping waits out its timeout and gets no answer (a fleet out of radio range)."""

    def __init__(self) -> None:
        self.asked: list[tuple[float, str]] = []
        self._lock = threading.Lock()

    def query_sync(self, key, msg, reply_type, timeout=1.0):
        with self._lock:
            self.asked.append((time.monotonic(), key))
        time.sleep(timeout)
        return []


def test_twenty_silent_uavs_are_each_pinged_every_round(monkeypatch):
    monkeypatch.setattr(feed_mod, "PING_PERIOD_S", 0.2)
    monkeypatch.setattr(feed_mod, "PING_TIMEOUT_S", 0.5)
    state = MonitorState()
    ids = [f"uav{i}" for i in range(1, 21)]
    for u in ids:
        state.on_alive(u, True)
    bus = SilentBus()
    feed = MonitorFeed(bus, state)  # type: ignore[arg-type]
    pinger = threading.Thread(target=feed._ping_loop, daemon=True)
    t0 = time.monotonic()
    pinger.start()
    time.sleep(1.6)  # two rounds of one timeout each (one after another: 20 s)
    feed._stop.set()
    pinger.join(5)
    assert not pinger.is_alive()
    first_round = [k for t, k in bus.asked if t - t0 < 0.2 + 0.5]
    assert sorted(first_round) == sorted(keys.ping(u) for u in ids), first_round
    assert all(len(state.uavs[u].pings) >= 2 for u in ids), {
        u: list(state.uavs[u].pings) for u in ids
    }
    assert all(p is None for u in ids for p in state.uavs[u].pings), "no answer is a loss"
