"""Integration fixtures: ``couav sim`` and ``couav agent`` as separate processes on free ports."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest

from couav.supervise import Child, Supervisor, free_udp_port
from couav.transport.config import free_port

from .ground import Ground

SPEEDUP = 10.0
FAST = 20.0  # for the tests whose checks do not depend on the speed-up: half the wall time
# Every integration test flies both simulated autopilots; the ArduPilot runs are `extended`
# (make test-extended): make test flies ArduPilot in tests/sim, the fleet's synchronised task and
# the demo, within its 20-minute budget.
AUTOPILOTS = ("px4", pytest.param("ardupilot", marks=pytest.mark.extended))


@dataclass
class Flying:
    ground: Ground
    sim: Child
    agent: Child
    sup: Supervisor
    record_dir: Path
    rendezvous: str
    autopilot: str = "px4"
    speedup: float = SPEEDUP

    def takeoff(self, alt: float = 10.0) -> None:
        g = self.ground
        cid = g.send("takeoff", alt=alt)
        assert g.final(cid, 30).state == "done", g.acks


@pytest.fixture(params=AUTOPILOTS)
def autopilot(request) -> str:
    """The simulator's personality (``couav sim --autopilot``): each test runs with each."""
    return request.param


@pytest.fixture
def fly(tmp_path, autopilot):
    """``fly(params={...}, rate=10, heartbeat=True)`` starts a simulator (as ``autopilot``) and an
    agent; all stopped after."""
    sup = Supervisor(tmp_path / "logs")
    grounds: list[Ground] = []

    def start(
        params: dict | None = None,
        rate: float | None = None,
        heartbeat: bool = True,
        record: bool = True,
        speedup: float = SPEEDUP,
    ) -> Flying:
        udp = free_udp_port()
        rendezvous = free_port()
        env = {"COUAV_RENDEZVOUS": str(rendezvous)}
        sim = sup.couav(
            "sim",
            "sim",
            "--uavs",
            "1",
            "--base-port",
            str(udp - 1),
            "--speedup",
            str(speedup),
            "--autopilot",
            autopilot,
            env=env,
        )
        sim.wait_for(r"uav1 system_id=1", 30)
        ground = Ground(
            "u1", rendezvous
        )  # subscribed before the agent starts: it sees its first status
        grounds.append(ground)
        if heartbeat:
            ground.start_heartbeat(0.2)
        args = [
            "-v",
            "agent",
            "--id",
            "u1",
            "--autopilot",
            f"udpin://127.0.0.1:{udp}",
            "--connect-timeout",
            "20",
        ]
        if record:
            args += ["--record", str(tmp_path / "rec"), "--record-source", "sim"]
        if params:
            f = tmp_path / "params.json"
            f.write_text(json.dumps(params))
            args += ["--params", str(f)]
        if rate is not None:
            args += ["--status-rate", str(rate)]
        agent = sup.couav("agent", *args, env=env)
        agent.wait_for(r"couav agent u1 connected", 40)
        ground.wait(lambda: len(ground.status) >= 3, 15, "first status")
        return Flying(
            ground, sim, agent, sup, tmp_path / "rec", str(rendezvous), autopilot, speedup
        )

    try:
        yield start
    finally:
        for g in grounds:
            g.close()
        sup.stop_all()
