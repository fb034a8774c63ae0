"""Frames: WGS-84 geodetic <-> local east-north-up around a home point.

The conversions are pymap3d's; couav never writes its own geodesy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import pymap3d

from couav.errors import ValidationError, check_number


@dataclass(frozen=True)
class GeoPoint:
    lat: float  # degrees
    lon: float  # degrees
    alt: float  # metres above mean sea level (WGS-84 ellipsoid height is used as AMSL)

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("lat", -90.0, 90.0),
            ("lon", -180.0, 180.0),
            ("alt", -1000.0, 20000.0),
        ):
            object.__setattr__(self, name, check_number(getattr(self, name), name, lo=lo, hi=hi))

    @classmethod
    def parse(cls, text: str) -> GeoPoint:
        """Parse ``LAT,LON,ALT`` as given on a command line."""
        parts = text.split(",")
        if len(parts) != 3:
            raise ValidationError(f"expected LAT,LON,ALT, got {text!r}")
        try:
            lat, lon, alt = (float(p) for p in parts)
        except ValueError:
            raise ValidationError(f"expected three numbers LAT,LON,ALT, got {text!r}") from None
        return cls(lat, lon, alt)

    def as_dict(self) -> dict[str, float]:
        return {"lat": self.lat, "lon": self.lon, "alt": self.alt}


WGS84 = pymap3d.Ellipsoid.from_name("wgs84")


@dataclass(frozen=True)
class LocalFrame:
    """A local ENU frame (metres) whose origin is a home point."""

    origin: GeoPoint

    @cached_property
    def _origin_ecef(self) -> tuple[float, float, float]:
        o = self.origin
        return pymap3d.geodetic2ecef(o.lat, o.lon, o.alt, WGS84)

    def to_enu(self, lat, lon, alt):
        """Geodetic (degrees, m AMSL) to local (east, north, up) in metres; arrays or scalars.

        pymap3d's ``geodetic2enu`` step by step, with the origin's ECEF kept: every status tick
        converts the UAV's own position and its peers', and for one point the origin's
        conversion and the ellipsoid's look-up were half the time (same numbers to the bit)."""
        x, y, z = pymap3d.geodetic2ecef(lat, lon, alt, WGS84)
        x0, y0, z0 = self._origin_ecef
        return pymap3d.uvw2enu(x - x0, y - y0, z - z0, self.origin.lat, self.origin.lon)

    def to_geodetic(self, east, north, up):
        """Local (east, north, up) in metres to (lat, lon, alt); arrays or scalars."""
        o = self.origin
        return pymap3d.enu2geodetic(east, north, up, o.lat, o.lon, o.alt)

    def point(self, east: float, north: float, up: float) -> GeoPoint:
        lat, lon, alt = self.to_geodetic(east, north, up)
        return GeoPoint(float(lat), float(lon), float(alt))


def grid_positions(n: int, spacing: float) -> list[np.ndarray]:
    """n start positions on a square grid of ``spacing`` metres centred on home (ENU, on the
    ground): where ``couav sim`` stands its vehicles, and the offline demo too."""
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    out = []
    for i in range(n):
        r, c = divmod(i, cols)
        out.append(np.array([(c - (cols - 1) / 2) * spacing, (r - (rows - 1) / 2) * spacing, 0.0]))
    return out


def distance_enu(a, b) -> float:
    """Euclidean distance between two local points (any dimension)."""
    return float(np.linalg.norm(np.asarray(a, float) - np.asarray(b, float)))
