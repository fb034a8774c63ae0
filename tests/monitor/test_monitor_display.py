"""What an operator sees of a 20-UAV fleet, in headless Chromium: the displays tell the truth.

Twenty fake UAVs in their own process (real Zenoh, 10 Hz statuses) and a monitor serving a local
tile folder; one page for the module. Each test keeps a screenshot in ``artifacts/``.
"""

from __future__ import annotations

import http.server
import math
import threading
import time
import urllib.error
import urllib.request

import pytest

from couav.geo import GeoPoint, LocalFrame
from tests.monitor.conftest import (
    chromium,
    open_page,
    screenshot,
    solid_png,
    start_fakes,
    start_monitor,
)
from tests.monitor.fake_uavs import HOME

pytestmark = pytest.mark.timeout(120)

IDS = [f"uav{i}" for i in range(1, 21)]
TILE_RGB = (200, 30, 160)
TILE_ZOOMS = {15: 3, 16: 4, 17: 6, 18: 10}  # zoom -> tiles each side of home


def _tile_xy(lat: float, lon: float, z: int) -> tuple[int, int]:
    n = 2**z
    x = int((lon + 180) / 360 * n)
    r = math.radians(lat)
    y = int((1 - math.log(math.tan(r) + 1 / math.cos(r)) / math.pi) / 2 * n)
    return x, y


def _tile_folder(root):
    for z, k in TILE_ZOOMS.items():
        x0, y0 = _tile_xy(HOME[0], HOME[1], z)
        png = solid_png(TILE_RGB, 64)
        for x in range(x0 - k, x0 + k + 1):
            d = root / str(z) / str(x)
            d.mkdir(parents=True, exist_ok=True)
            for y in range(y0 - k, y0 + k + 1):
                (d / f"{y}.png").write_bytes(png)
    return root


