"""How MAVSDK's action results become the agent's errors: a refusal names the autopilot's own
reason, a failure which commands were sent (PX4's or ArduPilot's) and what the autopilot said."""

from __future__ import annotations

import time

from mavsdk.plugins.action import ActionResult

from couav.agent.autopilot import CommandDenied, LinkLost
from couav.agent.mavsdk_autopilot import MavsdkAutopilot
from couav.errors import AutopilotError


def _autopilot(family: str, text: str | None) -> MavsdkAutopilot:
    ap = MavsdkAutopilot("udpin://127.0.0.1:1")  # never connected: only its error mapping is used
    ap.family = family
    if text is not None:
        ap._texts.append((time.monotonic(), text))
    return ap


def test_a_failed_arm_names_the_family_and_the_autopilots_text():
    ap = _autopilot("px4", "Arm: Battery 1 below minimum arming voltage")
    e = ap._action_error("arm", ActionResult.FAILED)
    assert type(e) is AutopilotError
    assert (
        str(e) == "arm failed: FAILED (px4 autopilot, Arm: Battery 1 below minimum arming voltage)"
    )
    assert str(_autopilot("px4", None)._action_error("arm", ActionResult.FAILED)) == (
        "arm failed: FAILED (px4 autopilot)"
    )


def test_a_denied_command_is_a_refusal_with_its_reason_and_a_timeout_a_lost_link():
    ap = _autopilot("px4", "Arming denied: GPS")
    e = ap._action_error("arm", ActionResult.COMMAND_DENIED)
    assert isinstance(e, CommandDenied) and "Arming denied: GPS" in str(e)
    assert isinstance(ap._action_error("takeoff", ActionResult.TIMEOUT), LinkLost)


def test_the_offboard_frame_is_pinned_at_the_ekf_origin_not_at_a_home_that_moves():
    """PX4 moves home at arming and tells it every 2 vehicle s: the frame taken at the take-off
    (against the home before) must still put follow()'s points where they are after the new home
    is heard. Taken as an offset from home, a UAV of the 20-UAV demo flew its trajectory 1.5 m
    off, then hovered 300 s short of its end."""
    import asyncio
    from types import SimpleNamespace as NS

    import numpy as np

    from couav.agent.autopilot import Telemetry
    from couav.geo import GeoPoint, LocalFrame

    boot_home = GeoPoint(47.397742, 8.545594, 488.0)
    origin = LocalFrame(boot_home).point(3.0, -2.0, 0.4)  # the EKF origin, where it stands
    armed_home = LocalFrame(boot_home).point(1.2, -0.7, 0.3)  # the estimate when it armed
    ap = MavsdkAutopilot("udpin://127.0.0.1:1")  # never connected: calls go to the fakes below
    sent = []
    ap._telemetry = NS(position_velocity_ned=lambda: NS(position=NS(north_m=0, east_m=0, down_m=0)))
    ap._action = NS(set_takeoff_altitude=lambda alt: None, takeoff=lambda: None)
    ap._offboard = NS(set_position_velocity_ned=lambda p, v: sent.append(p), start=lambda: None)

    async def call(what, fn, *args):
        return fn(*args)

    ap._call = call
    home = [boot_home]
    ap.telemetry = lambda: Telemetry(
        connected=True, lat=origin.lat, lon=origin.lon, alt=origin.alt, home=home[0],
        gps_ok=True, armed=True, in_air=home[0] is armed_home, mode="OFFBOARD",
    )  # fmt: skip
    asyncio.run(ap.takeoff(10.0))  # on the ground, the boot home still heard
    home[0] = armed_home  # then HOME_POSITION tells the one set at arming
    target = LocalFrame(origin).point(10.0, 20.0, 5.0)  # 10 m east, 20 m north, 5 m up of it
    asyncio.run(ap.follow(target, (0.0, 0.0, 0.0)))
    p = sent[-1]
    assert np.allclose([p.east_m, p.north_m, -p.down_m], [10.0, 20.0, 5.0], atol=0.01), p


def test_the_home_point_is_rebuilt_when_it_moves_and_a_bad_one_is_never_kept():
    import pytest

    from couav.errors import ValidationError

    ap = MavsdkAutopilot("udpin://127.0.0.1:1")  # never connected: only the home's reading
    first = ap._home_point(47.39, 8.54, 488.0)
    assert first is not None and ap._home_point(47.39, 8.54, 488.0) is first  # not rebuilt
    moved = ap._home_point(47.40, 8.54, 489.0)
    assert (moved.lat, moved.alt) == (47.40, 489.0)
    assert ap._home_point(0.0, 0.0, 0.0) is None  # PX4's "not set"
    assert ap._home_point(float("nan"), 8.54, 488.0) is None
    for _ in range(2):  # out of range: refused at every reading, never served from a cache
        with pytest.raises(ValidationError, match="lat"):
            ap._home_point(95.0, 8.54, 488.0)
    assert ap._home_point(47.40, 8.54, 489.0) == moved


def test_the_local_position_is_asked_at_every_status_only_until_the_frame_is_taken_at_rest():
    """LOCAL_POSITION_NED pins follow()'s frame against the global position (one snapshot of
    each): at every status while that frame may be taken from it in the air, once a wall second
    after the take-off took it at rest."""
    from types import SimpleNamespace as NS

    from couav.geo import GeoPoint

    ap = MavsdkAutopilot("udpin://127.0.0.1:1")  # never connected: the rates alone
    ap._telemetry = NS(heading=lambda: NS(heading_deg=90.0))
    for k in (1.0, 10.0):  # vehicle seconds per wall second
        before = ap._wanted_rates(10.0, k)
        assert before["position_velocity_ned"] == before["position"] == 10.0 / k
        ap._rest_origin = GeoPoint(47.39, 8.54, 488.0)
        after = ap._wanted_rates(10.0, k)
        assert after["position"] == 10.0 / k and after["position_velocity_ned"] == 1.0 / k
        ap._rest_origin = None
