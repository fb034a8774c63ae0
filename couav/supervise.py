"""Start, watch and stop the child processes of a ground-station job (the demo, tests).

Each child runs in its own process group so that stopping it stops whatever it
started, and every child is stopped by its own pid when the supervisor exits,
also on an exception or Ctrl-C.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from couav.errors import CouavError, CouavTimeout


def free_udp_port() -> int:
    """A UDP port free now on loopback (racy by nature: use it at once)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_block(n: int) -> int:
    """A base port P such that UDP ports P+1..P+n are free on loopback now (simulated vehicle i
    sends to P+i)."""
    for _ in range(50):
        base = free_udp_port() - 1
        if base + n > 65535:
            continue
        socks = []
        try:
            for i in range(1, n + 1):
                u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(u)
                u.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for u in socks:
                u.close()
    raise CouavError(f"no block of {n} free UDP ports on loopback")


class ChildFailed(CouavError):
    """A child process exited before it was ready, or while it was needed."""


class Child:
    """One child process, its output teed to a log file and scanned for a ready line."""

    def __init__(
        self, name: str, argv: Sequence[str], log_dir: Path, env: dict | None = None
    ) -> None:
        self.name = name
        self.argv = list(argv)
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = log_dir / f"{name}.log"
        self._lines: list[str] = []
        self._cond = threading.Condition()
        full_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        self._log = open(self.log_path, "w", encoding="utf-8")
        self.proc = subprocess.Popen(
            self.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=full_env,
            start_new_session=True,
            text=True,
            bufsize=1,
        )
        self._reader = threading.Thread(target=self._drain, name=f"drain-{name}", daemon=True)
        self._reader.start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _drain(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._log.write(line)
            self._log.flush()
            with self._cond:
                self._lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        """Block until a line of output matches ``pattern``; returns the match."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        seen = 0
        with self._cond:
            while True:
                for line in self._lines[seen:]:
                    m = rx.search(line)
                    if m:
                        return m
                seen = len(self._lines)
                if self.proc.poll() is not None and not self._reader.is_alive():
                    tail = "\n".join(self._lines[-10:])
                    raise ChildFailed(
                        f"{self.name} exited with {self.proc.returncode} before printing "
                        f"/{pattern}/; last output:\n{tail}"
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise CouavTimeout(
                        f"{self.name} did not print /{pattern}/ within {timeout:.0f} s (log: "
                        f"{self.log_path})"
                    )
                self._cond.wait(min(left, 0.2))

    def lines(self) -> list[str]:
        with self._cond:
            return list(self._lines)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGTERM the child's group, then SIGKILL after ``timeout``; returns the exit code."""
        self.signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.signal(signal.SIGKILL)
            self.proc.wait(5)
        # the group may hold grandchildren that ignored SIGTERM
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self._reader.join(2)
        self._log.close()
        return self.proc.returncode


class Supervisor:
    """Owns a set of children; stops them all, newest first, when the block ends."""

    def __init__(self, log_dir: str | os.PathLike) -> None:
        self.log_dir = Path(log_dir)
        self.children: list[Child] = []

    def start(self, name: str, argv: Sequence[str], env: dict | None = None) -> Child:
        child = Child(name, argv, self.log_dir, env)
        self.children.append(child)
        return child

    def couav(self, name: str, *args: str, env: dict | None = None) -> Child:
        """Start a ``couav`` subcommand with this interpreter."""
        return self.start(name, [sys.executable, "-m", "couav.cli.main", *args], env)

    def check(self) -> None:
        """Raise if any child has died."""
        for c in self.children:
            if not c.alive():
                raise ChildFailed(
                    f"{c.name} exited unexpectedly with {c.proc.returncode} (log: {c.log_path})"
                )

    def stop_all(self) -> None:
        for c in reversed(self.children):
            c.stop()
        self.children.clear()

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc) -> None:
        # Ctrl-C during shutdown must not leave children behind.
        old = (
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            if threading.current_thread() is threading.main_thread()
            else None
        )
        try:
            self.stop_all()
        finally:
            if old is not None:
                signal.signal(signal.SIGINT, old)
