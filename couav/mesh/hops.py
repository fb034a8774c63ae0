"""How many links a host's packets crossed: read from their IP TTL where they arrive.

Every Linux host sends with TTL 64 and every host that forwards a packet takes one off, so a
packet from ``src`` that arrives with TTL 62 was forwarded twice: it crossed three links. Run
in the receiving host's namespace (``couav mesh exec gs -- python -m couav.mesh.hops --from
10.42.0.3``), it captures on the mesh interface (a packet socket: root) and prints one JSON
line: the TTLs seen, the protocols, and the hop count. What it counts is the traffic that is
there, couav's own Zenoh segments included, not a probe of its own.
"""

from __future__ import annotations

import argparse
import collections
import json
import select
import socket
import struct
import sys
import time

DEFAULT_TTL = 64
ETH_P_IP = 0x0800
PROTOCOLS = {1: "icmp", 6: "tcp", 17: "udp"}


def capture(src: str, count: int, timeout: float, interface: str = "mesh0") -> dict:
    """The TTL, protocol and ports of up to ``count`` IPv4 packets from ``src`` on
    ``interface``, within ``timeout`` seconds."""
    want = socket.inet_aton(src)
    seen: list[tuple[int, str, int | None]] = []
    with socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(ETH_P_IP)) as s:
        s.bind((interface, ETH_P_IP))
        deadline = time.monotonic() + timeout
        while len(seen) < count and (left := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select([s], [], [], left)
            if not ready:
                break
            data, addr = s.recvfrom(65535)
            if addr[2] == socket.PACKET_OUTGOING or len(data) < 20 or data[12:16] != want:
                continue
            proto = data[9]
            ihl = (data[0] & 0x0F) * 4
            sport = struct.unpack("!H", data[ihl : ihl + 2])[0] if proto in (6, 17) else None
            seen.append((data[8], PROTOCOLS.get(proto, str(proto)), sport))
    ttls = collections.Counter(t for t, _, _ in seen)
    ttl = ttls.most_common(1)[0][0] if ttls else None
    return {
        "from": src,
        "packets": len(seen),
        "ttl": ttl,
        "ttls": dict(ttls),
        "hops": None if ttl is None else DEFAULT_TTL - ttl + 1,
        "protocols": dict(collections.Counter(p for _, p, _ in seen)),
        "source_ports": sorted({p for _, _, p in seen if p is not None}),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="src", required=True, help="the sender's mesh address")
    ap.add_argument("--count", type=int, default=20)
    ap.add_argument("--timeout", type=float, default=10.0)
    ap.add_argument("--interface", default="mesh0")
    args = ap.parse_args(argv)
    print("capturing", flush=True)
    print(json.dumps(capture(args.src, args.count, args.timeout, args.interface)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
