"""GET /api/state and the controls, against real Zenoh publishers in other processes."""

from __future__ import annotations

import json
import time

import pytest

from couav.errors import ValidationError
from tests.monitor.conftest import has_widget, start_fakes

pytestmark = pytest.mark.timeout(120)

BAD_TASK = {
    "version": 1,
    "name": "bad",
    "policy": "abort",
    "actions": [
        {
            "kind": "goto",
            "uav": "uav1",
            "step": 0,
            "sync": True,
            "north": 5,
            "east": 5,
        },  # first is not takeoff
        {"kind": "takeoff", "uav": "uav2", "step": 0, "sync": True, "alt": "high"},  # wrong type
        {"kind": "fly", "uav": "uav2", "step": 1, "sync": False},  # unknown kind
        {"kind": "land", "uav": "uav1", "step": 1, "sync": False, "colour": "red"},  # unknown key
    ],
}


RULES_TASK = {
    "version": 1,
    "name": "rules",
    "policy": "abort",
    "actions": [
        {
            "kind": "goto",
            "uav": "uav1",
            "step": 0,
            "sync": True,
            "north": 5,
            "east": 5,
        },  # first is not takeoff
        {"kind": "takeoff", "uav": "uav2", "step": 0, "sync": True, "alt": 10},
        {
            "kind": "hold",
            "uav": "uav2",
            "step": 1,
            "sync": False,
            "hold_s": 2,
        },  # last is not land/rtl
        {"kind": "land", "uav": "uav1", "step": 1, "sync": False},
    ],
}


def _uav(state: dict, uav_id: str) -> dict:
    return next(u for u in state["uavs"] if u["id"] == uav_id)


def test_state_reflects_real_publishers(fleet):
    mon = fleet["monitor"]
    s1 = mon.get("/api/state")
    u1 = _uav(s1, "uav1")
    for key in ("id", "lat", "lon", "alt", "battery_pct", "mode", "step"):
        assert key in u1
    assert u1["mode"] == "MISSION" and u1["step"] == 1 and not u1["lost"]
    assert (
        47.39 < u1["lat"] < 47.40
        and 8.54 < u1["lon"] < 8.55
        and u1["alt"] == pytest.approx(508.0, abs=0.5)
    )
    assert s1["origin"]["lat"] == pytest.approx(47.397742)
    time.sleep(0.6)
    s2 = mon.get("/api/state")
    u1b = _uav(s2, "uav1")
    moved = ((u1b["east"] - u1["east"]) ** 2 + (u1b["north"] - u1["north"]) ** 2) ** 0.5
    assert moved > 1.0, "the UAV flies at 5 m/s: it must have moved"
    assert u1b["speed"] == pytest.approx(5.0, abs=0.1)
    assert u1b["energy"]["flown_j"] > u1["energy"]["flown_j"] >= 0
    assert len(u1b["trail"]) > 3
    # uav1 circles at 20 m radius around (0, 0), uav2 around (30, 0): within the 50 m range
    link = next(k for k in s2["links"] if {k["a"], k["b"]} == {"uav1", "uav2"})
    assert link["distance_m"] < 90 and 0 <= link["quality"] <= 1
    assert link["class"] in ("good", "weak", "broken")


def test_events_and_step_progress(fleet):
    mon, fakes = fleet["monitor"], fleet["fakes"]
    fakes.send("event uav2 warning battery_low battery at 25 percent")
    fakes.send("sync search 1 uav1")
    s = mon.wait_state(
        lambda s: (
            any(e["kind"] == "battery_low" for e in s["events"])
            and any(t["task"] == "search" and t["arrived"] for t in s["steps"])
        ),
        10,
        "event and sync",
    )
    ev = next(e for e in s["events"] if e["kind"] == "battery_low")
    assert ev["severity"] == "warning" and ev["uav"] == "uav2" and "25 percent" in ev["text"]
    step = next(t for t in s["steps"] if t["task"] == "search")
    assert (
        step["current_step"] == 1
        and step["arrived"] == ["uav1"]
        and step["waiting_for"] == ["uav2"]
    )


