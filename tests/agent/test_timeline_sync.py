"""The soft sync at the demo's 10x timing: a member bounded by a slower one flies that one's
rate smoothly, not stop and go (its messages come a vehicle second apart, its looks half one)."""

import time

import pytest

from couav.agent.step_sync import TimelineSync
from couav.agent.trajectory import ReferenceClock
from couav.transport.schemas import TimelineLag
from tests.agent.test_trajectory import _Bus

TOLERANCE_S = 3.0


def _fly(look_s: float, heard_every: int, looks: int, behind_s: float = 4.5):
    """Member ``a`` (on time) bounded by member ``b`` (``behind_s`` behind its timeline, so its
    own lag asks half speed): a look every ``look_s`` vehicle s, ``b`` heard every
    ``heard_every`` looks. ``a``'s rate and how far its reference is ahead of ``b``'s, per look."""
    bus = _Bus()
    sync = TimelineSync(bus, "t-1", 2, "a", ["a", "b"])
    a, b = ReferenceClock(TOLERANCE_S), ReferenceClock(TOLERANCE_S)
    vt, rates, ahead = 100.0, [], []
    for k in range(looks):
        vt += look_s
        b.advance(look_s, [behind_s])
        if k % heard_every == 0:
            msg = TimelineLag(
                task_id="t-1",
                step=2,
                id="b",
                lag_s=behind_s,
                s=b.s,
                vt=vt,
                t=time.time(),
                rate=b.wanted,
            )
            bus.callback("k", msg)
        a.advance(look_s, [0.0])
        a.hold_to(sync.bound(vt), look_s * (k + 1))
        rates.append(a.rate)
        ahead.append(a.s - b.s)
    return rates, ahead, sync


@pytest.mark.parametrize("look_s, heard_every", [(0.5, 2), (0.05, 2)])  # 10x, 1x
def test_a_member_bounded_by_a_slower_one_flies_its_rate_smoothly(look_s, heard_every):
    rates, ahead, sync = _fly(look_s, heard_every, looks=int(40 / look_s))
    assert ReferenceClock(TOLERANCE_S).rate_for([4.5]) == pytest.approx(0.5)
    settled = rates[len(rates) // 2 :]
    # carried at the clock's rate, b's every message cut a back: rates 0 and 1 by turns
    assert min(settled) > 0.45 and max(settled) < 0.55
    assert max(ahead[len(ahead) // 2 :]) <= sync.slack_s + 1e-9


def test_a_member_that_publishes_its_wanted_rate_and_an_older_one_that_does_not():
    bus = _Bus()
    sync = TimelineSync(bus, "t-1", 2, "a", ["a", "b"])
    sync.publish(0.4, 12.0, 100.0, rate=0.25)
    assert bus.put_msgs[-1][1].rate == 0.25
    sync.publish(0.4, 12.0, 100.0, rate=7.0)  # never outside 0..1 on the bus
    old = TimelineLag(task_id="t-1", step=2, id="b", lag_s=0.0, s=10.0, vt=99.0, t=time.time())
    assert old.rate == 1.0  # a member that does not say is carried on the clock, as before
    bus.callback("k", old)
    assert sync.bound(100.0) == pytest.approx(10.0 + 1.0 + sync.slack_s)
