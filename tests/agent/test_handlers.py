"""Swarm messaging: an application's handler beside each agent (``couav agent --handler``), a
broadcast as one put every agent receives, UAV-to-UAV messages, and ``send_sync_msg`` answered by
the handler. Three agents in this process on a real Zenoh bus (loopback), each with its own
session and a scripted autopilot (no simulator: what is tested is the messaging)."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

import couav
from couav.agent.agent import Agent, AgentConfig
from couav.agent.handlers import load_factory
from couav.errors import CommandRejected, ValidationError
from couav.transport.bus import Bus
from couav.transport.config import BusConfig, free_port
from tests.agent.test_agent_logic import ScriptedAutopilot

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "search_relay.py"
IDS = ("uav1", "uav2", "uav3")


def test_a_bad_handler_spec_is_refused_with_what_is_wrong(tmp_path):
    with pytest.raises(ValidationError, match="MODULE:FACTORY"):
        load_factory("no_colon")
    with pytest.raises(ValidationError, match="no file"):
        load_factory(str(tmp_path / "missing.py") + ":make")
    with pytest.raises(ValidationError, match="has no callable nothing"):
        load_factory(f"{EXAMPLE}:nothing")
    bad = tmp_path / "broken.py"
    bad.write_text("raise RuntimeError('boom')\n")
    with pytest.raises(ValidationError, match="does not load: RuntimeError: boom"):
        load_factory(f"{bad}:make")
    with pytest.raises(ValidationError, match="no_such_module"):
        Agent(
            AgentConfig("uav1", "scripted://", handler="no_such_module:make"),
            autopilot=ScriptedAutopilot(),
        )


async def _fleet_of_agents(port: int, factory):
    stop = asyncio.Event()
    agents = [
        Agent(
            AgentConfig(u, "scripted://", bus=BusConfig.for_test(None, [port])),
            autopilot=ScriptedAutopilot(),
            handler=factory,
        )
        for u in IDS
    ]
    runs = [asyncio.create_task(a.run(stop)) for a in agents]
    return agents, runs, stop


def test_a_find_is_relayed_to_every_neighbour_and_each_tells_the_finder():
    port = free_port()
    hub = Bus(BusConfig.for_test(port))  # the rendezvous point every session connects to

    async def go():
        agents, runs, stop = await _fleet_of_agents(port, load_factory(f"{EXAMPLE}:make"))
        try:
            async with couav.Fleet(BusConfig.for_test(None, [port]), name="ground") as fleet:
                await fleet.wait_for_uavs(IDS, timeout=20)
                events: list = []
                fleet.on_event(events.append)
                find = {"east": 12.0, "north": 40.0, "what": "person"}
                reply = await fleet.send_sync_msg("uav1", {"found": find}, timeout=5)
                assert reply == {"id": "uav1-1", "known": 1, "told": "all"}

                async def asked(u):
                    return await fleet.send_sync_msg(u, {"ask": "finds"}, timeout=5)

                async def everyone_heard():
                    for _ in range(100):  # bounded: 10 s
                        r = await asked("uav1")
                        if r["heard_by"].get("uav1-1") == ["uav2", "uav3"]:
                            return r
                        await asyncio.sleep(0.1)
                    raise AssertionError(f"not everyone answered the finder: {r}")

                await everyone_heard()
                for u in ("uav2", "uav3"):  # each keeps the find, with who found it
                    (kept,) = (await asked(u))["finds"]
                    assert kept["id"] == "uav1-1" and kept["by"] == "uav1", kept
                await fleet.until(
                    lambda: {e.id for e in events if e.kind == "find_heard"} == {"uav2", "uav3"},
                    5,
                    "find_heard from uav2 and uav3",
                )
                # the ground tells everyone at once: one put, all three keep it
                fleet.broadcast({"found": {"id": "g-1", "east": 0.0, "north": 5.0}})

                async def all_know():
                    for _ in range(100):
                        known = [{f["id"] for f in (await asked(u))["finds"]} for u in IDS]
                        if all("g-1" in k for k in known):
                            return known
                        await asyncio.sleep(0.1)
                    raise AssertionError(f"the broadcast did not reach everyone: {known}")

                await all_know()
                # a request the handler does not know: the reply says why, the agent goes on
                with pytest.raises(CommandRejected, match="unknown request"):
                    await fleet.send_sync_msg("uav2", {"what": 1}, timeout=5)
                # a message its handler cannot take: a warning event, the agent goes on
                fleet.send_msg("uav3", {"found": {"east": 1.0}})
                await fleet.until(
                    lambda: any(e.kind == "handler_failed" and e.id == "uav3" for e in events),
                    5,
                    "handler_failed from uav3",
                )
                assert (await asked("uav3"))["finds"]
        finally:
            stop.set()
            await asyncio.gather(*runs, return_exceptions=True)
        return [r.exception() for r in runs if r.done() and not r.cancelled()]

    try:
        errors = asyncio.run(go())
    finally:
        hub.close()
    assert not any(errors), errors
