"""The one autopilot interface the agent flies through.

The agent never talks to an autopilot SDK directly: it holds an :class:`Autopilot`
and nothing else. :mod:`couav.agent.mavsdk_autopilot` implements it with MAVSDK
(PX4, and the simulator that behaves like PX4); another vehicle family is added by
writing one more subclass, and no other code changes (the paper's hardware
independence).

Conventions every implementation keeps:

- Units are SI; positions are WGS-84 degrees and metres AMSL; velocities are
  east-north-up m/s; headings degrees clockwise from north.
- :meth:`Autopilot.telemetry` is a cheap, non-blocking snapshot of the latest
  values: the agent calls it at its status rate.
- Commands return once the autopilot has *accepted* them (its COMMAND_ACK), not
  when the manoeuvre is finished; the agent watches telemetry for completion.
- A command issued while the link is down raises :class:`LinkLost` at once: it is
  never buffered and sent later, so nothing stale reaches the vehicle after a
  reconnection. :attr:`Autopilot.link_epoch` counts connections, so a caller can
  tell that a command decided before a reconnection belongs to the old link.
"""

from __future__ import annotations

import asyncio
import math
from abc import ABC, abstractmethod
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from couav.errors import AutopilotError
from couav.geo import GeoPoint, LocalFrame

if TYPE_CHECKING:  # pragma: no cover
    from couav.transport.schemas import Geofence


class LinkLost(AutopilotError):
    """The MAVLink (or other) link to the autopilot is down: the command was not sent."""


class CommandDenied(AutopilotError):
    """The autopilot answered and refused the command (for example takeoff while disarmed)."""


# PX4's flight modes as MAVSDK names them (an ArduPilot vehicle reports ArduCopter's own names,
# ``couav.agent.ardupilot.COPTER_MODES``; what it is doing is ``Telemetry.activity`` either way).
MODES = (
    "UNKNOWN",
    "READY",
    "TAKEOFF",
    "HOLD",
    "MISSION",
    "RTL",
    "LAND",
    "OFFBOARD",
    "FOLLOW_ME",
    "MANUAL",
    "ALTCTL",
    "POSCTL",
    "ACRO",
    "STABILIZED",
)


@dataclass(frozen=True)
class Telemetry:
    """The latest state of the vehicle, as one immutable snapshot.

    Quantities not (yet) measured are NaN (floats) or ``None``; ``connected`` says
    whether any of it is current.
    """

    connected: bool = False
    vehicle_time_s: float | None = (
        None  # the autopilot's clock (boot time), s; runs at the sim speed-up
    )
    # the autopilot's clock in the last message that carried it (the position's own time; not
    # extrapolated, so it never runs ahead of a vehicle whose clock slips)
    stamp_s: float | None = None
    lat: float = math.nan
    lon: float = math.nan
    alt: float = math.nan  # m AMSL
    rel_alt: float = math.nan  # m above home
    vx: float = 0.0  # east, m/s
    vy: float = 0.0  # north, m/s
    vz: float = 0.0  # up, m/s
    heading: float = 0.0  # degrees from north, clockwise, [0, 360)
    armed: bool = False
    in_air: bool = False
    landed_state: str = "UNKNOWN"  # ON_GROUND, IN_AIR, TAKING_OFF, LANDING, UNKNOWN
    mode: str = "UNKNOWN"  # the autopilot's own name (PX4: MODES; ArduPilot: GUIDED, LOITER, ...)
    activity: str = "unknown"  # couav's words, the same for every autopilot: schemas.ACTIVITIES
    battery_v: float = math.nan
    battery_a: float = math.nan
    battery_pct: float = math.nan  # 0..100
    gps_ok: bool = False  # a 3D fix and a global position estimate
    gps_sats: int = 0
    home: GeoPoint | None = None

    @property
    def has_position(self) -> bool:
        return math.isfinite(self.lat) and math.isfinite(self.lon) and math.isfinite(self.alt)

    @property
    def position(self) -> GeoPoint:
        if not self.has_position:
            raise AutopilotError("the vehicle's position is not known yet (no GPS fix)")
        return GeoPoint(self.lat, self.lon, self.alt)

    @property
    def ground_speed(self) -> float:
        return math.hypot(self.vx, self.vy)

    def with_(self, **changes) -> Telemetry:
        return replace(self, **changes)


@dataclass(frozen=True)
class MissionItem:
    """One waypoint of an autopilot mission: altitude above home, optional speed and hover time."""

    lat: float
    lon: float
    rel_alt: float
    speed: float | None = None
    hold_s: float | None = None


@dataclass(frozen=True)
class MissionProgress:
    current: int  # index of the item being flown (== total when finished)
    total: int

    @property
    def finished(self) -> bool:
        return self.total > 0 and self.current >= self.total


