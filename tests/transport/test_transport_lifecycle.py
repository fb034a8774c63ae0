"""Sessions always close: a forgotten Bus does not hang its process; close is idempotent."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import textwrap
import time

import pytest

from couav.errors import TransportError
from couav.transport import Bus, BusConfig, free_port, keys
from couav.transport import schemas as m
from couav.transport.bus import Stream


def test_a_process_that_forgets_to_close_its_bus_still_exits(tmp_path):
    port = free_port()
    script = tmp_path / "forgetful.py"
    script.write_text(
        textwrap.dedent(f"""
        from couav.transport import Bus, BusConfig, keys
        from couav.transport import schemas as m
        bus = Bus(BusConfig.for_test({port}))
        bus.subscribe(keys.all_status(), m.Status, lambda k, s: None)
        bus.watch_liveliness(keys.all_alive(), lambda k, a: None)
        bus.queryable(keys.ping("uav1"), m.Ping, lambda k, r: None)
        bus.declare_liveliness(keys.alive("uav1"))
        print("opened", flush=True)
        # no close: the atexit hook must undeclare everything and close the session
    """)
    )
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert "opened" in out.stdout
    assert time.monotonic() - t0 < 15


def test_close_is_idempotent_and_use_after_close_is_a_transport_error():
    bus = Bus(BusConfig.for_test(None))
    h = bus.subscribe(keys.all_status(), m.Status, lambda k, s: None)
    token = bus.declare_liveliness(keys.alive("uav1"))
    bus.close()
    bus.close()
    assert bus.closed and h.closed and token.closed
    h.close()  # after the session: harmless
    with pytest.raises(TransportError, match="closed"):
        bus.put(keys.status("uav1"), m.Ping(t=1.0))
    with pytest.raises(TransportError, match="closed"):
        bus.subscribe(keys.all_status(), m.Status, lambda k, s: None)


def test_async_apis_need_a_running_loop():
    with Bus(BusConfig.for_test(None)) as bus:
        with pytest.raises(TransportError, match="event loop"):
            bus.stream(keys.all_status(), m.Status)


def test_stream_is_bounded_and_drops_the_oldest():
    async def run():
        s: Stream[int] = Stream(asyncio.get_running_loop(), maxsize=3)
        for i in range(5):
            s._push_threadsafe(i)
        await asyncio.sleep(0.01)
        got = [await s.get(1), await s.get(1), await s.get(1)]
        with pytest.raises(asyncio.TimeoutError):
            await s.get(0.05)
        s.close()
        rest = [x async for x in s]
        return got, s.dropped, rest

    got, dropped, rest = asyncio.run(run())
    assert got == [2, 3, 4] and dropped == 2 and rest == []


def test_async_context_manager_and_stream_between_two_sessions():
    port = free_port()

    async def run():
        async with Bus(BusConfig.for_test(port)) as rx, Bus(BusConfig.for_test(None, [port])) as tx:
            async with rx.stream(keys.all_events(), m.Event) as events:
                assert tx.wait_matching(keys.event("uav1"), 5)
                tx.put(
                    keys.event("uav1"),
                    m.Event(
                        id="uav1", t=1.0, severity="critical", kind="battery_low", data={"pct": 9.5}
                    ),
                )
                return await events.get(5)

    key, ev = asyncio.run(run())
    assert key == "couav/uav1/event" and ev.kind == "battery_low" and ev.data == {"pct": 9.5}


def test_async_callbacks_run_on_the_loop_and_their_errors_are_counted():
    port = free_port()

    async def run():
        loop = asyncio.get_running_loop()
        seen: list[int] = []
        async with Bus(BusConfig.for_test(port)) as rx, Bus(BusConfig.for_test(None, [port])) as tx:

            async def on_status(key, s):
                await asyncio.sleep(0)
                seen.append(s.queue_len)
                if s.queue_len == 1:
                    raise ValueError("async bug")

            rx.subscribe(keys.all_status(), m.Status, on_status, loop=loop)
            rx.subscribe(
                keys.all_status(), m.Status, on_status
            )  # async without loop=: counted error
            assert tx.wait_matching(keys.status("a"), 5)
            from transport_peer import status

            tx.put(keys.status("a"), status("a", 0))
            tx.put(keys.status("a"), status("a", 1))
            for _ in range(200):
                if len(seen) >= 2 and rx.callback_errors >= 3:
                    break
                await asyncio.sleep(0.01)
            return seen, rx.callback_errors

    seen, errors = asyncio.run(run())
    assert seen == [0, 1] and errors == 3  # one raised on the loop, two without a loop
