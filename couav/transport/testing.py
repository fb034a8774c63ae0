"""Helpers for tests and benchmarks that run real Zenoh sessions in separate processes.

- :func:`free_port` and :meth:`BusConfig.for_test` give loopback endpoints on free ports,
  never the well-known 7447, with multicast off.
- :func:`test_pair` is a listening config and one that connects to it.
- :class:`Child` runs a process in its own process group, reads its stdout lines with
  timeouts and always kills the whole group on :meth:`Child.stop` (use it in a
  ``try/finally`` or as a context manager).
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

from couav.transport.config import BusConfig, free_port, loopback

__all__ = ["free_port", "loopback", "test_pair", "config_json", "Child"]


def test_pair(**kw: Any) -> tuple[BusConfig, BusConfig]:
    """``(listener, connector)``: two peer configs on a fresh loopback port."""
    port = free_port()
    return BusConfig.for_test(port, **kw), BusConfig.for_test(None, [port], **kw)


test_pair.__test__ = False  # type: ignore[attr-defined]  # not a pytest test


def config_json(config: BusConfig) -> str:
    """A BusConfig as JSON (``BusConfig(**json.loads(text))`` rebuilds it in a child)."""
    d = asdict(config)
    if d.get("tls") is None:
        d.pop("tls", None)
    return json.dumps(d)


class Child:
    """A child process whose stdout lines can be awaited; stopped by its own process group."""

    def __init__(
        self, argv: Sequence[str], *, env: dict[str, str] | None = None, cwd: str | None = None
    ) -> None:
        full_env = dict(os.environ)
        full_env.update(env or {})
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        self.argv = list(argv)
        self.proc = subprocess.Popen(
            self.argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=full_env,
            cwd=cwd,
            start_new_session=True,
        )
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        self.stderr_lines: list[str] = []
        self._readers = [
            threading.Thread(target=self._pump, args=(self.proc.stdout, self.lines), daemon=True),
            threading.Thread(target=self._drain_err, daemon=True),
        ]
        for t in self._readers:
            t.start()

    @classmethod
    def python(cls, script: str, *args: str, **kw: Any) -> Child:
        return cls([sys.executable, script, *args], **kw)

    @property
    def pid(self) -> int:
        return self.proc.pid

    @staticmethod
    def _pump(stream: Any, q: queue.Queue[str | None]) -> None:
        for line in stream:
            q.put(line.rstrip("\n"))
        q.put(None)

    def _drain_err(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.stderr_lines.append(line.rstrip("\n"))

    def expect(self, prefix: str, timeout: float = 10.0) -> str:
        """The next stdout line starting with ``prefix`` (others are kept in :attr:`seen`)."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(
                    f"no line {prefix!r} from {self.argv[1:3]} in {timeout}s; "
                    f"seen {self.seen[-5:]}; stderr {self.stderr_lines[-8:]}"
                )
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                continue
            if line is None:
                self.lines.put(None)
                raise EOFError(
                    f"{self.argv[1:3]} exited ({self.proc.poll()}) before {prefix!r}; "
                    f"seen {self.seen[-5:]}; stderr {self.stderr_lines[-8:]}"
                )
            self.seen.append(line)
            if line.startswith(prefix):
                return line

    def send(self, line: str) -> None:
        """Write one line to the child's stdin."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def signal(self, sig: int) -> None:
        """Signal the child's process group, only while the child is alive (never a reused id)."""
        if self.proc.poll() is not None:
            return
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, timeout: float = 5.0) -> int | None:
        """Close stdin (a clean exit), then SIGTERM, then SIGKILL the group."""
        if self.proc.poll() is None:
            self.signal(signal.SIGCONT)  # a stopped child cannot exit cleanly
            try:
                if self.proc.stdin:
                    self.proc.stdin.close()
            except OSError:
                pass
            try:
                self.proc.wait(timeout / 2)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGTERM)
                try:
                    self.proc.wait(timeout / 2)
                except subprocess.TimeoutExpired:
                    self.signal(signal.SIGKILL)
                    try:
                        self.proc.wait(timeout)
                    except subprocess.TimeoutExpired:  # pragma: no cover
                        pass
        if self.proc.returncode is not None:
            self._close_pipes()
        return self.proc.returncode

    def _close_pipes(self) -> None:
        """Once the readers have seen the end of the output (a grandchild may still hold it open:
        then the pipes stay open, read by their daemon threads)."""
        for t in self._readers:
            t.join(1.0)
        if not any(t.is_alive() for t in self._readers):
            for stream in (self.proc.stdout, self.proc.stderr):
                if stream is not None:
                    stream.close()

    def __enter__(self) -> Child:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