@pytest.fixture(scope="module")
def display(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("display")
    tiles = _tile_folder(tmp / "tiles")
    procs = []
    try:
        mon = start_monitor(tmp, "--tiles", str(tiles))
        procs.append(mon.proc)
        fakes = start_fakes(tmp, mon.zenoh_port, ",".join(IDS), "fakes20", "--spacing", "12")
        procs.append(fakes)
        fakes.send("mute uav6")  # a lossy ground link from the start (its statuses still come)
        mon.wait_state(lambda s: len(s["uavs"]) == 20, 20, "twenty UAVs")
        with chromium(tmp / "profile") as ctx:
            pg = open_page(ctx, mon.page_url)
            pg.wait_for_selector("#fleet tbody tr[data-id=uav20]", timeout=15000)
            yield {"monitor": mon, "fakes": fakes, "page": pg, "ctx": ctx}
    finally:
        for p in reversed(procs):
            p.stop()


def _cmds(fakes) -> int:
    return len(fakes.matching(r"^cmd "))


def test_twenty_uavs_in_natural_order_distinct_colours_and_health(display):
    mon, page, fakes = display["monitor"], display["page"], display["fakes"]
    fakes.send("gpsbad uav5")
    fakes.send("target uav7 200 150")
    assert [u["id"] for u in mon.get("/api/state")["uavs"]] == IDS
    page.wait_for_function(
        "() => document.querySelector('tr[data-id=uav5] td:nth-child(3)').textContent"
        ".includes('NO GPS')",
        timeout=5000,
    )
    rows = page.eval_on_selector_all("#fleet tbody tr", "rs => rs.map(r => r.dataset.id)")
    assert rows == IDS, "the table in natural order: uav2 before uav10"
    swatches = page.eval_on_selector_all(
        "#fleet tbody tr td:first-child .swatch", "ss => ss.map(s => s.style.background)"
    )
    assert len(set(swatches)) == 20, swatches
    assert "crit" in page.get_attribute("tr[data-id=uav5] td:nth-child(3)", "class")
    page.wait_for_function(
        "() => document.querySelector('tr[data-id=uav7] .doing').textContent.includes('m to go')",
        timeout=5000,
    )
    assert page.inner_text("tr[data-id=uav7] td.mode .m") == "MISSION"
    screenshot(page, "monitor-20-uavs")
    assert page.errors == [], page.errors


def test_a_lossy_ground_link_is_a_health_problem_not_a_bad_uav_link(display):
    """uav6 answers none of the monitor's pings while its statuses come: its health says so;
    its link column keeps the colour of its link to the other UAVs."""
    page = display["page"]
    page.wait_for_function(
        "() => document.querySelector('tr[data-id=uav6] td:nth-child(3)').textContent"
        ".includes('GS loss 100%')",
        timeout=15000,  # pings every 2 s
    )
    health = "tr[data-id={}] td:nth-child(3)"
    assert "crit" in page.get_attribute(health.format("uav6"), "class")
    assert page.inner_text(health.format("uav8")) == "GPS ✓", "the others answer their pings"
    link = "tr[data-id={}] td:nth-child(8)"
    assert page.get_attribute(link.format("uav6"), "class") in ("", None)
    assert page.inner_text(link.format("uav6")).endswith("%")


def test_a_uav_its_agent_holds_says_why_and_one_that_cooperates_is_marked(display):
    """The agents' safety services (#15): uav9 held by its connectivity service, with the
    agent's reason; uav10 taking its share of every avoidance."""
    page, fakes = display["page"], display["fakes"]
    why = "connectivity: its move would disconnect the fleet (range 60 m)"
    fakes.send(f"held uav9 {why}")
    fakes.send("avoids uav10")
    page.wait_for_selector("tr[data-id=uav9] .heldtag:not(.hidden)", timeout=5000)
    page.wait_for_selector("tr[data-id=uav10] .coop:not(.hidden)", timeout=5000)
    doing = page.locator("tr[data-id=uav9] .doing")
    assert doing.text_content() == f"step 1 held: {why}"
    assert "held" in doing.get_attribute("class")
    assert page.is_hidden("tr[data-id=uav10] .heldtag") and page.is_hidden("tr[data-id=uav8] .coop")
    screenshot(page, "monitor-held", "#fleet-card")


def test_the_feed_carries_changes_not_whole_trails(display):
    page = display["page"]
    page.wait_for_timeout(1500)  # trails grow
    assert page.evaluate("() => uavs()[0].trail.length") > 10
    assert page.evaluate("() => Object.values(S.uavs).every(u => !('trail' in u))")
    b0, f0 = page.evaluate("() => [renderStats.bytes, renderStats.frames]")
    t0 = time.monotonic()
    page.wait_for_timeout(2500)
    b1, f1 = page.evaluate("() => [renderStats.bytes, renderStats.frames]")
    rate = (b1 - b0) / (time.monotonic() - t0)
    # 20 UAVs at 10 Hz: the stream must stay well under 50 kB/s (the bench measures it properly)
    assert f1 - f0 >= 6 and rate < 50_000, f"{rate:.0f} B/s over {f1 - f0} frames"


def test_labels_legends_and_controls_do_not_overflow(display):
    page, fakes = display["page"], display["fakes"]
    for u in IDS[:8]:
        fakes.send(f"park {u}")
    fakes.send("pause uav3 search")
    page.click("#fit-btn")
    page.wait_for_function(
        "() => (window.mapLabels || []).some(l => l.more > 0)", timeout=8000
    )  # eight UAVs on one spot: one label says "+N" for the others
    labels = page.evaluate("() => window.mapLabels")
    for i, a in enumerate(labels):
        for b in labels[i + 1 :]:
            apart = (
                a["x"] + a["w"] <= b["x"]
                or b["x"] + b["w"] <= a["x"]
                or a["y"] + a["h"] <= b["y"]
                or b["y"] + b["h"] <= a["y"]
            )
            assert apart, f"labels {a['id']} and {b['id']} overlap"
    assert sum(lbl["more"] for lbl in labels) + len(labels) == 20
    page.wait_for_selector("tr[data-id=uav3] .pausedtag:not(.hidden)", timeout=5000)
    wrap = page.eval_on_selector("#fleet-card .table-wrap", "e => e.getBoundingClientRect().right")
    for u in IDS:
        box = page.locator(f"tr[data-id={u}] button[data-cmd=land]").bounding_box()
        assert box is not None and box["x"] + box["width"] <= wrap + 0.5, f"{u}'s land is hidden"
    hidden = page.eval_on_selector("#fleet-card .table-wrap", "e => e.scrollWidth - e.clientWidth")
    assert hidden <= 1, f"{hidden} px of the fleet table are under the sticky controls"
    for sel in ("#energy-legend", "#legend"):
        over = page.eval_on_selector(sel, "e => e.scrollWidth - e.clientWidth")
        assert over <= 1, f"{sel} overflows by {over} px"
    screenshot(page, "monitor-labels")


def test_energy_plot_units_and_the_prediction_against_flight_progress(display):
    """A started plan with a predicted energy per UAV: the prediction drawn is the plan's energy
    for the part of the route flown (the fakes circle within 20 m of their routes' start, so
    at most 20/900 of it), both curves end now, the ticks read in kJ with as many decimals as
    their step, and the map fits the new plan."""
    from couav.transport import Bus, BusConfig, keys
    from couav.transport.schemas import MonitorPlan

    mon, page = display["monitor"], display["page"]
    frame = LocalFrame(GeoPoint(*HOME))
    routes = [
        {
            "uav": u,
            "points": [[12.0 * i, 0.0, 20.0], [12.0 * i, 900.0, 20.0]],
            "times": [0.0, 600.0],
            "energy_j": 120_000.0,
        }
        for i, u in enumerate(IDS)
    ]
    plan = {"name": "far-north", "origin": frame.origin.as_dict(), "routes": routes}
    with Bus(BusConfig.for_test(None, [mon.zenoh_port])) as bus:
        bus.put(keys.monitor_plan(), MonitorPlan(plan=plan, started=True, t=time.time()))
        mon.wait_state(lambda s: s["plan"] and s["plan"]["name"] == "far-north", 5, "the plan")
    page.wait_for_function("() => S.plan && S.plan.name === 'far-north'", timeout=5000)
    page.wait_for_timeout(2500)
    inside = page.evaluate("""() => {
        const r = document.querySelector('#map').getBoundingClientRect();
        return S.plan.routes.every(rt => rt.points.every(p => {
            const [x, y] = toScreen(p[0], p[1], r.width, r.height);
            return x >= 0 && y >= 0 && x <= r.width && y <= r.height; })); }""")
    assert inside, "the map fits the new plan"
    plot = page.evaluate("() => window.energyPlot")
    flown = {s["name"]: s for s in plot["series"] if not s["dash"]}
    pred = [s for s in plot["series"] if s["dash"]]
    assert plot["unit"] == "kJ" and len(flown) == 20 and len(pred) == 20
    state = {u["id"]: u["energy"] for u in mon.get("/api/state")["uavs"]}
    for f, p in zip(flown.values(), pred):
        assert p["last"][0] == pytest.approx(f["last"][0], abs=0.5), "both end at the time flown"
        # the page's points are rounded to 3-4 digits: a flat line may read 0.4993 then 0.499
        assert -1e-3 <= p["last"][1] - p["first"][1] <= 120.0 * 21.0 / 900.0, (f["name"], p)
        so_far = state[f["name"]]["predicted_so_far_j"] / 1000.0
        assert p["last"][1] == pytest.approx(so_far, abs=0.5), "the line is the monitor's figure"
    assert any(p["last"][1] > p["first"][1] for p in pred), "progress along some routes"
    assert flown["uav1"]["first"][0] < 5, "the whole flight, from its start"
    ticks = page.get_attribute("#energy", "data-yticks").split("|")
    assert len(ticks) == len(set(ticks)) >= 2, f"every tick reads differently: {ticks}"
    screenshot(page, "monitor-energy")
    screenshot(page, "monitor-energy-plot", "#energy-card")


def test_events_are_grouped_and_critical_ones_stay_visible(display):
    page, fakes = display["page"], display["fakes"]
    for k in range(40):
        fakes.send(f"event {IDS[k % 20]} warning member_lost uav13 silent for 3.{k % 10} s")
    for k in range(30):
        fakes.send(f"event uav2 info chatter routine message {k}")
    fakes.send("event uav13 critical battery battery critical at 8 percent")
    page.wait_for_selector("#alerts li.sev-critical", timeout=8000)
    page.wait_for_function(
        "() => [...document.querySelectorAll('#events li')].some(li => "
        "li.textContent.includes('member_lost') && li.textContent.includes('×40'))",
        timeout=8000,
    )
    lost = page.eval_on_selector_all(
        "#events li", "ls => ls.filter(l => l.textContent.includes('member_lost')).length"
    )
    assert lost == 1, "forty identical warnings are one line"
    assert "battery critical" in page.inner_text("#alerts li.sev-critical")
    assert page.is_visible("#alert") and "CRITICAL" in page.inner_text("#alert")
    screenshot(page, "monitor-events", "#events-card")


def test_an_orderly_stop_is_shown_apart_from_a_lost_uav(display):
    page, fakes = display["page"], display["fakes"]
    fakes.send("stop uav19")
    fakes.send("vanish uav20")
    page.wait_for_selector("tr[data-id=uav19].stopped", timeout=8000)
    page.wait_for_selector("tr[data-id=uav20].lost", timeout=8000)
    assert "lost" not in page.get_attribute("tr[data-id=uav19]", "class")
    page.wait_for_function(
        "() => [...document.querySelectorAll('#alerts li.sev-critical')]"
        ".some(li => li.textContent.includes('uav20'))",
        timeout=8000,
    )
    crit = page.eval_on_selector_all("#alerts li.sev-critical", "ls => ls.map(l => l.textContent)")
    assert not any("uav19" in t for t in crit), crit
    screenshot(page, "monitor-stopped-lost")


def test_a_finished_task_is_shown_finished_with_its_controls_off(display):
    page, fakes = display["page"], display["fakes"]
    fakes.send("pause uav3 search")
    page.wait_for_selector("#steps .step-row[data-task=search][data-state=paused]", timeout=8000)
    assert page.is_enabled("button[data-task=resume]")
    assert not page.is_enabled("button[data-task=pause]")
    for u in ("uav1", "uav2"):
        fakes.send(f"sync fin1 0 {u}")
        fakes.send(f"event {u} info task_done task=fin1 task fin1 complete")
    page.wait_for_selector("#steps .step-row[data-task=fin1][data-state=finished]", timeout=8000)
    assert "finished" in page.inner_text("#steps .step-row[data-task=fin1]")
    options = page.eval_on_selector_all("#task-select option", "os => os.map(o => o.value)")
    assert "fin1" not in options, "a finished task is not one the controls act on"
    screenshot(page, "monitor-tasks", "#task-card")


def test_tiles_from_a_local_folder_are_drawn_under_the_grid(display):
    mon, page = display["monitor"], display["page"]
    x, y = _tile_xy(HOME[0], HOME[1], 17)
    with urllib.request.urlopen(f"{mon.url}tiles/17/{x}/{y}.png", timeout=5) as r:
        assert r.headers["Content-Type"] == "image/png" and r.read().startswith(b"\x89PNG")
    try:
        urllib.request.urlopen(f"{mon.url}tiles/3/0/0.png", timeout=5)
        raise AssertionError("a tile the folder does not have is a 404")
    except urllib.error.HTTPError as e:
        assert e.code == 404
    assert page.evaluate("() => S.tiles_url") == "/tiles/{z}/{x}/{y}.png"
    page.evaluate("() => { mapView.follow = false; mapView.cx = 0; mapView.cy = 0; }")
    page.evaluate("() => { mapView.scale = 1.0; drawMap(); }")
    page.wait_for_timeout(1500)
    share = page.evaluate(f"""() => {{ const c = document.querySelector('#map');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let hit = 0, n = 0;
        for (let i = 0; i < d.length; i += 4 * 331) {{ n++;
            if (Math.abs(d[i] - {TILE_RGB[0]}) < 40 && Math.abs(d[i + 1] - {TILE_RGB[1]}) < 40
                && Math.abs(d[i + 2] - {TILE_RGB[2]}) < 40) hit++; }}
        return hit / n; }}""")
    assert share > 0.5, f"only {share:.0%} of the map shows the tiles"
    screenshot(page, "monitor-tiles")


def test_another_origin_cannot_command_and_a_page_without_the_token_is_read_only(display):
    """A page from another origin sends a no-cors text/plain POST (what a browser lets any page
    do): refused, nothing reaches a UAV. The monitor opened without its token is read-only."""
    mon, fakes, ctx = display["monitor"], display["fakes"], display["ctx"]
    html = f"""<html><body><script>
      window.done = fetch("{mon.url}api/command", {{method: "POST", mode: "no-cors",
        headers: {{"Content-Type": "text/plain"}},
        body: JSON.stringify({{uav: "uav2", kind: "hold", confirm: true}})}})
        .then(() => "sent", e => "error " + e);
    </script></body></html>""".encode()

    class Evil(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 (the http.server name)
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(html)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Evil)  # another port, same host
    threading.Thread(target=server.serve_forever, daemon=True).start()
    before = _cmds(fakes)
    refused: list[int] = []
    evil = ctx.new_page()
    try:
        evil.on(
            "response",
            lambda r: refused.append(r.status) if r.url.endswith("/api/command") else None,
        )
        evil.goto(f"http://127.0.0.1:{server.server_address[1]}/evil.html")
        assert evil.evaluate("() => window.done") == "sent", (
            "the browser sent it: the monitor judges"
        )
        evil.wait_for_timeout(800)
    finally:
        evil.close()
        server.shutdown()
        server.server_close()
    assert _cmds(fakes) == before, "a cross-origin POST reached a UAV"
    assert refused and all(400 <= s < 500 for s in refused), refused
    ro = open_page(ctx, mon.url)  # no ?token=, and a new tab keeps nothing
    ro.wait_for_selector("#fleet tbody tr[data-id=uav2]", timeout=10000)
    assert ro.evaluate("() => document.body.classList.contains('readonly')")
    assert ro.is_visible("#readonly-badge")
    assert not ro.is_enabled("tr[data-id=uav2] button[data-cmd=hold]")
    screenshot(ro, "monitor-readonly")
    ro.close()


def test_an_ack_is_shown_with_the_state_and_reason_the_agent_gave(display):
    mon, page, fakes = display["monitor"], display["page"], display["fakes"]
    fakes.send("ack uav4 rejected inside the geofence margin: refused")
    page.wait_for_timeout(300)
    status, body = mon.post("/api/command", {"uav": "uav4", "kind": "hold", "confirm": True})
    assert status == 200 and body["acks"][0]["state"] == "rejected", body
    li = page.locator("#acks li[data-state=rejected]").first
    li.wait_for(timeout=5000)
    assert "inside the geofence margin: refused" in li.inner_text()
    assert "ack-bad" in li.get_attribute("class")


def test_with_one_uav_left_the_graph_badge_says_so(display):
    """Last in this module: every UAV but one goes."""
    page, fakes = display["page"], display["fakes"]
    for u in IDS[1:18]:
        fakes.send(f"vanish {u}")
    page.wait_for_function(
        "() => document.querySelector('#graph-badge').textContent === 'graph: 1 UAV, no links'",
        timeout=8000,
    )
    assert "margin" not in page.inner_text("#graph-badge")
    screenshot(page, "monitor-one-uav")
