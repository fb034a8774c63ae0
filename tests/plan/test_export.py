import copy

import numpy as np
import pytest

from couav.errors import ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.plan import PlanningProblem, plan
from couav.plan.export import _corners, geojson, mission_legs, qgc_plan, qgc_waypoints
from tests.plan.qgc_format import check_plan

FRAME = LocalFrame(GeoPoint(47.397742, 8.545594, 488.0))


def test_corners_drop_waits_and_pass_through_points():
    xy = np.array([[0, 0], [0, 0], [5, 0], [10, 0], [10, 10], [10, 10], [0, 0]], float)
    assert _corners(xy).tolist() == [[0, 0], [10, 0], [10, 10], [0, 0]]


def test_mission_legs_keep_the_timeline():
    # 10 m at 2 m/s, on in the same direction at 2 m/s (one leg), a 3 s wait, 10 m north at 1 m/s
    route = np.array(
        [[0, 0, 0], [2.5, 5, 0], [5, 10, 0], [8, 10, 0], [18, 10, 10], [28, 10, 20]], float
    )
    legs = mission_legs(route, speed=4.0)
    assert [(lg.x, lg.y, lg.speed_mps, lg.hold_s) for lg in legs] == [
        (10, 0, 2.0, 3.0),
        (10, 20, 1.0, 0.0),
    ]
    # never above the nominal speed, a wait at the start is a waypoint where the UAV took off
    legs = mission_legs(np.array([[0, 0, 0], [4, 0, 0], [5, 10, 0]], float), speed=4.0)
    assert [(lg.x, lg.y, lg.speed_mps, lg.hold_s) for lg in legs] == [
        (0, 0, 4.0, 4.0),
        (10, 0, 4.0, 0.0),
    ]


def _plan(return_to_depot: bool, speed: float = 4.0):
    rng = np.random.default_rng(3)
    pr = PlanningProblem(
        rng.uniform(0, 120, (12, 2)), 3, 15.0, speed=speed, return_to_depot=return_to_depot
    )
    return pr, plan(pr, "best")


@pytest.mark.parametrize("return_to_depot", [True, False])
def test_exported_missions_pass_the_qgc_checker_and_keep_the_plan(return_to_depot):
    pr, p = _plan(return_to_depot)
    for j in range(pr.n_uavs):
        doc = qgc_plan(p, pr, j, FRAME, altitude_m=20, altitude_step_m=3)
        assert check_plan(doc) == []
        m = doc["mission"]
        items = m["items"]
        cmds = [it["command"] for it in items]
        assert cmds[0] == 22 and cmds[-1] == (20 if return_to_depot else 21)
        assert m["cruiseSpeed"] == m["hoverSpeed"] == 4.0
        # the home is the launch point, at the ground's altitude (not 0 m AMSL)
        lat, lon, alt = m["plannedHomePosition"]
        e, n, u = FRAME.to_enu(lat, lon, alt)
        assert np.allclose([e, n], p.routes[j].xy[0], atol=1e-3) and alt == pytest.approx(488.0)
        # the plan's own speeds: every change-speed item in MAV_FRAME_MISSION at most nominal
        speeds = [it["params"][1] for it in items if it["command"] == 178]
        assert speeds and all(0 < v <= 4.0 for v in speeds)
        assert all(it["frame"] == 2 for it in items if it["command"] in (20, 178))
        # flying each leg at its speed with its holds takes the route's own time
        here, v, t = np.array(p.routes[j].xy[0]), None, 0.0
        for it in items[1:]:
            if it["command"] == 178:
                v = it["params"][1]
            elif it["command"] == 16:
                e, n, _ = FRAME.to_enu(it["params"][4], it["params"][5], 488.0)
                t += np.hypot(e - here[0], n - here[1]) / v + it["params"][0]
                here = np.array([e, n])
        assert t == pytest.approx(p.routes[j].end_time, rel=0.01, abs=0.5)
        if not return_to_depot:  # it lands where the route ends
            e, n, _ = FRAME.to_enu(items[-1]["params"][4], items[-1]["params"][5], 488.0)
            assert np.allclose([e, n], p.routes[j].xy[-1], atol=1e-3)
            assert items[-1]["params"][6] == 0


