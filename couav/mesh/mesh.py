"""A mesh in a box: every host its own network stack, links that can be capped, cut and healed.

``Mesh.up(topology, rate=...)`` makes one namespace per host (``couav-<run>-gs``,
``couav-<run>-uav1``, ...), links them as the topology says (:mod:`couav.mesh.net`), installs
the multi-hop routes and writes the deployment file every couav process on the mesh reads.
``with`` ends it (also on an exception or Ctrl-C); a crash leaves a state file that the next
``up`` clears (:mod:`couav.mesh.state`). Another process takes a running mesh with
:meth:`Mesh.attach` to cut, heal or run something in it.

A cut is silent, as a radio out of range is: both ends of the link go down, nothing tells a
socket, and only a lease can notice. The routes stay as they are: what is sent across a cut link
falls into the gap, as it does on a mesh before its routing protocol notices (OLSR's default
takes about 6 s), so TCP's own retransmissions carry a connection across a short outage.
"""

from __future__ import annotations

import json
import os
import secrets
import time
from collections.abc import Sequence
from pathlib import Path

from couav.errors import ValidationError
from couav.mesh import net, state
from couav.mesh.state import MeshState
from couav.mesh.topology import PREFIX_LEN, Topology, address
from couav.transport.deployment import bus_config_from_file

LEASE_MS = 3000
"""The mesh deployment's Zenoh lease: a host out of range is declared gone within 3 s."""
OPEN_TIMEOUT_MS = 3000
"""A handshake retried while a link was cut is given up after 3 s (Zenoh's default is 10 s,
which would then be the time to rejoin after a heal)."""


def deployment_toml(lease_ms: int = LEASE_MS) -> str:
    """The ``[bus]`` table of every couav process on the mesh: the same file on every host."""
    return f"""\
# A couav mesh deployment (docs/deployment.md): the same file on every host.
[bus]
mode = "peer"                        # agents reach each other without a router
listen = ["tcp/0.0.0.0:0#iface={net.BRIDGE}"]  # any free port, on the mesh interface only
rendezvous = "off"                   # no loopback rendezvous: peers meet on the mesh
multicast = true                     # scout the neighbours on the mesh interface ...
multicast_interface = "{net.BRIDGE}"       # ... and only there (TTL 1: one radio hop)
gossip = true                        # neighbours tell each other about hosts further away
lease_ms = {lease_ms}                      # a silent host is gone after this
keep_alive = 4
open_timeout_ms = {OPEN_TIMEOUT_MS}               # a handshake lost in a cut is retried after this
"""