def test_command_needs_confirmation_and_shows_the_ack(fleet):
    mon, fakes = fleet["monitor"], fleet["fakes"]
    status, body = mon.post("/api/command", {"uav": "uav1", "kind": "hold"})
    assert status == 409 and body["needs_confirmation"]
    time.sleep(0.3)
    assert not fakes.matching(r"^cmd uav1 hold"), "an unconfirmed command must not be sent"
    status, body = mon.post("/api/command", {"uav": "uav1", "kind": "hold", "confirm": True})
    assert status == 200, body
    assert [a["state"] for a in body["acks"]] == ["done"]
    assert body["acks"][0]["cmd_id"] == body["sent"][0]["cmd_id"]
    fakes.wait_for(r"^cmd uav1 hold")
    s = mon.wait_state(lambda s: _uav(s, "uav1")["mode"] == "HOLD", 5, "uav1 holding")
    assert any(a["cmd_id"] == body["sent"][0]["cmd_id"] and a["state"] == "done" for a in s["acks"])
    # bad input: unknown UAV, unknown kind; the monitor answers and keeps going
    assert mon.post("/api/command", {"uav": "ghost", "kind": "land", "confirm": True})[0] == 404
    assert mon.post("/api/command", {"uav": "uav1", "kind": "explode", "confirm": True})[0] == 400
    assert mon.post("/api/command", {"uav": "*", "kind": "land", "confirm": True})[0] == 400


def test_bad_task_file_shows_every_error_and_sends_nothing(fleet):
    mon, fakes = fleet["monitor"], fleet["fakes"]
    before = len(fakes.matching(r"^cmd "))
    status, body = mon.post(
        "/api/task/start", {"name": "bad.json", "text": json.dumps(BAD_TASK), "confirm": True}
    )
    assert status == 400 and not body["ok"]
    paths = [p["path"] for p in body["problems"]]
    assert paths == ["actions[1].alt", "actions[2].kind", "actions[3].colour"], body["problems"]
    s = mon.get("/api/state")
    assert s["task_errors"]["ok"] is False and len(s["task_errors"]["problems"]) == len(
        body["problems"]
    )
    time.sleep(0.5)
    assert len(fakes.matching(r"^cmd ")) == before, "a task with errors must send nothing"
    # a structurally sound task with rule errors: every one of them, and still nothing sent
    status, body = mon.post(
        "/api/task/start", {"name": "rules.json", "text": json.dumps(RULES_TASK), "confirm": True}
    )
    assert status == 400
    assert [p["path"] for p in body["problems"]] == ["actions[0].kind", "actions[2].kind"], body[
        "problems"
    ]
    time.sleep(0.3)
    assert len(fakes.matching(r"^cmd ")) == before
    status, body = mon.post("/api/task/validate", {"name": "broken.yaml", "text": "actions: [1, 2"})
    assert status == 200 and not body["ok"] and "YAML" in body["problems"][0]["message"]


def test_gui_app_callback_over_the_bus(fleet):
    mon, app = fleet["monitor"], fleet["app"]
    spec = mon.get("/api/state")["gui"]["testapp"]
    types = [w["type"] for w in spec["panels"][0]["widgets"]]
    assert {"number", "text", "select", "label", "table", "plot", "button"} <= set(types)
    assert spec["overlays"][0]["type"] == "polygon"
    status, body = mon.post(
        "/api/gui/testapp/event",
        {"widget": "go", "values": {"count": 4, "note": "x", "mode": "fast"}},
    )
    assert status == 200 and body == {"ok": True, "message": "made 4 marks"}
    app.wait_for(r"clicked count=4 mode=fast note=x")
    s = mon.wait_state(
        lambda s: any(o["id"] == "marks" for o in s["gui"]["testapp"]["overlays"]), 5, "marks"
    )
    marks = next(o for o in s["gui"]["testapp"]["overlays"] if o["id"] == "marks")
    assert len(marks["points"]) == 4
    # a callback's error comes back to the operator; out-of-range input never reaches the app
    status, body = mon.post(
        "/api/gui/testapp/event", {"widget": "go", "values": {"count": 2, "note": "fail"}}
    )
    assert status == 200 and body["ok"] is False and "fail" in body["message"]
    status, body = mon.post("/api/gui/testapp/event", {"widget": "go", "values": {"count": 99}})
    assert status == 400 and "Count: must be >= 1 and <= 10, got 99" in body["error"]
    assert mon.post("/api/gui/nosuchapp/event", {"widget": "go"})[0] == 404
    # a change of an input calls its on_change, and the inputs then show the operator's values
    status, body = mon.post(
        "/api/gui/testapp/event", {"widget": "mode", "value": "fast", "values": {"mode": "fast"}}
    )
    assert status == 200 and body == {"ok": True, "message": "mode is now fast"}
    app.wait_for(r"mode changed to fast")
    s = mon.wait_state(
        lambda s: (
            next(w for w in s["gui"]["testapp"]["panels"][0]["widgets"] if w["id"] == "mode")[
                "value"
            ]
            == "fast"
        ),
        5,
        "the select showing fast",
    )


