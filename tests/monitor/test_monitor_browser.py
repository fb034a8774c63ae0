"""The page in headless Chromium (Debian's /usr/bin/chromium, driven by Playwright).

With `couav sim` and one real `couav agent` per UAV: the page loads with no console
errors, shows the UAVs flying, a control (with its confirmation) sends a command that
the agent acknowledges, a GUI-API button calls back into its application process,
and a bad task file lists every error with nothing sent. A screenshot is kept in
artifacts/monitor.png.
"""

from __future__ import annotations

import json

import pytest

from tests.monitor.conftest import chromium, open_page, screenshot
from tests.monitor.test_monitor_api import BAD_TASK

pytestmark = pytest.mark.timeout(150)


@pytest.fixture(scope="module")
def page(real_fleet, tmp_path_factory):
    with chromium(tmp_path_factory.mktemp("chromium-profile")) as ctx:
        pg = open_page(ctx, real_fleet["monitor"].page_url)
        pg.wait_for_selector("#fleet tbody tr[data-id=uav2]", timeout=15000)
        yield pg


def test_page_loads_without_console_errors_and_shows_moving_uavs(page):
    page.wait_for_function(
        "() => document.querySelector('#conn').textContent === 'live'", timeout=10000
    )
    rows = page.locator("#fleet tbody tr")
    assert rows.count() >= 2
    # PX4 flies a go-to leg in HOLD: the page says what the UAV is doing beside the mode
    page.wait_for_function(
        "() => document.querySelector('#fleet tbody tr[data-id=uav1] td.mode .doing')"
        ".textContent.includes('leg:')",
        timeout=10000,
    )
    mode = page.locator("#fleet tbody tr[data-id=uav1] td.mode .m").inner_text()
    assert mode == "HOLD", mode
    page.wait_for_function("() => uavs().every(u => u.in_air && u.rel_alt > 8)", timeout=15000)
    e0 = page.evaluate("() => uavs().find(u => u.id === 'uav2').east")
    page.wait_for_timeout(1500)
    e1 = page.evaluate("() => uavs().find(u => u.id === 'uav2').east")
    assert abs(e1 - e0) > 1.0, f"the page must show uav2 flying east: {e0} -> {e1}"
    assert page.evaluate("() => uavs().find(u => u.id === 'uav1').trail.length") > 5
    # the map canvas was drawn (not blank)
    drawn = page.evaluate("""() => { const c = document.querySelector('#map');
        const g = c.getContext('2d');
        const d = g.getImageData(0, 0, c.width, c.height).data; let n = 0;
        for (let i = 0; i < d.length; i += 4 * 97) if (d[i] + d[i+1] + d[i+2] > 0) n++;
        return n; }""")
    assert drawn > 100
    assert page.errors == [], page.errors


def test_control_asks_for_confirmation_and_the_agent_acknowledges(page, real_fleet):
    mon = real_fleet["monitor"]
    mine = lambda: [a for a in mon.get("/api/state")["acks"] if a["cmd_id"].startswith("monitor-")]  # noqa: E731
    n_acks = len(mine())
    page.click("#fleet tbody tr[data-id=uav2] button[data-cmd=hold]")
    page.wait_for_selector("#modal:not(.hidden)")
    page.click("#modal-cancel")
    page.wait_for_timeout(500)
    assert len(mine()) == n_acks, "cancelled: nothing sent, nothing acknowledged"
    page.click("#fleet tbody tr[data-id=uav2] button[data-cmd=hold]")
    page.wait_for_selector("#modal:not(.hidden)")
    page.click("#modal-ok")
    page.wait_for_selector(
        ".toast:has-text('uav2: hold accepted'), .toast:has-text('uav2: hold done')", timeout=8000
    )
    page.wait_for_selector("#acks li.ack-good[data-state=done]:has-text('uav2')", timeout=10000)
    s = mon.wait_state(
        lambda s: next(u for u in s["uavs"] if u["id"] == "uav2")["speed"] < 0.5, 15, "uav2 holding"
    )
    assert next(u for u in s["uavs"] if u["id"] == "uav2")["mode"] == "HOLD"


def test_gui_api_button_calls_back_into_the_application(page, real_fleet):
    page.wait_for_selector("#app-testapp #w-testapp-go", timeout=10000)
    page.fill("#w-testapp-count", "5")
    page.select_option("#w-testapp-mode", "fast")
    page.click("#w-testapp-go")
    page.wait_for_selector(".toast:has-text('testapp: made 5 marks')", timeout=8000)
    real_fleet["app"].wait_for(r"clicked count=5 mode=fast note=hello")
    page.wait_for_selector("#w-testapp-result:has-text('count=5')", timeout=5000)


def test_bad_task_file_lists_every_error(page, real_fleet, tmp_path):
    mon = real_fleet["monitor"]
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(BAD_TASK))
    before = [a for a in mon.get("/api/state")["acks"] if a["cmd_id"].startswith("monitor-")]
    page.set_input_files("#task-file", str(f))
    page.wait_for_selector("#task-problems li", timeout=8000)
    items = page.locator("#task-problems li").all_inner_texts()
    assert len(items) == 3 and any("colour" in t for t in items) and any("alt" in t for t in items)
    page.click("#start-btn")  # validation fails again, so no confirmation and nothing sent
    page.wait_for_timeout(800)
    assert page.locator("#modal:not(.hidden)").count() == 0
    s = mon.get("/api/state")
    assert [a for a in s["acks"] if a["cmd_id"].startswith("monitor-")] == before, (
        "nothing was sent"
    )
    assert all(u["step"] is None for u in s["uavs"])


def test_screenshot_artifact(page):
    page.wait_for_timeout(1500)  # let trails grow
    out = screenshot(page, "monitor")
    assert out.stat().st_size > 20000
    assert page.errors == [], page.errors


def test_enter_does_not_confirm_a_fleet_wide_land_and_escape_closes(page, real_fleet):
    mon = real_fleet["monitor"]

    def mine():
        return [a for a in mon.get("/api/state")["acks"] if a["cmd_id"].startswith("monitor-")]

    n = len(mine())
    page.click("button[data-cmd=land][data-uav=all]")
    page.wait_for_selector("#modal:not(.hidden)")
    assert page.evaluate("() => document.activeElement.id") == "modal-cancel"
    page.keyboard.press("Enter")
    page.wait_for_selector("#modal", state="hidden")
    page.click("button[data-cmd=land][data-uav=all]")
    page.wait_for_selector("#modal:not(.hidden)")
    page.keyboard.press("Tab")  # the focus stays in the dialog
    assert page.evaluate("() => !!document.activeElement.closest('#modal')")
    page.keyboard.press("Escape")
    page.wait_for_selector("#modal", state="hidden")
    page.wait_for_timeout(800)
    assert len(mine()) == n, "neither Enter nor Escape may send the fleet-wide land"
    assert all(u["in_air"] for u in mon.get("/api/state")["uavs"]), "nobody landed"
