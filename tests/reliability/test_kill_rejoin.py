"""An agent SIGKILLed mid-task and started again: it rejoins cleanly, and the record of the
interrupted flight reads back valid. (What the survivors do under abort and continue is
tests/swarm/test_fleet_sim.py's; this test only checks that the survivor is not disturbed
by the restarted agent.)"""

from __future__ import annotations

import asyncio
import signal
import time

import pytest

import couav
from couav.records import read_record
from couav.swarm.validate import check_task

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

SPEEDUP = 10.0


def rejoin_task() -> couav.swarm.task.Task:
    """uav2 flies a long step 2 (it is killed there); uav1 a long step 3, so that uav2's agent is
    back while uav1 still has barrier 4 ahead: a survivor that took the restarted agent for the old
    member would wait there for it."""
    legs = {"uav1": [10.0, 10.0, 250.0, 5.0], "uav2": [10.0, 120.0, 10.0, 5.0]}
    acts = []
    for i, (u, lengths) in enumerate(legs.items()):
        acts.append({"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": 8.0 + 2 * i})
        for k, north in enumerate(lengths, 1):
            acts.append(
                {
                    "kind": "goby",
                    "uav": u,
                    "step": k,
                    "sync": True,
                    "north": north,
                    "east": 0.0,
                    "speed": 5,
                }
            )
        acts.append({"kind": "land", "uav": u, "step": len(lengths) + 1, "sync": False})
    return check_task({"name": "kill-rejoin", "policy": "continue", "actions": acts})


def test_a_killed_agent_restarted_mid_task_rejoins_cleanly_and_its_record_is_valid(flock):
    f = flock(("uav1", "uav2"), speedup=SPEEDUP, agent_args=("--status-rate", "20"))
    killed = f.agents["uav2"]

    async def go():
        async with couav.Fleet(f.bus_config(), name="rejoin-test") as fleet:
            await fleet.wait_for_uavs(["uav1", "uav2"], 30)
            run = asyncio.ensure_future(fleet.run(rejoin_task(), timeout=150))

            def uav2_in_step_2():
                if run.done():
                    raise AssertionError(run.result().summary())
                st = fleet.status("uav2")
                return st is not None and st.step == 2

            await fleet.until(uav2_in_step_2, 90, "uav2 in step 2")
            await asyncio.sleep(0.3)
            last = fleet.status("uav2")
            rx_age = fleet.status_age("uav2")
            kill_wall = time.time()
            killed.signal(signal.SIGKILL)
            vt_kill = last.vt + (rx_age + (time.time() - kill_wall) / 2) * SPEEDUP
            task_id = last.task
            await fleet.until(lambda: not fleet.is_alive("uav2"), 15, "uav2's liveliness gone")

            loop = asyncio.get_running_loop()
            again = await loop.run_in_executor(None, f.start_agent, "uav2")
            await fleet.wait_for_uavs(["uav2"], 30)
            st1 = fleet.status("uav1")
            assert st1.task == task_id, (
                "uav1 finished before uav2 was back: the test proves nothing",
                st1,
            )
            report = await run
            seen_after = []
            fleet.on_status(lambda st: seen_after.append(st) if st.id == "uav2" else None)
            await fleet.until(lambda: len(seen_after) >= 5, 10, "statuses of the restarted uav2")
            landed = await fleet.command_one("uav2", "land", wait="done", timeout=60)
            return report, vt_kill, task_id, seen_after, landed, again

    report, vt_kill, task_id, seen_after, landed, again = asyncio.run(go())
    # the survivor finished its task past the barrier that came after uav2's return
    assert report.uavs["uav1"].state == "done", report.summary()
    assert report.uavs["uav1"].steps_done == report.uavs["uav1"].steps_total, report.summary()
    assert report.uavs["uav2"].state == "lost", report.summary()
    # the restarted agent: seen by the Fleet, no task of its own, its commands acknowledged and done
    assert all(st.task is None and st.step is None for st in seen_after), seen_after[-1]
    assert landed.state == "done"
    assert "Traceback" not in again.log_path.read_text()
    # the interrupted flight's record: valid, and its rows reach to shortly before the kill
    csvs = sorted(killed.rec_dir.rglob("*.csv"))
    assert len(csvs) == 1, csvs
    rec = read_record(csvs[0])
    rec.validate()
    t0 = float(rec.meta.extra["vehicle_time_t0_s"])
    lost_wall_s = (vt_kill - (float(rec.t[-1]) + t0)) / SPEEDUP
    # the recorder flushes whole rows every 0.5 s (wall): up to that plus a status period is lost.
    # (Below zero: the kill time is estimated from the last status received, which a loaded
    # machine delivers late, so rows can reach past it; never by much.)
    assert -1.0 < lost_wall_s <= 1.0, (vt_kill, float(rec.t[-1]) + t0)
    assert (
        rec["z"].max() > 5.0
    )  # the flight is in it (where along the leg depends on the last flush:
    # 0.5 s of wall time is 5 s of flight at 10x)
