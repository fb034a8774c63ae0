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
