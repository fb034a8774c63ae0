"""The barrier's wake-up (a future per wait, resolved on the loop) with two real Zenoh sessions.

One process, two sessions linked on loopback: what is checked is the waiter's life cycle,
not the fan-out (test_step_sync.py runs agents in separate processes).
"""

import asyncio
import time

import pytest

from couav.agent.step_sync import StepBarrier
from couav.errors import CouavTimeout
from couav.transport import keys
from couav.transport.bus import Bus
from couav.transport.testing import test_pair


@pytest.fixture
def buses():
    listen, connect = test_pair()
    a = Bus(listen)
    try:
        b = Bus(connect)
        try:
            assert a.wait_for_peers(1, 10.0)
            yield a, b
        finally:
            b.close()
    finally:
        a.close()


def test_a_cancelled_wait_leaves_the_barrier_usable_and_the_release_is_prompt(buses):
    bus_a, bus_b = buses

    async def scenario():
        bus_a.declare_liveliness(keys.alive("w1"))
        bus_b.declare_liveliness(keys.alive("w2"))
        async with (
            StepBarrier(bus_a, "wake", "w1", ["w1", "w2"], incarnation="i1", resync_s=2.0) as a,
            StepBarrier(bus_b, "wake", "w2", ["w1", "w2"], incarnation="i2", resync_s=2.0) as b,
        ):
            # a waits alone: it times out naming w2, then a wait that is cancelled leaves it in step
            # 0
            with pytest.raises(CouavTimeout, match="w2"):
                await a.arrive_and_wait(0, timeout=0.3)
            waiting = asyncio.ensure_future(a.arrive_and_wait(0, timeout=5.0))
            await asyncio.sleep(0.2)
            assert not waiting.done()
            waiting.cancel()
            with pytest.raises(asyncio.CancelledError):
                await waiting
            assert a.current == 0
            # a waits again; b's arrival releases both, a promptly (not at its next resync tick)
            waiting = asyncio.ensure_future(a.arrive_and_wait(0, timeout=5.0))
            await asyncio.sleep(0.2)
            rb = await b.arrive_and_wait(0, timeout=5.0)
            ra = await asyncio.wait_for(waiting, 5.0)
            assert (ra.step, rb.step, a.current, b.current) == (0, 0, 1, 1)
            assert ra.released_at >= rb.arrived_at
            assert ra.known_at is not None and ra.known_at <= ra.released_at
            assert ra.released_at - rb.arrived_at < 1.0, (
                "the release waited for a timer, not the arrival"
            )
            # the next step works the same way round
            rb1 = asyncio.ensure_future(b.arrive_and_wait(1, timeout=5.0))
            ra1 = await a.arrive_and_wait(1, timeout=5.0)
            assert (ra1.step, (await rb1).step) == (1, 1)

    t0 = time.monotonic()
    asyncio.run(scenario())
    assert time.monotonic() - t0 < 20
