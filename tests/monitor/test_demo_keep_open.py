"""``couav demo --keep-open``: after landing and the report, the monitor stays up for review
with the whole flight on it (the agents shown stopped in order, not lost), until Ctrl-C."""

from __future__ import annotations

import json
import signal
import sys

import pytest

from tests.monitor.conftest import Monitor, Proc

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def test_the_monitor_stays_up_after_landing_until_ctrl_c(tmp_path):
    demo = Proc(
        [
            sys.executable,
            "-m",
            "couav.cli.main",
            "demo",
            "--uavs",
            "2",
            "--points",
            "2",
            "--area",
            "20",
            "--speedup",
            "20",
            "--keep-open",
            "--no-progress",
            "--http",
            "127.0.0.1:0",
            "--out",
            str(tmp_path / "out"),
        ],
        tmp_path / "demo.log",
    )
    try:
        url = demo.wait_for(r"stays up for review at (http://\S+)", 180).group(1)
        mon = Monitor(demo, url, 0)
        s = mon.wait_state(
            lambda s: all(u["condition"] == "stopped" for u in s["uavs"]), 10, "agents stopped"
        )
        assert [u["id"] for u in s["uavs"]] == ["uav1", "uav2"]
        # landed (its last status may still say in_air: the agent stops as the landing ends)
        assert all(not u["lost"] and u["rel_alt"] < 1.5 for u in s["uavs"]), s["uavs"]
        assert all(len(u["trail"]) > 3 and u["energy_series"] for u in s["uavs"])
        assert s["plan"] is not None and len(s["visited"]) == 2, "the flight is there to review"
        assert not [e for e in s["events"] if e["severity"] in ("critical", "emergency")]
        assert any(e["kind"] == "offline" and e["count"] == 2 for e in s["events"])
        assert demo.p.poll() is None, "still up after landing"
        demo.p.send_signal(signal.SIGINT)  # what Ctrl-C sends
        assert demo.p.wait(30) == 0
        demo.wait_for(r"stopping the monitor", 5)
        last = json.loads(demo.lines[-1])
        assert last["visited"] == 2 and last["report"].endswith("report.md")
    finally:
        demo.stop()
