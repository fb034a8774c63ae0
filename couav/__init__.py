"""couav: a platform for cooperative UAV fleets.

Applications ``import couav`` and use :class:`couav.Fleet`; each UAV runs ``couav agent``; the
simulator is the separate package ``sim``. The actions a fleet can be told (``couav.Goto``,
``couav.Takeoff``, ...) are the structs of :mod:`couav.transport.actions`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from couav.errors import (
    CommandRefused,
    CommandRejected,
    CommandTimeout,
    CouavError,
    CouavTimeout,
    UAVGone,
    UnknownUAV,
    ValidationError,
)

if TYPE_CHECKING:  # editors and type checkers see these; at run time they load on first use
    from couav.swarm.fleet import Fleet
    from couav.transport.actions import (
        Action,
        Arm,
        Disarm,
        Goby,
        Goto,
        Hold,
        Land,
        Mission,
        Pause,
        Resume,
        Rtl,
        SetSpeed,
        Takeoff,
        Trajectory,
        Waypoint,
    )

__version__ = "0.1.0"

__all__ = [
    "Fleet",
    "Action",
    "Arm",
    "Disarm",
    "Takeoff",
    "Goto",
    "Goby",
    "Hold",
    "Land",
    "Rtl",
    "SetSpeed",
    "Mission",
    "Waypoint",
    "Trajectory",
    "Pause",
    "Resume",
    "CouavError",
    "ValidationError",
    "CouavTimeout",
    "CommandTimeout",
    "CommandRejected",
    "CommandRefused",
    "UnknownUAV",
    "UAVGone",
]


def __getattr__(name: str):
    # The Fleet and the actions pull in Zenoh (couav.transport): imported when an application
    # first asks for them, so that the simulator, the planner and the energy tools start
    # without it.
    if name == "Fleet":
        from couav.swarm.fleet import Fleet

        return Fleet
    if name in __all__:  # an action (the errors are imported above)
        from couav.transport import actions

        return getattr(actions, name)
    raise AttributeError(f"module 'couav' has no attribute {name!r}")
