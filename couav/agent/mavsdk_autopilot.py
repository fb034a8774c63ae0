"""The :class:`~couav.agent.autopilot.Autopilot` for MAVLink autopilots, through MAVSDK (4.x native
API).

This is the only module of couav that calls MAVSDK. It uses MAVSDK's synchronous
ctypes classes: telemetry getters return MAVSDK's cached latest values in
microseconds, so a snapshot is read on the event loop without a thread hop;
commands block until the autopilot's COMMAND_ACK, so they run on a small thread
pool of their own and the loop stays free.

Link loss and reconnection: MAVSDK marks the system disconnected when its
heartbeats stop and connected again when they resume (the same system object);
while the link stays down the connection is also re-opened every few seconds, for
links MAVSDK does not recover by itself (a serial port that went away).
Each connection increments :attr:`MavsdkAutopilot.link_epoch`. While disconnected
every command raises :class:`LinkLost` without reaching MAVSDK (whose own
retransmissions would otherwise deliver it after the link came back), and a
command that was sent just before the loss and whose acknowledgement arrives on
a later link is reported failed, never silently kept.

Autopilot families: MAVSDK tells PX4 from ArduPilot by the heartbeat, and so does this class:
PX4 is flown through MAVSDK's plugins; for ArduPilot, what those plugins do not cover (its own
mode names, custom modes, GUIDED take-off and position targets, missions with home at item 0,
typed parameter writes) is :mod:`couav.agent.ardupilot`, through MAVSDK's MAVLink passthrough.
Either way the agent sees the same interface, and :attr:`Telemetry.activity` says what the UAV is
doing in couav's own words, the same for both.

Vehicle time: MAVSDK's telemetry does not expose the autopilot's boot clock, so
it is read from ``GLOBAL_POSITION_INT.time_boot_ms`` (then ``SYSTEM_TIME``) with
MAVSDK's MavlinkDirect plugin, and extrapolated between messages with the rate
at which that clock has been observed to run against the wall clock (the
simulator's speed-up). When the autopilot sends neither, vehicle time falls back
to the agent's monotonic clock since connection (documented in docs/agent.md).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import math
import re
import threading
import time
from collections.abc import AsyncIterator, Callable, Sequence
from typing import TypeVar

import numpy as np
from mavsdk import Configuration, Mavsdk
from mavsdk.autopilot import Autopilot as AutopilotType
from mavsdk.component_type import ComponentType
from mavsdk.logging import LogLevel, log_subscribe
from mavsdk.plugins.action import Action, ActionError, ActionResult
from mavsdk.plugins.geofence import (
    Circle,
    FenceType,
    Geofence,
    GeofenceData,
    GeofenceError,
    Point,
    Polygon,
)
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkDirectError
from mavsdk.plugins.mission import (
    Mission,
    MissionError,
    MissionPlan,
)
from mavsdk.plugins.mission import MissionItem as MsdkMissionItem
from mavsdk.plugins.mission_raw import MissionRawError
from mavsdk.plugins.offboard import Offboard, OffboardError, PositionNedYaw, VelocityNedYaw
from mavsdk.plugins.param import Param, ParamError
from mavsdk.plugins.telemetry import FixType, FlightMode, LandedState
from mavsdk.plugins.telemetry import Telemetry as MsdkTelemetry

from couav.agent import ardupilot
from couav.agent.autopilot import (
    Autopilot,
    CommandDenied,
    LinkLost,
    MissionItem,
    MissionProgress,
    Telemetry,
)
from couav.errors import AutopilotError, CouavTimeout
from couav.geo import GeoPoint, LocalFrame

log = logging.getLogger(__name__)
T = TypeVar("T")

_MODE_NAMES = {
    FlightMode.RETURN_TO_LAUNCH: "RTL",
}
# couav's neutral activity for a PX4 mode, as MAVSDK names it (the agent refines "hold" to "leg"
# while a go-to runs: PX4 flies it in HOLD)
_PX4_ACTIVITY = {
    "TAKEOFF": "takeoff",
    "HOLD": "hold",
    "MISSION": "mission",
    "RTL": "rtl",
    "LAND": "land",
    "OFFBOARD": "offboard",
    "FOLLOW_ME": "mission",
}
_DENIED = {
    ActionResult.COMMAND_DENIED,
    ActionResult.COMMAND_DENIED_NOT_LANDED,
    ActionResult.COMMAND_DENIED_LANDED_STATE_UNKNOWN,
    ActionResult.UNSUPPORTED,
    ActionResult.PARAMETER_ERROR,
    ActionResult.INVALID_ARGUMENT,
}
_LOG_HOOKED = False
_BOOT_MS = re.compile(r'"time_boot_ms"\s*:\s*(\d+)')
LINK_GRACE_S = 5.0
"""Wall seconds an autopilot may stay silent past MAVSDK's own heartbeat timeout (3 s of wall
clock) before it is declared lost: a loaded machine starves processes for seconds."""
SILENCE_VEHICLE_S = 5.0
"""Vehicle seconds of silence that make a lost link, judged on the autopilot's clock when it
speaks again."""
MODE_STALE_S = 1.5
"""Wall seconds after an offboard start during which a HOLD in telemetry is the mode before the
start (the next HEARTBEAT has not told), not PX4 falling back: follow() starts offboard again
only after telemetry showed OFFBOARD, or this long after the start."""


def _route_mavsdk_logs() -> None:
    """MAVSDK's own log lines go to Python logging (``couav.agent.mavsdk``) instead of stdout."""
    global _LOG_HOOKED
    if _LOG_HOOKED:
        return
    mlog = logging.getLogger("couav.agent.mavsdk")
    levels = {
        LogLevel.DEBUG: logging.DEBUG,
        LogLevel.INFO: logging.DEBUG,
        LogLevel.WARN: logging.WARNING,
        LogLevel.ERROR: logging.ERROR,
    }

    def on_log(level, message, file, line) -> bool:
        mlog.log(levels.get(level, logging.INFO), "%s", message)
        return True

    log_subscribe(on_log)
    _LOG_HOOKED = True


