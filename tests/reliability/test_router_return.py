"""The router killed and started again: ``couav monitor``, which reaches the fleet only through
it, shows the UAV lost and then, with the router back, shows it again with fresh statuses.
(That agents reaching each other peer to peer keep synchronising without the router is
test_faults.py's.)"""

from __future__ import annotations

import signal
import sys

import pytest

from couav.supervise import Child
from couav.transport.config import free_port
from tests.monitor.conftest import Monitor, Proc

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]


def start_router(port: int) -> Child:
    child = Child(
        [
            sys.executable,
            "-m",
            "couav.cli.main",
            "router",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--no-rendezvous",
        ]
    )
    try:
        child.expect("couav router", timeout=30)
    except BaseException:
        child.stop()
        raise
    return child


def test_the_monitor_shows_the_uavs_again_when_the_router_returns(flock, tmp_path):
    port = free_port()
    # the ground station: the monitor is a client of the router, its only way to the fleet
    ground = tmp_path / "ground.toml"
    ground.write_text(
        f'[bus]\nmode = "client"\nconnect = ["tcp/127.0.0.1:{port}"]\nrendezvous = "off"\n'
    )
    uav = tmp_path / "uav.toml"  # the agent: a peer that knows the router's endpoint
    uav.write_text(
        f'[bus]\nconnect = ["tcp/127.0.0.1:{port}"]\nlisten = ["tcp/127.0.0.1:0"]\nrendezvous = '
        '"off"\n'
    )
    routers = [start_router(port)]
    mon = None
    try:
        f = flock(("uav1",), agent_args=("--config", str(uav)))
        proc = Proc(
            [
                sys.executable,
                "-m",
                "couav.cli.main",
                "monitor",
                "--http",
                "127.0.0.1:0",
                "--config",
                str(ground),
            ],
            tmp_path / "monitor.log",
        )
        mon = Monitor(proc, proc.wait_for(r"serving (http://\S+)", 30).group(1), port)

        def uav1(state) -> dict | None:
            return next((u for u in state["uavs"] if u["id"] == "uav1"), None)

        def shown(state) -> bool:
            u = uav1(state)
            return u is not None and not u["lost"] and u["age_s"] is not None and u["age_s"] < 1.0

        mon.wait_state(shown, 40, "uav1 on the monitor")
        routers[0].signal(signal.SIGKILL)
        routers[0].proc.wait(10)
        lost = mon.wait_state(
            lambda s: uav1(s) is not None and uav1(s)["lost"], 20, "uav1 lost with the router"
        )
        assert uav1(lost)["lost_reason"]

        routers.append(
            start_router(port)
        )  # the same endpoint: what the monitor and the agent retry
        back = mon.wait_state(shown, 40, "uav1 on the monitor again")
        assert uav1(back)["alive"]
        assert f.agents["uav1"].alive(), "the agent must ride the router's absence out"
        assert proc.p.poll() is None
    finally:
        if mon is not None:
            mon.proc.stop()
        for r in routers:
            r.stop()
