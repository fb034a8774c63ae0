"""Geofence geometry in metres around the fence."""

import pytest

from couav.agent.fence import Fence
from couav.geo import GeoPoint, LocalFrame
from couav.transport.schemas import Geofence

HOME = GeoPoint(47.397742, 8.545594, 488.0)
F = LocalFrame(HOME)


def at(e, n, u=0.0):
    return F.point(e, n, u)


def test_circle_margin_and_ceiling():
    fence = Fence.from_spec(
        Geofence(shape="circle", lat=HOME.lat, lon=HOME.lon, radius_m=100.0, ceiling_m=50.0)
    )
    p = at(0, 60)
    assert fence.margin(p.lat, p.lon) == pytest.approx(40.0, abs=0.05)
    q = at(0, 130)
    assert fence.margin(q.lat, q.lon) == pytest.approx(-30.0, abs=0.05)
    assert fence.contains(p.lat, p.lon, 20.0) and not fence.contains(p.lat, p.lon, 51.0)
    la, lo = fence.nearest_inside(q.lat, q.lon, margin_m=5.0)
    e, n, _ = F.to_enu(la, lo, HOME.alt)
    assert n == pytest.approx(95.0, abs=0.1) and abs(e) < 0.1
    assert fence.margin(la, lo) >= 4.9


def test_nonconvex_polygon_leg_check():
    # an L: the straight leg between the two arms' ends crosses outside
    pts = [(0, 0), (100, 0), (100, 20), (20, 20), (20, 100), (0, 100)]
    poly = tuple((at(e, n).lat, at(e, n).lon) for e, n in pts)
    fence = Fence.from_spec(Geofence(shape="polygon", polygon=poly, ceiling_m=50.0))
    a, b = at(90, 10), at(10, 90)
    assert fence.margin(a.lat, a.lon) > 0 and fence.margin(b.lat, b.lon) > 0
    assert not fence.leg_inside(a, b)
    assert fence.leg_inside(a, at(10, 10))
