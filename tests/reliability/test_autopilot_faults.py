"""The autopilot side of a flight going wrong, through a Fleet, with ``couav sim`` and a real agent:
the MAVLink link lost and restored in the middle of a task, and the autopilot refusing a command.
(A single command across a link loss is tests/agent/test_agent_sim.py's; the vehicle's own
refusals over MAVSDK are tests/sim/test_mavsdk_flight.py's.)"""

from __future__ import annotations

import asyncio
import math

import pytest

import couav
from couav.errors import CommandRejected
from couav.swarm.validate import check_task

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]


def test_autopilot_refusal_and_link_loss_inside_a_task(flock):
    f = flock(("uav1",), agent_args=("--status-rate", "20"))

    async def go():
        async with couav.Fleet(f.bus_config(), name="mavlink-faults") as fleet:
            await fleet.wait_for_uavs(["uav1"], 30)
            events = []
            fleet.on_event(lambda ev: events.append(ev))

            # the autopilot refuses to arm without a GPS fix: the command fails with its word
            await fleet.command_one(
                "uav1",
                "set_autopilot_param",
                {"name": "SIM_GPS_FAIL", "value": 1},
                wait="done",
                timeout=15,
            )
            await fleet.until(lambda: not fleet.status("uav1").gps_ok, 10, "the GPS fix lost")
            with pytest.raises(CommandRejected) as refused:
                await fleet.command_one("uav1", "arm", wait="done", timeout=15)
            assert "refused by the autopilot" in str(refused.value), refused.value
            assert not fleet.status("uav1").armed
            await fleet.command_one(
                "uav1",
                "set_autopilot_param",
                {"name": "SIM_GPS_FAIL", "value": 0},
                wait="done",
                timeout=15,
            )
            await fleet.until(lambda: fleet.status("uav1").gps_ok, 20, "the GPS fix back")

            # the MAVLink link goes for 6 s (wall; 60 s simulated) while the task flies its long leg
            task = check_task(
                {
                    "name": "mavlink-loss",
                    "policy": "abort",
                    "actions": [
                        {"kind": "takeoff", "uav": "uav1", "step": 0, "sync": True, "alt": 8.0},
                        {
                            "kind": "goby",
                            "uav": "uav1",
                            "step": 1,
                            "sync": True,
                            "north": 300.0,
                            "east": 0.0,
                            "speed": 5.0,
                        },
                        {"kind": "land", "uav": "uav1", "step": 2, "sync": False},
                    ],
                }
            )
            run = asyncio.ensure_future(fleet.run(task, timeout=120))
            await fleet.until(
                lambda: (st := fleet.status("uav1")) is not None and st.step == 1 and st.vy > 1.0,
                60,
                "uav1 on its long leg",
            )
            # accepted, not done: the agent reads a written parameter back, and this one takes
            # the link down before the read-back can answer (the agent then says so)
            await fleet.command_one(
                "uav1",
                "set_autopilot_param",
                {"name": "SIM_LINK_OFF_S", "value": 60.0},
                wait="accepted",
                timeout=15,
            )
            report = await asyncio.wait_for(run, 60)
            await fleet.until(
                lambda: any(e.kind == "autopilot_link_restored" for e in events),
                40,
                "the autopilot link restored",
            )
            await fleet.until(
                lambda: (st := fleet.status("uav1")).autopilot_ok and st.mode == "HOLD",
                15,
                "holding after the link returned",
            )
            # the hold pins the vehicle where it was when the link came back: from 5 m/s it
            # brakes past that point (12 m at 1 m/s^2) and flies back to it. Wait until it is at
            # rest over 2 s of vehicle time (bounded): two positions agreeing at the turn of the
            # overshoot read its way back to the pin as a resumed leg (a 6.8 m "drift" in CI)
            rest_since = None
            for _ in range(100):
                st = fleet.status("uav1")
                if math.hypot(st.vx, st.vy) >= 0.3:
                    rest_since = None
                elif rest_since is None:
                    rest_since = st.vt
                elif st.vt - rest_since >= 2.0:
                    break
                await asyncio.sleep(0.1)
            north_then = fleet.position("uav1")[1]
            await asyncio.sleep(1.0)  # 10 s simulated: the interrupted leg must not resume
            st = fleet.status("uav1")
            drift = abs(fleet.position("uav1")[1] - north_then)
            back = await fleet.command_one(
                "uav1", "goby", {"north": -10.0, "east": 0.0}, wait="done", timeout=40
            )
            landed = await fleet.command_one("uav1", "land", wait="done", timeout=60)
            return report, events, st, drift, back, landed

    report, events, st, drift, back, landed = asyncio.run(go())
    kinds = [e.kind for e in events]
    assert "autopilot_link_lost" in kinds and kinds.index("autopilot_link_lost") < kinds.index(
        "autopilot_link_restored"
    )
    # the task ended, said why, and did not carry on when the link came back
    assert not report.completed
    p = report.uavs["uav1"]
    assert p.state == "failed" and "link" in p.reason, report.summary()
    assert st.task is None and st.in_air and math.hypot(st.vx, st.vy) < 0.5 and drift < 2.0, (
        st,
        drift,
    )
    # and the agent takes commands again on the new link
    assert back.state == "done" and landed.state == "done"
