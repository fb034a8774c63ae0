"""couav: a platform for cooperative UAV fleets.

Applications ``import couav`` and use :class:`couav.Fleet`; each UAV runs
``couav agent``; the simulator is the separate package ``sim``.
"""

from couav.errors import (  # noqa: F401
    CommandRejected,
    CommandTimeout,
    CouavError,
    CouavTimeout,
    UAVGone,
    UnknownUAV,
    ValidationError,
)

__version__ = "0.1.0"


def __getattr__(name: str):
    # The Fleet API pulls in Zenoh; import it only when an application asks for it.
    if name == "Fleet":
        from couav.swarm.fleet import Fleet

        return Fleet
    raise AttributeError(f"module 'couav' has no attribute {name!r}")