def test_the_checker_finds_what_an_autopilot_refuses():
    pr, p = _plan(False)
    good = qgc_plan(p, pr, 0, FRAME)
    assert check_plan(good) == []

    def broken(change):
        doc = copy.deepcopy(good)
        change(doc)
        return check_plan(doc)

    items = "plan.mission.items"
    # what couav wrote before: change speed in the global frame, no end
    k = next(i for i, it in enumerate(good["mission"]["items"]) if it["command"] == 178)
    errs = broken(lambda d: d["mission"]["items"][k].update(frame=3))
    assert any(f"{items}[{k}].frame" in e and "MAV_FRAME_MISSION" in e for e in errs)
    errs = broken(lambda d: d["mission"]["items"].pop())
    assert any("neither returns nor lands" in e for e in errs)
    errs = broken(lambda d: d["mission"]["items"][1]["params"].pop())
    assert any(f"{items}[1].params" in e for e in errs)
    errs = broken(lambda d: d["mission"]["items"][2].update(frame=2))
    assert any(f"{items}[2].frame" in e and "global" in e for e in errs)
    errs = broken(lambda d: d["mission"]["items"][2].update(doJumpId=7))
    assert any(f"{items}[2].doJumpId" in e for e in errs)
    errs = broken(lambda d: d["mission"].pop("plannedHomePosition"))
    assert "plan.mission.plannedHomePosition: missing" in errs
    errs = broken(lambda d: d.pop("rallyPoints"))
    assert "plan.rallyPoints: missing" in errs
    errs = broken(lambda d: d["mission"]["items"][k]["params"].__setitem__(1, 0))
    assert any(f"{items}[{k}].params[1]" in e for e in errs)


def test_qgc_waypoints_are_the_route_in_wgs84():
    pr = PlanningProblem([[100.0, 0.0], [100.0, 60.0]], 2, 10.0)
    p = plan(pr, "greedy")
    frame = LocalFrame(GeoPoint(47.0, 8.0, 400.0))
    doc = qgc_plan(p, pr, 1, frame, altitude_m=20, altitude_step_m=3)
    wps = [it for it in doc["mission"]["items"] if it["command"] == 16]
    corners = _corners(p.routes[1].xy)[1:]
    assert len(wps) >= len(corners)
    flown = []
    for it in wps:
        e, n, _ = frame.to_enu(it["params"][4], it["params"][5], 400.0)
        flown.append([e, n])
        assert it["params"][6] == 23  # 20 m + 3 m for UAV 1
    for x, y in corners:  # every corner of the route is a waypoint
        assert min(np.hypot(x - e, y - n) for e, n in flown) < 1e-3
    gj = geojson(p, pr, frame)
    assert gj["properties"]["verified"] is True
    assert sum(f["properties"]["kind"] == "route" for f in gj["features"]) == 2


def test_a_plan_read_back_as_a_missions_items_keeps_its_waypoints_speeds_and_holds():
    pr, p = _plan(False)
    doc = qgc_plan(p, pr, 0, FRAME, altitude_m=20, altitude_step_m=3)
    items = qgc_waypoints(doc)
    wps = [it for it in doc["mission"]["items"] if it["command"] == 16]
    assert [(w["lat"], w["lon"], w["alt"]) for w in items] == [
        (it["params"][4], it["params"][5], 20) for it in wps
    ]
    speeds, v = [], None  # each waypoint at the change-speed item before it
    for it in doc["mission"]["items"]:
        if it["command"] == 178:
            v = it["params"][1]
        elif it["command"] == 16:
            speeds.append(v)
    assert [w["speed"] for w in items] == speeds
    assert [w.get("hold_s", 0) for w in items] == [it["params"][0] for it in wps]
    # what it cannot fly is refused, naming the item
    bad = copy.deepcopy(doc)
    bad["mission"]["items"][1]["command"] = 31  # a loiter-to-altitude couav never writes
    with pytest.raises(ValidationError, match=r"mission\.items\[1\]"):
        qgc_waypoints(bad)
    bad = copy.deepcopy(doc)
    k = next(i for i, it in enumerate(bad["mission"]["items"]) if it["command"] == 16)
    bad["mission"]["items"][k]["frame"] = 0  # AMSL, not above home
    with pytest.raises(ValidationError, match=rf"mission\.items\[{k}\]"):
        qgc_waypoints(bad)
    with pytest.raises(ValidationError, match="mission"):
        qgc_waypoints({"fileType": "Plan"})