class VehicleClock:
    """The autopilot's boot clock, extrapolated between messages at its observed rate."""

    MAX_AHEAD_S = 2.5
    """Vehicle seconds the clock is guessed past the autopilot's last word; then it stops: a
    silent autopilot's clock is not known to run (SYSTEM_TIME comes once a vehicle second)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._ref: tuple[float, float] | None = (
            None  # (vehicle s, monotonic s) at the rate window start
        )
        self._last: tuple[float, float] | None = None
        self.rate = 1.0  # vehicle seconds per wall second
        self.rate_known = False
        self.source = "monotonic"

    def observe(self, vehicle_s: float, mono: float, source: str) -> None:
        with self._lock:
            if self._last is not None and vehicle_s < self._last[0] - 0.5:
                self._ref = None  # the autopilot rebooted: its clock started again
            if self._ref is None:
                self._ref = (vehicle_s, mono)
            elif mono - self._ref[1] >= 2.0:
                rate = (vehicle_s - self._ref[0]) / (mono - self._ref[1])
                if 0.05 <= rate <= 1000.0:
                    self.rate, self.rate_known = rate, True
                if mono - self._ref[1] >= 10.0:  # a sliding-ish window: follow a changed speed-up
                    self._ref = self._last
            self._last = (vehicle_s, mono)
            self.source = source

    def stamp(self) -> float | None:
        """The vehicle time of the last message that carried it."""
        with self._lock:
            return None if self._last is None else self._last[0]

    def now(self, mono: float | None = None) -> float | None:
        mono = time.monotonic() if mono is None else mono
        with self._lock:
            if self._last is None:
                return None
            v, m = self._last
            return v + min(self.rate * max(mono - m, 0.0), self.MAX_AHEAD_S)


COMMAND_TIMEOUT_S = 1.5
"""MAVSDK's wait for a COMMAND_ACK before it retries (its default 0.5 s, three tries): a loaded
machine delays an ack by more than that, and a command that timed out is failed although the
vehicle took it."""


def _set_command_timeout(mavsdk: Mavsdk, timeout_s: float) -> None:
    """``mavsdk_set_timeout_s`` of MAVSDK's C API (the Python wrapper does not expose it)."""
    import ctypes

    from mavsdk.cmavsdk_loader import _cmavsdk_lib

    fn = getattr(_cmavsdk_lib, "mavsdk_set_timeout_s", None)
    if fn is None:  # pragma: no cover - another MAVSDK build
        log.warning("this MAVSDK cannot set its command timeout: %.1f s not applied", timeout_s)
        return
    fn.argtypes = [ctypes.c_void_p, ctypes.c_double]
    fn.restype = None
    fn(mavsdk._handle, float(timeout_s))


