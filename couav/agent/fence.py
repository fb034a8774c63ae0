"""Geofence geometry: a circle or polygon on the ground, with a ceiling above home.

The fence is kept as a shapely polygon in a local east-north frame centred on the
fence itself (pymap3d does the geodesy), so every test is planar geometry in
metres: inside, signed margin to the edge, whether a straight leg stays inside,
and the nearest point well inside to bring a UAV back to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import nearest_points

from couav.errors import ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.transport.schemas import Geofence

CIRCLE_SEGMENTS = 64  # per quarter circle: the polygon is within r * 3e-5 of the true circle


@dataclass(frozen=True)
class Fence:
    """A validated geofence. ``ceiling_m`` is metres above home."""

    spec: Geofence
    frame: LocalFrame
    shape: Polygon

    @classmethod
    def from_spec(cls, spec: Geofence) -> Fence:
        problems = spec.problems()
        if problems:
            raise ValidationError([type(p)(f"geofence.{p.path}", p.message) for p in problems])
        if spec.shape == "circle":
            frame = LocalFrame(GeoPoint(spec.lat, spec.lon, 0.0))
            shape = Point(0.0, 0.0).buffer(spec.radius_m, quad_segs=CIRCLE_SEGMENTS)
        else:
            lats = [v[0] for v in spec.polygon]
            lons = [v[1] for v in spec.polygon]
            frame = LocalFrame(GeoPoint(float(np.mean(lats)), float(np.mean(lons)), 0.0))
            e, n, _ = frame.to_enu(np.array(lats), np.array(lons), np.zeros(len(lats)))
            shape = Polygon(list(zip(e, n)))
            if not shape.is_valid or shape.area <= 1.0:
                raise ValidationError(
                    "is not a simple polygon of at least 1 m^2", "geofence.polygon"
                )
        return cls(spec, frame, shape)

    @property
    def ceiling_m(self) -> float:
        return self.spec.ceiling_m

    def _xy(self, lat: float, lon: float) -> tuple[float, float]:
        e, n, _ = self.frame.to_enu(lat, lon, 0.0)
        return float(e), float(n)

    def margin(self, lat: float, lon: float) -> float:
        """Signed horizontal distance to the edge, m: positive inside, negative outside."""
        p = Point(self._xy(lat, lon))
        d = self.shape.exterior.distance(p)
        return d if self.shape.contains(p) else -d

    def contains(self, lat: float, lon: float, rel_alt: float | None = None) -> bool:
        if rel_alt is not None and rel_alt > self.ceiling_m:
            return False
        return self.margin(lat, lon) >= 0.0

    def leg_inside(self, a: GeoPoint, b: GeoPoint) -> bool:
        """Whether the straight leg from ``a`` to ``b`` stays inside (horizontally)."""
        pa, pb = self._xy(a.lat, a.lon), self._xy(b.lat, b.lon)
        if pa == pb:
            return self.shape.covers(Point(pa))
        return self.shape.covers(LineString([pa, pb]))

    def nearest_inside(self, lat: float, lon: float, margin_m: float) -> tuple[float, float]:
        """The point at least ``margin_m`` inside the edge nearest to (lat, lon); (lat, lon) if
        already there."""
        p = Point(self._xy(lat, lon))
        inner = self.shape.buffer(-margin_m)
        if inner.is_empty:  # a fence narrower than twice the margin: aim for its middle
            inner = Point(self.shape.representative_point())
        if inner.covers(p):
            return lat, lon
        q = nearest_points(inner, p)[0]
        # nearest_points lands on the inner boundary: step a hair further in so it counts as inside
        c = inner.centroid if inner.contains(inner.centroid) else inner.representative_point()
        dx, dy = c.x - q.x, c.y - q.y
        norm = math.hypot(dx, dy)
        x, y = (q.x + 0.01 * dx / norm, q.y + 0.01 * dy / norm) if norm > 0 else (q.x, q.y)
        la, lo, _ = self.frame.to_geodetic(x, y, 0.0)
        return float(la), float(lo)

    def describe(self) -> str:
        s = self.spec
        if s.shape == "circle":
            return (
                f"circle r={s.radius_m:g} m around ({s.lat:.6f}, {s.lon:.6f}), ceiling "
                f"{s.ceiling_m:g} m"
            )
        return f"polygon of {len(s.polygon)} vertices, ceiling {s.ceiling_m:g} m"
