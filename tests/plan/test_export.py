import numpy as np
import pytest

from couav.geo import GeoPoint, LocalFrame
from couav.plan import Problem, plan
from couav.plan.export import _corners, geojson, qgc_plan


def test_corners_drop_waits_and_pass_through_points():
    xy = np.array([[0, 0], [0, 0], [5, 0], [10, 0], [10, 10], [10, 10], [0, 0]], float)
    assert _corners(xy).tolist() == [[0, 0], [10, 0], [10, 10], [0, 0]]


def test_qgc_waypoints_are_the_route_in_wgs84():
    pr = Problem([[100.0, 0.0], [100.0, 60.0]], 2, 10.0)
    p = plan(pr, "greedy")
    frame = LocalFrame(GeoPoint(47.0, 8.0, 400.0))
    doc = qgc_plan(p, pr, 1, frame, altitude_m=20, altitude_step_m=3)
    wps = [it for it in doc["mission"]["items"] if it["command"] == 16]
    corners = _corners(p.routes[1].xy)[1:]
    assert len(wps) == len(corners)
    for it, (x, y) in zip(wps, corners):
        e, n, _ = frame.to_enu(it["params"][4], it["params"][5], 400.0)
        assert e == pytest.approx(x, abs=1e-3) and n == pytest.approx(y, abs=1e-3)
        assert it["params"][6] == 23  # 20 m + 3 m for UAV 1
    gj = geojson(p, pr, frame)
    assert gj["properties"]["verified"] is True
    assert sum(f["properties"]["kind"] == "route" for f in gj["features"]) == 2
