"""A lossy, delaying UDP relay between two Zenoh endpoints on 127.0.0.1.

The stand-in for ``tc qdisc ... netem loss/delay`` where the kernel has no netem (this
container: "Specified qdisc kind is unknown"). Zenoh over ``udp/`` endpoints does not
retransmit, so a datagram dropped here is a message lost, as on a radio link; whatever
must arrive has to be retried by couav itself.
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time


class LossyUdpRelay:
    """Clients send to :attr:`port`; each client gets its own upstream socket to ``target_port``.
    Every datagram, in either direction, is dropped with probability ``loss`` and otherwise
    delivered ``delay_s`` (+ up to ``jitter_s``) later. :meth:`blackout` drops all of one
    direction for a while (a burst, so that a test can be sure a given message is lost)."""

    def __init__(self, target_port: int, loss: float = 0.0, delay_s: float = 0.0, jitter_s: float = 0.0,
                 seed: int = 1) -> None:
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
        self._threads = [threading.Thread(target=self._receive, daemon=True),
                         threading.Thread(target=self._deliver, daemon=True)]
        for t in self._threads:
            t.start()

    def blackout(self, direction: str, seconds: float) -> None:
        """Drop every datagram going ``up`` (client to target) or ``down`` for ``seconds``."""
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

    def __enter__(self) -> "LossyUdpRelay":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