def test_garbage_and_disappearing_uav_are_marked_lost(fleet):
    mon, tmp = fleet["monitor"], fleet["tmp"]
    fakes = start_fakes(tmp, mon.zenoh_port, "uav8,uav9", name="fakes-bad")
    try:
        mon.wait_state(
            lambda s: {"uav8", "uav9"} <= {u["id"] for u in s["uavs"] if not u["lost"]},
            15,
            "uav8, uav9",
        )
        fakes.send("garbage uav8")
        s = mon.wait_state(lambda s: _uav(s, "uav8")["lost"], 5, "uav8 lost")
        assert "garbage" in _uav(s, "uav8")["lost_reason"] and _uav(s, "uav8")["bad_payloads"] > 0
        assert not _uav(s, "uav9")["lost"], "one UAV's garbage must not touch another"
        assert any(e["uav"] == "uav8" and e["kind"] == "garbage" for e in s["events"])
        fakes.send("vanish uav9")
        s = mon.wait_state(lambda s: _uav(s, "uav9")["lost"], 5, "uav9 lost")
        assert "liveliness" in _uav(s, "uav9")["lost_reason"]
        # the monitor keeps working: the others still update, and a lost UAV drops out of the link
        # graph
        t0 = _uav(s, "uav1")["t"]
        s = mon.wait_state(lambda s: _uav(s, "uav1")["t"] > t0, 5, "uav1 still updating")
        assert all("uav9" not in (k["a"], k["b"]) for k in s["links"])
        fakes.send("sane uav8")
        mon.wait_state(lambda s: not _uav(s, "uav8")["lost"], 5, "uav8 back")
    finally:
        fakes.stop()


def test_search_example_plans_and_shows_the_plan_before_flying(fleet):
    import sys

    from tests.monitor.conftest import REPO, Proc

    mon, tmp = fleet["monitor"], fleet["tmp"]
    dep = tmp / "app.toml"
    dep.write_text(
        f'[bus]\nconnect = ["tcp/127.0.0.1:{mon.zenoh_port}"]\nlisten = ["tcp/127.0.0.1:0"]\n'
        'rendezvous = "off"\n'
    )
    app = Proc(
        [sys.executable, str(REPO / "examples" / "gui_search_app.py"), "--config", str(dep)],
        tmp / "search-app.log",
    )
    try:
        app.wait_for("search application ready", 30)
        mon.wait_state(lambda s: has_widget(s, "search", "fly"), 10, "the search panel")
        # the fake UAVs circle up to 70 m apart: a range that keeps them connected where they stand
        values = {
            "uavs": 3,
            "area": 100,
            "points": 12,
            "range": 100,
            "speed": 4,
            "seed": 2,
            "algo": "best",
        }
        status, body = mon.post("/api/gui/search/event", {"widget": "plan", "values": values})
        assert status == 200 and body == {
            "ok": False,
            "message": "3 UAVs asked for, 2 alive: uav1, uav2",
        }
        values["uavs"] = 2  # the live fleet: the fake UAVs
        status, body = mon.post("/api/gui/search/event", {"widget": "plan", "values": values})
        assert status == 200 and body["ok"], body
        assert "planned 12 targets for 2 UAVs" in body["message"]
        s = mon.wait_state(
            lambda s: s["plan"] is not None and s["plan"]["name"] == "search-2", 10, "the plan"
        )
        plan = s["plan"]
        assert [r["uav"] for r in plan["routes"]] == ["uav1", "uav2"]
        assert (
            len(plan["targets"]) == 12
            and len(plan["geofence"]) == 4
            and plan["comm_range_m"] == 100
        )
        assert all(len(r["points"]) == len(r["times"]) >= 2 for r in plan["routes"])
        assert all(r["energy_j"] > 1000 for r in plan["routes"]), "predicted by couav.energy"
        assert s["plan_elapsed_s"] is None, "shown, not flown"
        s = mon.wait_state(  # the card follows its application within a round trip
            lambda s: len(_widget(s, "search", "routes")["rows"]) == 2, 5, "the routes table"
        )
        assert all(r[3] > 1 for r in _widget(s, "search", "routes")["rows"])
        # bad operator input is refused before the application sees it
        status, body = mon.post(
            "/api/gui/search/event", {"widget": "plan", "values": {**values, "uavs": 0}}
        )
        assert status == 400
    finally:
        app.stop()


