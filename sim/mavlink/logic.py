"""What every personality's flight logic knows of its vehicle: where it believes it is, its
parameters, whether it is flying, its home, and where a mission item is."""

from __future__ import annotations

import numpy as np

from sim.mavlink import mission as msn


class VehicleState:
    """Needs ``body`` (an Airframe), ``frame`` (a LocalFrame), ``params`` and ``landed_state``."""

    @property
    def pos(self) -> np.ndarray:
        """Where the autopilot believes it is (its estimate): what it reports and flies."""
        return self.body.gps().position

    def p(self, name: str) -> float:
        return self.params.get(name)

    @property
    def in_air(self) -> bool:
        return self.landed_state != msn.C.MAV_LANDED_STATE_ON_GROUND

    @property
    def home_local(self) -> np.ndarray:
        return self._home_local

    @home_local.setter
    def home_local(self, enu) -> None:
        self._home_local = np.array(enu, float)
        self._home_geo = self.frame.point(*(float(c) for c in self._home_local))  # read often

    @property
    def home_geo(self):
        return self._home_geo

    def item_local(self, item: msn.Item) -> np.ndarray:
        """A mission item's position in the local frame (relative altitudes are above home)."""
        alt = item.z + (self.home_geo.alt if item.frame in msn.RELATIVE_FRAMES else 0.0)
        e, n, u = self.frame.to_enu(item.lat, item.lon, alt)
        return np.array([float(e), float(n), float(u)])


__all__ = ["VehicleState"]
