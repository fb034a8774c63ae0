"""COMMAND_LONG and COMMAND_INT as one thing, and the positions they carry."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as C

from couav.geo import GeoPoint, LocalFrame

_GLOBAL = frozenset(
    {
        C.MAV_FRAME_GLOBAL,
        C.MAV_FRAME_GLOBAL_INT,
        C.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        C.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        C.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
RELATIVE_ALT = frozenset({C.MAV_FRAME_GLOBAL_RELATIVE_ALT, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})


@dataclass
class MavCommand:
    """A command's number and seven parameters (x, y in degrees for global frames)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None = None  # COMMAND_INT only

    @classmethod
    def from_msg(cls, m) -> MavCommand:
        if m.get_type() == "COMMAND_INT":
            glob = m.frame in _GLOBAL
            x = m.x * 1e-7 if glob else float(m.x)
            y = m.y * 1e-7 if glob else float(m.y)
            return cls(m.command, (m.param1, m.param2, m.param3, m.param4, x, y, m.z), m.frame)
        return cls(
            m.command, (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        )


def global_target(
    cmd: MavCommand, frame: LocalFrame, home: GeoPoint, current: np.ndarray
) -> np.ndarray:
    """A command's lat/lon/alt (params 5-7) as local ENU; NaN, or a 0/0 position, keeps the
    current value; a relative-altitude frame is above ``home``."""
    lat, lon, alt = cmd.params[4], cmd.params[5], cmd.params[6]
    if not (math.isfinite(lat) and math.isfinite(lon)) or (lat == 0 and lon == 0):
        e, n = current[0], current[1]
    else:
        e, n, _ = (float(v) for v in frame.to_enu(lat, lon, frame.origin.alt))
    if math.isfinite(alt):
        amsl = alt + home.alt if cmd.frame in RELATIVE_ALT else alt
        u = amsl - frame.origin.alt
    else:
        u = current[2]
    return np.array([e, n, u])


__all__ = ["MavCommand", "RELATIVE_ALT", "global_target"]
