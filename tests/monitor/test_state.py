"""The view model's derived views, on plain status objects (pure logic, no bus)."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from couav.errors import ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.monitor.plan_view import PlanView, RouteView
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
    in_air: bool = True
    battery_v: float | None = 16.0
    battery_a: float | None = 10.0
    battery_pct: float | None = 80.0
    gps_ok: bool = True
    step: int | None = 0
    task: str | None = None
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
