"""The supervisor starts children, sees their ready line, and stops them by pid."""

import os
import sys

import pytest

from couav.errors import CouavTimeout
from couav.supervise import ChildFailed, Supervisor


def _gone(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_ready_line_and_stop(tmp_path):
    code = "import time,signal,sys; print('ready on 123', flush=True); time.sleep(60)"
    with Supervisor(tmp_path) as sup:
        c = sup.start("sleeper", [sys.executable, "-c", code])
        m = c.wait_for(r"ready on (\d+)", 10)
        assert m.group(1) == "123"
        pid = c.pid
    assert _gone(pid)
    assert "ready on 123" in (tmp_path / "sleeper.log").read_text()


def test_child_that_dies_is_reported(tmp_path):
    with Supervisor(tmp_path) as sup:
        c = sup.start("dies", [sys.executable, "-c", "print('boom'); raise SystemExit(3)"])
        with pytest.raises(ChildFailed, match="exited with 3"):
            c.wait_for("never", 10)


def test_timeout(tmp_path):
    with Supervisor(tmp_path) as sup:
        c = sup.start("quiet", [sys.executable, "-c", "import time; time.sleep(30)"])
        with pytest.raises(CouavTimeout):
            c.wait_for("never", 0.5)


def test_sigterm_ignoring_child_is_killed(tmp_path):
    code = (
        "import signal,time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('up', "
        "flush=True); time.sleep(60)"
    )
    with Supervisor(tmp_path) as sup:
        c = sup.start("stubborn", [sys.executable, "-c", code])
        c.wait_for("up", 10)
        assert c.stop(timeout=0.5) is not None
        assert not c.alive()


def test_one_child_for_a_line_protocol_too(tmp_path):
    """The same Child talks a line protocol on stdin/stdout, hears stderr, and exits cleanly
    when its stdin closes."""
    from couav.supervise import Child

    code = (
        "import sys\n"
        "print('hello', flush=True); print('warned', file=sys.stderr, flush=True)\n"
        "for line in sys.stdin: print('echo ' + line.strip(), flush=True)\n"
        "print('bye', flush=True)\n"
    )
    with Child([sys.executable, "-c", code], name="echo", log_dir=tmp_path) as c:
        assert c.expect("hello", 10) == "hello"
        assert c.wait_for("warned", 10)  # stderr is heard too
        c.send("one")
        c.send("two")
        assert c.expect("echo two", 10) == "echo two" and "echo one" in c.seen
        c.send("three")
        c.expect("echo three", 10)
        c.forget()
        with pytest.raises(TimeoutError):
            c.expect("echo", 0.3)  # nothing new after forget
    assert c.proc.returncode == 0 and "bye" in c.lines()  # a clean exit on stdin's end
    assert "warned" in (tmp_path / "echo.log").read_text()


def test_a_udp_block_is_free_and_below_the_ephemeral_ports():
    import socket

    from couav.supervise import _ephemeral_low, free_udp_block

    base = free_udp_block(4)
    assert base + 4 < _ephemeral_low()  # no port-0 socket of another process can take it
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(4)]
    try:
        for i, s in enumerate(socks, 1):
            s.bind(("127.0.0.1", base + i))
    finally:
        for s in socks:
            s.close()


def _running(pid) -> bool:
    """Alive and not a zombie (an orphan's exit is reaped by whoever is PID 1 here, or not)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return not any(line.startswith("State:") and "Z" in line for line in f)
    except FileNotFoundError:
        return False


def test_a_couav_child_stops_itself_when_its_supervisor_is_killed(tmp_path):
    """A supervisor killed outright (SIGKILL, a CI timeout) cleans nothing up: its couav
    children see their parent gone and stop themselves within a few seconds."""
    import json
    import signal
    import subprocess
    import time

    from couav.supervise import free_udp_block

    base = free_udp_block(1)
    code = (
        "import json, os, signal, sys\n"
        "from couav.supervise import Supervisor\n"
        f"sup = Supervisor({str(tmp_path)!r})\n"
        f"c = sup.couav('sim', 'sim', '--uavs', '1', '--base-port', '{base}')\n"
        "c.wait_for(r'uav1 system_id=1', 30)\n"
        "print(json.dumps(c.pid), flush=True)\n"
        "os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    parent = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60
    )
    assert parent.returncode == -signal.SIGKILL, parent.stderr
    child = json.loads(parent.stdout.strip().splitlines()[-1])
    try:
        deadline = time.monotonic() + 10.0
        while _running(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _running(child), "the simulator outlived its supervisor"
    finally:
        if _running(child):
            os.kill(child, signal.SIGKILL)
