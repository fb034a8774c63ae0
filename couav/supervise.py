"""Start, watch and stop the child processes of a ground-station job (the demo, tests).

Each child runs in its own process group so that stopping it stops whatever it
started, and every child is stopped by its own pid when the supervisor exits,
also on an exception or Ctrl-C. A supervisor that is killed outright (SIGKILL, a CI
timeout) runs no clean-up: a ``couav`` child then stops itself, on seeing its parent
gone (:func:`stop_with_parent`), instead of flying on as an orphan that holds its
ports and a core.
"""

from __future__ import annotations

import os
import random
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


def _ephemeral_low() -> int:
    """The lowest port the OS hands out to a bind on port 0 (Linux: ip_local_port_range)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default


def free_udp_block(n: int) -> int:
    """A base port P such that UDP ports P+1..P+n are free on loopback now (simulated vehicle i
    sends to P+i).

    Drawn at random below the OS's ephemeral range: the agents bind the block seconds after this
    probe (once the simulator is up), and a block inside that range was taken in between by some
    other process's port-0 socket (a demo's agent failed with BIND_ERROR on a loaded machine).
    """
    low = _ephemeral_low()
    lo, hi = (10000, low - n - 1) if low - n - 1 > 10000 else (1024, 65535 - n)
    for _ in range(50):
        base = random.randint(lo, hi)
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


STOP_WITH_PARENT_ENV = "COUAV_STOP_WITH_PARENT"
PARENT_POLL_S = 1.0


def stop_with_parent() -> None:
    """In a process a :class:`Child` started: SIGTERM itself once its parent is gone (the
    child's own clean stop runs). The variable is taken out of the environment, so that what
    this process starts by other means does not watch a parent that is not its own."""
    if os.environ.pop(STOP_WITH_PARENT_ENV, None) != "1":
        return
    parent = os.getppid()
    if parent == 1:
        return  # already an orphan, or a child of init: nothing to watch

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="stop-with-parent", daemon=True).start()


class ChildFailed(CouavError):
    """A child process exited before it was ready, or while it was needed."""


class Child:
    """One child process in its own process group, stopped by its own pid.

    Its output is kept line by line (stdout in :meth:`lines`, stderr in :attr:`stderr_lines`),
    and teed to ``<log_dir>/<name>.log`` when a log directory is given. Wait for a line with
    :meth:`wait_for` (a pattern anywhere in the output so far) or :meth:`expect` (the next line
    with a prefix, a line protocol's reply); ``stdin=True`` opens a pipe for :meth:`send`, and
    :meth:`stop` then closes it first, a clean exit, before SIGTERM and SIGKILL.
    """

    def __init__(
        self,
        argv: Sequence[str],
        *,
        name: str | None = None,
        log_dir: str | os.PathLike | None = None,
        env: dict | None = None,
        cwd: str | os.PathLike | None = None,
        stdin: bool = True,
    ) -> None:
        self.argv = list(argv)
        self.name = name or Path(self.argv[0]).name
        self.log_path = Path(log_dir) / f"{self.name}.log" if log_dir is not None else None
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "w", encoding="utf-8") if self.log_path else None
        self._lines: list[str] = []  # stdout
        self.stderr_lines: list[str] = []
        self._all: list[str] = []  # both, as they came
        self.seen: list[str] = []  # the lines expect() went past
        self._cursor = 0
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(
            self.argv,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=dict(
                os.environ, PYTHONUNBUFFERED="1", **{STOP_WITH_PARENT_ENV: "1"}, **(env or {})
            ),
            cwd=cwd,
            start_new_session=True,
            text=True,
            bufsize=1,
        )
        self._readers = [
            threading.Thread(target=self._read, args=(self.proc.stdout, self._lines), daemon=True),
            threading.Thread(
                target=self._read, args=(self.proc.stderr, self.stderr_lines), daemon=True
            ),
        ]
        for t in self._readers:
            t.start()

    @classmethod
    def python(cls, script: str, *args: str, **kw) -> Child:
        """A Python script run by this interpreter."""
        return cls([sys.executable, script, *args], **kw)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self, stream, into: list[str]) -> None:
        for line in stream:
            with self._cond:
                if self._log is not None:
                    self._log.write(line)
                    self._log.flush()
                into.append(line.rstrip("\n"))
                self._all.append(into[-1])
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def _ended(self) -> bool:
        return self.proc.poll() is not None and not self._readers[0].is_alive()

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        """Block until a line of output (stdout or stderr) matches ``pattern``; the match."""
        rx = re.compile(pattern)

        def ended() -> Exception:
            return ChildFailed(
                f"{self.name} exited with {self.proc.returncode} before printing /{pattern}/; "
                f"last output: {self._lines[-5:]}; stderr: {self.stderr_lines[-8:]}"
            )

        def late() -> Exception:
            where = f"log: {self.log_path}" if self.log_path else f"seen {self._lines[-5:]}"
            return CouavTimeout(
                f"{self.name} did not print /{pattern}/ within {timeout:.0f} s ({where})"
            )

        return self._until(
            lambda: next(filter(None, map(rx.search, self._all)), None), timeout, ended, late
        )

    def expect(self, prefix: str, timeout: float = 10.0) -> str:
        """The next stdout line starting with ``prefix`` (the lines before it are kept in
        :attr:`seen`)."""

        def next_match() -> str | None:
            while self._cursor < len(self._lines):
                line = self._lines[self._cursor]
                self._cursor += 1
                self.seen.append(line)
                if line.startswith(prefix):
                    return line
            return None

        def ended() -> Exception:
            return EOFError(
                f"{self.argv[1:3]} exited ({self.proc.returncode}) before {prefix!r}; "
                f"seen {self.seen[-5:]}; stderr {self.stderr_lines[-8:]}"
            )

        def late() -> Exception:
            return TimeoutError(
                f"no line {prefix!r} from {self.argv[1:3]} in {timeout}s; "
                f"seen {self.seen[-5:]}; stderr {self.stderr_lines[-8:]}"
            )

        return self._until(next_match, timeout, ended, late)

    def _until(self, found, timeout: float, ended, late):
        """``found()`` once it is not None, re-asked as output comes; ``ended()`` raised if the
        child's output ends first, ``late()`` after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                got = found()
                if got is not None:
                    return got
                if self._ended():
                    raise ended()
                left = deadline - time.monotonic()
                if left <= 0:
                    raise late()
                self._cond.wait(min(left, 0.2))

    def forget(self) -> None:
        """Drop every line printed so far, read or not: :meth:`expect` sees only what follows."""
        with self._cond:
            self._cursor = len(self._lines)
            self.seen.clear()

    def send(self, line: str) -> None:
        """Write one line to the child's stdin."""
        assert self.proc.stdin is not None, "started without stdin=True"
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def lines(self) -> list[str]:
        """Every line of output so far, stdout and stderr as they came."""
        with self._cond:
            return list(self._all)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        """Signal the child's process group, only while the child is alive (never a reused id)."""
        if self.proc.poll() is not None:
            return
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, timeout: float | None = None) -> int | None:
        """Close stdin (a clean exit), then SIGTERM, then SIGKILL the group; the exit code.
        ``timeout``: for each of the first two (default 2.5 s with stdin, else 10 s for SIGTERM)."""
        if timeout is None:
            timeout = 5.0 if self.proc.stdin is not None else 10.0
        if self.proc.poll() is None:
            self.signal(signal.SIGCONT)  # a stopped child cannot exit cleanly
            if self.proc.stdin is not None:
                try:
                    self.proc.stdin.close()
                except OSError:
                    pass
                self._wait(timeout / 2)
            if self.proc.poll() is None:
                self.signal(signal.SIGTERM)
                if not self._wait(timeout / 2 if self.proc.stdin is not None else timeout):
                    self.signal(signal.SIGKILL)
                    self._wait(5.0)
        for t in self._readers:
            t.join(1.0)
        if not any(t.is_alive() for t in self._readers):  # a grandchild may still hold a pipe
            for stream in (self.proc.stdout, self.proc.stderr):
                if stream is not None:
                    stream.close()
        with self._cond:
            if self._log is not None:
                self._log.close()
                self._log = None
        return self.proc.returncode

    def _wait(self, timeout: float) -> bool:
        try:
            self.proc.wait(timeout)
            return True
        except subprocess.TimeoutExpired:
            return False

    def __enter__(self) -> Child:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class Supervisor:
    """Owns a set of children; stops them all, newest first, when the block ends."""

    def __init__(self, log_dir: str | os.PathLike) -> None:
        self.log_dir = Path(log_dir)
        self.children: list[Child] = []

    def start(self, name: str, argv: Sequence[str], env: dict | None = None) -> Child:
        child = Child(argv, name=name, log_dir=self.log_dir, env=env, stdin=False)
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
