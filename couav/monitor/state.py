"""The ground station's view of the fleet, fed by the bus and read by the page.

Everything the page shows is computed here, from what arrived on the bus, so
that ``GET /api/state`` (scripts, tests) and the page see the same thing. The
feed (``feed.py``) calls the ``on_*`` methods from Zenoh threads; the HTTP
server calls :meth:`MonitorState.to_json` and, for the live page,
:meth:`MonitorState.stream_view` and :meth:`MonitorState.appended`. One lock guards all.

Positions are kept in the local ENU frame of the home point: the plan's origin
when a plan is loaded, otherwise the first UAV's home (its position minus its
relative altitude).
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from couav.errors import is_number
from couav.geo import GeoPoint, LocalFrame
from couav.monitor.events import SEVERITIES, EventLog, natural_key
from couav.monitor.palette import Colours
from couav.monitor.plan_view import PlanView, RouteProgress, RouteView

__all__ = ["MonitorConfig", "MonitorState", "SEVERITIES", "natural_key"]

STATUS_FIELDS = (
    "t",
    "vt",
    "lat",
    "lon",
    "alt",
    "rel_alt",
    "vx",
    "vy",
    "vz",
    "heading",
    "armed",
    "mode",
    "activity",
    "in_air",
    "battery_v",
    "battery_a",
    "battery_pct",
    "gps_ok",
    "step",
    "task",
    "link_ok",
    "autopilot_ok",
    "queue_len",
    "paused",
    "avoids",  # its agent takes its share of every avoidance (cooperation services, #15)
    "held",  # what a safety service of its agent does to it now (holds or steers it), or None
    "target_lat",
    "target_lon",
    "target_alt",
    "target_speed",
)
STOP_EVENT = "agent_stopping"
"""What an agent says as it stops in order; its liveliness token going right after is no loss."""
STOP_WINDOW_S = 10.0  # a token gone this long after the agent said it stops: an orderly stop
LOSS_GRACE_S = 1.5  # the stop event may arrive just after the token goes: wait before "critical"
ALERT_WINDOW_S = 600.0
TIMELINE_FRESH_S = 2.0  # an agent flying a trajectory says its lag a few times a second
TASK_END_EVENTS = {"task_done": "finished", "task_failed": "ended", "task_aborted": "ended"}
_LANDING_MODES = {"LAND": "landing", "RETURN_TO_LAUNCH": "returning home", "RTL": "returning home"}
# couav's activity (Status.activity: the same words for PX4 and ArduPilot) read as the PX4 mode
# it stands for, where an agent sends one (an ArduCopter holds in GUIDED, flies missions in AUTO)
_ACTIVITY_MODE = {
    "takeoff": "TAKEOFF",
    "leg": "HOLD",
    "hold": "HOLD",
    "land": "LAND",
    "rtl": "RTL",
    "mission": "MISSION",
    "offboard": "OFFBOARD",
}
_MODE_DOING = {
    "TAKEOFF": "taking off",
    "MISSION": "flying a mission",
    "OFFBOARD": "following a trajectory",
}


@dataclass(frozen=True)
class MonitorConfig:
    comm_range_m: float = 60.0  # the fleet's communication range; a plan's own range overrides it
    weak_link_fraction: float = 0.8  # a link longer than this fraction of the range is "weak"
    stale_s: float = 3.0  # no valid status for this long: the UAV is lost
    trail_points: int = 600
    trail_min_step_m: float = 0.5  # thin trails: store a point only after this much motion
    visit_radius_m: float = 3.0  # a target is visited when a UAV passes this close (horizontally)
    lookahead_s: float = 30.0  # how far ahead the graph-break prediction looks
    lookahead_step_s: float = 0.5
    battery_capacity_j: float | None = None  # usable energy of a full pack, for energy at landing
    events_kept: int = 300  # groups of each kind (information, warnings and worse)
    acks_kept: int = 100
    energy_points: int = 1000  # the whole flight's energy curve, decimated to at most this


class History:
    """A whole flight's samples ``[t, y]`` within ``max_points``: when full, every other sample
    goes and the spacing doubles (decimated, never truncated). ``epoch`` counts decimations, so
    a page holding a copy knows to take the whole series again."""

    def __init__(self, max_points: int = 1000, spacing: float = 0.5) -> None:
        self.max_points, self.spacing = max_points, spacing
        self.points: list[list[float]] = []
        self.epoch = 0
        self.total = 0  # samples ever appended since the last decimation (a page's cursor)

    def add(self, t: float, y: float, p: float | None = None) -> None:
        """A sample ``[t, y]``, or ``[t, y, p]`` with a second value (the prediction so far)."""
        if self.points and t - self.points[-1][0] < self.spacing:
            return
        self.points.append([round(t, 1), round(y, 1)] + ([round(p, 1)] if p is not None else []))
        self.total += 1
        if len(self.points) > self.max_points:
            self.points = self.points[::2]
            self.spacing *= 2
            self.epoch += 1
            self.total = len(self.points)

    def since(self, epoch: int, n: int) -> tuple[bool, list[list[float]]]:
        """``(reset, samples)`` a holder of ``n`` samples of ``epoch`` lacks."""
        if epoch != self.epoch or n > self.total:
            return True, list(self.points)
        return False, self.points[len(self.points) - (self.total - n) :]


class Trail:
    """The latest ``keep`` positions, numbered from the first ever kept (a page's cursor)."""

    def __init__(self, keep: int) -> None:
        self.keep = keep
        self.points: list[list[float]] = []
        self.base = 0  # how many were dropped from the front
        self.epoch = 0  # bumped when the trail restarts (a new frame)

    def add(self, p: list[float]) -> None:
        self.points.append(p)
        if len(self.points) > self.keep + self.keep // 4:
            drop = len(self.points) - self.keep
            del self.points[:drop]
            self.base += drop

    def clear(self) -> None:
        self.points, self.base = [], 0
        self.epoch += 1

    def last(self) -> list[float] | None:
        return self.points[-1] if self.points else None

    def window(self) -> list[list[float]]:
        return self.points[-self.keep :]

    def since(self, epoch: int, n: int) -> tuple[bool, list[list[float]]]:
        total = self.base + len(self.points)
        if epoch != self.epoch or n > total or n < total - self.keep:
            return True, self.window()
        return False, self.points[n - self.base :]


CLIMBED = 0.95  # share of its first point's height at which a UAV's take-off is over


@dataclass
class UavView:
    id: str
    color: str = "#42c4f0"
    status: dict[str, Any] = field(default_factory=dict)
    enu: tuple[float, float, float] | None = None
    last_valid: float = 0.0  # monotonic time of the last valid status
    alive: bool = True  # liveliness token present
    garbage: str | None = None  # reason of the last undecodable payload, cleared by a valid status
    bad_payloads: int = 0
    trail: Trail = field(default_factory=lambda: Trail(600))
    energy_flown_j: float = 0.0
    energy: History = field(default_factory=History)
    plan_t0: float | None = None  # energy-series time when the plan's clock started
    plan_vt0: float | None = None  # vehicle time when the plan's clock started
    plan_e0: float = 0.0  # energy flown when the plan's clock started
    progress: RouteProgress | None = None  # along its planned route, once the plan's clock runs
    predicted_now_j: float | None = None  # the plan's energy for the part of the route flown
    after_route_s: float | None = None  # vehicle time since it reached its route's last point
    rate: float = 1.0  # vehicle seconds per wall second (the simulator's speed-up)
    stopping: tuple[float, str, str] | None = None  # (time, severity, text) of its stop event
    timeline: tuple[float, float, float] | None = None  # (received, s into it, lag s): trajectory
    stopped: str | None = None  # why it is offline in order, once its token went after stopping
    gone_at: float | None = None  # when the token went without a stop event (critical pending)
    _last_power: tuple[float, float] | None = None  # (vt, W)
    _last_clock: tuple[float, float] | None = None  # (vt, wall t) for the rate
    _vt0: float | None = None
    _pct0: float | None = None  # battery percent when the energy count began
    pings: deque = field(default_factory=lambda: deque(maxlen=10))  # ms, None for a loss

    def condition(self, now: float, stale_s: float) -> tuple[str, str | None]:
        """``("ok", None)``, ``("stopped", why)`` (offline in order) or ``("lost", why)``."""
        if not self.alive:
            if self.stopped is not None:
                return "stopped", self.stopped
            return "lost", "liveliness token gone"
        if self.garbage is not None:
            return "lost", f"garbage payload: {self.garbage}"
        if not self.last_valid:
            return "lost", "no valid status yet"
        if now - self.last_valid > stale_s:
            return "lost", f"silent for {now - self.last_valid:.1f} s"
        return "ok", None

    def lost_reason(self, now: float, stale_s: float) -> str | None:
        state, why = self.condition(now, stale_s)
        return why if state == "lost" else None

    def series_time(self) -> float | None:
        last = self._last_power
        return None if last is None or self._vt0 is None else last[0] - self._vt0


@dataclass(frozen=True)
class AckEntry:
    t: float
    uav: str
    cmd_id: str
    state: str  # whatever the agent says: accepted, done, rejected, failed, held, refused...
    reason: str


class MonitorState:
    """Thread-safe view model. ``clock`` is monotonic seconds (injectable for tests)."""

    def __init__(
        self,
        config: MonitorConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.config = config or MonitorConfig()
        self._clock, self._wall = clock, wall
        self._lock = threading.RLock()
        self.uavs: dict[str, UavView] = {}
        self.events = EventLog(self.config.events_kept)
        self.acks: deque[AckEntry] = deque(maxlen=self.config.acks_kept)
        self.frame: LocalFrame | None = None
        self.plan: PlanView | None = None
        self._routes: dict[str, RouteView] = {}
        self._plan_json: dict | None = None
        self.plan_id = 0  # bumped by every new plan: the page fits its map to it once
        self.plan_started: float | None = None  # monotonic time the planned routes began
        self.visited: set[int] = set()  # indices into plan.targets
        self.sync: dict[str, dict[int, set[str]]] = {}  # task -> step -> arrived ids
        self.task_members: dict[str, set[str]] = {}
        self.task_steps: dict[str, int] = {}  # task -> number of synchronised steps, when known
        self.task_ends: dict[str, dict[str, str]] = {}  # task -> uav -> finished/ended
        self.task_errors: dict[str, Any] = {"file": None, "problems": [], "ok": None}
        self.gui: dict[str, dict] = {}  # app name -> validated panel spec (see gui_spec.py)
        self.counters: dict[str, int] = {
            "status": 0,
            "garbage": 0,
            "events": 0,
            "acks": 0,
            "sync": 0,
        }
        self.tiles_url: str | None = None
        self.local_tiles = False  # the monitor serves /tiles/{z}/{x}/{y}.png itself
        self._colours = Colours()

    # ----------------------------------------------------------------- inputs (feed)
    def _uav(self, uav_id: str) -> UavView:
        u = self.uavs.get(uav_id)
        if u is None:
            u = self.uavs[uav_id] = UavView(
                uav_id,
                color=self._colours(uav_id),
                trail=Trail(self.config.trail_points),
                energy=History(self.config.energy_points),
            )
        return u

    def on_status(self, s: Any) -> None:
        """A decoded Status message (``couav.transport.schemas.Status``)."""
        with self._lock:
            self.counters["status"] += 1
            u = self._uav(s.id)
            u.status = {k: getattr(s, k, None) for k in STATUS_FIELDS}
            u.last_valid = self._clock()
            u.garbage = None  # liveliness alone says whether it is alive (a late status may
            # arrive after its token went)
            if self.frame is None and _finite(s.lat, s.lon, s.alt):
                hl, ho, ha = (getattr(s, k, None) for k in ("home_lat", "home_lon", "home_alt"))
                if _finite(hl, ho, ha):
                    self.frame = LocalFrame(GeoPoint(hl, ho, ha))
                else:  # no home reported: the point under the UAV at its home altitude
                    home_alt = s.alt - (s.rel_alt if _finite(s.rel_alt) else 0.0)
                    self.frame = LocalFrame(GeoPoint(s.lat, s.lon, home_alt))
            if self.frame is not None and _finite(s.lat, s.lon, s.alt):
                e, n, up = self.frame.to_enu(s.lat, s.lon, s.alt)
                u.enu = (float(e), float(n), float(up))
                last = u.trail.last()
                if last is None or math.dist(last, u.enu[:2]) >= self.config.trail_min_step_m:
                    u.trail.add([round(u.enu[0], 2), round(u.enu[1], 2)])
                self._mark_visited(u.enu)
            self._clock_rate(u, s)
            self._integrate_energy(u, s)
            task = getattr(s, "task", None)
            if task:
                self.task_members.setdefault(str(task), set()).add(s.id)

    def on_garbage(self, uav_id: str, key: str, reason: str) -> None:
        """An undecodable payload on a UAV's key: the UAV is marked lost until it talks sense
        again."""
        with self._lock:
            self.counters["garbage"] += 1
            u = self._uav(uav_id)
            u.bad_payloads += 1
            first = u.garbage is None
            u.garbage = reason[:200]
            if first:
                self._log(
                    uav_id, "warning", "garbage", f"undecodable payload on {key}: {reason[:200]}"
                )

    def on_alive(self, uav_id: str, alive: bool) -> None:
        with self._lock:
            u = self._uav(uav_id)
            now = self._clock()
            if alive:
                if not u.alive or not u.last_valid:
                    self._log(uav_id, "info", "liveliness", "appeared")
                u.alive, u.stopped, u.gone_at, u.stopping = True, None, None, None
                return
            if not u.alive:
                return
            u.alive = False
            if u.stopping is not None and now - u.stopping[0] <= STOP_WINDOW_S:
                self._stopped_in_order(u)
            else:
                u.gone_at = now  # critical unless its stop event follows within the grace

    def _stopped_in_order(self, u: UavView) -> None:
        _, severity, text = u.stopping or (0.0, "info", "")
        u.stopped = text or "stopped in order"
        u.gone_at = None
        self._log(
            u.id,
            "info" if severity == "info" else "warning",
            "offline",
            f"offline: {u.stopped}",
        )

    def _settle(self, now: float) -> None:
        """A token gone with no stop event, past the grace: that UAV is lost (critical)."""
        for u in self.uavs.values():
            if u.gone_at is not None and not u.alive and now - u.gone_at >= LOSS_GRACE_S:
                u.gone_at = None
                self._log(
                    u.id,
                    "critical",
                    "liveliness",
                    "disappeared (liveliness token gone without an orderly stop)",
                )

    def on_ping(self, uav_id: str, rtt_ms: float | None) -> None:
        """One ground-link round trip (None: no answer in time)."""
        with self._lock:
            u = self.uavs.get(uav_id)
            if u is not None:
                u.pings.append(rtt_ms)

    def on_event(self, e: Any) -> None:
        with self._lock:
            self.counters["events"] += 1
            uav = str(getattr(e, "id", "?"))
            sev = str(getattr(e, "severity", "info")).lower()
            kind = str(getattr(e, "kind", "event"))
            text = str(getattr(e, "message", "") or "")
            data = getattr(e, "data", None) or {}
            data = data if isinstance(data, dict) else {}
            self.events.add(self._wall(), uav, sev, kind, text, data)
            if kind == STOP_EVENT and uav in self.uavs:
                u = self.uavs[uav]
                u.stopping = (self._clock(), sev if sev in SEVERITIES else "info", text[:200])
                if not u.alive and u.gone_at is not None:  # the token went first: still in order
                    self._stopped_in_order(u)
            task = data.get("task")
            if kind in TASK_END_EVENTS and isinstance(task, str):
                self.task_ends.setdefault(task, {})[uav] = TASK_END_EVENTS[kind]

    def on_timeline(self, m: Any) -> None:
        """A UAV flying a trajectory: how far into it, and how far behind its timeline."""
        with self._lock:
            u = self.uavs.get(m.id)
            if u is not None and _finite(m.s, m.lag_s):
                u.timeline = (self._clock(), float(m.s), float(m.lag_s))

    def on_ack(self, a: Any) -> None:
        with self._lock:
            self.counters["acks"] += 1
            self.acks.append(
                AckEntry(self._wall(), str(a.id or "?"), a.cmd_id, str(a.state), a.reason or "")
            )

    def acks_for(self, cmd_ids: Iterable[str]) -> list[AckEntry]:
        want = set(cmd_ids)
        with self._lock:
            return [a for a in self.acks if a.cmd_id in want]

    def on_sync(self, task: str, step: int, uav_id: str) -> None:
        with self._lock:
            self.counters["sync"] += 1
            self.sync.setdefault(task, {}).setdefault(int(step), set()).add(uav_id)
            self.task_members.setdefault(task, set()).add(uav_id)

    def set_plan(self, plan: PlanView | None, started: bool = False) -> None:
        with self._lock:
            self.plan = plan
            self._routes = {r.uav: r for r in plan.routes} if plan else {}
            self._plan_json = plan.to_json() if plan else None
            self.plan_id += 1
            self.visited = set()
            self.plan_started = None
            if plan is not None and plan.origin is not None:
                self.frame = LocalFrame(plan.origin)
                for u in self.uavs.values():  # re-project into the plan's frame
                    u.trail.clear()
                    u.enu = None
            if started:
                self._start_plan_clock()

    def start_plan_clock(self) -> None:
        with self._lock:
            self._start_plan_clock()

    def _start_plan_clock(self) -> None:
        self.plan_started = self._clock()
        for u in self.uavs.values():
            u.plan_t0, u.plan_vt0 = u.series_time(), _opt(u.status.get("vt"))
            u.plan_e0, u.progress, u.predicted_now_j = u.energy_flown_j, None, None
            u.after_route_s = None

    def set_task(self, name: str, members: set[str], steps: int) -> None:
        """A task's members and number of synchronised steps (from its assignments)."""
        with self._lock:
            self.task_members[name] = set(members)
            self.task_steps[name] = steps
            self.sync.setdefault(name, {})

    def set_task_errors(self, file: str | None, problems: list[dict], ok: bool) -> None:
        with self._lock:
            self.task_errors = {"file": file, "problems": list(problems), "ok": ok}

    def set_gui(self, app: str, spec: dict | None) -> None:
        with self._lock:
            if spec is None:
                self.gui.pop(app, None)
            else:
                self.gui[app] = spec

    def log(self, uav: str, severity: str, kind: str, text: str) -> None:
        with self._lock:
            self._log(uav, severity, kind, text)

    def _log(self, uav: str, severity: str, kind: str, text: str) -> None:
        self.events.add(self._wall(), uav, severity, kind, text)

    def _mark_visited(self, p: tuple[float, float, float]) -> None:
        if not self.plan or not self.plan.targets:
            return
        r2 = self.config.visit_radius_m**2
        for i, (te, tn) in enumerate(self.plan.targets):
            if i not in self.visited and (p[0] - te) ** 2 + (p[1] - tn) ** 2 <= r2:
                self.visited.add(i)

    def _clock_rate(self, u: UavView, s: Any) -> None:
        """Vehicle seconds per wall second, smoothed: the simulator's speed-up, 1 in real life."""
        vt, t = getattr(s, "vt", None), getattr(s, "t", None)
        if not _finite(vt, t):
            return
        if u._last_clock is not None:
            dvt, dt = float(vt) - u._last_clock[0], float(t) - u._last_clock[1]
            if dt >= 0.05 and 0 < dvt < 1000 * dt:
                u.rate = 0.8 * u.rate + 0.2 * min(max(dvt / dt, 0.05), 1000.0)
            elif dt < 0.05 and 0 <= dvt:
                return  # too close to tell: keep the reference
        u._last_clock = (float(vt), float(t))

    def _integrate_energy(self, u: UavView, s: Any) -> None:
        """Flown energy: battery power integrated over the vehicle's clock (trapezoids)."""
        vt, v, a = (
            getattr(s, "vt", None),
            getattr(s, "battery_v", None),
            getattr(s, "battery_a", None),
        )
        if not _finite(vt, v, a):
            return
        p = float(v) * float(a)
        if u._vt0 is None:
            u._vt0 = float(vt)
            pct = getattr(s, "battery_pct", None)
            u._pct0 = float(pct) if _finite(pct) else None
            if self.plan_started is not None and u.plan_t0 is None:
                u.plan_t0, u.plan_vt0, u.plan_e0 = 0.0, float(vt), 0.0
        if u._last_power is not None:
            dt = float(vt) - u._last_power[0]
            if 0 < dt < 10:
                u.energy_flown_j += 0.5 * (p + u._last_power[1]) * dt
                u.energy.add(float(vt) - u._vt0, u.energy_flown_j, self._predicted_so_far(u, dt))
            elif dt != 0:  # a clock jump or a long gap is not integrated; the time goes on
                last_x = u.energy.points[-1][0] if u.energy.points else 0.0
                shift = float(vt) - last_x - u._vt0
                u._vt0 = float(vt) - last_x
                if u.plan_vt0 is not None:
                    u.plan_vt0 += shift
        u._last_power = (float(vt), p)

    def _predicted_so_far(self, u: UavView, dt: float) -> float | None:
        """The plan's energy for the part of its flight the UAV has flown (against its progress
        along the route, not the clock: a UAV that waits or flies slower than planned is not
        predicted to have used the energy of legs it has not flown yet). With the prediction's
        energy at each point, the take-off goes with the height climbed and the way home and
        the landing with the time since the last point, all of it once landed."""
        r = self._routes.get(u.id)
        if self.plan_started is None or r is None or r.energy_j is None or u.enu is None:
            return None
        if not r.times:
            return None
        at = u.progress or RouteProgress(0, r.times[0])
        u.progress = r.progress(u.enu[0], u.enu[1], at, dt, self.config.visit_radius_m)
        e = r.energy_so_far(u.progress)
        if e is None:
            return None
        if r.energy_at is not None:
            in_air, (le, ln, _) = u.status.get("in_air"), r.points[-1]
            if u.after_route_s is not None:  # the legs are done: the way home, the landing
                u.after_route_s += dt
            elif (
                in_air
                and u.progress.leg >= len(r.points) - 2
                and (
                    u.progress.s >= r.times[-1]
                    or math.hypot(u.enu[0] - le, u.enu[1] - ln) <= self.config.visit_radius_m
                )
            ):
                u.after_route_s = 0.0
            if u.after_route_s is not None:
                share = 1.0 if not r.end_s else min(u.after_route_s / r.end_s, 1.0)
                last = r.energy_at[-1]
                e = last + (r.energy_j - last) * (1.0 if in_air is False else share)
            elif u.progress.leg == 0:  # before its first leg: the take-off, by height climbed
                alt, up = _opt(u.status.get("rel_alt")) or 0.0, r.points[0][2]
                climbed = alt / up if up > 1.0 else float(bool(in_air))
                if climbed < CLIMBED:
                    e = r.energy_at[0] * max(climbed, 0.0)
        # never back (a barometer's noise on the ground is no take-off undone)
        u.predicted_now_j = max(u.plan_e0 + e, u.predicted_now_j or 0.0)
        return u.predicted_now_j

    # ----------------------------------------------------------------- derived views
    def comm_range(self) -> float:
        if self.plan and self.plan.comm_range_m:
            return self.plan.comm_range_m
        return self.config.comm_range_m

    def _active(self, now: float) -> list[UavView]:
        return [
            u
            for u in self.uavs.values()
            if u.enu is not None and u.condition(now, self.config.stale_s)[0] == "ok"
        ]

    def alive_ids(self) -> list[str]:
        """The UAVs a fleet-wide control reaches (their token is there), in natural order."""
        with self._lock:
            return sorted((u.id for u in self.uavs.values() if u.alive), key=natural_key)

    def links(self, now: float) -> list[dict]:
        """Every pair of active UAVs: distance, margin to the range, quality in [0, 1] and a
        class."""
        rng, weak = self.comm_range(), self.config.weak_link_fraction
        out = []
        active = sorted(self._active(now), key=lambda u: natural_key(u.id))
        for a, b in itertools.combinations(active, 2):
            d = math.dist(a.enu[:2], b.enu[:2]) if a.enu and b.enu else math.inf
            q = max(0.0, min(1.0, 1.0 - d / rng))
            cls = "broken" if d > rng else "weak" if d > weak * rng else "good"
            out.append(
                {
                    "a": a.id,
                    "b": b.id,
                    "distance_m": round(d, 2),
                    "margin_m": round(rng - d, 2),
                    "quality": round(q, 3),
                    "class": cls,
                }
            )
        return out

    def _plan_elapsed_vt(self, u: UavView) -> float | None:
        """Vehicle seconds since the plan's clock started, on ``u``'s clock."""
        vt = _opt(u.status.get("vt"))
        if self.plan_started is None or vt is None:
            return None
        if u.plan_vt0 is None:
            u.plan_vt0 = vt
        return max(vt - u.plan_vt0, 0.0)

    def _predicted_positions(
        self, active: list[UavView], taus: np.ndarray, now: float
    ) -> np.ndarray:
        """Positions (len(taus), m, 2) ``taus`` wall seconds ahead: along the timed plan when it
        is flown, else the velocity; both on the vehicle's clock (a simulator's speed-up)."""
        routes = {r.uav: r for r in self.plan.routes} if self.plan else {}
        out = np.empty((len(taus), len(active), 2))
        for j, u in enumerate(active):
            r = routes.get(u.id)
            ahead = taus * u.rate
            elapsed = self._plan_elapsed_vt(u) if r is not None and r.times else None
            if elapsed is not None:
                t = elapsed + ahead
                ts = np.asarray(r.times)
                pts = np.asarray(r.points)
                out[:, j, 0] = np.interp(t, ts, pts[:, 0])
                out[:, j, 1] = np.interp(t, ts, pts[:, 1])
            else:  # no timed plan: extrapolate the current velocity (vx east, vy north)
                ve, vn = _f(u.status.get("vx")), _f(u.status.get("vy"))
                out[:, j, 0] = u.enu[0] + ve * ahead
                out[:, j, 1] = u.enu[1] + vn * ahead
        return out

    def graph_outlook(self, now: float) -> dict:
        """Is the fleet's link graph connected now, and when (within the look-ahead) would it break?

        All look-ahead steps at once: reachability by repeated squaring of the adjacency
        matrices (m is small), so the page's 4 Hz refresh stays cheap.
        """
        active = sorted(self._active(now), key=lambda u: natural_key(u.id))
        rng = self.comm_range()
        result = {
            "connected": True,
            "components": 1 if active else 0,
            "uavs": len(active),
            "breaks_in_s": None,
            "break_link": None,
            "min_margin_m": None,
            "lookahead_s": self.config.lookahead_s,
        }
        if len(active) < 2:
            return result
        ids = [u.id for u in active]
        m = len(ids)
        taus = (
            np.arange(int(self.config.lookahead_s / self.config.lookahead_step_s) + 1)
            * self.config.lookahead_step_s
        )
        pts = self._predicted_positions(active, taus, now)
        d = np.linalg.norm(pts[:, :, None, :] - pts[:, None, :, :], axis=-1)  # (K, m, m)
        reach = (d <= rng).astype(np.float32)
        for _ in range(max(1, math.ceil(math.log2(m)))):
            reach = np.minimum(reach @ reach, 1.0)
        connected = (reach[:, 0, :] > 0).all(axis=1)
        n0, _ = connected_components(csr_matrix(d[0] <= rng), directed=False)
        result["connected"] = bool(connected[0])
        result["components"] = int(n0)
        result["min_margin_m"] = round(float(rng - _bottleneck(d[0])), 2)
        broken = np.flatnonzero(~connected)
        if len(broken):
            k = int(broken[0])
            result["breaks_in_s"] = float(taus[k])
            _, labels = connected_components(csr_matrix(d[k] <= rng), directed=False)
            # the link that goes: the shortest pair between two components
            masked = np.where(labels[:, None] != labels[None, :], d[k], np.inf)
            i, j = np.unravel_index(int(np.argmin(masked)), masked.shape)
            result["break_link"] = [ids[i], ids[j]]
        return result

    def _task_state(self, task: str, members: set[str], done: int) -> str:
        """running, paused, finished (every step done, or every member said so) or ended."""
        total = self.task_steps.get(task)
        ends = self.task_ends.get(task, {})
        if members and members <= set(ends):
            return "finished" if all(v == "finished" for v in ends.values()) else "ended"
        if total and done >= total:
            return "finished"
        if any(
            self.uavs[m].status.get("paused") and self.uavs[m].status.get("task") == task
            for m in members
            if m in self.uavs
        ):
            return "paused"
        return "running"

    def step_progress(self) -> list[dict]:
        out = []
        for task in sorted(set(self.sync) | set(self.task_members), key=natural_key):
            arrivals = self.sync.get(task, {})
            members = self.task_members.get(task, set())
            done = [k for k in sorted(arrivals) if members and members <= arrivals[k]]
            open_steps = [k for k in sorted(arrivals) if not (members and members <= arrivals[k])]
            current = open_steps[0] if open_steps else (done[-1] + 1 if done else 0)
            waited = sorted(members - arrivals.get(current, set())) if current in arrivals else []
            out.append(
                {
                    "task": task,
                    "members": sorted(members, key=natural_key),
                    "steps_total": self.task_steps.get(task),
                    "steps_done": len(done),
                    "current_step": current,
                    "arrived": sorted(arrivals.get(current, set()), key=natural_key),
                    "waiting_for": sorted(waited, key=natural_key),
                    "state": self._task_state(task, members, len(done)),
                }
            )
        return out

    def task_outlook(self, task: str) -> tuple[list[str] | None, str | None]:
        """``(alive members, None)`` of a running task; ``(members, "finished")`` of one that
        ended; ``(None, None)`` for a task the monitor never heard of."""
        with self._lock:
            known = self.task_members.get(task)
            if not known:
                return None, None
            (p,) = [p for p in self.step_progress() if p["task"] == task]
            alive = [
                u for u in sorted(known, key=natural_key) if u in self.uavs and self.uavs[u].alive
            ]
            return alive, p["state"] if p["state"] in ("finished", "ended") else None

    def _energy(self, u: UavView) -> dict:
        """Predicted and flown energy, and the battery percent predicted at landing.

        The pack's usable energy is the configured capacity or, without one, measured: the
        energy flown so far over the percent it took (once at least 2 % went).
        """
        pred, duration = None, None
        if self.plan:
            for r in self.plan.routes:
                if r.uav == u.id:
                    pred, duration = r.energy_j, r.duration_s
        pct = u.status.get("battery_pct")
        cap, measured = self.config.battery_capacity_j, False
        if (
            not cap
            and u._pct0 is not None
            and _finite(pct)
            and u._pct0 - pct >= 2.0
            and u.energy_flown_j > 0
        ):
            cap, measured = u.energy_flown_j / ((u._pct0 - pct) / 100.0), True
        left = None
        if cap and pred is not None and _finite(pct):
            left = round(pct - 100.0 * max(pred - u.energy_flown_j, 0.0) / cap, 1)
        t = u.series_time()
        return {
            "predicted_j": pred,
            "flown_j": round(u.energy_flown_j, 1),
            "left_at_landing_pct": left,
            "capacity_j": round(cap, 0) if cap else None,
            "capacity_measured": measured,
            "t": round(t, 1) if t is not None else None,  # series time of flown_j
            "plan_t0": round(u.plan_t0, 1) if u.plan_t0 is not None else None,
            "plan_duration_s": duration,
            # the plan's energy for the route flown so far (flight progress, not the clock)
            "predicted_so_far_j": _round_or_none(u.predicted_now_j, 0),
            "route_progress_s": round(u.progress.s, 1) if u.progress is not None else None,
        }

    def _doing(self, u: UavView, state: str) -> str:
        """What the UAV is doing, in words, from its status (the autopilot mode alone misleads:
        PX4 flies a go-to leg in HOLD)."""
        s = u.status
        if state == "stopped":
            return "agent stopped"
        if not s:
            return "—"
        mode = _ACTIVITY_MODE.get(s.get("activity"), str(s.get("mode") or "").upper())
        if s.get("paused"):
            return f"paused ({s.get('task')})" if s.get("task") else "paused"
        if mode in _LANDING_MODES:
            return _LANDING_MODES[mode]
        if not s.get("in_air"):
            return "armed on the ground" if s.get("armed") else "on the ground"
        step = s.get("step")
        where = f"step {step} " if step is not None else ""
        if s.get("held"):  # the agent's own words for it, ahead of the leg it is kept from
            return f"{where}held: {s['held']}"
        tl = u.timeline
        if tl is not None and self._clock() - tl[0] <= TIMELINE_FRESH_S:
            _, into, lag = tl
            late = (
                "on time"
                if abs(lag) < 0.5
                else f"{lag:.1f} s behind"
                if lag > 0
                else f"{-lag:.1f} s ahead"
            )
            return f"{where}trajectory: {into:.0f} s in, {late}"
        to_go = self._to_target(u)
        if to_go is not None and to_go > 1.5 and mode != "TAKEOFF":
            v = s.get("target_speed")
            what = "mission leg" if mode == "MISSION" else f"{where}leg"
            return f"{what}: {to_go:.0f} m to go" + (f" at {v:.1f} m/s" if _finite(v) else "")
        if mode in _MODE_DOING:
            return _MODE_DOING[mode]
        if mode in ("HOLD", "LOITER", "POSHOLD", "BRAKE"):
            return f"{where}holding" if where else "holding"
        return mode.lower() or "flying"

    def _to_target(self, u: UavView) -> float | None:
        s = u.status
        lat, lon, alt = s.get("target_lat"), s.get("target_lon"), s.get("target_alt")
        if self.frame is None or u.enu is None or not _finite(lat, lon):
            return None
        e, n, _ = self.frame.to_enu(lat, lon, alt if _finite(alt) else self.frame.origin.alt)
        return math.hypot(float(e) - u.enu[0], float(n) - u.enu[1])

    def _uav_json(self, u: UavView, now: float, quality: dict[str, float]) -> dict:
        s = u.status
        state, why = u.condition(now, self.config.stale_s)
        vx, vy, vz = _f(s.get("vx")), _f(s.get("vy")), _f(s.get("vz"))  # east, north, up
        return {
            "id": u.id,
            "color": u.color,
            **{k: _clean(s.get(k)) for k in STATUS_FIELDS},
            "east": _r(u.enu[0]) if u.enu else None,
            "north": _r(u.enu[1]) if u.enu else None,
            "up": _r(u.enu[2]) if u.enu else None,
            "speed": round(math.hypot(vx, vy), 2),
            "climb": round(vz, 2),
            "condition": state,
            "lost": state == "lost",
            "lost_reason": why if state == "lost" else None,
            "stopped": why if state == "stopped" else None,
            "alive": u.alive,
            "doing": self._doing(u, state),
            "age_s": round(now - u.last_valid, 2) if u.last_valid else None,
            "bad_payloads": u.bad_payloads,
            "link_quality": quality.get(u.id),
            "ground_link": _ground_link(u.pings),
            "energy": self._energy(u),
        }

    def _common(self, now: float) -> tuple[list[dict], dict, dict[str, float]]:
        links = self.links(now)
        quality: dict[str, float] = {}
        for link in links:  # a UAV's link quality: its best link (to stay connected it needs one)
            for k in ("a", "b"):
                quality[link[k]] = max(quality.get(link[k], 0.0), link["quality"])
        return links, self.graph_outlook(now), quality

    def _sorted(self) -> list[UavView]:
        return sorted(self.uavs.values(), key=lambda x: natural_key(x.id))

    def to_json(self) -> dict:
        """The whole view, as ``GET /api/state`` gives it (with whole trails and energy)."""
        with self._lock:
            now = self._clock()
            self._settle(now)
            links, graph, quality = self._common(now)
            uavs = []
            for u in self._sorted():
                j = self._uav_json(u, now, quality)
                j["trail"] = u.trail.window()
                j["energy_series"] = list(u.energy.points)
                uavs.append(j)
            return {
                "wall_time": self._wall(),
                "origin": self.frame.origin.as_dict() if self.frame else None,
                "comm_range_m": self.comm_range(),
                "uavs": uavs,
                "links": links,
                "graph": graph,
                "plan": self._plan_json,
                "plan_id": self.plan_id,
                "plan_elapsed_s": round(now - self.plan_started, 1)
                if self.plan_started is not None
                else None,
                "visited": sorted(self.visited),
                "steps": self.step_progress(),
                "events": [g.to_json() for g in self.events.groups(200)],
                "alerts": [g.id for g in self.events.alerts(self._wall() - ALERT_WINDOW_S)],
                "acks": [a.__dict__ for a in list(self.acks)[-30:]],
                "task_errors": self.task_errors,
                "gui": self.gui,
                "counters": dict(self.counters),
                "tiles_url": self.tiles_url,
                "local_tiles": self.local_tiles,
            }

    def stream_view(self) -> dict:
        """What the live page needs, at display resolution, keyed for a merge-patch diff
        (:mod:`couav.monitor.delta`): trails and energy curves travel apart, by cursor
        (:meth:`appended`)."""
        with self._lock:
            now = self._clock()
            self._settle(now)
            links, graph, quality = self._common(now)
            uavs = {}
            for u in self._sorted():
                j = self._uav_json(u, now, quality)
                uavs[u.id] = {k: _display(k, j[k]) for k in _STREAM_UAV_FIELDS}
            plan_elapsed = round(now - self.plan_started) if self.plan_started is not None else None
            return {
                "wall_time": round(self._wall(), 1),
                "origin": self.frame.origin.as_dict() if self.frame else None,
                "comm_range_m": self.comm_range(),
                "weak_link_fraction": self.config.weak_link_fraction,
                "trail_points": self.config.trail_points,
                "uavs": uavs,
                "links": {
                    f"{k['a']}|{k['b']}": [round(k["quality"] * 20) / 20, k["class"]] for k in links
                },
                "graph": {
                    **graph,
                    "min_margin_m": _round_or_none(graph["min_margin_m"], 0),
                    "breaks_in_s": _round_or_none(graph["breaks_in_s"], 1),
                },
                "plan": self._plan_json,
                "plan_id": self.plan_id,
                "plan_elapsed_s": plan_elapsed,
                "visited": sorted(self.visited),
                "steps": {p["task"]: p for p in self.step_progress()},
                "events": {str(g.id): g.to_json() for g in self.events.groups(150)},
                "alerts": [g.id for g in self.events.alerts(self._wall() - ALERT_WINDOW_S)][:20],
                "acks": {a.cmd_id: a.__dict__ for a in list(self.acks)[-30:]},
                "task_errors": self.task_errors,
                "gui": dict(self.gui),  # a copy: set_gui changes the dict a page's diff compares
                "tiles_url": self.tiles_url,
                "local_tiles": self.local_tiles,
            }

    def appended(self, cursors: dict[str, tuple[int, int, int, int]]) -> dict:
        """Trail points and energy samples a page holding ``cursors`` lacks; ``cursors`` is
        updated in place. A page that must start a series afresh gets ``reset``."""
        out: dict[str, dict] = {}
        with self._lock:
            for u in self._sorted():
                te, tn, ee, en = cursors.get(u.id, (-1, 0, -1, 0))
                t_reset, t_new = u.trail.since(te, tn)
                e_reset, e_new = u.energy.since(ee, en)
                if t_reset or t_new or e_reset or e_new:
                    d: dict[str, Any] = {}
                    if t_reset or t_new:
                        d["trail"] = t_new
                        if t_reset:
                            d["trail_reset"] = True
                    if e_reset or e_new:
                        d["energy"] = e_new
                        if e_reset:
                            d["energy_reset"] = True
                    out[u.id] = d
                cursors[u.id] = (
                    u.trail.epoch,
                    u.trail.base + len(u.trail.points),
                    u.energy.epoch,
                    u.energy.total,
                )
        return out


_STREAM_UAV_FIELDS = (
    "color",
    "mode",
    "doing",
    "armed",
    "in_air",
    "rel_alt",
    "speed",
    "heading",
    "battery_v",
    "battery_pct",
    "gps_ok",
    "link_ok",
    "autopilot_ok",
    "paused",
    "avoids",
    "held",
    "step",
    "task",
    "east",
    "north",
    "condition",
    "lost",
    "lost_reason",
    "stopped",
    "alive",
    "age_s",
    "bad_payloads",
    "link_quality",
    "ground_link",
    "energy",
)
_DIGITS = {
    "rel_alt": 1,
    "speed": 1,
    "heading": 0,
    "battery_v": 2,
    "battery_pct": 0,
    "east": 1,
    "north": 1,
    "age_s": 0,
    "link_quality": 2,
}


def _display(key: str, v: Any) -> Any:
    if key == "energy":  # the route progress changes every frame: /api/state has it
        return {
            **{k: x for k, x in v.items() if k != "route_progress_s"},
            "flown_j": round(v["flown_j"]),
        }
    digits = _DIGITS.get(key)
    if digits is None or not _finite(v):
        return v
    return round(float(v), digits) if digits else round(float(v))


def _round_or_none(v: float | None, digits: int) -> float | None:
    return None if v is None else round(v, digits)


def _ground_link(pings: deque) -> dict | None:
    """The last round trips to the ground: median RTT and the share lost."""
    if not pings:
        return None
    ok = sorted(p for p in pings if p is not None)
    return {
        "rtt_ms": round(ok[len(ok) // 2], 1) if ok else None,
        "loss": round(1.0 - len(ok) / len(pings), 2),
        "samples": len(pings),
    }


def _bottleneck(d: np.ndarray) -> float:
    """Longest edge of the minimum spanning tree: the link whose loss disconnects first."""
    from scipy.sparse.csgraph import minimum_spanning_tree

    mst = minimum_spanning_tree(csr_matrix(d + 1e-9 * (d == 0)))  # zero distances would vanish
    return float(mst.max()) if mst.nnz else 0.0


def _finite(*xs: Any) -> bool:
    return all(map(is_number, xs))


def _f(x: Any) -> float:
    return float(x) if _finite(x) else 0.0


def _opt(x: Any) -> float | None:
    return float(x) if _finite(x) else None


def _r(x: float) -> float:
    return round(float(x), 2)


def _clean(v: Any) -> Any:
    """JSON-safe: NaN and infinities become null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
