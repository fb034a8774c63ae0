"""netem on loopback: relays that give a 127.0.0.1 link what a radio link has (latency, loss, a
partition).

This kernel has no sch_netem (``tc qdisc add dev lo root netem ...``: "Specified qdisc kind is
unknown"), so the benches and tests put one of these relays on the only path between two ends:

- :class:`TcpRelay`: TCP, a fixed delay each way (a FIFO per direction: order kept, back pressure
  through a bounded queue), :meth:`TcpRelay.cut` / :meth:`TcpRelay.heal` (a blackhole: bytes read
  and dropped, connections kept open, a silent partition that only a lease detects), counters and
  :meth:`TcpRelay.stats`. One asyncio implementation, run either in-process on a loop of its own in
  a background thread (:meth:`TcpRelay.start`; bench/reliability.py's partition) or as a process
  serving many ports (bench/sync.py ``--link-delay-ms``)::

      python bench/netem.py tcp --target-port 7448 --count 21 --delay-ms 5

  which prints ``ports P1,P2,...`` (its own ports, 127.0.0.1, port 0: never a taken one; every
  connection accepted on one is relayed to ``--target-port``), answers a ``stats`` line on stdin
  with ``relay {json}`` and runs until its stdin closes.
- :class:`LossyUdpRelay`: UDP, each datagram dropped with a probability or delayed (+ jitter), and
  blackouts of one direction (tests/reliability/test_lossy_link.py: Zenoh over ``udp/`` does not
  retransmit, so a datagram dropped here is a message lost, as on a radio link).
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import heapq
import json
import random
import select
import socket
import statistics
import sys
import threading
import time

QUEUE_CHUNKS = 256  # per direction; at most this many chunks of at most READ_BYTES are held
READ_BYTES = 65536
LATENESS_KEPT = 200_000  # the most recent chunks whose lateness is kept for the statistics
CONNECT_TIMEOUT_S = 5.0


class TcpRelay:
    """Every connection accepted on one of :attr:`ports` is relayed to ``target_port``.

    Each direction is a FIFO: a chunk read at time t is written at t + ``delay_s`` (no chunk
    overtakes another) through a bounded queue (a full queue stops the reading side: back pressure,
    not unbounded memory). While :meth:`cut`, a chunk read, or due to be written, is dropped; the
    connections stay open (a side that closes its end still closes the relayed connection, as a
    lease expiry does). Lateness is how long after its due time a chunk was written (asyncio's epoll
    timer rounds up to the millisecond: a chunk is held for the delay plus that lateness).
    """

    def __init__(self, target_port: int, delay_s: float = 0.0) -> None:
        if not 0 < target_port < 65536 or not 0 <= delay_s <= 10.0:
            raise ValueError(
                f"TcpRelay: target_port {target_port!r} not in 1..65535 "
                f"or delay_s {delay_s!r} not in 0..10"
            )
        self.target_port = target_port
        self.delay_s = delay_s
        self.ports: list[int] = []
        self.lateness_s: collections.deque[float] = collections.deque(maxlen=LATENESS_KEPT)
        self.connections = 0  # accepted and connected to the target, since the start
        self.chunks = 0  # written, since the start
        self.bytes = 0
        self.forwarded = 0  # bytes written since the last heal()
        self.dropped_chunks = 0  # blackholed by a cut
        self.dropped_bytes = 0
        self._cut = False
        self._open: set[asyncio.Task] = set()
        self._servers: list[asyncio.Server] = []
        self._loop: asyncio.AbstractEventLoop | None = None  # start(): the background thread's loop
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        """The first (for a relay of one port: the) port to connect to."""
        return self.ports[0]

    # ---- the partition ---------------------------------------------------------------------

    def cut(self) -> None:
        """Blackhole both directions: bytes are read and dropped, the connections stay open."""
        self._cut = True

    def heal(self) -> None:
        """Forward again (what a lease closed during the cut, the peers' connect retries open
        anew)."""
        self.forwarded = 0
        self._cut = False

    # ---- serving (on whichever loop runs it) -------------------------------------------------

    async def listen(self, count: int = 1) -> list[int]:
        """Open ``count`` ports of its own (127.0.0.1, port 0); returns them (also
        :attr:`ports`)."""
        for _ in range(count):
            server = await asyncio.start_server(self._serve_one, "127.0.0.1", 0)
            self._servers.append(server)
            self.ports.append(server.sockets[0].getsockname()[1])
        return self.ports

    async def aclose(self) -> None:
        """Stop listening and end every connection still open (each task ends normally, not
        cancelled)."""
        for server in self._servers:
            server.close()
        for task in self._open:
            task.cancel()
        await asyncio.gather(*self._open, return_exceptions=True)
        for server in self._servers:
            await server.wait_closed()

    async def _serve_one(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """One accepted connection: open its twin to the target and pump both ways."""
        task = asyncio.current_task()
        assert task is not None
        self._open.add(task)
        up_writer = None
        try:
            up_reader, up_writer = await asyncio.wait_for(
                asyncio.open_connection("127.0.0.1", self.target_port), CONNECT_TIMEOUT_S
            )
            self.connections += 1
            await asyncio.gather(
                self._pipe(reader, up_writer), self._pipe(up_reader, writer), return_exceptions=True
            )
        except (TimeoutError, OSError, asyncio.CancelledError):  # refused, or the relay is closing
            pass
        finally:
            for w in (writer, up_writer):
                if w is not None:
                    w.close()
                    try:
                        await w.wait_closed()
                    except (OSError, asyncio.CancelledError):
                        pass
            self._open.discard(task)

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[tuple[float, bytes] | None] = asyncio.Queue(QUEUE_CHUNKS)

        async def read_side() -> None:
            try:
                while data := await reader.read(READ_BYTES):  # ends at EOF or a reset
                    if self._cut:
                        self._drop(data)
                    else:
                        await queue.put((loop.time() + self.delay_s, data))
            except (ConnectionError, OSError):
                pass
            await queue.put(None)  # not when cancelled: then nobody is left to read it

        async def write_side() -> None:
            while (item := await queue.get()) is not None:  # ends with the read side's None
                due, data = item
                wait = due - loop.time()
                if wait > 0:
                    await asyncio.sleep(wait)
                if self._cut:
                    self._drop(data)
                    continue
                self.lateness_s.append(loop.time() - due)
                self.chunks += 1
                self.bytes += len(data)
                self.forwarded += len(data)
                writer.write(data)
                await writer.drain()
            if writer.can_write_eof():
                writer.write_eof()

        reading = asyncio.ensure_future(read_side())
        try:
            await write_side()
        except (ConnectionError, OSError):
            pass
        finally:
            reading.cancel()
            await asyncio.gather(reading, return_exceptions=True)
            writer.close()

    def _drop(self, data: bytes) -> None:
        self.dropped_chunks += 1
        self.dropped_bytes += len(data)

    def stats(self) -> dict[str, float | int | bool | None]:
        late = sorted(self.lateness_s)
        pick = (
            (lambda q: round(late[min(len(late) - 1, int(q * len(late)))] * 1e3, 3))
            if late
            else (lambda q: None)
        )
        return {
            "delay_ms": self.delay_s * 1e3,
            "connections": self.connections,
            "chunks": self.chunks,
            "bytes": self.bytes,
            "cut": self._cut,
            "dropped_chunks": self.dropped_chunks,
            "dropped_bytes": self.dropped_bytes,
            "late_ms_median": round(statistics.median(late) * 1e3, 3) if late else None,
            "late_ms_p90": pick(0.9),
            "late_ms_p99": pick(0.99),
            "late_ms_max": pick(1.0),
        }

    # ---- in-process: a loop of its own in a background thread -------------------------------

    def start(self, count: int = 1, timeout: float = 10.0) -> TcpRelay:
        """Serve from a background thread's event loop (for a caller with no loop, or its own);
        returns once listening. :meth:`close` stops it."""
        if self._loop is not None:
            raise RuntimeError(f"TcpRelay to port {self.target_port} already started")
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(
            target=self._loop.run_forever, name="netem-tcp", daemon=True
        )
        self._thread.start()
        try:
            asyncio.run_coroutine_threadsafe(self.listen(count), self._loop).result(timeout)
        except BaseException:
            self.close(timeout)
            raise
        return self

    def close(self, timeout: float = 10.0) -> None:
        """Stop a :meth:`start`-ed relay: every connection closed, the thread joined, the loop
        closed."""
        loop, thread = self._loop, self._thread
        if loop is None or thread is None:
            return
        self._loop = self._thread = None
        try:
            asyncio.run_coroutine_threadsafe(self.aclose(), loop).result(timeout)
        finally:
            loop.call_soon_threadsafe(loop.stop)
            thread.join(timeout)
            if not thread.is_alive():
                loop.close()

    def __enter__(self) -> TcpRelay:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


async def serve_tcp(target_port: int, count: int, delay_ms: float) -> None:
    """The process: ``ports ...`` on stdout, ``stats`` answered, until stdin closes."""
    relay = TcpRelay(target_port, delay_ms / 1000.0)
    ports = await relay.listen(count)
    print("ports " + ",".join(map(str, ports)), flush=True)
    loop = asyncio.get_running_loop()
    while line := await loop.run_in_executor(None, sys.stdin.readline):  # ends when stdin closes
        if line.strip() == "stats":
            print("relay " + json.dumps(relay.stats()), flush=True)
    await relay.aclose()


class LossyUdpRelay:
    """Clients send to :attr:`port`; each client gets its own upstream socket to ``target_port``.
    Every datagram, in either direction, is dropped with probability ``loss`` and otherwise
    delivered ``delay_s`` (+ up to ``jitter_s``) later. :meth:`blackout` drops all of one
    direction for a while (a burst, so that a test can be sure a given message is lost).
    :attr:`sent` and :attr:`dropped` count datagrams per direction (``up``: client to target)."""

    def __init__(
        self,
        target_port: int,
        loss: float = 0.0,
        delay_s: float = 0.0,
        jitter_s: float = 0.0,
        seed: int = 1,
    ) -> None:
        self.target = ("127.0.0.1", target_port)
        self.loss, self.delay_s, self.jitter_s = loss, delay_s, jitter_s
        self._rng = random.Random(seed)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.port = self.front.getsockname()[1]
        self._up: dict[tuple, socket.socket] = {}  # client address -> its upstream socket
        self._client_of: dict[socket.socket, tuple] = {}
        self._queue: list[tuple[float, int, socket.socket, bytes, tuple]] = []
        self._n = 0
        self._cv = threading.Condition()
        self._blackout = {"up": 0.0, "down": 0.0}  # direction -> monotonic time the blackout ends
        self.sent = {"up": 0, "down": 0}
        self.dropped = {"up": 0, "down": 0}
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._receive, daemon=True),
            threading.Thread(target=self._deliver, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def blackout(self, direction: str, seconds: float) -> None:
        """Drop every datagram going ``up`` (client to target) or ``down`` for ``seconds``."""
        if direction not in self._blackout:
            raise ValueError(
                f"LossyUdpRelay.blackout: direction {direction!r} is not 'up' or 'down'"
            )
        self._blackout[direction] = time.monotonic() + seconds

    def _receive(self) -> None:
        while not self._stop.is_set():
            socks = [self.front, *self._client_of]
            try:
                ready, _, _ = select.select(socks, [], [], 0.1)
            except (OSError, ValueError):
                continue
            for s in ready:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                if s is self.front:
                    up = self._up.get(addr)
                    if up is None:
                        up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                        up.bind(("127.0.0.1", 0))
                        self._up[addr], self._client_of[up] = up, addr
                    self._forward("up", up, data, self.target)
                else:
                    self._forward("down", self.front, data, self._client_of[s])

    def _forward(self, direction: str, via: socket.socket, data: bytes, to: tuple) -> None:
        if time.monotonic() < self._blackout[direction] or self._rng.random() < self.loss:
            self.dropped[direction] += 1
            return
        at = time.monotonic() + self.delay_s + self._rng.random() * self.jitter_s
        with self._cv:
            self._n += 1
            heapq.heappush(self._queue, (at, self._n, via, data, to))
            self._cv.notify()
        self.sent[direction] += 1

    def _deliver(self) -> None:
        while not self._stop.is_set():
            with self._cv:
                if not self._queue:
                    self._cv.wait(0.1)
                    continue
                at = self._queue[0][0]
                now = time.monotonic()
                if at > now:
                    self._cv.wait(at - now)
                    continue
                _, _, via, data, to = heapq.heappop(self._queue)
            try:
                via.sendto(data, to)
            except OSError:
                pass

    def close(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        for t in self._threads:
            t.join(2)
        for s in [self.front, *self._client_of]:
            s.close()

    def __enter__(self) -> LossyUdpRelay:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="kind", required=True)
    tcp = sub.add_parser("tcp", help="a delaying TCP relay serving --count ports (stats on stdin)")
    tcp.add_argument("--target-port", type=int, required=True)
    tcp.add_argument("--count", type=int, required=True)
    tcp.add_argument("--delay-ms", type=float, required=True)
    a = ap.parse_args()
    bad = [
        f"{name} {value:g} is not in {lo}..{hi}"
        for name, value, lo, hi in (
            ("--target-port", a.target_port, 1, 65535),
            ("--count", a.count, 1, 1000),
            ("--delay-ms", a.delay_ms, 0, 10_000),
        )
        if not lo <= value <= hi
    ]
    if bad:
        tcp.error("; ".join(bad))
    asyncio.run(serve_tcp(a.target_port, a.count, a.delay_ms))


if __name__ == "__main__":
    main()