def test_map_tile_setting_is_validated(fleet):
    mon = fleet["monitor"]
    status, body = mon.post("/api/settings", {"tiles_url": "http://tiles.local/{z}/{x}/{y}.png"})
    assert status == 200 and body["tiles_url"] == "http://tiles.local/{z}/{x}/{y}.png"
    assert mon.get("/api/state")["tiles_url"] == "http://tiles.local/{z}/{x}/{y}.png"
    for bad in ("javascript:alert(1)", "http://x/no-placeholders.png", "http://a b/{z}/{x}/{y}", 5):
        assert mon.post("/api/settings", {"tiles_url": bad})[0] == 400, bad
    assert mon.post("/api/settings", {"tiles_url": None}) == (200, {"tiles_url": None})


def test_cli_bad_arguments_are_one_line(tmp_path, capsys):
    import socket

    from couav.cli.main import main
    from couav.transport import free_port

    def run(*args) -> tuple[int, str]:
        try:
            rc = main(["monitor", *args])
        except SystemExit as e:  # argparse: bad arguments
            rc = e.code
        return rc, capsys.readouterr().err

    rc, err = run("--http", "nonsense")
    assert rc == 2 and "--http" in err and len(err.strip().splitlines()) == 1
    rc, err = run("--comm-range", "-5")
    assert rc == 2 and "--comm-range: must be > 0, got -5" in err
    rc, err = run("--config", str(tmp_path / "missing.toml"), "--http", "127.0.0.1:0")
    assert rc == 1 and "does not exist" in err and len(err.strip().splitlines()) == 1
    rc, err = run("--tiles", str(tmp_path / "nowhere"), "--http", "127.0.0.1:0")
    assert rc == 1 and "no such folder" in err and len(err.strip().splitlines()) == 1
    weak = tmp_path / "weak.toml"
    weak.write_text('[monitor]\nsecret = "short"\ncolour = 1\n')
    rc, err = run("--config", str(weak), "--http", "127.0.0.1:0")
    assert rc == 1 and "monitor.secret" in err and "monitor.colour" in err, err
    dep = tmp_path / "d.toml"
    dep.write_text(f'[bus]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\nrendezvous = "off"\n')
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        rc, err = run("--config", str(dep), "--http", f"127.0.0.1:{busy.getsockname()[1]}")
    assert rc == 1 and "cannot serve" in err and len(err.strip().splitlines()) == 1, err


def test_task_abort_holds_every_member(fleet):
    mon, fakes = fleet["monitor"], fleet["fakes"]
    assert mon.post("/api/task/control", {"task": "search", "kind": "abort"})[0] == 409
    assert (
        mon.post("/api/task/control", {"task": "nosuch", "kind": "abort", "confirm": True})[0]
        == 400
    )
    status, body = mon.post(
        "/api/task/control", {"task": "search", "kind": "abort", "confirm": True}
    )
    assert status == 200 and {s["uav"] for s in body["sent"]} == {
        "uav1",
        "uav2",
    }  # the alive members
    assert all(s["kind"] == "hold" for s in body["sent"]) and all(
        a["state"] == "done" for a in body["acks"]
    )
    fakes.wait_for(r"^cmd uav2 hold")


# ---- who may command -----------------------------------------------------------------------------


def _cmds(fakes) -> int:
    return len(fakes.matching(r"^cmd "))


