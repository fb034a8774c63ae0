"""The guard: the agent's services run at every status tick, and what they decide is flown.

Every motion command reaches the autopilot through :class:`GuardedAutopilot`, the autopilot the
agent's :class:`~couav.agent.flight.Flight` flies with: a go-to and each point of a trajectory
(``follow``) become the UAV's :class:`~couav.agent.services.base.Intent`, whichever action,
task, monitor reaction or application produced them; a hold, a take-off, a landing, a return or a
mission end it (the last four are the autopilot's own manoeuvres, which the agent cannot steer:
its status then says ``avoids: false`` and its neighbours keep clear of it alone).

At every tick :meth:`Guard.tick` takes the UAV's own telemetry and its peers' latest statuses
(:class:`~couav.agent.services.peers.PeerTable`) and asks the services, in an order that puts
safety last: connectivity and the geofence may hold the intent; collision avoidance then judges
what is left (a held UAV still steps aside for a neighbour), and has the last word; divergence is
asked only while the UAV flies its command untouched. The guard flies the result: nothing (the
command as given), a sidestep point, a hold where the UAV is, the command again (when a hold or a
sidestep ends, or divergence re-issues it). Each change of what it does is an event; a hold of a
command is its ack ``held`` (with the reason), its end the ack ``accepted`` again; a command a
service refuses before it starts, or holds for longer than the service allows, is ``refused``.

Time the guard holds or slows the UAV does not count against the flight's own time limits
(:meth:`held_s`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from couav.agent.autopilot import Autopilot, Telemetry
from couav.agent.fence import Fence
from couav.agent.services.base import GO, Decision, Intent, Own, Peers
from couav.agent.services.collision import CollisionAvoidance
from couav.agent.services.config import ServicesConfig
from couav.agent.services.connectivity import ConnectivityMaintenance, connected
from couav.agent.services.divergence import DivergenceWatch
from couav.agent.services.geofence import FenceKeeping
from couav.agent.services.peers import PeerTable
from couav.errors import CouavError
from couav.geo import GeoPoint, LocalFrame

log = logging.getLogger(__name__)

REISSUE_TURN_RAD = math.radians(4.0)  # a sidestep point is sent again when it turns this much
REISSUE_SPEED_MPS = 0.3  # ... or its speed changes this much
REISSUE_AFTER_S = 1.0  # ... or this many vehicle seconds have passed


class Refused(CouavError):
    """A service refused the command for safety (its ack: ``refused``, with the reason)."""

    ack_state = "refused"


def _ewma(old: float | None, new: float, k: float = 0.2) -> float:
    return new if old is None else (1.0 - k) * old + k * new


class Guard:
    """One agent's services and what they make the UAV do (see the module docstring).

    ``emit_event(kind, severity, message, **data)`` publishes an event; ``on_hold(reason)`` is
    told when a service starts holding the command under way (``None`` when it goes on);
    ``on_fence_action(action)`` asks the agent for a fence action (``land`` or ``rtl``);
    ``waited_for()`` says whether every other member of the running task waits for this UAV at
    its barrier (then a connectivity hold could never clear)."""

    def __init__(
        self,
        uav_id: str,
        autopilot: Autopilot,
        config: ServicesConfig,
        fences: Callable[[], Sequence[Fence]],
        emit_event: Callable[..., None],
        on_hold: Callable[[str | None], None] = lambda reason: None,
        on_fence_action: Callable[[str], None] = lambda action: None,
        waited_for: Callable[[], bool] = lambda: False,
        comm_range: Callable[[], float | None] = lambda: None,
        range_of_task: Callable[[], bool] = lambda: False,
        peers: PeerTable | None = None,
    ) -> None:
        """``peers``: the process's table of statuses (shared by hosted agents); a table of its
        own by default, which the caller feeds."""
        self.uav_id = uav_id
        self.raw = autopilot
        self.config = config
        self.peers = peers if peers is not None else PeerTable()
        self._fences = fences
        self._emit = emit_event
        self._on_hold = on_hold
        self._on_fence_action = on_fence_action
        self._waited_for = waited_for
        self._comm_range = comm_range
        self._range_of_task = range_of_task  # the range is the running task's: its members only
        c = config
        self.collision = CollisionAvoidance(c.collision) if c.collision.enabled else None
        self.connectivity = (
            ConnectivityMaintenance(c.connectivity) if c.connectivity.enabled else None
        )
        self.geofence = (
            FenceKeeping(c.geofence, fences, self.frame, c.collision.accel_mps2)
            if c.geofence.enabled
            else None
        )
        self.divergence = DivergenceWatch(c.divergence) if c.divergence.enabled else None
        self.intent = Intent()
        self.decision: Decision = GO
        self.failure: CouavError | None = None  # the command under way must end with this
        self.task: str | None = None
        self.step: int | None = None
        self.decisions = 0
        self._frame: LocalFrame | None = None
        self._home: GeoPoint | None = None
        self._flown: tuple | None = None  # what the guard last sent: (kind, point, speed, vt)
        self._hold_point: np.ndarray | None = None
        self._held_vt = 0.0
        self._last_vt: float | None = None
        self._rate: float | None = None
        self._rate_ref: tuple[float, float] | None = None  # (vt, monotonic) a while ago
        self._period: float | None = None
        self._last_tick: float | None = None
        self._lag: float | None = None
        self._con_since: float | None = None
        self._con_exempt: tuple | None = None  # (task, step) whose connectivity hold was lifted
        self._last_tel = Telemetry()
        self._lock = asyncio.Lock()
        self._busy: asyncio.Task | None = None
        self._pending: Callable[[], Any] | None = None
        self._epoch = 0  # a hold or a manoeuvre of the autopilot's own voids commands not yet sent
        self._disconnected = False

    # ---- what the agent publishes -----------------------------------------------------------

    @property
    def avoids(self) -> bool:
        """Whether this UAV takes its share of every avoidance now (its status says so)."""
        return self.collision is not None and self.intent.steerable and self._last_tel.in_air

    @property
    def held(self) -> str | None:
        """Why a service holds or steers the UAV now (None: it flies as commanded)."""
        d = self.decision
        return None if d.go else f"{d.by}: {d.reason}"[:200]

    @property
    def pace(self) -> float | None:
        """The speed connectivity slows its go-to to now (m/s), None when not paced."""
        d = self.decision
        return d.speed if d.verdict == "pace" else None

    def held_s(self) -> float:
        """Vehicle seconds the guard has held or steered the UAV so far."""
        return self._held_vt

    def frame(self) -> LocalFrame | None:
        return self._frame

    # ---- clocks -----------------------------------------------------------------------------

    def _clocks(self, tel: Telemetry, mono: float) -> None:
        vt = tel.vehicle_time_s
        if vt is not None:
            if self._rate_ref is None:
                self._rate_ref = (vt, mono)
            else:
                dv, dw = vt - self._rate_ref[0], mono - self._rate_ref[1]
                if dw >= 1.0:
                    if dv > 0:
                        self._rate = _ewma(self._rate, dv / dw, 0.5)
                    self._rate_ref = (vt, mono)
        if self._last_tick is not None:
            self._period = _ewma(self._period, mono - self._last_tick)
        self._last_tick = mono

    @property
    def rate(self) -> float:
        """Vehicle seconds per wall second (the simulator's speed-up; 1 in the field)."""
        return min(max(self._rate or 1.0, 0.01), 1000.0)

    # ---- intents (from GuardedAutopilot) -----------------------------------------------------

    def _enu(self, lat: float, lon: float, alt: float) -> np.ndarray | None:
        if self._frame is None:
            return None
        return np.array(self._frame.to_enu(lat, lon, alt), float)

    def _here(self) -> np.ndarray | None:
        tel = self.raw.telemetry()
        return self._enu(tel.lat, tel.lon, tel.alt) if tel.has_position else None

    def set_intent(self, intent: Intent) -> None:
        if intent.kind != self.intent.kind or intent.kind != "follow":
            self.failure = None
        self.intent = intent

    def _vt(self) -> float:
        return self.raw.telemetry().vehicle_time_s or 0.0

    def intend_goto(self, lat: float, lon: float, alt: float, speed: float | None) -> bool:
        """A go-to is the intent; True if it may go to the autopilot now as it is."""
        self._ensure_frame()
        target = self._enu(lat, lon, alt)
        self.set_intent(
            Intent("goto", target, speed, None, self._here(), "goto", self._vt())
            if target is not None
            else Intent()
        )
        return self.decision.go

    def intend_follow(self, point: GeoPoint, velocity) -> bool:
        self._ensure_frame()
        target = self._enu(point.lat, point.lon, point.alt)
        v = np.asarray(velocity, float)
        speed = float(math.hypot(v[0], v[1]))
        self.intent = Intent("follow", target, max(speed, 0.5), v, None, "trajectory", self._vt())
        return self.decision.go

    def intend_hold(self) -> None:
        here = self._here()
        self.set_intent(Intent("hold", here, None, None, here, "hold", self._vt()))
        self._reset("hold")

    def command_ended(self) -> None:
        """The command under way ended without arriving (refused, failed): the UAV hovers where
        it is now, and that is its intent."""
        if self.intent.kind in ("goto", "follow"):
            here = self._here()
            self.intent = Intent("hold", here, None, None, here, "hold", self._vt())
            self._hold_point = None

    def intend_autopilot(self, what: str) -> None:
        self.set_intent(Intent("autopilot", None, None, None, None, what, self._vt()))
        self._reset(what)

    def _reset(self, why: str) -> None:
        """A hold or a manoeuvre of the autopilot's own ends what the guard was doing; a
        sidestep or hold it has not yet sent is never sent (it would cut a landing short)."""
        self._epoch += 1
        self._pending = None
        if not self.decision.go:
            self._transition(GO, why)
        self._flown = None

    def _ensure_frame(self, tel: Telemetry | None = None) -> None:
        """The frame around the UAV's home (``tel``: the tick's snapshot, not read again)."""
        home = (tel if tel is not None else self.raw.telemetry()).home
        if home is not None and home != self._home:
            self._home, self._frame = home, LocalFrame(home)

    # ---- the task in force ------------------------------------------------------------------

    def set_task(self, task: str | None, step: int | None) -> None:
        self.task, self.step = task, step

    # ---- before a command is accepted --------------------------------------------------------

    def admit(self, kind: str, target: GeoPoint | None, speed: float | None) -> None:
        """Raise :class:`Refused` when a service refuses a new move toward ``target``."""
        if self.connectivity is None or target is None or kind not in ("goto", "goby", "land"):
            return
        own, peers = self._observe(self.raw.telemetry())
        if own is None:
            return
        self.connectivity.comm_range = self._comm_range()
        t = self._enu(target.lat, target.lon, target.alt)
        d = self.connectivity.admit(own, peers, Intent("goto", t, speed or 1.0, None, own.pos))
        if d.verdict == "refuse":
            raise Refused(f"{d.by}: {d.reason}")

    # ---- the tick ---------------------------------------------------------------------------

    def _observe(self, tel: Telemetry) -> tuple[Own | None, Peers]:
        self._ensure_frame(tel)
        if self._frame is None or not tel.has_position:
            return None, Peers.none()
        pos = self._enu(tel.lat, tel.lon, tel.alt)
        rate = self.rate
        own = Own(
            self.uav_id,
            pos,
            np.array([tel.vx, tel.vy, tel.vz], float),
            tel.in_air,
            tel.vehicle_time_s or 0.0,
            rate,
            (self._period or 0.1) * rate,
            (self._lag or 0.02) * rate,
            self.config.collision.accel_mps2,
            self.task,
            self.step,
        )
        return own, self.peers.snapshot(self.uav_id, self._frame, rate, self.config.stale_s)

    def tick(self, tel: Telemetry) -> None:
        """One round of every service on a fresh telemetry snapshot (the agent's status tick)."""
        mono = time.monotonic()
        self._clocks(tel, mono)
        self._last_tel = tel
        own, peers = self._observe(tel)
        if own is None:
            return
        if self._last_vt is not None and not self.decision.go:
            self._held_vt += max(own.vt - self._last_vt, 0.0)
        self._last_vt = own.vt
        self._settle(tel, own)
        self._watch_fleet(own, peers)
        decision = self._decide(own, peers)
        self._act(own, decision)
        self.decisions += 1

    def _settle(self, tel: Telemetry, own: Own) -> None:
        """A UAV hovering after the autopilot's own manoeuvre (a take-off, a mission) or found
        in the air at start is holding where it is: the agent may steer it again."""
        it = self.intent
        idle = it.kind == "none" or (it.kind == "autopilot" and it.what in ("takeoff", "mission"))
        if (
            idle
            and tel.in_air
            and tel.landed_state == "IN_AIR"
            and tel.mode not in ("TAKEOFF", "LAND", "RTL", "MISSION", "OFFBOARD")
            and math.hypot(tel.vx, tel.vy) < 0.5
            and abs(tel.vz) < 0.3
        ):
            self.intent = Intent(
                "hold", own.pos.copy(), None, None, own.pos.copy(), "hover", own.vt
            )

    def _decide(self, own: Own, peers: Peers) -> Decision:
        intent = self.intent
        if not own.in_air or not intent.steerable:
            return GO
        now = own.vt
        holds: list[Decision] = []
        pace: Decision | None = None
        if self.connectivity is not None:
            self.connectivity.comm_range = self._comm_range()
            d = self.connectivity.decide(own, self._linked(peers), intent, now)
            if d.verdict == "hold":
                d = self._connectivity_bounds(own, d)
            if d.verdict == "hold":
                holds.append(d)
            else:
                self._con_since = None
                pace = d if d.verdict == "pace" else None
        if self.geofence is not None:
            d = self.geofence.decide(own, peers, intent, now)
            if d.verdict in ("hold", "fence"):
                holds.append(d)
            if d.data.get("final") and self.failure is None:
                self.failure = Refused(f"{d.by}: {d.reason}")
        effective = intent
        if holds:
            if self._hold_point is None:
                self._hold_point = own.pos.copy()
            effective = Intent("hold", self._hold_point, None, None, None, "hold", intent.since_vt)
        elif pace is not None:  # the same leg, slower: collision avoidance judges that
            effective = Intent(
                "goto", intent.target, pace.speed, None, intent.start, intent.what, intent.since_vt
            )
        if self.collision is not None:
            d = self.collision.decide(own, peers, effective, now)
            if not d.go:
                if holds:
                    d = Decision(
                        d.verdict,
                        d.by,
                        f"{d.reason}; held by {holds[0].by}",
                        d.point,
                        d.speed,
                        d.data,
                    )
                return d
        if holds:
            return holds[0]
        self._hold_point = None
        if pace is not None:
            return pace
        if self.divergence is not None and self.decision.go:
            d = self.divergence.decide(own, peers, intent, now)
            if not d.go:
                return d
        return GO

    def _linked(self, peers: Peers) -> Peers:
        """The UAVs whose links the connectivity service keeps: a task's range joins the task's
        members (a UAV parked beside it is no part of that fleet), the agent's range everyone."""
        if self.task is not None and self._range_of_task():
            return peers.of_task(self.task)
        return peers

    def _connectivity_bounds(self, own: Own, d: Decision) -> Decision:
        """A connectivity hold that must end: in a task, once every other member waits for
        this UAV at its barrier (nothing would ever move to clear it: it goes on, as the task
        planned it); outside a task, after ``max_hold_s`` (the command is refused)."""
        if self.task is not None and self._con_exempt == (self.task, self.step):
            return GO
        if self._con_since is None:
            self._con_since = own.vt
        if self.task is not None:
            if self._waited_for():
                self._con_exempt = (self.task, self.step)
                self._emit(
                    "connectivity_hold_lifted",
                    "warning",
                    f"every other member of task {self.task} waits for it at barrier "
                    f"{self.step}: going on; the fleet may disconnect as the task planned it",
                    task=self.task,
                    step=self.step,
                )
                return GO
            return d
        limit = self.config.connectivity.max_hold_s
        if own.vt - self._con_since > limit and self.failure is None:
            self.failure = Refused(f"connectivity: held {limit:g} s: {d.reason}")
        return d

    def _watch_fleet(self, own: Own, peers: Peers) -> None:
        """Report the link graph coming apart (and together again), once."""
        r = self._comm_range() if self.connectivity is not None else None
        peers = self._linked(peers)
        if r is None or peers.n == 0:
            return
        pos = np.vstack([own.pos[:2], peers.pos[:, :2]])
        apart = not connected(pos, r)
        if apart and not self._disconnected:
            self._emit(
                "fleet_disconnected",
                "critical",
                f"the fleet's link graph is not connected now (range {r:g} m)",
                comm_range_m=r,
            )
        elif not apart and self._disconnected:
            self._emit("fleet_connected", "info", "the fleet's link graph is connected again")
        self._disconnected = apart

    # ---- flying the decision ----------------------------------------------------------------

    def _transition(self, new: Decision, why: str = "") -> None:
        old = self.decision
        self.decision = new
        was_hold, is_hold = old.verdict == "hold", new.verdict == "hold"
        if new.verdict in ("hold", "pace", "sidestep") and (old.verdict, old.by) != (
            new.verdict,
            new.by,
        ):
            kind = f"{new.by}_" + {"hold": "hold", "pace": "pace"}.get(new.verdict, "avoid")
            self._emit(
                kind,
                "warning" if is_hold else "info",
                new.reason + (f" (task {self.task})" if self.task else ""),
                **dict(new.data),
                **({"task": self.task} if self.task else {}),
            )
        elif new.go and not old.go:
            self._emit(
                f"{old.by}_clear",
                "info",
                f"clear ({why or 'the way is free'}): flying its command again",
                **({"task": self.task} if self.task else {}),
            )
        if is_hold and not was_hold:
            self._on_hold(f"{new.by}: {new.reason}")
        elif was_hold and not is_hold:
            self._on_hold(None)

    def _act(self, own: Own, d: Decision) -> None:
        old = self.decision
        if d.verdict in ("reissue", "unrecoverable"):
            sev = "warning" if d.verdict == "reissue" else "critical"
            self._emit(f"divergence_{d.verdict}", sev, d.reason, **dict(d.data))
            if d.verdict == "unrecoverable":
                if self.failure is None:
                    self.failure = CouavError(f"divergence: {d.reason}")
                return
            self._send_intent(own)
            return
        if d.verdict == "fence":
            self._transition(GO, "fence action")
            self._on_fence_action(d.data.get("action", "hold"))
            return
        if d.go:
            if not old.go:
                self._transition(GO)
                self.intent = _restart(self.intent, own.pos, own.vt)
                self._send_intent(own)
            return
        self._transition(d)
        if d.verdict == "hold":
            point = d.point if d.point is not None else own.pos
            if self._flown is None or self._flown[0] != "hold":
                self._send("hold", point, None, own.vt)
            return
        # sidestep: send again only when it changed enough
        f = self._flown
        if f is not None and f[0] == "sidestep":
            a, b = f[1][:2] - own.pos[:2], d.point[:2] - own.pos[:2]
            turn = abs(math.atan2(a[0] * b[1] - a[1] * b[0], float(a @ b)))
            if (
                turn < REISSUE_TURN_RAD
                and abs((f[2] or 0.0) - (d.speed or 0.0)) < REISSUE_SPEED_MPS
                and own.vt - f[3] < REISSUE_AFTER_S
            ):
                return
        self._send("sidestep", d.point, d.speed, own.vt)

    def _send_intent(self, own: Own) -> None:
        it = self.intent
        if it.kind == "goto" and it.target is not None:
            self._send("goto", it.target, it.speed, own.vt)
        elif it.kind == "hold" and it.target is not None:
            self._send("hold", it.target, None, own.vt)
        else:  # a trajectory: its next point goes to the autopilot as it is
            self._flown = None

    def _send(self, kind: str, point: np.ndarray, speed: float | None, vt: float) -> None:
        """Fly ``point`` (ENU) at ``speed``: one autopilot command at a time, the latest wins."""
        self._flown = (kind, np.asarray(point, float).copy(), speed, vt)
        frame = self._frame
        if frame is None:
            return
        geo = frame.point(float(point[0]), float(point[1]), float(point[2]))
        following = self.intent.kind == "follow"
        epoch = self._epoch

        async def command() -> None:
            if epoch != self._epoch:  # a hold, landing, return or take-off came first
                return
            t0 = time.monotonic()
            if following:
                here = self._here()
                v = np.zeros(3)
                if kind == "sidestep" and here is not None and speed:
                    d = np.asarray(point, float) - here
                    n = float(np.linalg.norm(d[:2]))
                    v[:2] = d[:2] / n * speed if n > 1e-6 else 0.0
                await self.raw.follow(geo, v)
            else:
                await self.raw.goto(geo.lat, geo.lon, geo.alt, speed)
            self._lag = _ewma(self._lag, time.monotonic() - t0)

        self._pending = command
        if self._busy is None or self._busy.done():
            self._busy = asyncio.ensure_future(self._drain())

    async def _drain(self) -> None:
        while self._pending is not None:
            job, self._pending = self._pending, None
            try:
                async with self._lock:
                    await job()
            except CouavError as e:
                log.warning("%s: the guard's command was not taken: %s", self.uav_id, e)

    async def close(self) -> None:
        if self._busy is not None and not self._busy.done():
            self._busy.cancel()
            try:
                await self._busy
            except (asyncio.CancelledError, CouavError):
                pass


def _restart(intent: Intent, pos: np.ndarray, vt: float) -> Intent:
    """The intent flown again from ``pos`` at ``vt`` (its leg begins where the hold or sidestep
    ended)."""
    if intent.kind != "goto":
        return intent
    return Intent(
        intent.kind, intent.target, intent.speed, intent.velocity, pos.copy(), intent.what, vt
    )


class GuardedAutopilot:
    """The autopilot as :class:`~couav.agent.flight.Flight` sees it: every call goes to the real
    one, and the motion calls tell the guard the UAV's intent first (module docstring)."""

    def __init__(self, autopilot: Autopilot, guard: Guard) -> None:
        self._ap = autopilot
        self.guard = guard

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ap, name)

    @property
    def unguarded(self) -> Autopilot:
        """The autopilot itself, for what the autopilot flies as its own manoeuvre: a take-off
        readying the trajectory after it (couav.agent.flight) climbs under the take-off's intent,
        as the take-off itself does; the trajectory's own setpoints come through the guard."""
        return self._ap

    async def goto(self, lat: float, lon: float, alt: float, speed: float | None = None) -> None:
        if self.guard.intend_goto(lat, lon, alt, speed):
            async with self.guard._lock:
                await self._ap.goto(lat, lon, alt, speed)

    async def follow(self, point: GeoPoint, velocity_enu) -> None:
        if self.guard.intend_follow(point, velocity_enu):
            async with self.guard._lock:
                await self._ap.follow(point, velocity_enu)

    async def stop_following(self) -> None:
        self.guard.intend_hold()
        async with self.guard._lock:
            await self._ap.stop_following()

    async def hold(self) -> None:
        self.guard.intend_hold()
        async with self.guard._lock:
            await self._ap.hold()

    async def takeoff(self, rel_alt: float) -> None:
        self.guard.intend_autopilot("takeoff")
        async with self.guard._lock:  # after any guard command under way, never before it
            await self._ap.takeoff(rel_alt)

    async def land(self) -> None:
        self.guard.intend_autopilot("land")
        async with self.guard._lock:  # after any guard command under way, never before it
            await self._ap.land()

    async def land_from_following(self) -> None:
        self.guard.intend_autopilot("land")
        async with self.guard._lock:  # after any guard command under way, never before it
            await self._ap.land_from_following()

    async def rtl(self) -> None:
        self.guard.intend_autopilot("rtl")
        async with self.guard._lock:  # after any guard command under way, never before it
            await self._ap.rtl()

    async def start_mission(self) -> None:
        self.guard.intend_autopilot("mission")
        async with self.guard._lock:  # after any guard command under way, never before it
            await self._ap.start_mission()
