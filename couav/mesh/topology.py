"""Which host reaches which: the mesh's hosts, its links and the shortest paths over them.

Pure computation (no ``ip``, no sockets), so that what a mesh will look like can be checked
before anything is made. The hosts are the ground station ``gs`` and ``uav1`` .. ``uavN``; each
has one mesh address on ``10.42.0.0/24`` (``uavK`` is ``10.42.0.K``, ``gs`` is
``10.42.0.254``), as every node of a mesh Wi-Fi holds one address on one interface.
"""

from __future__ import annotations

import re
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

from couav.errors import Problem, ValidationError, number_or_problem

GS = "gs"
SUBNET = "10.42.0.0/24"
PREFIX_LEN = 24
GS_ADDRESS = "10.42.0.254"
MAX_UAVS = 250
KINDS = ("full", "star", "line")
_UAV = re.compile(r"uav([1-9][0-9]{0,2})")


def address(host: str) -> str:
    """The host's mesh address: ``uavK`` is ``10.42.0.K``, the ground station ``10.42.0.254``."""
    if host == GS:
        return GS_ADDRESS
    m = _UAV.fullmatch(host)
    if not m or int(m.group(1)) > MAX_UAVS:
        raise ValidationError(f"{host!r} is not a mesh host (gs or uav1..uav{MAX_UAVS})", "host")
    return f"10.42.0.{int(m.group(1))}"


def _uav_number(host: str) -> int:
    return 0 if host == GS else int(host[3:])