def test_commands_need_the_secret_json_and_the_monitors_own_origin(fleet):
    """A page from another origin (a no-cors text/plain POST), a request without the secret or
    with a wrong one, a non-JSON body: each refused with 4xx, and nothing reaches a UAV."""
    mon, fakes = fleet["monitor"], fleet["fakes"]
    body = json.dumps({"uav": "uav2", "kind": "hold", "confirm": True}).encode()
    auth = {"Authorization": f"Bearer {mon.token}"}
    before = _cmds(fakes)
    evil = {"Content-Type": "text/plain", "Origin": "http://evil.example"}
    cases = {
        "cross-origin text/plain, no secret": (evil, 403),
        "cross-origin text/plain, with the secret": ({**evil, **auth}, 403),
        "another port on this host": (
            {"Content-Type": "application/json", "Origin": "http://127.0.0.1:1", **auth},
            403,
        ),
        "cross-site fetch metadata": (
            {"Content-Type": "application/json", "Sec-Fetch-Site": "cross-site", **auth},
            403,
        ),
        "no secret": ({"Content-Type": "application/json"}, 401),
        "wrong secret": (
            {"Content-Type": "application/json", "Authorization": "Bearer x" * 3},
            403,
        ),
        "not JSON": ({"Content-Type": "text/plain", **auth}, 415),
    }
    for what, (headers, code) in cases.items():
        status, reply = mon.post_raw("/api/command", body, headers)
        assert status == code, (what, status, reply)
        assert reply["refused"] is True and reply["error"], what
    for path in ("/api/task/control", "/api/settings", "/api/task/start", "/api/gui/testapp/event"):
        assert mon.post_raw(path, b"{}", {"Content-Type": "application/json"})[0] == 401, path
    time.sleep(0.5)
    assert _cmds(fakes) == before, "a refused request must send nothing"
    # the page's own origin with the secret is what goes through
    origin = mon.url.rstrip("/")
    status, reply = mon.post_raw(
        "/api/command", body, {"Content-Type": "application/json", "Origin": origin, **auth}
    )
    assert status == 200 and [a["state"] for a in reply["acks"]] == ["done"], reply
    fakes.wait_for(r"^cmd uav2 hold")
    # read-only views stay open on loopback, but not to a rebound host name
    assert mon.get("/api/state")["uavs"]
    import urllib.error
    import urllib.request

    req = urllib.request.Request(mon.url + "api/state", headers={"Host": "evil.example"})
    try:
        urllib.request.urlopen(req, timeout=5)
        raise AssertionError("a rebound Host must be refused")
    except urllib.error.HTTPError as e:
        assert e.code == 403


def test_every_field_is_checked_before_anything_is_sent(fleet):
    mon, fakes = fleet["monitor"], fleet["fakes"]
    before = _cmds(fakes)
    good = {"uav": "uav1", "kind": "hold", "confirm": True}
    bad = {
        "timeout": ({**good, "timeout": "x"}, "timeout"),
        "timeout null": ({**good, "timeout": None}, "timeout"),
        "timeout -5": ({**good, "timeout": -5}, "timeout"),
        "timeout 0": ({**good, "timeout": 0}, "timeout"),
        "timeout 1e9": ({**good, "timeout": 1e9}, "timeout"),
        "confirm 'yes'": ({**good, "confirm": "yes"}, "confirm"),
        "uav 5": ({**good, "uav": 5}, "uav"),
        "uav null": ({**good, "uav": None}, "uav"),
        "kind": ({**good, "kind": "explode"}, "kind"),
        "unknown field": ({**good, "speed": 3}, "speed"),
    }
    for what, (body, path) in bad.items():
        status, reply = mon.post("/api/command", body)
        assert status == 400, (what, status, reply)
        assert path in [p["path"] for p in reply["problems"]], (what, reply)
    status, reply = mon.post("/api/command", {"uav": 7, "kind": "fly", "timeout": "x"})
    assert status == 400 and {p["path"] for p in reply["problems"]} == {"uav", "kind", "timeout"}
    for body, path in (
        ({"task": "search", "kind": "pause", "confirm": True, "timeout": -1}, "timeout"),
        ({"task": "no such/task", "kind": "pause", "confirm": True}, "task"),
    ):
        status, reply = mon.post("/api/task/control", body)
        assert status == 400 and path in [p["path"] for p in reply["problems"]], reply
    status, reply = mon.post("/api/task/start", {"name": "t.json", "text": 5, "confirm": "yes"})
    assert status == 400 and reply["problems"][0]["path"] == "confirm"
    time.sleep(0.5)
    assert _cmds(fakes) == before, "a request with a bad field must send nothing"
    assert mon.post("/api/command", {**good, "timeout": 2.5})[0] == 200