class MavsdkHub:
    """One MAVSDK instance for the autopilots of one process: MAVSDK 4 serves many systems on many
    connections, told apart by their system ids. A lone agent has a hub of its own; agents hosted
    together (:mod:`couav.agent.host`) share one, and with it MAVSDK's threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._mavsdk: Mavsdk | None = None
        self._users = 0
        self._claimed: set[int] = set()
        self._new_system_handle = None
        self._changed: list[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = []

    def acquire(self) -> Mavsdk:
        with self._lock:
            if self._mavsdk is None:
                _route_mavsdk_logs()
                # As a ground station (system id 245): a companion computer would take the
                # vehicle's own system id, which some autopilots (and the simulator) drop as their
                # own echo.
                config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
                self._mavsdk = Mavsdk(config)
                _set_command_timeout(self._mavsdk, COMMAND_TIMEOUT_S)
                self._new_system_handle = self._mavsdk.subscribe_on_new_system(self._on_new_system)
            self._users += 1
            return self._mavsdk

    def release(self, system_id: int | None, connection=None) -> None:
        """A user is done: its connection goes (the others' stay); the last one destroys MAVSDK."""
        with self._lock:
            self._claimed.discard(system_id)
            self._users -= 1
            mavsdk = self._mavsdk
            if mavsdk is None:
                return
            if self._users <= 0:
                self._mavsdk = None
        if self._users > 0:
            if connection is not None:
                mavsdk.remove_connection(connection)
            return
        mavsdk.destroy()

    def _on_new_system(self, _user_data=None) -> None:  # MAVSDK's thread
        with self._lock:
            waiting = list(self._changed)
        for loop, event in waiting:
            try:
                loop.call_soon_threadsafe(event.set)
            except RuntimeError:  # loop closed
                pass

    async def system(self, system_id: int | None, timeout_s: float):
        """The autopilot with ``system_id`` (None: the first one not taken by another user), once
        MAVSDK has heard it; None after ``timeout_s``."""
        loop = asyncio.get_running_loop()
        changed = asyncio.Event()
        entry = (loop, changed)
        with self._lock:
            self._changed.append(entry)
        deadline = loop.time() + timeout_s
        try:
            while True:
                changed.clear()
                found = self._find(system_id)
                if found is not None or loop.time() >= deadline:
                    return found
                try:  # woken by a new system, or look again: has_autopilot may come a bit later
                    await asyncio.wait_for(changed.wait(), min(0.5, deadline - loop.time()))
                except TimeoutError:
                    pass
        finally:
            with self._lock:
                self._changed.remove(entry)

    def _find(self, system_id: int | None):
        mavsdk = self._mavsdk
        if mavsdk is None:
            return None
        for system in mavsdk.get_systems():
            sid = system.get_system_id()
            # has_autopilot comes with any message of component 1; the autopilot's type only with
            # its HEARTBEAT: a system taken before would fly an ArduPilot with PX4's commands
            if not system.has_autopilot() or system.autopilot_type() == AutopilotType.UNKNOWN:
                continue
            with self._lock:
                if sid in self._claimed or (system_id is not None and sid != system_id):
                    continue
                self._claimed.add(sid)
            return system
        return None


class MavsdkAutopilot(Autopilot):
    """One MAVLink vehicle reached at a MAVSDK connection URL (``udpin://127.0.0.1:14541``)."""

    def __init__(
        self,
        url: str,
        command_threads: int = 3,
        reopen_after_s: float = 5.0,
        link_grace_s: float = LINK_GRACE_S,
        silence_vehicle_s: float = SILENCE_VEHICLE_S,
        *,
        hub: MavsdkHub | None = None,
        system_id: int | None = None,
    ) -> None:
        self.url = url
        self.system_id = system_id  # None: the first autopilot heard on the URL
        self._hub = hub if hub is not None else MavsdkHub()
        self.reopen_after_s = reopen_after_s
        self.link_grace_s = link_grace_s
        self.silence_vehicle_s = silence_vehicle_s
        self.telemetry_hz = 10.0  # what the agent reads at (wall Hz): the rates asked follow it
        self.silences_forgiven = 0  # MAVSDK timeouts the autopilot's own clock did not confirm
        self.state_timeout_s = (
            10.0  # connect() waits this long for the first value of each telemetry kind
        )
        self.reopens = 0
        self._conn = None
        self._watchdog: asyncio.Task | None = None
        self._mavsdk: Mavsdk | None = None
        self._system = None
        self._offboard: Offboard | None = None
        self._following = False  # offboard started by follow(), not yet stopped
        self.offboard_restarts = 0  # times follow() had to switch offboard on again
        self._point_at = -math.inf  # wall time follow() last sent a point
        # offboard as started last (wall time) and whether telemetry has shown it since: a HOLD
        # read right after the start is the mode before it, not PX4 falling back
        self._offboard_started = -math.inf
        self._offboard_seen = False
        self._local_origin: GeoPoint | None = None  # PX4's local frame's origin (follow())
        self._rest_origin: GeoPoint | None = None  # the same, taken on the ground (takeoff())
        self._pool = concurrent.futures.ThreadPoolExecutor(
            command_threads, thread_name_prefix="mavsdk-cmd"
        )
        self._epoch = 0
        self._connected = False  # the agent's judgement of the link (see _on_mavsdk_link)
        self._mavsdk_up = False  # MAVSDK's (heartbeats within its 3 s wall-clock timeout)
        self._mavsdk_up_event = asyncio.Event()
        self._suspect: asyncio.TimerHandle | None = None  # MAVSDK said down: lost if it lasts
        self._silent_from: float | None = None  # vehicle time last heard before MAVSDK's timeout
        self._judging: asyncio.TimerHandle | None = None  # back: waiting for the clock to judge
        # (wall Hz, clock rate, epoch, follow()'s frame taken at rest)
        self._rates_asked: tuple[float, float, int, bool] | None = None
        self._listeners: list[asyncio.Queue[bool]] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._clock = VehicleClock()
        self._position_stamp: float | None = None  # vehicle s of the last GLOBAL_POSITION_INT
        self._home_raw: tuple[float, float, float] | None = None  # HOME_POSITION as last read
        self._home_pt: GeoPoint | None = None
        self._mono_at_connect = time.monotonic()
        self._subs: list[tuple[Callable, object]] = []
        self._closed = False
        self.family = "unknown"  # "px4" or "ardupilot", from the heartbeat once connected
        self._apm: ardupilot.ArduPilotCommands | None = None
        self._texts: list[tuple[float, str]] = []  # the autopilot's last STATUSTEXTs (refusals)

    # ---- link ---------------------------------------------------------------------------
    async def connect(self, timeout_s: float = 30.0) -> None:
        self._loop = asyncio.get_running_loop()
        self._mavsdk = self._hub.acquire()
        try:
            self._conn = await self._loop.run_in_executor(
                self._pool, self._mavsdk.add_any_connection_with_handle, self.url
            )
        except Exception as e:
            raise AutopilotError(f"cannot open MAVLink connection {self.url!r}: {e}") from None
        system = await self._hub.system(self.system_id, timeout_s)
        if system is None:
            which = "" if self.system_id is None else f" with system id {self.system_id}"
            raise CouavTimeout(f"no autopilot{which} heard on {self.url} within {timeout_s:g} s")
        self.system_id = system.get_system_id()
        self._system = system
        self._action = Action(system)
        self._telemetry = MsdkTelemetry(system)
        self._mission = Mission(system)
        self._param = Param(system)
        self._geofence = Geofence(system)
        self._direct = MavlinkDirect(system)
        self._offboard = Offboard(system)
        self._local_origin = None  # the EKF origin, found by follow()
        self._rest_origin = None
        self._position_stamp = None
        h = system.subscribe_is_connected(lambda connected, _ud: self._on_link(bool(connected)))
        self._subs.append((system.unsubscribe_is_connected, h))
        h = self._telemetry.subscribe_status_text(lambda t, _ud: self._on_text(t.text))
        self._subs.append((self._telemetry.unsubscribe_status_text, h))
        if system.autopilot_type() == AutopilotType.ARDUPILOT:
            self.family = "ardupilot"
            self._apm = ardupilot.ArduPilotCommands(system, self._direct)
            for name in ("HEARTBEAT", "MISSION_ITEM_REACHED", "MISSION_CURRENT"):
                h = self._direct.subscribe_message(
                    name, lambda m, _ud=None: self._apm.on_message(m)
                )
                self._subs.append((self._direct.unsubscribe_message, h))
        else:
            self.family = "px4"
        # the clock from SYSTEM_TIME (once a vehicle second); GLOBAL_POSITION_INT (one per
        # status, as asked in _wanted_rates) stamps the position with its own time, which a timed
        # trajectory's lag is measured at, and is the clock when the autopilot sends no SYSTEM_TIME.
        # Each is read through one regular expression, not a JSON decode.
        self._watch_clock("SYSTEM_TIME")
        self._watch_clock("GLOBAL_POSITION_INT")
        await self._first_values(min(timeout_s, self.state_timeout_s))
        self._mavsdk_up = True
        self._mavsdk_up_event.set()
        self._set_link(True)
        self._watchdog = asyncio.create_task(self._watch(), name="mavlink-watch")

    async def _first_values(self, timeout_s: float) -> None:
        """Wait until every telemetry value the status reports has arrived once.

        MAVSDK's getters return defaults (not armed, on the ground, mode unknown) until the
        first message of each kind: a status built before that would report a flying UAV as
        landed. Each stream is subscribed to until its first value, then dropped."""
        loop = asyncio.get_running_loop()
        t = self._telemetry
        streams = {
            name: (getattr(t, f"subscribe_{name}"), getattr(t, f"unsubscribe_{name}"))
            for name in (
                "position",
                "home",
                "in_air",
                "landed_state",
                "armed",
                "flight_mode",
                "battery",
                "gps_info",
            )
        }
        missing = set(streams)
        all_seen = loop.create_future()
        handles: dict[str, object] = {}

        def seen(name: str) -> None:
            if name in missing:
                missing.discard(name)
                if not missing and not all_seen.done():
                    all_seen.set_result(None)

        for name, (subscribe, _) in streams.items():
            handles[name] = subscribe(
                lambda _data, _ud, name=name: loop.call_soon_threadsafe(seen, name)
            )
        try:
            await asyncio.wait_for(asyncio.shield(all_seen), timeout_s)
        except TimeoutError:
            log.warning(
                "no %s from the autopilot within %.0f s: reported as unknown until they come",
                ", ".join(sorted(missing)),
                timeout_s,
            )
        finally:
            for name, handle in handles.items():
                streams[name][1](handle)

    def _watch_clock(self, name: str) -> None:
        h = self._direct.subscribe_message(name, self._on_clock_message)
        self._subs.append((self._direct.unsubscribe_message, h))

    async def _watch(self) -> None:
        """Once a second: re-open a connection that stays down (a serial port that went away and
        came back, a network interface that was reset: MAVSDK recovers a UDP link by itself, not
        those), and ask the autopilot again for the telemetry rates when the link or the vehicle
        clock's speed changed."""
        down_since: float | None = None
        while not self._closed:
            await asyncio.sleep(1.0)
            if self._mavsdk_up:
                down_since = None
                await self._ask_rates()
                continue
            now = time.monotonic()
            if down_since is None:
                down_since = now
            elif now - down_since >= self.reopen_after_s:
                down_since = now
                try:
                    await asyncio.get_running_loop().run_in_executor(self._pool, self._reopen)
                except Exception as e:  # stay down, try again later
                    log.warning("re-opening %s failed: %s", self.url, e)

    def use_rate(self, hz: float) -> None:
        self.telemetry_hz = float(hz)

    def _wanted_rates(self, hz: float, k: float) -> dict[str, float]:
        """Vehicle-clock Hz for each MAVSDK telemetry setter: what the agent reads at ``hz`` wall
        Hz and no more (``k`` vehicle seconds per wall second); -1 stops a stream it never
        reads."""
        w = hz / k  # one new sample per status
        heading_ok = math.isfinite(self._telemetry.heading().heading_deg)
        return {
            "position": w,  # GLOBAL_POSITION_INT: position, velocity, heading
            # LOCAL_POSITION_NED pins follow()'s frame: at every status until that frame is taken
            # at rest (takeoff()), then once a wall second (9 of the 27 messages a second a
            # vehicle sent at 1x, each a wake-up of MAVSDK's threads and of the simulator's)
            "position_velocity_ned": w if self._rest_origin is None else min(w, 1.0 / k),
            "in_air": min(w, 1.0),  # EXTENDED_SYS_STATE: in air, landed state
            "gps_info": min(w, 1.0 / k),  # GPS_RAW_INT: fix type, satellites (1 Hz of wall)
            # BATTERY_STATUS at the autopilot's own 1 Hz of vehicle time: the record integrates its
            # power into the flight's energy (at a tenth of a vehicle Hz, a 10x simulator's, a
            # take-off's peak was held for 10 s: the demo's records read 1-7 % too much)
            "battery": min(w, 1.0),
            "home": min(w, 0.5 / k),  # HOME_POSITION: changes when it is set
            "attitude_euler": -1.0 if heading_ok else w,  # ATTITUDE: heading when GPI has none
            "attitude_quaternion": -1.0,
            "altitude": -1.0,
            "fixedwing_metrics": -1.0,  # VFR_HUD
        }

    async def _ask_rates(self) -> None:
        k = self._clock.rate if self._clock.rate_known else 1.0
        asked = self._rates_asked
        at_rest = self._rest_origin is not None
        if (
            asked is not None
            and asked[2] == self._epoch
            and asked[0] == self.telemetry_hz
            and abs(k - asked[1]) <= 0.25 * asked[1]
            and asked[3] == at_rest
        ):
            return
        self._rates_asked = (self.telemetry_hz, k, self._epoch, at_rest)
        for name, rate in self._wanted_rates(self.telemetry_hz, k).items():
            try:
                await self._call(f"rate {name}", getattr(self._telemetry, f"set_rate_{name}"), rate)
            except AutopilotError as e:  # an autopilot that streams at its own rates: fine
                log.debug("telemetry rate %s %.2f Hz not taken: %s", name, rate, e)

    def _reopen(self) -> None:
        if self._mavsdk is None or self._closed:
            return
        self._mavsdk.remove_connection(self._conn)
        self._conn = self._mavsdk.add_any_connection_with_handle(self.url)
        self.reopens += 1
        log.info("autopilot link down for %.0f s: re-opened %s", self.reopen_after_s, self.url)

    def _on_clock_message(self, msg, _user_data=None) -> None:
        # MAVSDK's thread. SYSTEM_TIME is the clock; GLOBAL_POSITION_INT stamps the position, and
        # is the clock only when there is no SYSTEM_TIME.
        try:  # one field of the message's JSON: a regular expression, not a whole decode
            found = _BOOT_MS.search(msg.fields_json)
        except (TypeError, AttributeError):
            return
        boot_ms = int(found.group(1)) if found else 0
        if boot_ms <= 0:
            return
        if msg.message_name == "GLOBAL_POSITION_INT":
            self._position_stamp = boot_ms / 1000.0
            if self._clock.source == "SYSTEM_TIME":
                return
        self._clock.observe(boot_ms / 1000.0, time.monotonic(), msg.message_name)
        if self._judging is not None and self._loop is not None:
            try:
                self._loop.call_soon_threadsafe(self._judge, boot_ms / 1000.0)
            except RuntimeError:  # loop closed
                pass

    def _on_text(self, text: str) -> None:
        # MAVSDK's thread; a refusal's reason comes as a STATUSTEXT just before its COMMAND_ACK
        self._texts = [*self._texts[-7:], (time.monotonic(), text)]

    def recent_text(self, within_s: float = 1.5) -> str | None:
        """The autopilot's last STATUSTEXT if it came within ``within_s`` (a refusal's reason)."""
        texts = self._texts
        if texts and time.monotonic() - texts[-1][0] <= within_s:
            return texts[-1][1]
        return None

    def _on_link(self, connected: bool) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(self._on_mavsdk_link, connected)
            except RuntimeError:
                pass

    def _on_mavsdk_link(self, up: bool) -> None:
        """MAVSDK's view (heartbeats within 3 s of the wall clock), judged in the clock that
        matters: a silent autopilot is lost when its own clock, once heard again, moved on by
        more than ``silence_vehicle_s``, or when it stays silent ``link_grace_s`` more wall
        seconds. A simulator starved of CPU on a loaded machine stops its clock too: its
        silence is forgiven. An autopilot without a clock of its own is judged by MAVSDK alone."""
        if up == self._mavsdk_up or self._closed:
            return
        self._mavsdk_up = up
        loop = asyncio.get_running_loop()
        if not up:
            self._mavsdk_up_event.clear()
            self._cancel_judging()
            if not self._connected:
                return
            if self._clock.source == "monotonic" or self.link_grace_s <= 0:
                self._set_link(False)
                return
            if self._suspect is None:
                self._silent_from = self._clock.stamp()
                self._suspect = loop.call_later(self.link_grace_s, self._silence_too_long)
            return
        self._mavsdk_up_event.set()
        if not self._connected:
            self._set_link(True)
            return
        if self._suspect is not None:  # back within the grace: the next clock message judges
            self._suspect.cancel()
            self._suspect = None
            self._judging = loop.call_later(
                max(3.0, 3.0 / max(self._clock.rate, 0.05)), self._judge, None
            )

    def _silence_too_long(self) -> None:
        self._suspect = None
        log.warning(
            "autopilot silent for %.0f s beyond MAVSDK's heartbeat timeout: link lost",
            self.link_grace_s,
        )
        self._set_link(False)

    def _cancel_judging(self) -> None:
        for h in (self._suspect, self._judging):
            if h is not None:
                h.cancel()
        self._suspect = self._judging = None

    def _judge(self, vehicle_s: float | None) -> None:
        """The autopilot speaks again after MAVSDK's timeout: how long was it silent on its own
        clock? (``None``: no clock came either: the silence is not held against it.)"""
        if self._judging is None:
            return
        self._judging.cancel()
        self._judging = None
        before = self._silent_from
        silent = None if vehicle_s is None or before is None else vehicle_s - before
        if silent is not None and (silent > self.silence_vehicle_s or silent < -0.5):
            log.warning(
                "autopilot silent for %.1f s of its own clock (more than %.1f s): link lost",
                silent,
                self.silence_vehicle_s,
            )
            self._set_link(False)
            self._set_link(True)
            return
        self.silences_forgiven += 1
        log.info(
            "MAVSDK's heartbeat timeout passed, but the autopilot's clock moved %s: "
            "a starved process, not a lost link",
            "an unknown time" if silent is None else f"{silent:.2f} s",
        )

    def _set_link(self, connected: bool) -> None:
        if connected == self._connected:
            return
        self._connected = connected
        if connected:
            self._epoch += 1
        log.info("autopilot link %s (epoch %d)", "up" if connected else "down", self._epoch)
        for q in self._listeners:
            q.put_nowait(connected)

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._connected = False
        self._cancel_judging()
        if self._watchdog is not None:
            self._watchdog.cancel()
        for unsubscribe, handle in self._subs:
            try:
                unsubscribe(handle)
            except Exception as e:  # pragma: no cover - teardown is best effort
                log.debug("unsubscribe: %s", e)
        self._subs.clear()
        self._pool.shutdown(wait=False, cancel_futures=True)
        if self._mavsdk is not None:
            self._mavsdk = None
            try:
                self._hub.release(self.system_id, self._conn)
            except Exception as e:  # pragma: no cover - teardown is best effort
                log.debug("release MAVSDK: %s", e)

    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def link_epoch(self) -> int:
        return self._epoch

    @property
    def vehicle_time_source(self) -> str:
        return self._clock.source

    async def link_changes(self) -> AsyncIterator[bool]:
        q: asyncio.Queue[bool] = asyncio.Queue()
        self._listeners.append(q)
        try:
            while True:
                yield await q.get()
        finally:
            self._listeners.remove(q)

    # ---- telemetry ----------------------------------------------------------------------
    def telemetry(self) -> Telemetry:
        if self._system is None or self._closed:
            return Telemetry()
        t = self._telemetry
        pos = t.position()
        vel = t.velocity_ned()
        bat = t.battery()
        gps = t.gps_info()
        health = t.health()
        home = t.home()
        heading = t.heading().heading_deg
        if not math.isfinite(heading):
            heading = t.attitude_euler().yaw_deg
        heading = heading % 360.0 if math.isfinite(heading) else 0.0
        if self._apm is not None:
            mode_name = self._apm.mode
            activity = ardupilot.MODE_ACTIVITY.get(mode_name, "manual")
        else:
            mode = t.flight_mode()
            mode_name = _MODE_NAMES.get(mode, FlightMode(mode).name)
            activity = _PX4_ACTIVITY.get(mode_name, "manual")
        landed = LandedState(t.landed_state()).name
        in_air = bool(t.in_air())
        if not in_air:
            activity = "idle"
        elif landed == "TAKING_OFF":
            activity = "takeoff"
        elif landed == "LANDING" and activity != "rtl":
            activity = "land"
        pct = bat.remaining_percent  # MAVSDK 2+ reports 0..100
        vt = self._clock.now()
        if vt is None:
            vt = time.monotonic() - self._mono_at_connect
        home_pt = self._home_point(home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)
        has_fix = gps.fix_type >= FixType.FIX_3D
        return Telemetry(
            connected=self._connected,
            vehicle_time_s=vt,
            stamp_s=self._position_stamp
            if self._position_stamp is not None
            else self._clock.stamp(),
            lat=pos.latitude_deg,
            lon=pos.longitude_deg,
            alt=pos.absolute_altitude_m,
            rel_alt=pos.relative_altitude_m,
            vx=vel.east_m_s,
            vy=vel.north_m_s,
            vz=-vel.down_m_s,
            heading=heading,
            armed=bool(t.armed()),
            in_air=in_air,
            landed_state=landed,
            mode=mode_name,
            activity=activity,
            battery_v=bat.voltage_v,
            battery_a=bat.current_battery_a,
            battery_pct=pct,
            gps_ok=bool(has_fix and health.is_global_position_ok),
            gps_sats=int(gps.num_satellites),
            home=home_pt,
        )

    def _home_point(self, lat: float, lon: float, alt: float) -> GeoPoint | None:
        """The home as a checked GeoPoint, built again only when it moves (every status tick
        asks; the check is a fifth of the snapshot's cost)."""
        raw = (lat, lon, alt)
        if raw != self._home_raw:
            known = math.isfinite(lat) and math.isfinite(alt) and (lat != 0.0 or lon != 0.0)
            # a home out of range raises here at every tick, as before: never cached
            self._home_pt = GeoPoint(lat, lon, alt) if known else None
            self._home_raw = raw
        return self._home_pt

    # ---- commands -----------------------------------------------------------------------
    async def _call(self, what: str, fn: Callable[..., T], *args) -> T:
        """Run a blocking MAVSDK call off the loop, refusing it when the link is down or changed."""
        if not self._connected or self._system is None:
            raise LinkLost(f"{what}: the autopilot link is down; command not sent")
        epoch = self._epoch
        if not self._mavsdk_up:  # silent but not judged lost: MAVSDK would refuse it, so wait
            try:
                await asyncio.wait_for(self._mavsdk_up_event.wait(), self.link_grace_s + 1.0)
            except TimeoutError:
                pass
            if not self._connected or not self._mavsdk_up or epoch != self._epoch:
                raise LinkLost(f"{what}: the autopilot link is down; command not sent")
        loop = asyncio.get_running_loop()
        try:
            try:
                result = await loop.run_in_executor(self._pool, fn, *args)
            except ActionError as e:
                # no COMMAND_ACK within MAVSDK's three tries while heartbeats still come: a
                # starved simulator or a busy link, not a lost one; an action is idempotent
                # (arm, take-off, go-to, hold, land, return, speed), so it is sent once more
                if e.result != ActionResult.TIMEOUT or not self._mavsdk_up or epoch != self._epoch:
                    raise
                log.warning("%s: no answer from the autopilot yet; sent again", what)
                result = await loop.run_in_executor(self._pool, fn, *args)
        except ActionError as e:
            raise self._action_error(what, e.result) from None
        except (
            MissionError,
            MissionRawError,
            ParamError,
            GeofenceError,
            OffboardError,
            MavlinkDirectError,
        ) as e:
            raise AutopilotError(f"{what} failed: {getattr(e.result, 'name', e.result)}") from None
        except CommandDenied as e:
            raise self._with_reason(e) from None
        except RuntimeError as e:  # pool shut down
            raise LinkLost(f"{what}: the autopilot interface is closed ({e})") from None
        if epoch != self._epoch:
            raise LinkLost(
                f"{what}: the autopilot link dropped and came back while it was sent; "
                "it is not counted as done"
            )
        return result

    def _with_reason(self, e: CommandDenied) -> CommandDenied:
        text = self.recent_text()
        return CommandDenied(f"{e} ({text})") if text else e

    def _action_error(self, what: str, result: ActionResult) -> AutopilotError:
        name = getattr(result, "name", str(result))
        if result in _DENIED or (result == ActionResult.FAILED and self._apm is not None):
            # ArduPilot answers a refusal with FAILED, and its reason as a STATUSTEXT
            return self._with_reason(CommandDenied(f"{what} refused by the autopilot: {name}"))
        if result in (ActionResult.NO_SYSTEM, ActionResult.CONNECTION_ERROR, ActionResult.TIMEOUT):
            return LinkLost(f"{what}: no answer from the autopilot ({name})")
        # the family says which commands were sent (PX4's or ArduPilot's), the text why
        text = self.recent_text()
        why = f", {text}" if text else ""
        return AutopilotError(f"{what} failed: {name} ({self.family} autopilot{why})")

    async def arm(self) -> None:
        if self._apm is not None:  # from a mode it arms in (a landing leaves it in LAND)
            if self._apm.mode not in ardupilot.ARMABLE:
                await self._call("arm", self._apm.set_mode, ardupilot.GUIDED, "arm")
            await self._call("arm", self._apm.arm)
            return
        await self._call("arm", self._action.arm)

    async def disarm(self) -> None:
        await self._call("disarm", self._action.disarm)

    async def takeoff(self, rel_alt: float) -> None:
        tel = self.telemetry()
        if not tel.in_air and tel.home is not None and tel.has_position:
            self._rest_origin = self._frame_origin(tel)  # at rest: follow()'s frame
        if self._apm is not None:  # ArduCopter takes off only in GUIDED: switch first
            await self._call("takeoff", self._apm.set_mode, ardupilot.GUIDED, "takeoff")
            await self._call("takeoff", self._apm.takeoff, float(rel_alt))
            return
        await self._call("set takeoff altitude", self._action.set_takeoff_altitude, float(rel_alt))
        await self._call("takeoff", self._action.takeoff)

    async def goto(self, lat: float, lon: float, alt: float, speed: float | None = None) -> None:
        if self._apm is not None:  # a GUIDED position target (DO_REPOSITION is 4.1+)
            await self._call("goto", self._apm.set_mode, ardupilot.GUIDED, "goto")
            if speed is not None:
                await self.set_speed(speed)
            await self._call("goto", self._apm.goto, float(lat), float(lon), float(alt))
            return
        if speed is not None:
            await self.set_speed(speed)
        await self._call(
            "goto", self._action.goto_location, float(lat), float(lon), float(alt), float("nan")
        )

    async def set_speed(self, speed: float) -> None:
        await self._call("set speed", self._action.set_current_speed, float(speed))

    async def follow(self, point: GeoPoint, velocity_enu) -> None:
        tel = self.telemetry()
        if tel.home is None or not tel.has_position:
            raise AutopilotError("follow refused: no home or position yet")
        if self._local_origin is None:
            # taken on the ground before the take-off where there is one: a snapshot while the
            # UAV climbs pairs two messages of different times (1.3 m low at 2.5 m/s)
            self._local_origin = (
                self._rest_origin if self._rest_origin is not None else self._frame_origin(tel)
            )
        e, n, u = LocalFrame(self._local_origin).to_enu(point.lat, point.lon, point.alt)
        ve, vn, vu = (float(c) for c in velocity_enu)
        yaw = math.degrees(math.atan2(ve, vn)) if math.hypot(ve, vn) > 0.5 else tel.heading
        setpoint = (
            PositionNedYaw(float(n), float(e), float(-u), yaw),
            VelocityNedYaw(vn, ve, -vu, yaw),
        )
        await self._call("trajectory point", self._offboard.set_position_velocity_ned, *setpoint)
        now = time.monotonic()
        since, self._point_at = now - self._point_at, now
        self._offboard_seen |= tel.mode == "OFFBOARD"
        fell_back = tel.mode == "HOLD" and (
            self._offboard_seen or now - self._offboard_started > MODE_STALE_S
        )
        if not self._following or fell_back:
            # MAVSDK's is_active() is true once any setpoint is set, before the mode switch; and
            # an autopilot that fell back to Hold (PX4's failsafe when its setpoints were lost for
            # a moment) needs offboard again (any other mode is someone's decision: left alone)
            if self._following:
                self.offboard_restarts += 1
                log.warning(
                    "%s: offboard again (restart %d): autopilot in %s, %.2f wall s since the "
                    "previous point; its last text: %s",
                    f"{self.url} system {self.system_id}",
                    self.offboard_restarts,
                    tel.mode,
                    since,
                    self.recent_text(5.0),
                )
            for attempt in range(3):
                try:
                    await self._call("start offboard", self._start_offboard, setpoint)
                    self._offboard_started, self._offboard_seen = time.monotonic(), False
                    break
                except LinkLost:
                    raise
                except AutopilotError as e:  # a lost ack on a loaded link: the next point tries
                    if self._following or attempt == 2:
                        log.warning("offboard start: %s", e)
                        if not self._following:
                            raise
                        break
            self._following = True

    def _frame_origin(self, tel: Telemetry) -> GeoPoint:
        """PX4's local frame starts at its EKF origin, not at home: the origin is the global
        position less the local one (one snapshot). Kept as a point, not as an offset from home:
        PX4 moves home at arming, and HOME_POSITION comes every 2 vehicle s, so the home heard at
        the take-off was the one before; an offset taken against it and applied against the next
        put every setpoint the home's move off (the 20-UAV demo: one UAV 1.5 m off its whole
        trajectory, then 300 s hovering short of its end)."""
        frame = LocalFrame(tel.home)
        here = np.array(frame.to_enu(tel.lat, tel.lon, tel.alt), float)
        ned = self._telemetry.position_velocity_ned().position
        return frame.point(*(here - np.array([ned.east_m, ned.north_m, -ned.down_m])))

    def _start_offboard(self, setpoint) -> None:
        """The setpoint again, then the switch, in one worker call: MAVSDK drops its setpoint
        on any HEARTBEAT not in offboard (PX4 in Hold before the switch) and refuses the start
        with NO_SETPOINT_SET; twenty agents in one loop took long enough between the two that
        the 20-UAV demo at 10x aborted at its first trajectory (seeds 2 and 3)."""
        self._offboard.set_position_velocity_ned(*setpoint)
        self._offboard.start()

    async def stop_following(self) -> None:
        self._local_origin = None
        if self._following:
            self._following = False
            try:
                # MAVSDK's stop switches to Hold itself (PX4 loiters where it is as it leaves
                # offboard): a hold and its pin after it cost two more round trips at the
                # trajectory's end (about a second of hover at 10x)
                await self._call("stop offboard", self._offboard.stop)
                return
            except LinkLost:
                raise
            except AutopilotError as e:  # the hold below switches modes as well
                log.warning("offboard stop: %s", e)
        try:
            await self.hold()
        except LinkLost:
            raise
        except AutopilotError as e:  # still in offboard at the last point (at rest): it hovers
            log.warning("hold after a trajectory: %s", e)

    async def hold(self) -> None:
        # ArduPilot: MAVSDK 4 takes its Hold for BRAKE (older MAVSDK for LOITER): it stops there
        await self._call("hold", self._action.hold)
        if self._apm is not None:
            return
        # PX4 flies a go-to (reposition) in HOLD mode, and a switch to the mode it is already in may
        # leave that reposition running: pin the hold to where the vehicle is now.
        tel = self.telemetry()
        if tel.in_air and tel.gps_ok and tel.has_position:
            try:
                await self._call(
                    "hold position",
                    self._action.goto_location,
                    tel.lat,
                    tel.lon,
                    tel.alt,
                    float("nan"),
                )
            except AutopilotError as e:  # HOLD itself was accepted; the pin is a refinement
                log.debug("hold position not pinned: %s", e)

    async def land(self) -> None:
        await self._call("land", self._action.land)

    async def land_from_following(self) -> None:
        if self._apm is not None or not self._following:  # ArduPilot: out of GUIDED first
            await super().land_from_following()
            return
        # PX4 takes NAV_LAND in offboard (the simulator as PX4), and MAVSDK stops streaming the
        # setpoint at the first HEARTBEAT not in offboard: no stop and Hold in between (their
        # round trip was 0.2-0.4 s of hover at each trajectory's end at 10x)
        await self._call("land", self._action.land)
        self._following = False
        self._local_origin = None

    async def rtl(self) -> None:
        await self._call("return to launch", self._action.return_to_launch)

    async def upload_mission(self, items: Sequence[MissionItem]) -> None:
        if self._apm is not None:
            home = self.telemetry().home
            if home is None:
                raise AutopilotError("mission upload: no home position yet (ArduPilot's item 0)")
            await self._call("mission upload", self._apm.upload_mission, list(items), home)
            return
        plan = MissionPlan(
            [
                MsdkMissionItem(
                    latitude_deg=w.lat,
                    longitude_deg=w.lon,
                    relative_altitude_m=w.rel_alt,
                    speed_m_s=w.speed,
                    is_fly_through=False,
                    loiter_time_s=w.hold_s,
                )
                for w in items
            ]
        )
        await self._call("mission upload", self._mission.upload_mission, plan)

    async def start_mission(self) -> None:
        if self._apm is not None:
            await self._call("mission start", self._apm.start_mission)
            return
        await self._call("mission start", self._mission.start_mission)

    def mission_progress(self) -> MissionProgress:
        if self._apm is not None:
            return self._apm.mission_progress()
        p = self._mission.mission_progress()
        return MissionProgress(int(p.current), int(p.total))

    async def upload_geofence(self, fence) -> bool:
        """The fence's shape as an inclusion fence (MAVLink mission protocol, fence items); the
        ceiling is not part of it (PX4 takes a vertical limit as the parameter GF_MAX_VER_DIST)."""
        if fence is None:
            await self._call("geofence clear", self._geofence.clear_geofence)
            return True
        if fence.shape == "circle":
            data = GeofenceData(
                circles=[
                    Circle(Point(fence.lat, fence.lon), float(fence.radius_m), FenceType.INCLUSION)
                ]
            )
        else:
            data = GeofenceData(
                polygons=[Polygon([Point(la, lo) for la, lo in fence.polygon], FenceType.INCLUSION)]
            )
        await self._call("geofence upload", self._geofence.upload_geofence, data)
        return True

    async def get_param(self, name: str) -> float | int:
        try:
            return await self._call(f"get {name}", self._param.get_param_float, name)
        except AutopilotError as e:
            if not _wrong_type(e):
                raise
        return await self._call(f"get {name}", self._param.get_param_int, name)

    async def set_param(self, name: str, value: float | int) -> None:
        """Write as the type ``value`` has; if the autopilot holds the other type, as that one.
        ArduPilot: as the type it holds, read first (a write of the other type is answered with
        the parameter's own type, which MAVSDK takes for a lost write and retries until timeout)."""
        if self._apm is not None:
            held = await self.get_param(name)
            value = int(value) if isinstance(held, int) else float(value)
        as_int = isinstance(value, int) and not isinstance(value, bool)
        first = (
            (self._param.set_param_int, int(value))
            if as_int
            else (self._param.set_param_float, float(value))
        )
        try:
            await self._call(f"set {name}", first[0], name, first[1])
            return
        except AutopilotError as e:
            if not _wrong_type(e) or (not as_int and not float(value).is_integer()):
                raise
        second = (
            (self._param.set_param_float, float(value))
            if as_int
            else (self._param.set_param_int, int(value))
        )
        await self._call(f"set {name}", second[0], name, second[1])


def _wrong_type(e: AutopilotError) -> bool:
    return "WRONG_TYPE" in str(e) or "TYPE_UNSUPPORTED" in str(e)


__all__ = ["MavsdkAutopilot", "VehicleClock"]