class Mesh:
    """A mesh that is up (made by :meth:`up`, or found by :meth:`attach`)."""

    def __init__(self, st: MeshState, directory: Path, owner: bool) -> None:
        self._st = st
        self.dir = directory
        self.owner = owner
        self.topology = Topology(st.kind, tuple(st.hosts), tuple(tuple(x) for x in st.links))

    # ---- making and ending -----------------------------------------------------------------

    @classmethod
    def up(
        cls,
        topology: Topology,
        *,
        rate: str | int | None = None,
        run: str | None = None,
        state_dir: str | os.PathLike | None = None,
        lease_ms: int = LEASE_MS,
    ) -> Mesh:
        """Make the mesh (leftovers of crashed runs are removed first); this process owns it."""
        net.require_root()
        bits = net.parse_rate(f"{rate}bit" if isinstance(rate, int) else rate)
        run = run or secrets.token_hex(3)
        if not state.RUN_PATTERN.fullmatch(run):
            raise ValidationError(f"{run!r} must be 1-12 lower-case letters or digits", "run")
        directory = state.state_dir(state_dir)
        st = MeshState(
            run=run,
            kind=topology.kind,
            hosts=list(topology.hosts),
            links=[list(x) for x in topology.links],
            rate_bits=bits,
            owner_pid=os.getpid(),
            owner_start=state.process_start(os.getpid()),
            created=time.time(),
        )
        with state.locked(directory):
            state.sweep(directory)
            taken = state.read(run, directory)
            if taken is not None:
                raise net.MeshError(
                    f"a mesh named {run!r} is up already (owner pid "
                    f"{taken.owner_pid}): 'couav mesh down --run {run}' first"
                )
            state.write(st, directory)  # before anything is made: a crash leaves a full list
            mesh = cls(st, directory, owner=True)
            try:
                mesh._make()
                (directory / f"{run}.toml").write_text(deployment_toml(lease_ms))
                bus_config_from_file(mesh.deployment_file)  # the file couav reads is valid
                st.made = True
                state.write(st, directory)
            except BaseException:
                state.remove(st, directory)
                raise
        return mesh

    @classmethod
    def attach(cls, run: str | None = None, state_dir: str | os.PathLike | None = None) -> Mesh:
        """The running mesh ``run`` (or the only one) from its state file, to change or use."""
        directory = state.state_dir(state_dir)
        live = [r for r in state.runs(directory) if (s := state.read(r, directory)) and s.made]
        if run is None:
            if not live:
                raise net.MeshError("no mesh is up ('couav mesh up' makes one)")
            if len(live) > 1:
                raise net.MeshError(
                    f"{len(live)} meshes are up ({', '.join(live)}): say which with --run"
                )
            run = live[0]
        st = state.read(run, directory)
        if st is None or not st.made:
            raise net.MeshError(
                f"no mesh {run!r} is up" + (f" (up: {', '.join(live)})" if live else "")
            )
        return cls(st, directory, owner=False)

    def down(self) -> list[str]:
        """Remove the mesh: the processes still in it, its namespaces, links and state file."""
        with state.locked(self.dir):
            st = state.read(self.run, self.dir) or self._st
            return state.remove(st, self.dir)

    def __enter__(self) -> Mesh:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.owner:
            self.down()

    def _make(self) -> None:
        t = self.topology
        net.batch(None, (f"netns add {self.namespace(h)}" for h in t.hosts))
        for h in t.hosts:
            lines = [
                "link set lo up",
                f"link add {net.BRIDGE} type bridge",
                f"addr add {address(h)}/{PREFIX_LEN} dev {net.BRIDGE}",
                f"link set {net.BRIDGE} up",
            ]
            lines += [
                f"link add {net.port(b)} type veth peer name {net.port(a)} "
                f"netns {self.namespace(b)}"
                for a, b in t.links
                if a == h
            ]
            net.batch(self.namespace(h), lines)
        for h in t.hosts:
            ports = [net.port(n) for n in t.neighbours(h)]
            net.batch(
                self.namespace(h),
                [
                    line
                    for p in ports
                    for line in (
                        f"link set {p} master {net.BRIDGE}",
                        f"link set {p} type bridge_slave isolated on",
                        f"link set {p} up",
                    )
                ],
            )
            net.run(["ip", "netns", "exec", self.namespace(h), "sysctl", "-qw", *net.SYSCTLS])
            if self._st.rate_bits:
                net.batch(
                    self.namespace(h), (net.tbf_line(p, self._st.rate_bits) for p in ports), "tc"
                )
            net.batch(
                self.namespace(h),
                [
                    f"route add {address(d)}/32 via {address(via)} dev {net.BRIDGE} "
                    f"proto {net.ROUTE_PROTO}"
                    for d, via in t.routes(h).items()
                ],
            )

    # ---- names and places ------------------------------------------------------------------

    @property
    def run(self) -> str:
        return self._st.run

    @property
    def rate_bits(self) -> int | None:
        return self._st.rate_bits

    @property
    def deployment_file(self) -> Path:
        return self.dir / f"{self.run}.toml"

    def namespace(self, host: str) -> str:
        return state.namespace(self.run, self.topology.check_host(host))

    def address(self, host: str) -> str:
        return address(self.topology.check_host(host))

    def entered(self, host: str):
        """``with mesh.entered("gs"):`` this thread (and what it starts) in ``host``'s stack."""
        return net.entered(self.namespace(host))

    def argv(self, host: str, argv: Sequence[str]) -> list[str]:
        """``argv`` to run inside ``host``'s network stack (``ip netns exec``: it execs the
        program, so the pid a caller gets is the program's own)."""
        return ["ip", "netns", "exec", self.namespace(host), *argv]

    # ---- faults ----------------------------------------------------------------------------

    def down_links(self) -> list[tuple[str, str]]:
        """The links that are down now: cut, or touching an isolated host."""
        st = self._st
        cut = {tuple(x) for x in st.down}
        cut |= {link for link in self.topology.links if set(link) & set(st.isolated)}
        return sorted(cut)

    def cut(self, a: str, b: str) -> None:
        """Take the link a-b down, silently (both ends lose carrier; no socket is told)."""
        link = list(self.topology.check_link(a, b))
        self._change(lambda st: st.down.append(link) if link not in st.down else None)

    def heal(self, a: str | None = None, b: str | None = None) -> None:
        """Bring the link a-b up again; with no hosts, every cut link and isolated host."""
        if (a is None) != (b is None):
            raise ValidationError("heal takes two hosts (a link) or none (everything)", "link")
        if a is None:

            def change(st: MeshState) -> None:
                st.down.clear()
                st.isolated.clear()

            self._change(change)
            return
        link = list(self.topology.check_link(a, b))
        self._change(lambda st: st.down.remove(link) if link in st.down else None)

    def isolate(self, host: str) -> None:
        """Every link of ``host`` down (out of range of everyone)."""
        self.topology.check_host(host)
        self._change(lambda st: st.isolated.append(host) if host not in st.isolated else None)

    def rejoin(self, host: str) -> None:
        """Undo :meth:`isolate` (links cut one by one stay cut)."""
        self.topology.check_host(host)
        self._change(lambda st: st.isolated.remove(host) if host in st.isolated else None)

    def _change(self, edit) -> None:
        with state.locked(self.dir):
            st = state.read(self.run, self.dir)
            if st is None:
                raise net.MeshError(f"mesh {self.run!r} is no longer up")
            edit(st)
            self._st = st
            self._apply()
            state.write(st, self.dir)

    def _apply(self) -> None:
        """Make the kernel match the state: each port up or down."""
        down = set(self.down_links())
        t = self.topology
        for h in t.hosts:
            net.batch(
                self.namespace(h),
                [
                    f"link set {net.port(n)} {'down' if t.check_link(h, n) in down else 'up'}"
                    for n in t.neighbours(h)
                ],
            )

    # ---- measuring -------------------------------------------------------------------------

    def link_bytes(self) -> dict[tuple[str, str], int]:
        """Bytes each host has sent to each neighbour since the mesh came up: ``(a, b)`` is
        a -> b, counted at a's port toward b (what crossed the link, headers included)."""
        out: dict[tuple[str, str], int] = {}
        for h in self.topology.hosts:
            doc = json.loads(net.run(["ip", "-n", self.namespace(h), "-j", "-s", "link", "show"]))
            for dev in doc:
                name = dev.get("ifname", "")
                if name.startswith("p-"):
                    out[(h, name[2:])] = int(dev["stats64"]["tx"]["bytes"])
        return out

    def describe(self) -> str:
        """People's view: hosts, addresses, links and what is down."""
        down = set(self.down_links())
        rows = [
            f"mesh {self.run}: {self.topology.kind}, {len(self.topology.uavs)} UAVs, links "
            f"{net.format_rate(self.rate_bits)}; deployment file {self.deployment_file}"
        ]
        for h in self.topology.hosts:
            rows.append(f"  {h:<6} {address(h):<13} netns {self.namespace(h)}")
        for a, b in self.topology.links:
            rows.append(f"  link {a}-{b}{'  DOWN' if (a, b) in down else ''}")
        return "\n".join(rows)
