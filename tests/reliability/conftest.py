"""Fixtures for the reliability tests: a secured deployment (certificates by
scripts/make-certs.sh)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from couav.supervise import Child
from couav.transport.config import free_port

ROOT = Path(__file__).resolve().parents[2]
PEER = str(Path(__file__).with_name("secure_peer.py"))
NAMES = ("router", "gs", "mission", "uav1", "uav2", "uav3")


def example_deployment() -> str:
    """The worked example's TOML, taken from docs/deployment.md (so the doc is what is tested)."""
    text = (ROOT / "docs" / "deployment.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", text, re.S)
    return next(b for b in blocks if "[deployment]" in b)


def make_deployment(folder: Path, port: int | None = None) -> Path:
    """Certificates into ``folder/certs`` and the doc's deployment file with the router on
    ``port``."""
    subprocess.run(
        ["sh", str(ROOT / "scripts" / "make-certs.sh"), str(folder / "certs"), *NAMES],
        check=True,
        capture_output=True,
        timeout=60,
    )
    text = example_deployment().replace(
        "tls/127.0.0.1:7450", f"tls/127.0.0.1:{port or free_port()}"
    )
    path = folder / "deployment.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def deployment(tmp_path_factory) -> Path:
    return make_deployment(tmp_path_factory.mktemp("deploy"))


@pytest.fixture(scope="module")
def secured_router(deployment):
    """``couav router --config`` (a secured deployment) in its own process, for the module."""
    child = Child([sys.executable, "-m", "couav.cli.main", "router", "--config", str(deployment)])
    try:
        child.expect("couav router", timeout=30)
        yield child
    finally:
        child.stop()


@pytest.fixture
def peers():
    """``peers(config_dict, role, *keys)`` starts secure_peer.py, stopped at teardown."""
    import json

    started: list[Child] = []

    def start(conf: dict, role: str, *keys: str) -> Child:
        child = Child.python(PEER, json.dumps(conf), role, *keys)
        started.append(child)
        return child

    try:
        yield start
    finally:
        for c in started:
            c.stop()


# ---- the simulator and real agents (faults) ------------------------------------------------------


class Flock:
    """``couav sim`` with one vehicle per id and one ``couav agent`` process per UAV, on free ports
    (the pattern of tests/swarm's world, with the agents' options and restarts in the test's
    hands)."""

    def __init__(
        self,
        root: Path,
        uavs: tuple[str, ...],
        speedup: float = 10.0,
        agent_args: tuple[str, ...] = (),
    ) -> None:
        from couav.supervise import Supervisor, free_udp_block

        self.root, self.uavs, self.agent_args = root, uavs, agent_args
        self.sup = Supervisor(root / "logs")
        self.rendezvous = free_port()
        self.env = {"COUAV_RENDEZVOUS": str(self.rendezvous)}
        self.base = free_udp_block(len(uavs))
        self.agents: dict = {}
        self.generation = 0
        try:
            self.sim = self.sup.couav(
                "sim",
                "sim",
                "--uavs",
                str(len(uavs)),
                "--base-port",
                str(self.base),
                "--speedup",
                str(speedup),
                "--spacing",
                "8",
                env=self.env,
            )
            self.sim.wait_for(rf"uav{len(uavs)} system_id={len(uavs)}", 30)
            for u in uavs:
                self.start_agent(u, wait=False)
            for u in uavs:
                self.agents[u].wait_for(rf"couav agent {u} connected", 60)
        except BaseException:
            self.sup.stop_all()
            raise

    def start_agent(self, uav: str, wait: bool = True, extra: tuple[str, ...] = ()):
        """Start (or start again) ``uav``'s agent, recording into a fresh folder per start."""
        self.generation += 1
        rec = self.root / "rec" / f"{uav}-{self.generation}"
        index = self.uavs.index(uav) + 1
        child = self.sup.couav(
            f"agent-{uav}-{self.generation}",
            "agent",
            "--id",
            uav,
            "--autopilot",
            f"udpin://127.0.0.1:{self.base + index}",
            "--connect-timeout",
            "30",
            "--record",
            str(rec),
            "--record-source",
            "sim",
            *self.agent_args,
            *extra,
            env=self.env,
        )
        child.rec_dir = rec
        self.agents[uav] = child
        if wait:
            child.wait_for(rf"couav agent {uav} connected", 60)
        return child

    def bus_config(self):
        from couav.transport.config import BusConfig

        return BusConfig.local(self.rendezvous)

    def close(self) -> None:
        self.sup.stop_all()


@pytest.fixture
def flock(tmp_path):
    """``flock(("uav1", "uav2"), agent_args=(...))``: started on call, every process stopped
    after."""
    made: list[Flock] = []

    def start(uavs: tuple[str, ...] = ("uav1",), **kw) -> Flock:
        f = Flock(tmp_path / f"flock{len(made)}", uavs, **kw)
        made.append(f)
        return f

    try:
        yield start
    finally:
        for f in made:
            f.close()
