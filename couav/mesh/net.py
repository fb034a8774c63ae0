"""The kernel side of a mesh: ``ip`` and ``tc`` run as subprocesses, nothing else.

One host is one network namespace with one mesh interface, ``mesh0``: a bridge that holds the
host's address and one port per link (a veth pair between two namespaces). Every port is
*isolated*, so a frame that comes in on one link is never bridged out on another: a host hears
its neighbours, and only them, like a radio. Broadcast and multicast reach exactly the
neighbours (Zenoh's multicast scouting finds them), and a host two links away is reached only
through IP forwarding by the host between, by the routes this module installs (what OLSR or
batman-adv would do on a real mesh). ICMP redirects are off: the forwarder sends a packet back
out of the interface it came in on, which is normal on a one-interface mesh, and a redirect
would tell the sender to try a direct path that does not exist.
"""

from __future__ import annotations

import ctypes
import os
import re
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager

from couav.errors import CouavError, ValidationError

BRIDGE = "mesh0"
"""Every host's one mesh interface (the name the deployment file's multicast scouting names)."""
ROUTE_PROTO = "static"
"""The routes the mesh installs carry this protocol (``ip route show proto static``)."""
SYSCTLS = (
    "net.ipv4.ip_forward=1",
    "net.ipv4.conf.all.send_redirects=0",
    "net.ipv4.conf.default.send_redirects=0",
    f"net.ipv4.conf.{BRIDGE}.send_redirects=0",
    "net.ipv4.conf.all.accept_redirects=0",
    f"net.ipv4.conf.{BRIDGE}.accept_redirects=0",
)
TBF_LATENCY_MS = 200
"""How long a frame may wait in a capped link's queue before tbf drops it (a radio's queue)."""


class MeshError(CouavError):
    """A mesh could not be made, changed or removed; the message names what failed."""


NEEDS_ROOT = (
    "couav mesh needs root (CAP_SYS_ADMIN and CAP_NET_ADMIN): it makes network namespaces, "
    "veth pairs and bridges with 'ip' and caps links with 'tc'; run it as root (sudo)"
)


CAP_NET_ADMIN, CAP_SYS_ADMIN = 12, 21


def has_capabilities() -> bool:
    """Does this process hold CAP_SYS_ADMIN (mounting a namespace) and CAP_NET_ADMIN (links)?

    Asked of the kernel (``CapEff``), not of the user id: root with the capabilities dropped
    (a container, ``setpriv``) cannot make a mesh either."""
    try:
        with open("/proc/self/status") as f:
            eff = next(int(line.split()[1], 16) for line in f if line.startswith("CapEff:"))
    except (OSError, StopIteration, ValueError):
        return os.geteuid() == 0
    return all(eff >> bit & 1 for bit in (CAP_NET_ADMIN, CAP_SYS_ADMIN))


def require_root() -> None:
    """Raise the one-line explanation unless this process may make namespaces."""
    if not has_capabilities():
        raise MeshError(NEEDS_ROOT)
    for tool in ("ip", "tc"):
        if shutil.which(tool) is None:
            raise MeshError(f"couav mesh needs the '{tool}' program (iproute2), not found on PATH")


def port(peer: str) -> str:
    """The name of the port toward ``peer`` (at most 15 characters, the kernel's limit)."""
    return f"p-{peer}"


# ---- running ip and tc -------------------------------------------------------------------------


def run(argv: Sequence[str], stdin: str | None = None, check: bool = True) -> str:
    """Run one command; a failure is a :class:`MeshError` that shows the command and its stderr."""
    try:
        done = subprocess.run(list(argv), input=stdin, capture_output=True, text=True, timeout=60)
    except FileNotFoundError:
        raise MeshError(f"{argv[0]}: not found (iproute2 is needed)") from None
    except subprocess.TimeoutExpired:
        raise MeshError(f"'{' '.join(argv)}' did not finish within 60 s") from None
    if check and done.returncode != 0:
        what = " ".join(argv) + (f" < {stdin.strip().splitlines()[0]} ..." if stdin else "")
        raise MeshError(f"'{what}' failed: {done.stderr.strip() or done.stdout.strip()}")
    return done.stdout


def batch(ns: str | None, lines: Iterable[str], tool: str = "ip") -> None:
    """Many ``ip``/``tc`` commands in one process (``-batch``), in namespace ``ns`` if given."""
    text = "".join(f"{line}\n" for line in lines)
    if not text:
        return
    argv = [tool] + (["-n", ns] if ns else []) + ["-batch", "-"]
    run(argv, stdin=text)


def namespaces() -> list[str]:
    """The names of the network namespaces that ``ip netns`` knows now."""
    out = run(["ip", "netns", "list"], check=False)
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def pids_in(ns: str) -> list[int]:
    out = run(["ip", "netns", "pids", ns], check=False)
    return [int(p) for p in out.split() if p.isdigit()]


