"""``couav demo --keep-open``: after landing and the report, the monitor stays up for review
with the whole flight on it (the agents shown stopped in order, not lost), until Ctrl-C.

Real agents, stopped in order after a finished task, are what an operator reviews: the page (in
headless Chromium) shows them *stopped*, not LOST, no CRITICAL banner, the task finished with
its controls off, and the energy curves from take-off on."""

from __future__ import annotations

import json
import signal
import sys

import pytest

from tests.monitor.conftest import Monitor, Proc, chromium, open_page, screenshot

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


@pytest.mark.extended  # 27 s of make test's 20 min: a whole demo under the monitor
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
            # at the demo's own 10x: at 20x the agents' fence look-ahead (two status periods, 4
            # vehicle s) reached 20 m past a UAV in this 20 m area and held it off its target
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
        assert s["steps"] and all(t["state"] == "finished" for t in s["steps"]), s["steps"]
        routes = {r["uav"]: r for r in s["plan"]["routes"]}
        for u in s["uavs"]:
            _prediction_covers_the_whole_flight(
                u["id"], u["energy"], u["energy_series"], routes[u["id"]]
            )
        _review_page(url, tmp_path)
        assert demo.p.poll() is None, "still up after landing"
        demo.p.send_signal(signal.SIGINT)  # what Ctrl-C sends
        assert demo.p.wait(30) == 0
        demo.wait_for(r"stopping the monitor", 5)
        last = json.loads(demo.lines[-1])
        assert last["visited"] == 2 and last["report"].endswith("report.md")
    finally:
        demo.stop()


def _prediction_covers_the_whole_flight(uav: str, energy: dict, series: list, route: dict) -> None:
    """The prediction line reaches the UAV's predicted total at the end of its flight, not when
    its legs are done: from the energy of its route's last point it goes on rising over the way
    home and the landing (about half the demo's flight)."""
    rows = [p for p in series if len(p) == 3]
    end = rows[-1][2]
    e0 = min(series, key=lambda p: abs(p[0] - energy["plan_t0"]))[1]  # flown when it began
    assert end == pytest.approx(e0 + energy["predicted_j"], rel=0.1), (uav, energy, rows[:5])
    assert route["energy_at"][-1] < 0.8 * route["energy_j"], route
    legs_done = next(t for t, _, p in rows if p >= e0 + route["energy_at"][-1] - 1.0)
    t95 = next(t for t, _, p in rows if p >= 0.95 * end)
    assert t95 - legs_done >= 0.5 * route["end_s"], (uav, legs_done, t95, route, rows[::5])


def _review_page(url: str, tmp) -> None:
    with chromium(tmp / "profile") as ctx:
        page = open_page(ctx, url)
        page.wait_for_selector("#fleet tbody tr[data-id=uav2].stopped", timeout=15000)
        page.wait_for_selector("#steps .step-row[data-state=finished]", timeout=5000)
        page.wait_for_function("() => window.energyPlot && window.energyPlot.series.length >= 2")
        assert page.eval_on_selector_all("#fleet tbody tr.lost", "rs => rs.length") == 0
        assert not page.is_visible("#alert"), page.inner_text("#alert")
        for k in ("pause", "resume", "abort"):
            assert not page.is_enabled(f"button[data-task={k}]"), f"{k} after the task ended"
        assert "finished" in page.inner_text("#steps")
        series = [x for x in page.evaluate("() => window.energyPlot.series") if not x["dash"]]
        assert len(series) == 2 and all(x["n"] > 10 for x in series), series
        # the curve starts with the flight, before the take-off had used 1 % of its energy
        assert all(x["first"][1] <= 0.01 * x["last"][1] for x in series), series
        screenshot(page, "monitor-review-after-landing")
        assert page.errors == [], page.errors
