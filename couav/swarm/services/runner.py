"""The cooperation services running over a :class:`couav.Fleet`.

Every ``period_s`` the runner takes each live UAV's position and velocity (the fleet's
common ENU frame) and the move the application commanded through the Fleet
(:attr:`Fleet.legs`), asks the pure services what to do, and does it: a ``hold``
(high priority) for a UAV that must wait, the same ``goto`` again when it may go on
or when it has diverged, the planner hook when re-issuing is not enough. Each decision
is published as an :class:`Event` of that UAV (``couav/<id>/event``, ``data.source`` =
``services``) and kept in :attr:`CooperationServices.events`.

Moves commanded through the Fleet (``goto``/``goby``) are held with a ``hold`` and
resumed by re-issuing the ``goto``. A UAV flying a task (its status names the task and
the target the agent flies to) is instead *paused* (``pause`` with ``by`` = the
service) and *resumed*: the task stays alive and keeps its step discipline (a paused
member makes the others wait at the next barrier), and the agent re-issues the
interrupted action itself.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from couav.errors import CouavError, check_number
from couav.swarm.services import collision as col
from couav.swarm.services import connectivity as con
from couav.swarm.services.divergence import DivergenceTracker
from couav.swarm.services.stall import stalled_pause
from couav.swarm.services.state import Leg, UAVState
from couav.transport import keys
from couav.transport.actions import Goto, Hold, Pause, Resume
from couav.transport.schemas import Event, SyncArrival

log = logging.getLogger(__name__)


def _positive(cfg: Any, name: str, *fields: str, zero: bool = False) -> None:
    """ValidationError naming the first field that is not a finite positive (or, ``zero``, >= 0)
    number."""
    for f in fields:
        check_number(getattr(cfg, f), f"{name}.{f}", lo=0, lo_open=not zero)


@dataclass
class CollisionConfig:
    min_sep: float = 6.0  # m
    horizon_s: float = 8.0  # vehicle seconds of look-ahead
    priority: tuple[str, ...] = ()
    # Hysteresis: a yielder goes on only when its predicted separation clears min_sep by this much.
    # Resuming at exactly min_sep leaves nothing for the status latency, the autopilot's
    # acceleration and GPS noise: the pair then passes a few centimetres inside the minimum.
    resume_margin: float = 1.5  # m
    # A hold is not instant: the status latency (at the simulator's speed-up a loaded machine's
    # 0.1 s is a vehicle second), the pause of a task's action and the brake to a stop carry the
    # yielder on. A conflict is therefore declared when the predicted separation falls below
    # min_sep + hold_margin (and the pair still closes in by more than that), so that the pair
    # stays outside min_sep itself.
    hold_margin: float = 1.0  # m

    def __post_init__(self) -> None:
        _positive(self, "collision", "min_sep", "horizon_s")
        _positive(self, "collision", "resume_margin", "hold_margin", zero=True)


@dataclass
class ConnectivityConfig:
    comm_range: float = 100.0  # m
    horizon_s: float = 8.0
    dt_s: float = 0.5
    max_rtt_s: float = 0.5
    max_loss: float = 0.2
    ground: np.ndarray | None = None  # (east, north, up) of the ground station, if it is a node
    ping_period_s: float = 1.0


@dataclass
class DivergenceConfig:
    threshold: float = 3.0
    max_reissues: int = 2
    settle_s: float = 2.0
    progress: float = (
        0.5  # closing on the target faster than this fraction of the leg speed: on its way back
    )
    slow_fraction: float | None = (
        None  # set (e.g. 0.5): a UAV on its line but slower than this is diverging too
    )
    slow_window_s: float = 5.0  # vehicle seconds over which its progress is judged
    replan: Callable[[Mapping[str, np.ndarray]], Any] | None = None  # e.g. divergence.PlanReplanner


@dataclass
class ServiceEvent:
    t: float
    uav_id: str
    kind: str
    message: str
    data: dict = field(default_factory=dict)


class CooperationServices:
    """``async with CooperationServices(fleet, collision=CollisionConfig(), ...):`` runs them in the
    background."""

    def __init__(
        self,
        fleet,
        *,
        collision: CollisionConfig | None = None,
        connectivity: ConnectivityConfig | None = None,
        divergence: DivergenceConfig | None = None,
        period_s: float = 0.05,
        max_pause_s: float | None = 120.0,
    ) -> None:
        if max_pause_s is not None:
            check_number(
                max_pause_s, "max_pause_s", lo=0, lo_open=True
            )  # seconds, or None: no limit
        self.fleet = fleet
        self.max_pause_s = (
            max_pause_s  # wall seconds a service may keep a task paused (see services.stall)
        )
        self.collision = collision
        self.connectivity = connectivity
        self.divergence = divergence
        self.period_s = period_s
        self.held: dict[
            str, set[str]
        ] = {}  # uav -> the services holding it ("collision", "connectivity")
        self.paused: dict[
            str, tuple[str, str]
        ] = {}  # uav flying a task -> (task, by): paused, not held
        self.events: list[ServiceEvent] = []
        self.quality: dict[tuple[str, str], con.LinkQuality] = {}
        self._tracker = (
            DivergenceTracker(
                divergence.threshold,
                divergence.max_reissues,
                divergence.settle_s,
                divergence.progress,
                divergence.slow_fraction,
                divergence.slow_window_s,
            )
            if divergence
            else None
        )
        self._task_legs: dict[
            str, tuple[tuple, Leg]
        ] = {}  # uav -> (its task's target, the leg toward it)
        self._tasks: list[asyncio.Task] = []
        self._pings: dict[str, list[bool]] = {}
        self._degraded: set[tuple[str, str]] = set()
        self._disconnected_reported = False
        self._arrived: dict[
            tuple[str, int], set[str]
        ] = {}  # (task, step) -> who has arrived at its barrier
        self._paused_since: dict[str, float] = {}  # uav -> monotonic time its task was paused
        self._exempt: dict[
            str, tuple[str, int]
        ] = {}  # uav -> (task, step) in which a stalled pause was lifted
        self._sync_handle = None
        self._stall_seen: dict[
            str, float
        ] = {}  # uav -> when a deadlock of its pause was first seen

    STALL_GRACE_S = 1.0  # a deadlock must last this long (wall s) before its pause is lifted

    async def __aenter__(self) -> CooperationServices:
        self._sync_handle = self.fleet.bus.subscribe(
            keys.all_sync(), SyncArrival, self._on_arrival, loop=asyncio.get_running_loop()
        )
        if self.collision is not None:
            self.fleet.gates.append(self._collision_gate)
        if self.connectivity is not None:
            self.fleet.gates.append(self._connectivity_gate)
        self._tasks.append(asyncio.ensure_future(self._loop()))
        if self.connectivity is not None and self.connectivity.ping_period_s:
            self._tasks.append(asyncio.ensure_future(self._measure_links()))
        return self

    async def __aexit__(self, *exc: object) -> None:
        for gate in (self._collision_gate, self._connectivity_gate):
            if gate in self.fleet.gates:
                self.fleet.gates.remove(gate)
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._sync_handle is not None:
            self._sync_handle.close()
            self._sync_handle = None
        for uav, (task, by) in list(self.paused.items()):  # never leave a task paused behind
            self.paused.pop(uav, None)
            try:
                await self.fleet.command_one(
                    uav, Resume(task=task, by=by), priority="high", _service=True
                )
            except CouavError as e:
                log.warning("%s: resuming task %s on exit failed: %s", uav, task, e)

    # ---- state ------------------------------------------------------------------------------

    def states(self) -> list[UAVState]:
        fleet, out = self.fleet, []
        for u in fleet.uavs:
            pos, st = fleet.position(u), fleet.statuses().get(u)
            if pos is None or st is None:
                continue
            leg = fleet.legs.get(u) or self._task_leg(st, pos)
            out.append(
                UAVState(
                    u, pos, np.array([st.vx, st.vy, st.vz]), leg, bool(self.held.get(u)), st.vt
                )
            )
        return out

    def _task_of(self, uav: str) -> str | None:
        """The task ``uav`` flies now: one this Fleet runs on it (known before its status says so),
        or the one its status names; None for a move commanded through the Fleet."""
        if uav in self.fleet.legs:
            return None
        st = self.fleet.statuses().get(uav)
        return self.fleet.tasks.get(uav) or (st.task if st is not None else None)

    def _airborne(self, states: list[UAVState]) -> list[UAVState]:
        sts = self.fleet.statuses()
        return [s for s in states if (st := sts.get(s.uav_id)) is not None and st.in_air]

    def _task_leg(self, st, pos: np.ndarray) -> Leg | None:
        """The move a task is flying now, from the target its agent reports (while paused: where it
        resumes to).

        It starts where the UAV was when that target first appeared, and stays the same object while
        the target does: divergence measures the distance from that segment and counts its re-issues
        per leg."""
        frame = self.fleet.frame
        if (
            st.task is None
            or st.target_lat is None
            or st.target_lon is None
            or st.target_alt is None
            or frame is None
        ):
            self._task_legs.pop(st.id, None)
            return None
        key = (st.task, st.target_lat, st.target_lon, st.target_alt, st.target_speed)
        known = self._task_legs.get(st.id)
        if known is not None and known[0] == key:
            return known[1]
        target = np.array(frame.to_enu(st.target_lat, st.target_lon, st.target_alt), float)
        speed = st.target_speed if st.target_speed else max(float(np.hypot(st.vx, st.vy)), 1.0)
        leg = Leg(np.asarray(pos, float).copy(), target, float(speed))
        self._task_legs[st.id] = (key, leg)
        return leg

    def _event(
        self, uav: str, kind: str, message: str, severity: str = "warning", **data: Any
    ) -> None:
        self.events.append(ServiceEvent(time.time(), uav, kind, message, data))
        log.info("%s %s: %s", uav, kind, message)
        try:
            self.fleet.bus.put(
                keys.event(uav),
                Event(
                    id=uav,
                    t=time.time(),
                    severity=severity,
                    kind=kind,
                    message=message[:1024],
                    data={"source": "services", **data},
                ),
            )
        except CouavError as e:
            log.warning("service event not published: %s", e)

    # ---- acting -----------------------------------------------------------------------------

    async def _hold(self, uav: str, why: str, message: str, **data: Any) -> None:
        task = self._task_of(uav)
        st = self.fleet.statuses().get(uav)
        if task and self._exempt.get(uav) == (task, st.step if st is not None else None):
            return  # a pause of this step was lifted as stalled: pausing it again would stall again
        first = not self.held.get(uav)
        self.held.setdefault(uav, set()).add(why)
        if first:
            self._event(
                uav,
                f"{why}_hold",
                message + (f" (task {task} paused)" if task else ""),
                **({"task": task} if task else {}),
                **data,
            )
            try:
                # inside a task: pause it (the task stays alive), never a hold (that would end it)
                if task:
                    self.paused[uav] = (task, why)
                    self._paused_since[uav] = time.monotonic()
                    await self.fleet.command_one(
                        uav, Pause(task=task, by=why), priority="high", _service=True
                    )
                else:
                    await self.fleet.command_one(uav, Hold(), priority="high", _service=True)
            except CouavError as e:
                self.paused.pop(uav, None)
                self._paused_since.pop(uav, None)
                self._event(
                    uav, "service_failed", f"hold for {why} failed: {e}", severity="critical"
                )

    async def _release(self, uav: str, why: str, message: str, **data: Any) -> None:
        reasons = self.held.get(uav, set())
        if why not in reasons:
            return
        reasons.discard(why)
        self._event(uav, f"{why}_clear", message, severity="info", **data)
        if not reasons:
            self.held.pop(uav, None)
            if uav in self.paused:
                task, by = self.paused.pop(uav)
                self._paused_since.pop(uav, None)
                await self._resume_task(uav, task, by, f"{why} clear")
            else:
                await self._reissue(uav, f"{why} clear")

    async def _resume_task(self, uav: str, task: str, by: str, context: str) -> None:
        """Lift ``by``'s pause of ``task`` on ``uav``; a failure is a critical event naming
        ``context``."""
        try:
            await self.fleet.command_one(
                uav, Resume(task=task, by=by), priority="high", _service=True
            )
        except CouavError as e:
            self._event(
                uav,
                "service_failed",
                f"resuming task {task} ({context}) failed: {e}",
                severity="critical",
            )

    async def _reissue_task(self, uav: str, task: str, why: str) -> None:
        """Re-issue a task's current target: a pause and a resume by ``why``; the agent issues the
        suspended action again toward the same target (its task stays alive, its barrier waits)."""
        try:
            await self.fleet.command_one(
                uav, Pause(task=task, by=why), priority="high", wait="done", _service=True
            )
            await self.fleet.command_one(
                uav,
                Resume(task=task, by=why),
                priority="high",
                wait="done",
                _service=True,
            )
        except CouavError as e:
            self._event(
                uav,
                "service_failed",
                f"re-issuing task {task}'s target ({why}) failed: {e}",
                severity="critical",
            )

    async def _reissue(self, uav: str, why: str) -> None:
        leg = self.fleet.legs.get(uav)
        if leg is None:
            return
        frame = self.fleet.frame
        lat, lon, _ = frame.to_geodetic(float(leg.target[0]), float(leg.target[1]), 0.0)
        st = self.fleet.statuses().get(uav)
        home_alt = st.home_alt if st is not None and st.home_alt is not None else frame.origin.alt
        alt = float(leg.target[2]) + frame.origin.alt - home_alt
        try:
            await self.fleet.command_one(
                uav,
                Goto(lat=float(lat), lon=float(lon), alt=alt, speed=leg.speed),
                _service=True,
            )
        except CouavError as e:
            self._event(
                uav,
                "service_failed",
                f"re-issuing the target ({why}) failed: {e}",
                severity="critical",
            )

    # ---- the services -----------------------------------------------------------------------

    async def _collision(self, states: list[UAVState]) -> None:
        cfg = self.collision
        states = self._airborne(states)  # UAVs on the ground do not collide (and cannot yield)
        conflicts = col.predict_conflicts(
            states, cfg.min_sep, cfg.horizon_s, cfg.priority, cfg.hold_margin
        )
        for c in conflicts:
            if "collision" not in self.held.get(c.yielder, set()):
                await self._hold(
                    c.yielder,
                    "collision",
                    f"yields to {c.right_of_way}: predicted {c.d_cpa:.1f} m "
                    f"apart in {c.t_cpa:.1f} s (minimum {cfg.min_sep:g} m)",
                    other=c.right_of_way,
                    d_cpa=round(c.d_cpa, 2),
                    t_cpa=round(c.t_cpa, 2),
                )
        # One yielder goes on per round, the first by the fixed rule: two yielders that wait for
        # each other (each clear of the other at rest) must not both start at once.
        rank = {u: i for i, u in enumerate(cfg.priority)}
        for s in sorted(states, key=lambda s: (rank.get(s.uav_id, len(rank)), s.uav_id)):
            if "collision" not in self.held.get(s.uav_id, set()):
                continue
            d_moving, d_rest = col.resume_separations(
                s, states, cfg.horizon_s
            )  # sampled: computed once
            if col.resume_clear(d_moving, d_rest, cfg.min_sep, cfg.resume_margin):
                d = min(d_moving, d_rest)
                await self._release(
                    s.uav_id,
                    "collision",
                    f"conflict gone (going on, it would keep {d:.1f} m): resuming its move",
                    d_min=round(d, 2) if math.isfinite(d) else None,
                    leg=s.leg is not None,
                )
                break

    def _collision_gate(self, uav: str, leg) -> str | None:
        """Before a new move is sent: a UAV yielding now waits with it (the loop sends it once
        clear).

        Sent at once, the new move would override the hold while the service still took the UAV
        at rest: it would judge the conflict gone and let the pair fly into each other."""
        if "collision" not in self.held.get(uav, set()):
            return None
        return "it yields (collision avoidance); sent when the conflict is gone"

    def _limits(self) -> tuple[con.LinkLimits, dict | None]:
        cfg = self.connectivity
        return con.LinkLimits(cfg.comm_range, cfg.max_rtt_s, cfg.max_loss), (
            {"gs": cfg.ground} if cfg.ground is not None else None
        )

    def _connectivity_gate(self, uav: str, leg) -> str | None:
        """Before a new move is sent: would it break the link graph within the look-ahead?"""
        from dataclasses import replace

        cfg = self.connectivity
        limits, fixed = self._limits()
        states = [replace(s, leg=leg, held=False) if s.uav_id == uav else s for s in self.states()]
        if (
            con.first_disconnection(states, limits, cfg.horizon_s, cfg.dt_s, fixed, self.quality)
            is None
        ):
            return None
        at_rest = [replace(s, held=True) if s.uav_id == uav else s for s in states]
        if (
            con.first_disconnection(at_rest, limits, cfg.horizon_s, cfg.dt_s, fixed, self.quality)
            is not None
        ):
            return (
                None  # disconnected anyway: holding this move would not help (reported by the loop)
            )
        reason = f"its move would disconnect the fleet (range {cfg.comm_range:g} m)"
        self.held.setdefault(uav, set()).add("connectivity")
        self._event(uav, "connectivity_hold", reason + "; not started")
        return reason

    async def _connectivity(self, states: list[UAVState]) -> None:
        cfg = self.connectivity
        limits = con.LinkLimits(cfg.comm_range, cfg.max_rtt_s, cfg.max_loss)
        fixed = {"gs": cfg.ground} if cfg.ground is not None else None
        degraded = set(con.degraded_links(limits, self.quality))
        for pair in degraded - self._degraded:
            q = self.quality[pair]
            self._event(
                pair[1] if pair[0] == "gs" else pair[0],
                "link_degraded",
                f"link {pair[0]}-{pair[1]} degraded (rtt {q.rtt_s}, loss {q.loss})",
                a=pair[0],
                b=pair[1],
            )
        self._degraded = degraded
        for u in con.runaways(states, limits, cfg.horizon_s, cfg.dt_s, fixed, self.quality):
            await self._hold(
                u,
                "connectivity",
                f"its move would disconnect the fleet (range {cfg.comm_range:g} m)",
            )
        states = self.states()
        for s in states:
            if "connectivity" in self.held.get(s.uav_id, set()) and con.may_release(
                s.uav_id, states, limits, cfg.horizon_s, cfg.dt_s, fixed, self.quality
            ):
                await self._release(
                    s.uav_id, "connectivity", "the fleet stays connected with it moving: resuming"
                )
        pos = {s.uav_id: s.pos for s in states}
        if fixed:
            pos.update(fixed)
        now_connected = con.is_connected(con.link_graph(pos, limits, self.quality))
        if not now_connected and not self._disconnected_reported and states:
            self._event(
                states[0].uav_id,
                "fleet_disconnected",
                "the link graph is not connected now",
                severity="critical",
                components=[sorted(c) for c in con.components(con.link_graph(pos, limits))],
            )
        self._disconnected_reported = not now_connected

    async def _divergence(self, states: list[UAVState]) -> None:
        sts = self.fleet.statuses()
        # a task paused by someone (an operator, another service) is not flying its leg: not
        # divergence
        states = [s for s in states if not ((st := sts.get(s.uav_id)) is not None and st.paused)]
        for d in self._tracker.decide(states, time.monotonic()):
            if d.action == "reissue":
                task = self._task_of(d.uav_id)
                what = (
                    "slower than planned along its leg"
                    if d.slow
                    else f"{d.deviation:.1f} m off its planned leg"
                )
                self._event(
                    d.uav_id,
                    "divergence_reissue",
                    f"{what}: target re-issued" + (f" (task {task})" if task else ""),
                    deviation=round(d.deviation, 2),
                    slow=d.slow,
                    **({"task": task} if task else {}),
                )
                if task:
                    await self._reissue_task(d.uav_id, task, "divergence")
                else:
                    await self._reissue(d.uav_id, "divergence")
            else:
                what = "still slow" if d.slow else f"{d.deviation:.1f} m off"
                self._event(
                    d.uav_id,
                    "divergence_replan",
                    f"{what} after re-issuing: asking the planner",
                    deviation=round(d.deviation, 2),
                    slow=d.slow,
                )
                if self.divergence.replan is not None:
                    try:
                        self.divergence.replan({s.uav_id: s.pos for s in states})
                    except CouavError as e:
                        self._event(
                            d.uav_id,
                            "service_failed",
                            f"replanning failed: {e}",
                            severity="critical",
                        )

    def _on_arrival(self, _key: str, msg: SyncArrival) -> None:
        self._arrived.setdefault((msg.task_id, msg.step), set()).add(msg.id)

    async def _lift_stalled_pauses(self) -> None:
        """Lift a service's pause that cannot clear (see :mod:`.stall`), with an event saying
        why."""
        sts = self.fleet.statuses()
        for uav, (task, by) in list(self.paused.items()):
            st = sts.get(uav)
            step = st.step if st is not None and st.task == task else None
            members = {u for u, s in sts.items() if s.task == task and u in self.fleet.uavs}
            arrived = self._arrived.get((task, step), set()) if step is not None else set()
            since = self._paused_since.get(uav, time.monotonic())
            cause = stalled_pause(
                uav, step, members, arrived, time.monotonic() - since, self.max_pause_s
            )
            if cause == "deadlock":  # the others may still be settling at their step ends: give the
                first = self._stall_seen.setdefault(
                    uav, time.monotonic()
                )  # service a moment to clear it
                if time.monotonic() - first < self.STALL_GRACE_S:
                    continue
            self._stall_seen.pop(uav, None)
            if cause is None:
                continue
            reasons = sorted(self.held.pop(uav, set()))
            self.paused.pop(uav, None)
            self._paused_since.pop(uav, None)
            if step is not None:
                self._exempt[uav] = (task, step)
            why = {
                "at_barrier": f"it has arrived at barrier {step}: the paused move is over",
                "deadlock": (
                    f"every other member of task {task} waits for it at barrier {step}: "
                    "nothing would ever clear the pause"
                ),
                "timeout": f"paused longer than {self.max_pause_s:g} s",
            }[cause]
            severity = (
                "info"
                if cause == "at_barrier"
                else "critical"
                if "collision" in reasons
                else "warning"
            )
            self._event(
                uav,
                "pause_lifted",
                f"{', '.join(reasons)} pause lifted: {why}"
                + (
                    "; it goes on without the service's protection for the rest of the step"
                    if cause != "at_barrier"
                    else ""
                ),
                severity=severity,
                task=task,
                step=step,
                cause=cause,
                by=reasons,
            )
            await self._resume_task(uav, task, by, cause)

    async def step(self) -> None:
        """One round of every configured service (the loop calls it; tests may too)."""
        states = self.states()
        if not states:
            return
        if self.collision is not None:
            await self._collision(states)
            states = self.states()
        if self.connectivity is not None:
            await self._connectivity(states)
            states = self.states()
        if self._tracker is not None:
            await self._divergence(states)
        if self.paused:
            await self._lift_stalled_pauses()

    async def _loop(self) -> None:
        while True:
            try:
                await self.step()
            except CouavError as e:
                log.warning("cooperation services: %s", e)
            await asyncio.sleep(self.period_s)

    async def _measure_links(self) -> None:
        """Ground-to-UAV link quality from pings: round trip and loss over the last 10."""
        cfg = self.connectivity
        while True:
            for u in self.fleet.uavs:
                hist = self._pings.setdefault(u, [])
                try:
                    rtt = await self.fleet.ping(u, timeout=cfg.max_rtt_s * 2)
                    hist.append(True)
                except CouavError:
                    rtt = None
                    hist.append(False)
                del hist[:-10]
                self.quality[("gs", u)] = con.LinkQuality(
                    rtt_s=rtt, loss=1.0 - sum(hist) / len(hist)
                )
            await asyncio.sleep(cfg.ping_period_s)