def stop_processes(ns: str, grace_s: float = 3.0) -> list[int]:
    """SIGTERM, then SIGKILL, each process still inside ``ns`` (by its pid); returns the pids.

    The processes of a mesh's namespace are the ones its owner started there; they are normally
    gone by the time the mesh comes down, and this catches what a crash left behind.
    """
    pids = [p for p in pids_in(ns) if p != os.getpid()]
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for p in pids:
            try:
                os.kill(p, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline and any(_exists(p) for p in pids):
            time.sleep(0.05)
        if not any(_exists(p) for p in pids):
            break
    return pids


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie child of ours still answers: it is gone for every purpose here
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


# ---- entering a host -------------------------------------------------------------------------

CLONE_NEWNET = 0x40000000


def _setns(fd: int) -> None:
    if hasattr(os, "setns"):  # Python 3.12
        os.setns(fd, CLONE_NEWNET)
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.setns(fd, CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise MeshError(f"cannot enter a network namespace: {os.strerror(err)}")


@contextmanager
def entered(ns: str) -> Iterator[None]:
    """Run the calling thread in network namespace ``ns`` for the block.

    Every socket this thread opens in the block, every thread it starts (Zenoh's runtime) and
    every process it starts lives in that host's network stack, as a process started there
    would. Threads that were running before (numpy's workers) stay where they were: none of them
    opens a socket. The thread's own namespace is restored at the end.

    Zenoh's runtime is one set of threads for the whole process, started by its first session
    and opening the sockets of every later one: open every Zenoh session of a process in one
    network stack (the demo opens all of its own in the ground station's).
    """
    own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    try:
        try:
            target = os.open(f"/run/netns/{ns}", os.O_RDONLY)
        except FileNotFoundError:
            raise MeshError(f"network namespace {ns} does not exist") from None
        try:
            _setns(target)
        finally:
            os.close(target)
        try:
            yield
        finally:
            _setns(own)
    finally:
        os.close(own)


class PortForward:
    """A TCP port of this host that leads to a port inside a mesh host (the ground station's
    monitor page, from the browser of the machine the mesh runs on).

    The listening socket is made at once, in the caller's network stack; each connection it
    accepts is joined to ``127.0.0.1:<target>`` opened from inside namespace ``ns``.
    """

    def __init__(self, host: str, port: int) -> None:
        self._server = socket.create_server((host, port), reuse_port=False)
        self.address = self._server.getsockname()[:2]
        self._stop = threading.Event()

    def start(self, ns: str, target_port: int) -> None:
        threading.Thread(
            target=self._serve, args=(ns, target_port), name="port-forward", daemon=True
        ).start()

    def _serve(self, ns: str, target_port: int) -> None:
        with entered(ns):  # sockets this thread opens are the namespace's
            while not self._stop.is_set():
                try:
                    client, _ = self._server.accept()
                except OSError:  # closed
                    return
                try:
                    inner = socket.create_connection(("127.0.0.1", target_port), timeout=5)
                except OSError:
                    client.close()
                    continue
                inner.settimeout(None)
                for a, b in ((client, inner), (inner, client)):
                    threading.Thread(target=_pump, args=(a, b), daemon=True).start()

    def close(self) -> None:
        self._stop.set()
        self._server.close()


def _pump(src: socket.socket, dst: socket.socket) -> None:
    try:
        while data := src.recv(65536):
            dst.sendall(data)
    except OSError:
        pass
    finally:
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()


# ---- rates -------------------------------------------------------------------------------------

_RATE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(bit|kbit|mbit|gbit)\s*$", re.IGNORECASE)
_UNIT = {"bit": 1, "kbit": 1_000, "mbit": 1_000_000, "gbit": 1_000_000_000}


def parse_rate(text: str | int | None) -> int | None:
    """``2mbit`` -> 2_000_000 bits/s (``bit``, ``kbit``, ``mbit``, ``gbit``; bits, as tc counts
    them, never tc's ambiguous ``bps``, which means bytes); None for no cap."""
    if text is None or text == "" or text == "none":
        return None
    m = _RATE.match(str(text))
    if not m:
        raise ValidationError(
            f"{text!r} is not a rate like 2mbit, 500kbit (bit, kbit, mbit, gbit)", "rate"
        )
    bits = int(float(m.group(1)) * _UNIT[m.group(2).lower()])
    if not 8_000 <= bits <= 10_000_000_000:
        raise ValidationError(f"{text!r}: a link rate must be between 8kbit and 10gbit", "rate")
    return bits


def format_rate(bits: int | None) -> str:
    if bits is None:
        return "uncapped"
    for unit, size in (("gbit", 10**9), ("mbit", 10**6), ("kbit", 10**3)):
        if bits >= size:
            return f"{bits / size:g}{unit}"
    return f"{bits}bit"


def tbf_line(dev: str, bits: int) -> str:
    """``tc`` batch line capping ``dev``'s egress at ``bits``/s with a token bucket.

    The bucket holds 10 ms at the rate (at least two full frames), so a burst the size of one
    Zenoh batch passes at once, as on a radio with its own buffer.
    """
    burst = max(2 * 1514, bits // 8 // 100)
    return (
        f"qdisc replace dev {dev} root tbf rate {bits}bit burst {burst} latency {TBF_LATENCY_MS}ms"
    )