def test_a_finished_task_cannot_be_paused(fleet):
    mon, fakes = fleet["monitor"], fleet["fakes"]
    for u in ("uav1", "uav2"):
        fakes.send(f"sync done9 0 {u}")
        fakes.send(f"event {u} info task_done task=done9 task done9 complete")
    mon.wait_state(
        lambda s: any(t["task"] == "done9" and t["state"] == "finished" for t in s["steps"]),
        5,
        "the task finished",
    )
    before = _cmds(fakes)
    for kind in ("pause", "resume", "abort"):
        status, reply = mon.post(
            "/api/task/control", {"task": "done9", "kind": kind, "confirm": True}
        )
        assert status == 409 and "finished" in reply["error"], reply
    time.sleep(0.3)
    assert _cmds(fakes) == before


# ---- GUI APIs that recover -----------------------------------------------------------------------


def test_no_other_session_can_take_over_an_applications_card(fleet):
    """A rogue session puts a spec for the test application with seq 10**9, declares the
    application's liveliness under its own session id and answers spec queries: the real card
    stays, and the real application's later updates still show."""
    from couav.transport import Bus, BusConfig, keys
    from couav.transport.schemas import GuiSpec, MonitorHello

    mon, app = fleet["monitor"], fleet["app"]
    title = mon.get("/api/state")["gui"]["testapp"]["title"]
    rogue_spec = GuiSpec(app="testapp", seq=10**9, title="PWNED", panels=(), overlays=(), t=0.0)
    with Bus(BusConfig.for_test(None, [mon.zenoh_port])) as bus:
        bus.queryable(keys.gui_spec("testapp"), MonitorHello, lambda k, m: rogue_spec)
        bus.declare_liveliness(keys.gui_alive("testapp", bus.zid))
        time.sleep(0.3)
        for _ in range(3):
            bus.put(keys.gui_spec("testapp"), rogue_spec)
        s = mon.wait_state(
            lambda s: any("another session" in e["text"] for e in s["events"]), 5, "the warning"
        )
        time.sleep(1.0)  # the monitor asks the owner after each put: its answers win
        s = mon.get("/api/state")
        assert s["gui"]["testapp"]["title"] == title and s["gui"]["testapp"]["seq"] < 10**9
        status, body = mon.post(
            "/api/gui/testapp/event",
            {"widget": "go", "values": {"count": 3, "note": "owner", "mode": "fast"}},
        )
        assert status == 200 and body == {"ok": True, "message": "made 3 marks"}, body
        app.wait_for(r"clicked count=3 mode=fast note=owner")
        mon.wait_state(
            lambda s: "count=3" in _widget(s, "testapp", "result")["text"], 5, "the owner's update"
        )
        assert mon.get("/api/state")["gui"]["testapp"]["title"] == title


def _widget(s: dict, app: str, wid: str) -> dict:
    for p in s["gui"][app]["panels"]:
        for w in p["widgets"]:
            if w["id"] == wid:
                return w
    raise KeyError(wid)


def test_an_app_whose_publications_are_lost_still_appears(fleet):
    """The monitor asks every application that appears, and asks again: an application whose
    every spec put is lost still gets its card."""
    from couav.monitor.gui_api import GuiApp
    from couav.transport import Bus, BusConfig

    mon = fleet["monitor"]
    bus = Bus(BusConfig.for_test(None, [mon.zenoh_port]))
    real_put = bus.put
    bus.put = lambda key, msg, **kw: None if key.endswith("/spec") else real_put(key, msg, **kw)
    try:
        with GuiApp("quiet", title="Lost publications", bus=bus) as app:
            p = app.panel("p", "P")
            p.label("l", "hello")
            s = mon.wait_state(lambda s: "quiet" in s["gui"], 12, "the card without any put")
            assert _widget(s, "quiet", "l")["text"] == "hello"
        mon.wait_state(lambda s: "quiet" not in s["gui"], 5, "the card gone with its app")
    finally:
        bus.close()


