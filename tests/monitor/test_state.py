"""The view model's derived views, on plain status objects (pure logic, no bus)."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pytest

from couav.errors import ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.monitor.plan_view import PlanView, RouteView, route_energy
from couav.monitor.state import MonitorConfig, MonitorState

HOME = GeoPoint(47.397742, 8.545594, 488.0)
FRAME = LocalFrame(HOME)


@dataclass
class St:
    id: str
    lat: float
    lon: float
    alt: float
    vx: float = 0.0
    vy: float = 0.0
    vz: float = 0.0
    t: float = 0.0
    vt: float = 0.0
    rel_alt: float = 20.0
    heading: float = 0.0
    armed: bool = True
    mode: str = "MISSION"
    activity: str = "unknown"
    avoids: bool = False
    held: str | None = None
    in_air: bool = True
    battery_v: float | None = 16.0
    battery_a: float | None = 10.0
    battery_pct: float | None = 80.0
    gps_ok: bool = True
    step: int | None = 0
    task: str | None = None
    paused: bool = False
    target_lat: float | None = None
    target_lon: float | None = None
    target_alt: float | None = None
    target_speed: float | None = None
    home_lat: float | None = HOME.lat
    home_lon: float | None = HOME.lon
    home_alt: float | None = HOME.alt


def at(uav: str, e: float, n: float, **kw) -> St:
    lat, lon, alt = FRAME.to_geodetic(e, n, 20.0)
    return St(uav, float(lat), float(lon), float(alt), **kw)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_graph_break_is_predicted_from_velocities():
    clock = Clock()
    s = MonitorState(MonitorConfig(comm_range_m=50.0, lookahead_s=30.0), clock=clock)
    s.on_status(at("a", 0, 0))
    s.on_status(at("b", 30, 0, vx=2.0))  # flies east at 2 m/s: 50 m is reached after 10 s
    g = s.graph_outlook(clock())
    assert g["connected"] and g["min_margin_m"] == pytest.approx(20.0, abs=0.1)
    assert g["breaks_in_s"] == pytest.approx(10.5, abs=0.51) and sorted(g["break_link"]) == [
        "a",
        "b",
    ]
    s.on_status(at("b", 30, 0, vx=-1.0))  # turned back: no break ahead
    assert s.graph_outlook(clock())["breaks_in_s"] is None


def test_graph_break_follows_the_timed_plan_when_flying_it():
    clock = Clock()
    s = MonitorState(MonitorConfig(comm_range_m=50.0, lookahead_s=30.0), clock=clock)
    plan = PlanView(
        routes=(
            RouteView("a", ((0, 0, 20), (0, 0, 20)), (0.0, 100.0)),
            RouteView("b", ((30, 0, 20), (130, 0, 20)), (0.0, 100.0)),
        ),
        origin=HOME,
    )
    s.set_plan(plan, started=True)
    s.on_status(at("a", 0, 0))
    s.on_status(at("b", 30, 0))  # hovering now, but the plan takes it away at 1 m/s
    g = s.graph_outlook(clock())
    assert g["breaks_in_s"] == pytest.approx(20.0, abs=0.51)


def test_links_quality_classes_and_lost_uavs():
    clock = Clock()
    s = MonitorState(MonitorConfig(comm_range_m=50.0, stale_s=3.0), clock=clock)
    s.on_status(at("a", 0, 0))
    s.on_status(at("b", 10, 0))
    s.on_status(at("c", 55, 0))
    links = {(k["a"], k["b"]): k for k in s.links(clock())}
    assert links[("a", "b")]["class"] == "good" and links[("a", "b")]["quality"] == pytest.approx(
        0.8, abs=0.01
    )
    assert links[("b", "c")]["class"] == "weak"
    assert links[("a", "c")]["class"] == "broken" and links[("a", "c")]["quality"] == 0
    clock.t += 5  # nobody spoke for 5 s: all lost
    j = s.to_json()
    assert all(u["lost"] and "silent" in u["lost_reason"] for u in j["uavs"]) and j["links"] == []
    s.on_status(at("a", 0, 0))
    s.on_garbage("b", "couav/b/status", "not msgpack")
    j = {u["id"]: u for u in s.to_json()["uavs"]}
    assert not j["a"]["lost"] and "garbage" in j["b"]["lost_reason"]


def test_targets_visited_energy_and_steps():
    clock = Clock()
    s = MonitorState(MonitorConfig(visit_radius_m=3.0, battery_capacity_j=100_000.0), clock=clock)
    s.set_plan(
        PlanView(
            origin=HOME,
            targets=((10, 0), (50, 50)),
            routes=(RouteView("a", ((0, 0, 20), (10, 0, 20)), None, 20_000.0),),
        )
    )
    s.on_status(at("a", 0, 0, vt=0.0))
    s.on_status(at("a", 9, 1, vt=2.0))  # 1.4 m from the first target; 160 W for 2 s
    assert s.visited == {0}
    j = s.to_json()["uavs"][0]["energy"]
    assert j["flown_j"] == pytest.approx(320.0) and j["predicted_j"] == 20_000.0
    # 80 % of 100 kJ now, 19.68 kJ still to fly: 60.3 % left at landing
    assert j["left_at_landing_pct"] == pytest.approx(60.3, abs=0.05)
    s.set_task("t", {"a", "b"}, steps=3)
    s.on_sync("t", 0, "a")
    s.on_sync("t", 0, "b")
    s.on_sync("t", 1, "b")
    (p,) = s.step_progress()
    assert (
        p["steps_done"] == 1
        and p["current_step"] == 1
        and p["waiting_for"] == ["a"]
        and p["steps_total"] == 3
    )


def test_plan_document_reports_every_problem():
    with pytest.raises(ValidationError) as e:
        PlanView.from_json(
            {
                "routes": [{"uav": "", "points": [[0, "x"]], "times": [0, 1]}],
                "targets": [[1]],
                "geofence": [[0, 0], [1, 1]],
                "comm_range_m": -1,
            }
        )
    paths = {p.path for p in e.value.problems}
    assert {
        "routes[0].uav",
        "routes[0].points[0][1]",
        "routes[0].times",
        "targets[0]",
        "geofence",
        "comm_range_m",
    } <= paths
    good = PlanView(
        name="p",
        origin=HOME,
        routes=(RouteView("a", ((0, 0, 1), (1, 1, 1)), (0.0, 2.0), 5.0),),
        targets=((1.0, 2.0),),
        geofence=((0, 0), (1, 0), (1, 1)),
        comm_range_m=40.0,
    )
    assert PlanView.from_json(good.to_json()) == good


def test_energy_series_survives_a_vehicle_clock_jump():
    s = MonitorState(MonitorConfig())
    for vt in (0.0, 1.0, 2.0):
        s.on_status(at("a", 0, 0, vt=vt))
    s.on_status(at("a", 0, 0, vt=0.5))  # the agent switched to the autopilot's clock
    s.on_status(at("a", 0, 0, vt=1.5))
    series = s.to_json()["uavs"][0]["energy_series"]
    xs = [x for x, _ in series]
    assert xs == sorted(xs) and xs[-1] == pytest.approx(3.0)
    assert s.uavs["a"].energy_flown_j == pytest.approx(
        3 * 160.0
    )  # the jump itself is not integrated


def test_energy_left_at_landing_with_a_measured_capacity():
    s = MonitorState(MonitorConfig())  # no configured capacity
    s.set_plan(
        PlanView(origin=HOME, routes=(RouteView("a", ((0, 0, 20), (10, 0, 20)), None, 10_000.0),))
    )
    s.on_status(at("a", 0, 0, vt=0.0, battery_pct=90.0))
    assert s.to_json()["uavs"][0]["energy"]["left_at_landing_pct"] is None  # nothing measured yet
    for k in range(1, 6):  # 160 W x 25 s = 4 kJ for 2 %: 200 kJ a pack
        s.on_status(at("a", 0, 0, vt=5.0 * k, battery_pct=90.0 - 0.4 * k))
    e = s.to_json()["uavs"][0]["energy"]
    assert e["capacity_measured"] and e["capacity_j"] == pytest.approx(200_000.0)
    assert e["left_at_landing_pct"] == pytest.approx(88.0 - 100 * 6_000 / 200_000, abs=0.05)


def test_ground_link_from_pings():
    s = MonitorState(MonitorConfig())
    s.on_status(at("a", 0, 0))
    for rtt in (2.0, None, 4.0, 3.0):
        s.on_ping("a", rtt)
    g = s.to_json()["uavs"][0]["ground_link"]
    assert g == {"rtt_ms": 3.0, "loss": 0.25, "samples": 4}


@dataclass
class Ev:
    id: str
    severity: str
    kind: str
    message: str
    data: dict | None = None


def test_the_whole_flights_energy_is_kept_decimated_not_cut():
    s = MonitorState(MonitorConfig(energy_points=60))
    st = at("a", 0, 0)
    for k in range(1800):  # half an hour at 1 Hz
        st.vt = 1.0 * k
        s.on_status(st)
    series = s.to_json()["uavs"][0]["energy_series"]
    assert 30 <= len(series) <= 60
    assert series[0][0] == pytest.approx(1.0) and series[-1][0] > 1700
    xs = [x for x, _ in series]
    assert xs == sorted(xs)
    gaps = [b - a for a, b in zip(xs, xs[1:])]
    assert max(gaps) < 2.5 * min(gaps), "evenly thinned over the whole flight"
    # at 160 W the energy is the integral of the flight, checked at the ends
    assert series[-1][1] == pytest.approx(160.0 * series[-1][0], rel=1e-3)


def test_ids_in_natural_order_everywhere():
    clock = Clock()
    s = MonitorState(MonitorConfig(), clock=clock)
    for uid in ("uav10", "uav2", "uav1", "uav21", "uav3"):
        s.on_status(at(uid, 0, 0))
    order = ["uav1", "uav2", "uav3", "uav10", "uav21"]
    assert [u["id"] for u in s.to_json()["uavs"]] == order
    assert list(s.stream_view()["uavs"]) == order
    assert s.alive_ids() == order
    links = s.links(clock())
    assert (links[0]["a"], links[0]["b"]) == ("uav1", "uav2")


def test_colours_are_distinct_for_a_large_fleet():
    """Each of 24 UAVs gets its own colour, far apart in CIELAB (computed here independently of
    how the palette was made), and a UAV keeps its colour."""
    import math as m

    def lab(hexcolor: str) -> tuple[float, float, float]:
        rgb = [int(hexcolor[i : i + 2], 16) / 255 for i in (1, 3, 5)]
        lin = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in rgb]
        x = (0.4124 * lin[0] + 0.3576 * lin[1] + 0.1805 * lin[2]) / 0.95047
        y = 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]
        z = (0.0193 * lin[0] + 0.1192 * lin[1] + 0.9505 * lin[2]) / 1.08883

        def f(t: float) -> float:
            return t ** (1 / 3) if t > 0.008856 else 7.787 * t + 16 / 116

        return 116 * f(y) - 16, 500 * (f(x) - f(y)), 200 * (f(y) - f(z))

    s = MonitorState(MonitorConfig())
    for i in range(24, 0, -1):
        s.on_status(at(f"uav{i}", 0, 0))
    colours = {u["id"]: u["color"] for u in s.to_json()["uavs"]}
    assert len(set(colours.values())) == 24
    labs = [lab(c) for c in colours.values()]
    closest = min(m.dist(a, b) for i, a in enumerate(labs) for b in labs[i + 1 :])
    assert closest > 20, f"two UAV colours only {closest:.1f} apart"
    s.on_status(at("uav3", 5, 5))
    assert s.to_json()["uavs"][2]["color"] == colours["uav3"]


def test_an_orderly_stop_is_not_a_loss():
    clock = Clock()
    s = MonitorState(MonitorConfig(stale_s=3.0), clock=clock)
    for uid in ("a", "b"):
        s.on_alive(uid, True)
        s.on_status(at(uid, 0, 0))
    s.on_event(Ev("a", "info", "agent_stopping", "agent stopping in order: UAV on the ground"))
    s.on_alive("a", False)
    s.on_alive("b", False)  # b just vanished
    clock.t += 10
    j = {u["id"]: u for u in s.to_json()["uavs"]}
    assert (
        j["a"]["condition"] == "stopped" and not j["a"]["lost"] and "in order" in j["a"]["stopped"]
    )
    assert j["b"]["condition"] == "lost" and "liveliness" in j["b"]["lost_reason"]
    events = s.to_json()["events"]
    crit = [e for e in events if e["severity"] == "critical"]
    assert [e["uav"] for e in crit] == ["b"], events
    assert any(
        e["uav"] == "a" and e["kind"] == "offline" and e["severity"] == "info" for e in events
    )
    # the stop event may arrive just after the token went: still in order, no critical
    s.on_alive("c", True)
    s.on_status(at("c", 0, 0))
    s.on_alive("c", False)
    clock.t += 0.2
    s.on_event(Ev("c", "info", "agent_stopping", "agent stopping in order: UAV on the ground"))
    clock.t += 5
    j = {u["id"]: u for u in s.to_json()["uavs"]}
    assert j["c"]["condition"] == "stopped"
    assert [e["uav"] for e in s.to_json()["events"] if e["severity"] == "critical"] == ["b"]
    assert s.alive_ids() == []


def test_events_are_grouped_and_warnings_survive_a_flood():
    s = MonitorState(MonitorConfig(events_kept=50))
    ids = [f"uav{i}" for i in range(1, 21)]
    for step in range(3):
        for u in ids:
            s.on_event(Ev(u, "info", "step_arrived", "waiting", {"task": "t", "step": step}))
        for u in ids:
            s.on_event(Ev(u, "info", "step_released", "released", {"task": "t", "step": step}))
    for k in range(139):  # every agent reporting the same lost member
        s.on_event(Ev(ids[k % 20], "warning", "member_lost", "uav7 silent for 3.2 s"))
    s.on_event(Ev("uav7", "critical", "battery", "battery critical: 9 %"))
    j = s.to_json()
    steps = [e for e in j["events"] if e["kind"] == "step"]
    assert len(steps) == 3 and all(e["count"] == 40 and len(e["uavs"]) == 20 for e in steps)
    assert "20 arrived, 20 released" in steps[0]["text"]
    lost = [e for e in j["events"] if e["kind"] == "member_lost"]
    assert len(lost) == 1 and lost[0]["count"] == 139 and len(lost[0]["uavs"]) == 20
    for k in range(500):  # information of 500 different kinds: the bound keeps 50 of them
        s.on_event(Ev("uav1", "info", f"chatter{k}", "a message of a kind of its own"))
    j = s.to_json()
    kinds = {e["kind"] for e in j["events"]}
    assert {"battery", "member_lost"} <= kinds, "warnings are not pushed out by information"
    assert sum(k.startswith("chatter") for k in kinds) == 50
    alerts = {e["id"]: e for e in j["events"]}
    assert alerts[j["alerts"][0]]["severity"] == "critical"


def test_task_states_and_what_each_uav_is_doing():
    clock = Clock()
    s = MonitorState(MonitorConfig(), clock=clock)
    tlat, tlon, talt = FRAME.to_geodetic(40.0, 0.0, 20.0)
    s.on_status(at("a", 0, 0, mode="HOLD", step=2, target_lat=tlat, target_lon=tlon, task="t"))
    s.on_status(at("b", 0, 0, mode="HOLD", task="t"))
    s.on_status(at("c", 0, 0, mode="RETURN_TO_LAUNCH"))
    s.on_status(at("d", 0, 0, mode="HOLD", in_air=False, armed=False))
    doing = {u["id"]: u["doing"] for u in s.to_json()["uavs"]}
    assert doing["a"] == "step 2 leg: 40 m to go" and doing["b"] == "step 0 holding"
    assert doing["c"] == "returning home" and doing["d"] == "on the ground"
    # an ArduCopter's modes say little (it holds and flies legs in GUIDED): its activity speaks
    s.on_status(at("e", 0, 0, mode="GUIDED", activity="hold", step=None))
    s.on_status(at("f", 0, 0, mode="AUTO", activity="mission", step=None))
    s.on_status(at("g", 0, 0, mode="SMART_RTL", activity="rtl", step=None))
    doing = {u["id"]: u["doing"] for u in s.to_json()["uavs"]}
    assert (doing["e"], doing["f"], doing["g"]) == ("holding", "flying a mission", "returning home")
    # a safety service of its agent holds or steers it: its words, ahead of the leg it flies
    why = "collision: sidestepping uav2 (right, 7.1 m)"
    s.on_status(at("a", 0, 0, mode="HOLD", step=2, target_lat=tlat, target_lon=tlon, held=why))
    s.on_status(at("h", 0, 0, mode="HOLD", avoids=True, step=None))
    view = {u["id"]: u for u in s.to_json()["uavs"]}
    assert view["a"]["doing"] == f"step 2 held: {why}" and view["a"]["held"] == why
    assert view["h"]["avoids"] is True and view["h"]["held"] is None
    assert view["h"]["doing"] == "holding" and view["b"]["avoids"] is False
    streamed = s.stream_view()["uavs"]["a"]
    assert streamed["held"] == why and streamed["avoids"] is False
    s.set_task("t", {"a", "b"}, steps=2)
    assert s.task_outlook("t") == (["a", "b"], None)
    s.on_event(Ev("a", "info", "task_done", "task t complete", {"task": "t"}))
    assert s.step_progress()[0]["state"] == "running"
    s.on_event(Ev("b", "warning", "task_failed", "task t ended: hold", {"task": "t"}))
    assert s.step_progress()[0]["state"] == "ended" and s.task_outlook("t")[1] == "ended"
    for step in (0, 1):
        for u in ("a", "b"):
            s.on_sync("u", step, u)
    s.set_task("u", {"a", "b"}, steps=2)
    assert [p["state"] for p in s.step_progress()] == ["ended", "finished"]


def test_the_feed_sends_changes_and_new_points_only():
    from couav.monitor.delta import apply_patch, merge_patch

    s = MonitorState(MonitorConfig())
    for k in range(50):
        for i in range(20):
            s.on_status(at(f"uav{i + 1}", 3.0 * k, 10.0 * i, vt=0.1 * k))
    cursors: dict = {}
    v0 = s.stream_view()
    first = s.appended(cursors)
    assert len(first["uav1"]["trail"]) == 50 and first["uav1"]["trail_reset"]
    held = apply_patch({}, merge_patch({}, v0))

    def no_nulls(o):  # a merge patch cannot carry null values: the page reads absent as null
        return {k: no_nulls(v) for k, v in o.items() if v is not None} if isinstance(o, dict) else o

    assert held == no_nulls(json.loads(json.dumps(v0, allow_nan=False)))
    s.on_status(at("uav1", 150.0, 0.0, vt=5.0))
    v1 = s.stream_view()
    patch = merge_patch(v0, v1)
    assert set(patch["uavs"]) == {"uav1"}, "only the UAV that moved"
    more = s.appended(cursors)
    assert set(more) == {"uav1"} and more["uav1"]["trail"] == [[150.0, 0.0]]
    assert "trail_reset" not in more["uav1"]
    assert apply_patch(held, patch)["uavs"]["uav1"]["east"] == 150.0
    assert s.appended(cursors) == {}, "nothing new: nothing sent"


@dataclass
class Lag:
    id: str
    lag_s: float
    s: float
    task_id: str = "t"
    step: int = 1


def test_a_uav_flying_a_trajectory_says_how_far_in_and_how_late():
    clock = Clock()
    s = MonitorState(MonitorConfig(), clock=clock)
    s.on_status(at("a", 0, 0, mode="OFFBOARD", step=1))
    assert s.to_json()["uavs"][0]["doing"] == "following a trajectory"
    s.on_timeline(Lag("a", 2.34, 41.0))
    assert s.to_json()["uavs"][0]["doing"] == "step 1 trajectory: 41 s in, 2.3 s behind"
    s.on_timeline(Lag("a", 0.2, 42.0))
    assert s.to_json()["uavs"][0]["doing"].endswith("42 s in, on time")
    clock.t += 5  # no lag said for 5 s: the trajectory is over
    assert "trajectory:" not in s.to_json()["uavs"][0]["doing"]


def test_route_progress_follows_the_legs_and_the_waits_never_back():
    from couav.monitor.plan_view import RouteProgress

    # east 100 m in 100 s, wait there 30 s, north 100 m in 100 s, then back west over the start
    r = RouteView(
        "a",
        ((0, 0, 20), (100, 0, 20), (100, 0, 20), (100, 100, 20), (0, 100, 20), (0, -50, 20)),
        (0.0, 100.0, 130.0, 230.0, 330.0, 480.0),
    )
    at = RouteProgress()
    at = r.progress(50.0, 3.0, at, 1.0, 3.0)
    assert at.s == pytest.approx(50.0)
    assert r.progress(40.0, 0.0, at, 1.0, 3.0).s == pytest.approx(50.0), "never back"
    at = r.progress(99.6, 0.2, at, 1.0, 3.0)  # at the corner: the wait begins (1 s)
    for _ in range(4):
        at = r.progress(100.2, 0.3, at, 5.0, 3.0)
    assert at.s == pytest.approx(121.0) and at.leg == 1, at  # 1 s at the corner, then 4 x 5 s
    for _ in range(4):
        at = r.progress(100.2, 0.3, at, 5.0, 3.0)
    assert at.s == pytest.approx(130.0), "a wait ends at its planned end"
    at = r.progress(100.0, 50.0, at, 1.0, 3.0)
    assert at.s == pytest.approx(180.0)
    at = r.progress(0.0, 100.0, at, 1.0, 3.0)
    at = r.progress(0.0, 1.0, at, 1.0, 3.0)  # back over the route's start: the last leg
    assert at.s == pytest.approx(330.0 + 99.0 / 150.0 * 150.0)
    # a UAV that skips the wait flies on: its progress is where it is
    skip = r.progress(100.0, 60.0, r.progress(99.0, 0.0, RouteProgress(), 1.0, 3.0), 1.0, 3.0)
    assert skip.s == pytest.approx(190.0)


def test_the_prediction_follows_the_route_flown_not_the_clock():
    """A UAV that flies half its route in twice the planned time is predicted half the plan's
    energy (a clock-based line would say all of it); one that waits at the start, none."""
    clock = Clock()
    s = MonitorState(MonitorConfig(), clock=clock)
    plan = PlanView(
        name="p",
        routes=(
            RouteView("a", ((0, 0, 20), (200, 0, 20)), (0.0, 100.0), energy_j=40_000.0),
            RouteView("b", ((0, 30, 20), (200, 30, 20)), (0.0, 100.0), energy_j=40_000.0),
        ),
        origin=HOME,
    )
    s.set_plan(plan, started=True)
    for k in range(201):  # 200 s of vehicle time: a at 0.5 m/s, b still at its start
        s.on_status(at("a", 0.5 * k, 0, vt=float(k), battery_a=10.0))
        s.on_status(at("b", 0, 30, vt=float(k), battery_a=10.0))
    en = {u["id"]: u["energy"] for u in s.to_json()["uavs"]}
    assert en["a"]["route_progress_s"] == pytest.approx(50.0)
    assert en["a"]["predicted_so_far_j"] == pytest.approx(20_000.0, rel=0.01)
    assert en["b"]["predicted_so_far_j"] == pytest.approx(0.0, abs=1.0)
    assert en["a"]["flown_j"] == pytest.approx(200 * 160.0, rel=0.01)  # 16 V x 10 A
    series = s.to_json()["uavs"][0]["energy_series"]
    assert all(len(p) == 3 for p in series), "every sample carries the prediction so far"
    assert series[-1][2] == pytest.approx(20_000.0, rel=0.02)
    mid = min(series, key=lambda p: abs(p[0] - 100.0))
    assert mid[2] == pytest.approx(10_000.0, rel=0.03), "the prediction at each moment"


@dataclass
class AckMsg:
    id: str
    cmd_id: str
    state: str
    reason: str = ""


def test_a_command_held_by_a_safety_service_is_answered_with_what_followed():
    """A hold ack is not final: the answer is what came after it; a final first ack stays."""
    import asyncio

    from couav.monitor.controls import Sent, wait_acks

    s = MonitorState(MonitorConfig())
    s.on_ack(AckMsg("a", "c1", "held", "connectivity: would disconnect the fleet"))
    s.on_ack(AckMsg("a", "c1", "refused", "connectivity: still disconnects after 30 s"))
    s.on_ack(AckMsg("b", "c2", "done", "hold done"))
    s.on_ack(AckMsg("b", "c2", "failed", "a later, unrelated line"))
    s.on_ack(AckMsg("c", "c3", "held", "collision: sidestepping a"))
    sent = [Sent("a", "c1", "goto"), Sent("b", "c2", "hold"), Sent("c", "c3", "goto")]
    got = {a["cmd_id"]: a["state"] for a in asyncio.run(wait_acks(s, sent, timeout=0.2))}
    assert got == {"c1": "refused", "c2": "done", "c3": "held"}


def _track(rows):
    """A predicted flight by hand: [t, east, north, up, energy, phase] (1 take-off, 2 mission,
    4 land, 5 landed), the energy 100 J a second."""
    return [[t, e, n, u, 100.0 * t, ph] for t, e, n, u, ph in rows]


def test_the_predictions_energy_at_each_point_of_a_route():
    """Each point takes the energy of the flight's closest pass after the previous point (the
    first after the take-off, a repeated point where the flight leaves it); the rest of the
    flight after the last point is its way home and landing."""
    rows = [(t, 0, 0, 2 * t, 1) for t in range(11)]  # 10 s climb to 20 m
    rows += [(10 + t, 10 * t, 0, 20, 2) for t in range(1, 11)]  # 100 m east in 10 s
    rows += [(20 + t, 100, 0, 20, 2) for t in range(1, 6)]  # 5 s there
    rows += [(25 + t, 100 - 10 * t, 0, 20, 2) for t in range(1, 11)]  # home
    rows += [(35 + t, 0, 0, 20 - 4 * t, 4) for t in range(1, 6)] + [(41, 0, 0, 0, 5)]
    at, end_s = route_energy([(0, 0), (51, 0), (100, 0), (100, 0)], _track(rows))
    assert at == pytest.approx((1000.0, 1500.0, 2000.0, 2500.0), abs=1.0)
    assert end_s == pytest.approx(41 - 25)
    at, _ = route_energy([(0, 0), (100, 0), (0, 0)], _track(rows))
    assert at[2] == pytest.approx(3500.0), "the start passed again on the way home, not at 0 s"


def test_the_prediction_covers_the_take_off_the_legs_and_the_way_home():
    """With the prediction's energy at each point: the take-off is predicted as the UAV climbs,
    the legs as it flies them, the way home with the time since the last point, and the whole
    energy once it has landed (the last point is not the end of the flight)."""
    clock = Clock()
    s = MonitorState(MonitorConfig(), clock=clock)
    route = RouteView(
        "a",
        ((0, 0, 20), (100, 0, 20)),
        (0.0, 20.0),
        energy_j=10_000.0,
        energy_at=(2_000.0, 6_000.0),
        end_s=40.0,
    )
    s.set_plan(PlanView(name="p", routes=(route,), origin=HOME), started=True)
    vt = 0.0

    def fly(e, alt, **kw):
        nonlocal vt
        vt += 1.0
        s.on_status(at("a", e, 0, vt=vt, rel_alt=alt, **kw))
        return s.to_json()["uavs"][0]["energy"]["predicted_so_far_j"]

    fly(1, 0, in_air=False)  # the energy count begins
    # 1 m along its first leg (where it stands, or its GPS): no take-off yet
    assert fly(1, 0, in_air=False) == pytest.approx(0.0, abs=1.0)
    assert fly(0, 10) == pytest.approx(1_000.0, abs=1.0), "half the climb"
    assert fly(0, 20) == pytest.approx(2_000.0, abs=50.0), "the take-off done (the 1 m kept)"
    assert fly(50, 20) == pytest.approx(4_000.0, abs=1.0), "half the leg"
    assert fly(100, 20) == pytest.approx(6_000.0, abs=1.0), "the legs done, not the flight"
    for _ in range(19):
        e = fly(100 - 5 * (_ + 1), 20)
    assert e == pytest.approx(6_000.0 + 4_000.0 * 20 / 40, abs=150.0), "half the way home"
    assert fly(0, 0, in_air=False) == pytest.approx(10_000.0, abs=1.0), "all of it, landed"


def test_energy_at_is_checked_with_the_plan():
    good = {"uav": "a", "points": [[0, 0], [10, 0]], "times": [0, 5], "energy_j": 100.0}
    assert PlanView.from_json({"routes": [good]}).routes[0].energy_at is None
    ok = PlanView.from_json({"routes": [{**good, "energy_at": [10, 60], "end_s": 3}]})
    assert ok.routes[0].energy_at == (10.0, 60.0) and ok.routes[0].end_s == 3.0
    assert PlanView.from_json(ok.to_json()) == ok
    for bad, path in (
        ({"energy_at": [10]}, "routes[0].energy_at"),
        ({"energy_at": [60, 10]}, "routes[0].energy_at"),
        ({"energy_at": [10, 600]}, "routes[0].energy_at"),
        ({"energy_at": [10, "x"]}, "routes[0].energy_at[1]"),
        ({"energy_at": [10, 60], "end_s": -1}, "routes[0].end_s"),
        ({"end_s": 3}, "routes[0].end_s"),
    ):
        with pytest.raises(ValidationError) as e:
            PlanView.from_json({"routes": [{**good, **bad}]})
        assert path in {p.path for p in e.value.problems}, (bad, e.value)


def test_a_real_prediction_is_matched_to_its_route():
    """predict_plan's own flight (out 100 m, back, land): the far point is reached with less
    than the whole energy, and the way home takes about the time a 100 m leg at 5 m/s and the
    descent from 20 m take."""
    from couav.energy.feasibility import UAVRoute, predict_plan

    with pytest.warns(Warning):
        feas = predict_plan([UAVRoute("a", "quad-3s", [[0, 0, 20], [100, 0, 20], [0, 0, 20]], 5)])
    v = feas.uavs[0]
    (e0, e1), end_s = route_energy([(0, 0), (100, 0)], v.track)
    assert 0 < e0 < e1 < v.energy_j
    assert 0.3 < (e1 - e0) / (v.energy_j - e0) < 0.7, "out is about half of out and back"
    assert 20 + 20 / 3 < end_s < 20 + 20 / 0.5 + 10, end_s
    assert "track" not in feas.as_dict()["uavs"][0]