class Autopilot(ABC):
    """One vehicle's autopilot, as the agent sees it.

    Subclasses implement the single-vehicle primitives; what can be expressed with
    them (go-by, waiting for states, the telemetry stream) lives here, once.
    """

    # ---- link -----------------------------------------------------------------------
    @abstractmethod
    async def connect(self, timeout_s: float = 30.0) -> None:
        """Open the link and wait until the vehicle is seen; raises :class:`AutopilotError`."""

    @abstractmethod
    async def close(self) -> None:
        """Release the link and every resource; idempotent."""

    @property
    @abstractmethod
    def connected(self) -> bool:
        """Whether the vehicle is heard now."""

    @property
    @abstractmethod
    def link_epoch(self) -> int:
        """Number of times the link came up (1 after the first connection)."""

    @abstractmethod
    def link_changes(self) -> AsyncIterator[bool]:
        """``True`` when the link comes up, ``False`` when it drops, as they happen."""

    # ---- telemetry ------------------------------------------------------------------
    @abstractmethod
    def telemetry(self) -> Telemetry:
        """The latest snapshot; non-blocking."""

    def use_rate(self, hz: float) -> None:
        """The agent reads :meth:`telemetry` ``hz`` times a wall second: an implementation may ask
        its autopilot to send no more than that (every sample costs the companion computer)."""
        return None

    async def telemetry_stream(self, rate_hz: float) -> AsyncIterator[Telemetry]:
        """Snapshots at ``rate_hz`` (wall clock), for as long as the caller iterates."""
        period = 1.0 / rate_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            yield self.telemetry()
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:  # fell behind (a stalled loop): do not burst to catch up
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))

    # ---- commands -------------------------------------------------------------------
    @abstractmethod
    async def arm(self) -> None: ...

    @abstractmethod
    async def disarm(self) -> None: ...

    @abstractmethod
    async def takeoff(self, rel_alt: float) -> None:
        """Take off to ``rel_alt`` metres above home and hover there (the vehicle must be armed)."""

    @abstractmethod
    async def goto(self, lat: float, lon: float, alt: float, speed: float | None = None) -> None:
        """Fly to a position (``alt`` m AMSL) at ``speed`` (m/s, ``None``: the current speed) and
        hover."""

    @abstractmethod
    async def set_speed(self, speed: float) -> None:
        """Horizontal speed for the following go-tos and mission legs, m/s."""

    @abstractmethod
    async def hold(self) -> None:
        """Stop and hover where the vehicle is."""

    @abstractmethod
    async def land(self) -> None: ...

    @abstractmethod
    async def rtl(self) -> None:
        """Return to the launch point and land there."""

    @abstractmethod
    async def upload_mission(self, items: Sequence[MissionItem]) -> None: ...

    @abstractmethod
    async def start_mission(self) -> None: ...

    @abstractmethod
    def mission_progress(self) -> MissionProgress: ...

    def recent_text(self, within_s: float = 1.5) -> str | None:
        """The autopilot's last text message if it came within ``within_s`` (a refusal's or a
        failsafe's reason); None when it said nothing or cannot say."""
        return None

    @abstractmethod
    async def get_param(self, name: str) -> float | int: ...

    @abstractmethod
    async def set_param(self, name: str, value: float | int) -> None: ...

    async def follow(self, point: GeoPoint, velocity_enu: Sequence[float]) -> None:
        """One point of a trajectory: be at ``point`` (AMSL) moving at ``velocity_enu`` (east,
        north, up m/s) now. The first call hands the position controller to the agent (PX4's
        offboard control, MAVLink position and velocity setpoints); :meth:`stop_following` hands it
        back. Points must keep coming (a few a second) or the autopilot holds."""
        raise AutopilotError("this autopilot cannot follow a trajectory")

    async def stop_following(self) -> None:
        """End a trajectory: the autopilot holds where the vehicle is."""
        await self.hold()

    async def land_from_following(self) -> None:
        """End a trajectory by landing where it ends. By default :meth:`stop_following`, then
        :meth:`land`; an autopilot that takes a land command while it follows (PX4 in offboard)
        lands straight away, a round trip and a mode switch sooner (hovered at every
        trajectory's end otherwise)."""
        await self.stop_following()
        await self.land()

    async def upload_geofence(self, fence: Geofence | None) -> bool:
        """Give the autopilot the fence too (``None`` clears it), as a second line of defence that
        holds even if the agent dies. Returns False when this autopilot cannot take one. The agent
        enforces the fence itself either way."""
        return False

    # ---- built on the primitives ----------------------------------------------------
    def goby_target(
        self, north: float, east: float, up: float = 0.0, start: GeoPoint | None = None
    ) -> GeoPoint:
        """Where a go-by of (north, east, up) metres from ``start`` (default: here) ends."""
        origin = start if start is not None else self.telemetry().position
        return LocalFrame(origin).point(east, north, up)

    async def goby(
        self, north: float, east: float, up: float = 0.0, speed: float | None = None
    ) -> GeoPoint:
        """Fly ``north``/``east``/``up`` metres from here; returns the target."""
        target = self.goby_target(north, east, up)
        await self.goto(target.lat, target.lon, target.alt, speed)
        return target