def test_a_refused_change_is_rolled_back(fleet):
    """A refused change (a bad widget, a bad overlay, a bad batch) leaves the application's
    spec as it was, so the next valid change goes through."""
    from couav.monitor.gui_api import GuiApp
    from couav.transport import Bus, BusConfig

    mon = fleet["monitor"]
    with Bus(BusConfig.for_test(None, [mon.zenoh_port])) as bus, GuiApp("undo", bus=bus) as app:
        p = app.panel("p", "P")
        p.number("n", "N", value=1, min=0, max=5)
        with pytest.raises(ValidationError):
            p.number("m", "M", value=9, min=0, max=5)  # value outside its bounds
        with pytest.raises(ValidationError):
            app.points("o", [(0.0, float("nan"))])
        with pytest.raises(ValidationError):
            app.update("n", value=99)
        with pytest.raises(ValidationError), app.batch():
            p.label("ok", "fine")
            app.line("bad", [(0, 0)], color="red")  # not #rrggbb, one point
        assert [w["id"] for w in p.widgets] == ["n"] and app.overlays == {}
        assert p.widgets[0]["value"] == 1
        p.label("after", "still works")
        app.update("n", value=4)

        def both_changes(s):  # one spec a change: the label's may come before the update's
            if "undo" not in s["gui"]:
                return False
            ids = {w["id"]: w for w in s["gui"]["undo"]["panels"][0]["widgets"]}
            return set(ids) == {"n", "after"} and ids["n"].get("value") == 4

        s = mon.wait_state(both_changes, 8, "the valid changes on the page")
        assert _widget(s, "undo", "n")["value"] == 4 and _widget(s, "undo", "after")


def test_commands_are_built_through_the_shared_vocabulary():
    """What the monitor sends is decoded into the action struct every agent decodes it with:
    a field the vocabulary does not know, or a bad value, is refused with its path."""
    from couav.monitor import controls
    from couav.transport import actions

    out = controls.outgoing("pause", {"task": "search-1"})
    assert isinstance(out.action, actions.Pause) and out.action.task == "search-1" and out.high
    assert isinstance(controls.outgoing("rtl").action, actions.Rtl)
    for kind, args, path in (
        ("hold", {"speed": 3}, "action.speed"),
        ("pause", {"task": "no/such task"}, "action.task"),
        ("fly", {}, "action"),
    ):
        with pytest.raises(ValidationError) as e:
            controls.outgoing(kind, args)
        assert any(p.path.startswith(path) for p in e.value.problems), (kind, e.value.problems)


def test_a_task_with_trajectories_goes_through_the_upload(fleet):
    """The trajectory action of the shared vocabulary is a task action like any other: checked
    with every problem named; flown through the upload in test_monitor_real_agent.py."""
    mon = fleet["monitor"]
    path = [[0, 0, 0], [4, 2, 0], [8, 8, 0]]
    acts = []
    for u in ("uav1", "uav2", "uav3"):
        acts += [
            {"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": 5},
            {"kind": "trajectory", "uav": u, "step": 1, "sync": False, "alt": 5, "points": path},
            {"kind": "land", "uav": u, "step": 1, "sync": False},
        ]
    doc = {"version": 1, "name": "traj", "actions": acts}
    status, body = mon.post("/api/task/validate", {"name": "traj.json", "text": json.dumps(doc)})
    assert status == 200 and body["ok"] and body["uavs"] == ["uav1", "uav2", "uav3"], body
    acts[1] = {**acts[1], "points": [[0, 0, 0], [4, 2, 0], [2, 8, 0]]}  # back in time
    acts[4] = {**acts[4], "speed": 3}  # not a field of a trajectory
    status, body = mon.post(
        "/api/task/start", {"name": "t.json", "text": json.dumps(doc), "confirm": True}
    )
    assert status == 400 and not body["ok"]
    paths = [p["path"] for p in body["problems"]]
    assert any(p.startswith("actions[1].points") for p in paths), paths
    assert any(p.startswith("actions[4].speed") for p in paths), paths
