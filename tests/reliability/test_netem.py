"""bench/netem.py's relays on their own, against echo servers: the delay each way, the blackhole
(nothing arrives, the connection stays open), the heal, the process form, UDP loss."""

from __future__ import annotations

import json
import select
import socket
import threading
import time

import pytest

from bench import netem
from bench.netem import LossyUdpRelay, TcpRelay
from couav.supervise import Child

pytestmark = pytest.mark.timeout(60)

DELAY_S = 0.1
NETEM = netem.__file__  # run as a process


class Echo:
    """A TCP or UDP echo server on 127.0.0.1 (port 0), served by one thread until :meth:`close`."""

    def __init__(self, kind: int) -> None:
        self.server = socket.socket(socket.AF_INET, kind)
        self.server.bind(("127.0.0.1", 0))
        if kind == socket.SOCK_STREAM:
            self.server.listen(8)
        self.port = self.server.getsockname()[1]
        self.conns: list[socket.socket] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.server, *self.conns], [], [], 0.05)
            for s in ready:
                if s is self.server and s.type == socket.SOCK_STREAM:
                    self.conns.append(s.accept()[0])
                elif s is self.server:
                    data, addr = s.recvfrom(65536)
                    s.sendto(data, addr)
                else:
                    data = s.recv(65536)
                    if data:
                        s.sendall(data)
                    else:
                        self.conns.remove(s)
                        s.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        for s in [self.server, *self.conns]:
            s.close()


@pytest.fixture
def echo_tcp():
    e = Echo(socket.SOCK_STREAM)
    yield e
    e.close()


@pytest.fixture
def echo_udp():
    e = Echo(socket.SOCK_DGRAM)
    yield e
    e.close()


def recv_exactly(sock: socket.socket, n: int, timeout: float = 5.0) -> bytes:
    sock.settimeout(timeout)
    got = b""
    while len(got) < n:
        chunk = sock.recv(n - len(got))
        assert chunk, f"connection closed after {got!r}"
        got += chunk
    return got


def test_tcp_relay_delays_each_way_blackholes_when_cut_and_forwards_again_when_healed(echo_tcp):
    with (
        TcpRelay(echo_tcp.port, delay_s=DELAY_S).start() as relay,
        socket.create_connection(("127.0.0.1", relay.port), timeout=5) as c,
    ):
        t0 = time.monotonic()
        c.sendall(b"ping")
        assert recv_exactly(c, 4) == b"ping"
        assert time.monotonic() - t0 >= 2 * DELAY_S  # the delay is paid on the way out and back

        for i in range(5):  # chunks sent apart in time come back in the order sent
            c.sendall(b"%d," % i)
            time.sleep(0.01)
        assert recv_exactly(c, 10) == b"0,1,2,3,4,"

        relay.cut()
        c.sendall(b"lost")
        c.settimeout(4 * DELAY_S)
        with pytest.raises(
            socket.timeout
        ):  # nothing arrives, and the connection is not closed (b"")
            c.recv(64)
        assert relay.stats()["dropped_chunks"] >= 1
        assert relay.connections == 1

        relay.heal()
        assert relay.forwarded == 0
        c.sendall(b"back")
        assert (
            recv_exactly(c, 4) == b"back"
        )  # the same connection, and nothing of what the cut dropped
        assert relay.connections == 1 and relay.forwarded == 8
        stats = relay.stats()
        assert (
            stats["cut"] is False
            and stats["late_ms_median"] is not None
            and stats["late_ms_median"] >= 0
        )
    assert not any(
        t.name == "netem-tcp" for t in threading.enumerate()
    )  # close() joined its thread


def test_tcp_relay_process_prints_its_ports_and_answers_stats(echo_tcp):
    child = Child.python(
        NETEM,
        "tcp",
        "--target-port",
        str(echo_tcp.port),
        "--count",
        "2",
        "--delay-ms",
        str(DELAY_S * 1000),
    )
    try:
        ports = [int(p) for p in child.expect("ports ", 20)[len("ports ") :].split(",")]
        assert len(ports) == 2
        for port in ports:
            with socket.create_connection(("127.0.0.1", port), timeout=5) as c:
                t0 = time.monotonic()
                c.sendall(b"hello")
                assert recv_exactly(c, 5) == b"hello"
                assert time.monotonic() - t0 >= 2 * DELAY_S
        child.send("stats")
        stats = json.loads(child.expect("relay ", 10)[len("relay ") :])
        assert stats["connections"] == 2 and stats["chunks"] >= 4 and stats["bytes"] >= 20, stats
        assert stats["delay_ms"] == DELAY_S * 1000
    finally:
        assert child.stop() == 0  # stdin closed: a clean exit


def send_datagrams(relay: LossyUdpRelay, n: int, wait_s: float = 1.0) -> list[bytes]:
    """Send ``n`` datagrams through the relay; what came back within ``wait_s`` of the last one."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as c:
        c.bind(("127.0.0.1", 0))
        for i in range(n):
            c.sendto(b"d%d" % i, ("127.0.0.1", relay.port))
        got: list[bytes] = []
        deadline = time.monotonic() + wait_s
        while len(got) < n and (left := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select([c], [], [], left)
            if ready:
                got.append(c.recv(65536))
        return got


def test_udp_relay_loss_one_drops_every_datagram_and_loss_zero_delivers_every_one(echo_udp):
    n = 20
    with LossyUdpRelay(echo_udp.port, loss=1.0) as relay:
        assert send_datagrams(relay, n, wait_s=0.5) == []
        assert relay.dropped == {"up": n, "down": 0} and relay.sent == {"up": 0, "down": 0}
    with LossyUdpRelay(echo_udp.port, loss=0.0, delay_s=0.01) as relay:
        got = send_datagrams(relay, n)
        assert sorted(got) == sorted(b"d%d" % i for i in range(n))
        deadline = time.monotonic() + 2  # the relay counts a datagram just after queueing it
        while relay.sent["down"] < n and time.monotonic() < deadline:
            time.sleep(0.01)
        assert relay.dropped == {"up": 0, "down": 0} and relay.sent == {"up": n, "down": n}
        relay.blackout("down", 5.0)
        assert send_datagrams(relay, 3, wait_s=0.3) == []
        assert relay.dropped == {"up": 0, "down": 3}
        with pytest.raises(ValueError, match="sideways"):
            relay.blackout("sideways", 1.0)
