"""Where the demo's processes run and how they meet: one machine, or a mesh of network stacks.

The demo starts the same processes either way (``couav monitor``, ``couav sim``, one ``couav
agent`` per UAV); a placement says in which host each one runs and which deployment file they
all read. :class:`OnOneMachine` is the default: every process on this host, meeting on a private
loopback endpoint. :class:`OnMesh` (``couav demo --mesh line``) is the field rehearsal: the demo
itself, its Fleet and the monitor in the ground station's network stack, and in each UAV's its
own simulated vehicle (``couav sim --only K``: the MAVLink link stays inside the host, as on a
companion computer) and its agent, all reading the mesh's deployment file.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from couav.demo.analysis import agent_events
from couav.mesh import GS, Mesh, Topology
from couav.mesh.net import PortForward
from couav.supervise import free_udp_block
from couav.transport.config import BusConfig, free_port, loopback
from couav.transport.deployment import bus_config_from_file

MESH_LEASE_MS = 10_000
"""The demo mesh's lease (Zenoh's and couav's default): a ground station out of range for a few
seconds takes the UAVs for late, not lost. TCP's retransmissions, backed off during an outage,
get through about 1.4 s (3 s lease) or 6 s (10 s lease) after the first loss: a shorter lease
would end the sessions of an outage that a longer one rides out."""


class OnOneMachine:
    """Every process on this host; they meet on the demo's own loopback endpoint."""

    mesh: Mesh | None = None

    def __init__(self, out: Path, uavs: int, base_port: int | None) -> None:
        port = free_port()
        self.bus = BusConfig(listen=(loopback(port),))  # the demo's own session listens
        self.bus_file = out / "bus.toml"  # every child connects to it, listens anywhere
        self.bus_file.write_text(
            f'[bus]\nconnect = ["{loopback(port)}"]\nlisten = ["{loopback(0)}"]\n'
            'rendezvous = "off"\n'
        )
        self.base_port = base_port if base_port is not None else free_udp_block(uavs)

    def argv(self, host: str, *args: str) -> list[str]:
        """A ``couav`` subcommand to run in ``host`` (here: this host)."""
        return [sys.executable, "-m", "couav.cli.main", *args]

    def sims(self, ids: list[str]) -> list[tuple[str, str, list[str]]]:
        """``(process name, host, extra sim arguments)``: one simulator for every vehicle."""
        return [("sim", GS, [])]

    def monitor_http(self, http: str) -> str:
        """Where the monitor serves its page (``HOST:PORT``)."""
        return http

    def expose(self, url: str) -> str:
        """The monitor page's URL as this machine's browser reaches it."""
        return url

    def note_progress(self, p) -> None:
        pass

    def figures(self, rec_dir: Path) -> dict:
        return {}


@dataclass
class GroundCut:
    """Take the ground station out of range of everyone for ``seconds`` once every UAV has
    passed its first barrier (``--cut-ground``): the agents must synchronise without it."""

    mesh: Mesh
    seconds: float
    started: float | None = None  # time.time() of the cut
    ended: float | None = None
    _first_step: set[str] = field(default_factory=set)

    def note_progress(self, p, members: int) -> None:
        if self.seconds <= 0 or self.started is not None:
            return
        if p.steps_done >= 1:
            self._first_step.add(p.uav_id)
        if len(self._first_step) == members:
            self.started = time.time()
            self.mesh.isolate(GS)
            threading.Thread(target=self._rejoin, name="ground-cut", daemon=True).start()

    def _rejoin(self) -> None:
        time.sleep(self.seconds)
        try:
            self.mesh.rejoin(GS)
        finally:
            self.ended = time.time()


class OnMesh(OnOneMachine):
    """The ground station's host runs the demo; each UAV's host its vehicle and its agent."""

    def __init__(
        self, mesh: Mesh, uavs: int, cut_ground_s: float, forward: PortForward | None = None
    ) -> None:
        self.mesh = mesh
        self.forward = forward
        self.bus = bus_config_from_file(mesh.deployment_file)
        self.bus_file = mesh.deployment_file
        self.base_port = 14540  # each host has a loopback of its own: no port is shared
        self.uavs = uavs
        self.cut = GroundCut(mesh, cut_ground_s)

    def argv(self, host: str, *args: str) -> list[str]:
        return self.mesh.argv(host, super().argv(host, *args))

    def sims(self, ids: list[str]) -> list[tuple[str, str, list[str]]]:
        return [(f"sim-{u}", u, ["--only", str(k)]) for k, u in enumerate(ids, 1)]

    def monitor_http(self, http: str) -> str:
        return "127.0.0.1:0"  # the ground station's own loopback; the forward leads there

    def expose(self, url: str) -> str:
        if self.forward is None:
            return url
        self.forward.start(self.mesh.namespace(GS), int(url.rstrip("/").rsplit(":", 1)[1]))
        host, port = self.forward.address
        return f"http://{host}:{port}/"

    def note_progress(self, p) -> None:
        self.cut.note_progress(p, self.uavs)

    def figures(self, rec_dir: Path) -> dict:
        """The mesh's figures: its shape, the far UAV's hops, what the agents did while the
        ground station was out of range (from their own event records)."""
        t = self.mesh.topology
        out: dict = {
            "topology": t.kind,
            "hosts": len(t.hosts),
            "max_hops_to_gs": max(t.hops(u, GS) for u in t.uavs),
            "lease_ms": self.bus.lease_ms,
        }
        if self.cut.started is not None:
            end = self.cut.ended or time.time()
            released = lost = 0
            for ev in agent_events(rec_dir):
                if ev.get("kind") == "step_released" and self.cut.started <= ev["t"] <= end:
                    released += 1
                    lost += len((ev.get("data") or {}).get("lost") or [])
            out.update(
                ground_cut_s=round(end - self.cut.started, 1),
                steps_released_while_ground_cut=released,
                members_lost_while_ground_cut=lost,
            )
        return out


@contextmanager
def on_mesh(
    topology: str, uavs: int, rate: str | None, cut_ground_s: float, http: str | None
) -> Iterator[OnMesh]:
    """Bring the mesh up and run the block in the ground station's network stack; the mesh comes
    down at the end (also on an error or Ctrl-C). ``http`` (``HOST:PORT`` on this machine, port
    0 for any): where the monitor's page is forwarded to."""
    with Mesh.up(Topology.build(topology, uavs), rate=rate, lease_ms=MESH_LEASE_MS) as mesh:
        forward = None
        if http is not None:
            host, _, port = http.rpartition(":")
            forward = PortForward(host or "127.0.0.1", int(port))  # in this machine's stack
        try:
            with mesh.entered(GS):
                yield OnMesh(mesh, uavs, cut_ground_s, forward)
        finally:
            if forward is not None:
                forward.close()
