"""The typed Fleet: each method puts the action it names on the bus, and a bad argument is
refused before anything is sent. One real bus, no agent (the commands time out unanswered)."""

from __future__ import annotations

import asyncio
import inspect

import numpy as np
import pytest

import couav
from couav.errors import CommandTimeout, ValidationError
from couav.transport import keys
from couav.transport.actions import (
    Goby,
    Goto,
    Hold,
    Land,
    Mission,
    Rtl,
    SetSpeed,
    Takeoff,
    Trajectory,
)
from couav.transport.bus import Bus
from couav.transport.config import BusConfig
from couav.transport.schemas import Command

TYPED = ("takeoff", "goto", "goby", "hold", "land", "rtl", "set_speed", "mission", "trajectory")


def sent_by(calls):
    """Run ``calls(fleet)`` against a fleet that believes ``u1`` is alive; the commands put on
    ``couav/u1/cmd``."""
    got: list[Command] = []

    async def main():
        with Bus(BusConfig.for_test()) as bus:
            bus.subscribe(keys.cmd("u1"), Command, lambda k, c: got.append(c))
            async with couav.Fleet(bus=bus, heartbeat_s=None, command_retries=0) as fleet:
                fleet._alive.add("u1")  # no agent: the commands go out and time out
                await calls(fleet)
                await asyncio.sleep(0.2)

    asyncio.run(main())
    return got


async def _expect_timeout(aw):
    res = await aw
    assert isinstance(res["u1"].error, CommandTimeout)


def test_each_method_sends_the_action_it_names():
    async def calls(fleet):
        t = 0.2
        await _expect_timeout(fleet.takeoff("u1", alt=12, timeout=t))
        await _expect_timeout(fleet.goto("u1", 47.4, 8.5, 20, speed=4, timeout=t))
        await _expect_timeout(fleet.goto("u1", north=30, east=-5, timeout=t))
        await _expect_timeout(fleet.goby("u1", 10, 0, up=2, timeout=t))
        await _expect_timeout(fleet.hold("u1", 3, timeout=t))
        await _expect_timeout(fleet.land("u1", north=1, east=2, timeout=t))
        await _expect_timeout(fleet.rtl("u1", speed=6, timeout=t))
        await _expect_timeout(fleet.set_speed("u1", 4.5, timeout=t))
        await _expect_timeout(
            fleet.mission("u1", [{"lat": 47.4, "lon": 8.5, "alt": 10}], timeout=t)
        )
        path = np.array([[0.0, 0.0, 0.0], [10.0, 40.0, -5.0]])  # rows [t, east, north]
        await _expect_timeout(fleet.trajectory("u1", path, 15, lead_s=2, timeout=t))
        await _expect_timeout(fleet.command("u1", "takeoff", {"alt": 10}, timeout=t))

    got = [c.action for c in sent_by(calls)]
    assert got == [
        Takeoff(alt=12.0),
        Goto(lat=47.4, lon=8.5, alt=20.0, speed=4.0),
        Goto(north=30.0, east=-5.0),
        Goby(north=10.0, east=0.0, up=2.0),
        Hold(hold_s=3.0),
        Land(north=1.0, east=2.0),
        Rtl(speed=6.0),
        SetSpeed(speed=4.5),
        Mission(items=(couav.Waypoint(lat=47.4, lon=8.5, alt=10.0),)),
        Trajectory(points=((0.0, 0.0, 0.0), (10.0, 40.0, -5.0)), alt=15.0, lead_s=2.0),
        Takeoff(alt=10.0),  # the kind-and-arguments form builds the same struct
    ]


@pytest.mark.parametrize(
    "call, path, words",
    [
        (lambda f: f.takeoff("u1", alt=0.2), "alt", "must be >= 1 and <= 10000, got 0.2"),
        (lambda f: f.goto("u1", lat=47.4), "lon", "is missing"),
        (lambda f: f.goto("u1", lat=95, lon=8), "lat", "must be >= -90 and <= 90, got 95"),
        (lambda f: f.goby("u1", "north", 0), "north", "must be a number, got string 'north'"),
        (lambda f: f.set_speed("u1", float("nan")), "speed", "must be a finite number, got nan"),
        (lambda f: f.mission("u1", []), "items", "must have at least 1 items, got 0"),
        (
            lambda f: f.trajectory("u1", [[0, 0, 0], [-1, 5, 0]], 12),
            "points[1][0]",
            "must be >= 0 and <= 86400, got -1",
        ),
        (
            lambda f: f.trajectory("u1", [[0, 0, 0], [5, 1, 1], [3, 0, 0]], 12),
            "points[2]",
            "goes back in time: t 3 after 5",
        ),
        (lambda f: f.trajectory("u1", [[0, 0, 0]], 12), "points", "at least 2 items"),
        (lambda f: f.command("u1", Trajectory(points=(1, 2), alt=12)), "points[0]", "a list"),
        (lambda f: f.command("u1", "teleport", {}), "action.kind", "got string 'teleport'"),
        (lambda f: f.command("u1", Goto(lat=1, lon=2, alt=-3)), "alt", "got -3"),
    ],
)
def test_a_bad_argument_is_refused_before_anything_is_sent(call, path, words):
    async def calls(fleet):
        with pytest.raises(ValidationError) as e:
            await call(fleet)
        assert e.value.path == path and words in str(e.value)

    assert sent_by(calls) == []


def test_every_typed_method_is_documented_with_units():
    for name in TYPED:
        doc = inspect.getdoc(getattr(couav.Fleet, name)) or ""
        assert len(doc) > 60, name
        assert any(unit in doc for unit in ("metres", "m/s", "seconds", "above home")), name