@dataclass(frozen=True)
class Topology:
    """The hosts (``gs`` first, then the UAVs in order) and the undirected links between them."""

    kind: str
    hosts: tuple[str, ...]
    links: tuple[tuple[str, str], ...]

    # ---- constructors --------------------------------------------------------------------

    @classmethod
    def build(cls, kind: str, uavs: int | None = None) -> Topology:
        """``full``, ``star`` or ``line`` of ``uavs`` UAVs, or an edge list (``gs-uav1,uav1-uav2``)
        whose hosts are the ones it names (``uavs``, if given, must agree)."""
        if not isinstance(kind, str) or not kind.strip():
            raise ValidationError(
                "must be full, star, line or an edge list like gs-uav1,uav1-uav2", "topology"
            )
        kind = kind.strip()
        if kind not in KINDS and "-" not in kind:
            raise ValidationError(
                f"{kind!r} is not full, star, line or an edge list like gs-uav1,uav1-uav2",
                "topology",
            )
        if kind not in KINDS:
            return cls.from_edges(kind, uavs)
        if uavs is None:
            raise ValidationError(f"a {kind} mesh needs its number of UAVs", "uavs")
        problems: list[Problem] = []
        n = number_or_problem(uavs, "uavs", problems, lo=1, hi=MAX_UAVS, integer=True)
        if problems:
            raise ValidationError(problems)
        ids = [f"uav{k}" for k in range(1, int(n) + 1)]
        if kind == "full":
            everyone = [GS, *ids]
            links = [(a, b) for i, a in enumerate(everyone) for b in everyone[i + 1 :]]
        elif kind == "star":
            links = [(GS, u) for u in ids]
        else:  # line: gs - uav1 - uav2 - ... - uavN
            chain = [GS, *ids]
            links = list(zip(chain, chain[1:]))
        return cls(kind, (GS, *ids), tuple(links))

    @classmethod
    def from_edges(cls, text: str, uavs: int | None = None) -> Topology:
        """An edge list ``a-b,b-c`` of hosts named ``gs`` / ``uavK``: every problem reported."""
        problems: list[Problem] = []
        links: list[tuple[str, str]] = []
        for i, part in enumerate(p.strip() for p in text.split(",")):
            ends = [e.strip() for e in part.split("-")]
            if len(ends) != 2 or not all(ends):
                problems.append(Problem(f"topology[{i}]", f"{part!r} is not a link like gs-uav1"))
                continue
            bad = [e for e in ends if not _is_host(e)]
            if bad:
                problems.append(Problem(f"topology[{i}]", f"{bad[0]!r} is not a host (gs or uavK)"))
                continue
            if ends[0] == ends[1]:
                problems.append(Problem(f"topology[{i}]", f"{part!r} links a host to itself"))
                continue
            link = _pair(*ends)
            if link in links:
                problems.append(Problem(f"topology[{i}]", f"{part!r} is given twice"))
                continue
            links.append(link)
        named = {h for link in links for h in link}
        if links and GS not in named:
            problems.append(Problem("topology", "no link reaches the ground station gs"))
        hosts = tuple(sorted(named, key=_uav_number))
        if uavs is not None and not problems and len(hosts) - 1 != uavs:
            problems.append(
                Problem("uavs", f"the edge list names {len(hosts) - 1} UAVs, --uavs says {uavs}")
            )
        if problems:
            raise ValidationError(problems)
        if not links:
            raise ValidationError("an edge list needs at least one link", "topology")
        topo = cls("edges", hosts, tuple(links))
        cut_off = [h for h in hosts if topo.path(GS, h) is None]
        if cut_off:
            raise ValidationError(
                f"{', '.join(cut_off)} cannot reach gs: the graph is not connected", "topology"
            )
        return topo

    # ---- questions -----------------------------------------------------------------------

    @property
    def uavs(self) -> tuple[str, ...]:
        return tuple(h for h in self.hosts if h != GS)

    def check_host(self, host: str) -> str:
        if host not in self.hosts:
            raise ValidationError(
                f"{host!r} is not a host of this mesh ({', '.join(self.hosts)})", "host"
            )
        return host

    def check_link(self, a: str, b: str) -> tuple[str, str]:
        self.check_host(a)
        self.check_host(b)
        link = _pair(a, b)
        if link not in self.links:
            raise ValidationError(f"there is no link {a}-{b} in this mesh", "link")
        return link

    def neighbours(self, host: str, down: Iterable[tuple[str, str]] = ()) -> list[str]:
        """Hosts one link away over the links that are up."""
        cut = {_pair(*d) for d in down}
        out = []
        for a, b in self.links:
            if (a, b) in cut:
                continue
            if a == host:
                out.append(b)
            elif b == host:
                out.append(a)
        return sorted(out, key=_uav_number)

    def path(self, src: str, dst: str, down: Iterable[tuple[str, str]] = ()) -> list[str] | None:
        """A shortest path ``[src, ..., dst]`` over the links that are up, or None."""
        down = list(down)
        prev: dict[str, str | None] = {src: None}
        queue = deque([src])
        while queue:
            h = queue.popleft()
            if h == dst:
                out = [h]
                while (p := prev[out[-1]]) is not None:
                    out.append(p)
                return out[::-1]
            for n in self.neighbours(h, down):
                if n not in prev:
                    prev[n] = h
                    queue.append(n)
        return None

    def hops(self, src: str, dst: str, down: Iterable[tuple[str, str]] = ()) -> int | None:
        """Links crossed from ``src`` to ``dst`` (1 for neighbours), None when unreachable."""
        p = self.path(src, dst, down)
        return None if p is None else len(p) - 1

    def routes(self, host: str, down: Iterable[tuple[str, str]] = ()) -> dict[str, str]:
        """``{destination: next hop}`` for every host this one reaches only through another."""
        down = list(down)
        out = {}
        for dst in self.hosts:
            p = self.path(host, dst, down)
            if p is not None and len(p) > 2:
                out[dst] = p[1]
        return out


def _is_host(name: str) -> bool:
    if name == GS:
        return True
    m = _UAV.fullmatch(name)
    return bool(m) and int(m.group(1)) <= MAX_UAVS


def _pair(a: str, b: str) -> tuple[str, str]:
    """A link's canonical form: the ground station first, else the lower UAV number."""
    return (a, b) if _uav_number(a) < _uav_number(b) else (b, a)
