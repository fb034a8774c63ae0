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
