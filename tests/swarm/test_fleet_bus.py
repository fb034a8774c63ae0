"""The Fleet's distinct errors over a real bus, without a simulator.

A stand-in agent process (``barrier_agent.py``) holds a liveliness token but never
answers commands: a command to it times out; killing it while a command waits gives
UAVGone; an id nobody holds gives UnknownUAV, before anything is sent.
"""

import asyncio
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

import couav
from couav.errors import CommandTimeout, UAVGone, UnknownUAV
from couav.supervise import Child
from couav.swarm.validate import check_task
from couav.transport import keys
from couav.transport.bus import Bus
from couav.transport.config import BusConfig, free_port
from couav.transport.schemas import Ack, Command, GsHeartbeat
from couav.transport.testing import config_json

AGENT = str(Path(__file__).parents[1] / "agent" / "barrier_agent.py")


@pytest.fixture
def mute_agent():
    port = free_port()
    hub = Bus(BusConfig.for_test(port))
    child = Child.python(AGENT, "mute", "m-1", config_json(BusConfig.for_test(None, [port])))
    try:
        child.expect("ready", 20)
        yield port, child
    finally:
        child.stop()
        hub.close()


def test_unknown_timeout_and_gone_are_distinct(mute_agent):
    port, child = mute_agent
    task = check_task(
        {
            "actions": [
                {"kind": "takeoff", "uav": "ghost", "step": 0, "sync": False, "alt": 5},
                {"kind": "land", "uav": "ghost", "step": 1, "sync": False},
            ]
        }
    )

    async def go():
        async with couav.Fleet(BusConfig.for_test(None, [port]), heartbeat_s=None) as fleet:
            await fleet.wait_for_uavs(["mute"], timeout=10, with_status=False)
            with pytest.raises(UnknownUAV, match="ghost"):
                await fleet.run(task)  # refused before any assignment is sent
            with pytest.raises(UnknownUAV):
                await fleet.command_one("ghost", "hold")
            t0 = time.monotonic()
            with pytest.raises(CommandTimeout, match="mute: no acknowledgement of hold"):
                await fleet.command_one("mute", "hold", timeout=0.5)
            assert time.monotonic() - t0 < 2.0
            res = await fleet.command("all", "hold", timeout=0.5)
            assert isinstance(res["mute"].error, CommandTimeout)
            waiting = asyncio.ensure_future(fleet.command_one("mute", "land", timeout=20.0))
            await asyncio.sleep(0.3)
            child.signal(signal.SIGKILL)
            with pytest.raises(UAVGone, match="mute went away"):
                await asyncio.wait_for(waiting, 15)
            assert not fleet.is_alive("mute")
            with pytest.raises(UnknownUAV):
                await fleet.ping("mute")

    asyncio.run(go())


def test_a_task_nobody_accepts_is_reported_not_flown(mute_agent):
    from couav.swarm.distribute import run_task

    port, _child = mute_agent
    task = check_task(
        {
            "name": "quiet",
            "actions": [
                {"kind": "takeoff", "uav": "mute", "step": 0, "sync": False, "alt": 5},
                {"kind": "land", "uav": "mute", "step": 1, "sync": False},
            ],
        }
    )

    async def go():
        async with couav.Fleet(BusConfig.for_test(None, [port]), heartbeat_s=None) as fleet:
            await fleet.wait_for_uavs(["mute"], timeout=10, with_status=False)
            return await run_task(fleet, task, accept_timeout=1.0)

    report = asyncio.run(go())
    assert not report.completed and report.uavs["mute"].state == "rejected"
    assert "no answer within 1 s" in report.reason and "NOT completed" in report.summary()
    assert report.energy is not None and report.energy.feasible  # the gate let it go


def test_a_task_a_battery_cannot_finish_is_refused_before_it_is_sent(mute_agent):
    """The mute agent would never accept it: refused with the prediction, at once, instead of
    the acceptance timeout a sent task would run into."""
    from couav.swarm.energy_gate import EnergyRefused

    port, _child = mute_agent
    far = {"kind": "goto", "uav": "mute", "step": 1, "sync": False, "north": 8000.0, "east": 0.0}
    task = check_task(
        {
            "name": "far",
            "actions": [
                {"kind": "takeoff", "uav": "mute", "step": 0, "sync": False, "alt": 5},
                far,
                {"kind": "land", "uav": "mute", "step": 2, "sync": False},
            ],
        }
    )

    async def go():
        async with couav.Fleet(BusConfig.for_test(None, [port]), heartbeat_s=None) as fleet:
            await fleet.wait_for_uavs(["mute"], timeout=10, with_status=False)
            with pytest.raises(EnergyRefused, match="mute: the battery runs empty before landing"):
                await fleet.run(task, timeout=5)

    asyncio.run(go())


def test_couav_cmd_waits_for_a_named_agent_and_sends_nothing_if_one_never_comes(tmp_path):
    """A new ``couav cmd`` session sees the agents' tokens one by one (seconds apart for twenty
    on a loaded machine): a named agent that comes after the command started is waited for
    within --timeout; one that never comes gets nothing, and neither does any other target."""
    port = free_port()
    dep = tmp_path / "deploy.toml"
    dep.write_text(f'[bus]\nconnect = ["tcp/127.0.0.1:{port}"]\nrendezvous = "off"\n')
    got: list[tuple[str, str]] = []
    beat = threading.Event()

    def cmd(*args: str) -> Child:
        return Child([sys.executable, "-m", "couav.cli.main", "cmd", *args, "--config", str(dep)])

    with Bus(BusConfig.for_test(port)) as hub:

        def answer(key: str, c: Command) -> None:
            u = keys.parse_uav_id(key, "cmd")
            got.append((u, c.kind))
            hub.put(keys.ack(u), Ack(cmd_id=c.cmd_id, state="accepted", t=time.time(), id=u))

        for u in ("late", "ghost"):
            hub.subscribe(keys.cmd(u), Command, answer)
        hub.subscribe(keys.gs_heartbeat(), GsHeartbeat, lambda k, h: beat.set())

        with cmd("late", "hold", "--timeout", "10") as child:
            assert beat.wait(20), "couav cmd never opened its session"
            time.sleep(1.0)  # the command is waiting: its session is up and 'late' is not alive
            token = hub.declare_liveliness(keys.alive("late"))
            child.wait_for(r"^late: accepted", 15)
            assert child.stop() == 0
        assert got == [("late", "hold")]

        t0 = time.monotonic()
        with cmd("late,ghost", "land", "--timeout", "2") as child:
            child.wait_for(r"no live agent 'ghost' within 2 s .*nothing was sent", 20)
            assert child.stop() == 1
        assert time.monotonic() - t0 >= 2.0
        assert got == [("late", "hold")]  # late, alive, got nothing either

        t0 = time.monotonic()
        with cmd("ghost", "goto", "lat=47.0", "--timeout", "30") as child:
            child.wait_for(r"lat and lon go together", 20)  # refused before any wait
            assert child.stop() == 1
        assert time.monotonic() - t0 < 15.0
        token.close()
