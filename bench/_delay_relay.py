"""A TCP relay that delays every chunk by a fixed time each way: a radio link's latency on loopback.

``bench/sync.py --link-delay-ms`` puts one of these between every process and the Zenoh router,
so that each process-router leg costs what a radio hop costs. One process serves every leg: it
listens on ``--count`` ports of its own (127.0.0.1, port 0, so never a taken one) and prints them
as ``ports P1,P2,...``; each connection accepted on a port is relayed to ``--target-port``.

Each direction is a FIFO: a chunk read at time t is written at t + delay (order kept, no chunk
overtakes another), through a bounded queue (a full queue stops the reading side: back pressure,
not unbounded memory). The relay runs until its stdin closes; a ``stats`` line on stdin prints
``relay {json}``: chunks relayed and how late they were written after their due time (asyncio's
epoll timer rounds up to the millisecond, so a chunk is held for the delay plus that lateness).

    python bench/_delay_relay.py --target-port 7448 --count 21 --delay-ms 5
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import json
import statistics
import sys

QUEUE_CHUNKS = 256  # per direction; at most this many chunks of at most READ_BYTES are held
READ_BYTES = 65536
LATENESS_KEPT = 200_000  # the most recent chunks whose lateness is kept for the statistics


class DelayRelay:
    def __init__(self, target_port: int, delay_s: float) -> None:
        self.target_port = target_port
        self.delay_s = delay_s
        self.lateness_s: collections.deque[float] = collections.deque(maxlen=LATENESS_KEPT)
        self.chunks = 0
        self.bytes = 0
        self.connections = 0
        self.open: set[asyncio.Task] = set()

    async def close(self) -> None:
        """At the end: stop every connection still open (each task ends normally, not cancelled)."""
        for task in self.open:
            task.cancel()
        await asyncio.gather(*self.open, return_exceptions=True)

    async def serve_one(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """One accepted connection: open its twin to the target and pump both ways."""
        self.connections += 1
        task = asyncio.current_task()
        assert task is not None
        self.open.add(task)
        up_writer = None
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.target_port)
            await asyncio.gather(self.pipe(reader, up_writer), self.pipe(up_reader, writer), return_exceptions=True)
        except (OSError, asyncio.CancelledError):  # the target refused, or the relay is closing
            pass
        finally:
            for w in (writer, up_writer):
                if w is not None:
                    w.close()
            self.open.discard(task)

    async def pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[tuple[float, bytes] | None] = asyncio.Queue(QUEUE_CHUNKS)

        async def read_side() -> None:
            try:
                while data := await reader.read(READ_BYTES):  # ends at EOF or a reset
                    await queue.put((loop.time() + self.delay_s, data))
            except (ConnectionError, OSError):
                pass
            finally:
                await queue.put(None)

        async def write_side() -> None:
            while (item := await queue.get()) is not None:  # ends with the read side's None
                due, data = item
                wait = due - loop.time()
                if wait > 0:
                    await asyncio.sleep(wait)
                self.lateness_s.append(loop.time() - due)
                self.chunks += 1
                self.bytes += len(data)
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
            writer.close()

    def stats(self) -> dict[str, float | int | None]:
        late = sorted(self.lateness_s)
        pick = (lambda q: round(late[min(len(late) - 1, int(q * len(late)))] * 1e3, 3)) if late else (lambda q: None)
        return {"delay_ms": self.delay_s * 1e3, "connections": self.connections, "chunks": self.chunks,
                "bytes": self.bytes, "late_ms_median": round(statistics.median(late) * 1e3, 3) if late else None,
                "late_ms_p90": pick(0.9), "late_ms_p99": pick(0.99), "late_ms_max": pick(1.0)}


async def main(target_port: int, count: int, delay_ms: float) -> None:
    relay = DelayRelay(target_port, delay_ms / 1000.0)
    servers = [await asyncio.start_server(relay.serve_one, "127.0.0.1", 0) for _ in range(count)]
    ports = [s.sockets[0].getsockname()[1] for s in servers]
    print("ports " + ",".join(map(str, ports)), flush=True)
    loop = asyncio.get_running_loop()
    while line := await loop.run_in_executor(None, sys.stdin.readline):  # ends when stdin closes
        if line.strip() == "stats":
            print("relay " + json.dumps(relay.stats()), flush=True)
    for s in servers:
        s.close()
    await relay.close()


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target-port", type=int, required=True)
    ap.add_argument("--count", type=int, required=True)
    ap.add_argument("--delay-ms", type=float, required=True)
    a = ap.parse_args()
    if not 0 < a.target_port < 65536 or not 1 <= a.count <= 1000 or not 0 <= a.delay_ms <= 10_000:
        ap.error("--target-port 1..65535, --count 1..1000, --delay-ms 0..10000")
    asyncio.run(main(a.target_port, a.count, a.delay_ms))
