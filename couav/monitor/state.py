"""The ground station's view of the fleet, fed by the bus and read by the page.

Everything the page shows is computed here, from what arrived on the bus, so
that ``GET /api/state`` (scripts, tests) and the page see the same thing. The
feed (``feed.py``) calls the ``on_*`` methods from Zenoh threads; the HTTP
server calls :meth:`MonitorState.to_json`. One lock guards both.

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
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from couav.errors import is_number
from couav.geo import GeoPoint, LocalFrame
from couav.monitor.plan_view import PlanView

SEVERITIES = ("info", "warning", "critical", "emergency")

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
)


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
    battery_capacity_j: float | None = (
        None  # usable energy of a full pack, for energy left at landing
    )
    events_kept: int = 500
    acks_kept: int = 100


@dataclass
class UavView:
    id: str
    status: dict[str, Any] = field(default_factory=dict)
    enu: tuple[float, float, float] | None = None
    last_valid: float = 0.0  # monotonic time of the last valid status
    alive: bool = True  # liveliness token present
    garbage: str | None = None  # reason of the last undecodable payload, cleared by a valid status
    bad_payloads: int = 0
    trail: deque = field(default_factory=lambda: deque(maxlen=600))
    energy_flown_j: float = 0.0
    energy_series: deque = field(default_factory=lambda: deque(maxlen=400))  # (vt since first, J)
    _last_power: tuple[float, float] | None = None  # (vt, W)
    _vt0: float | None = None
    _pct0: float | None = None  # battery percent when the energy count began
    pings: deque = field(
        default_factory=lambda: deque(maxlen=10)
    )  # round trips in ms, None for a loss

    def lost_reason(self, now: float, stale_s: float) -> str | None:
        if not self.alive:
            return "liveliness token gone"
        if self.garbage is not None:
            return f"garbage payload: {self.garbage}"
        if self.last_valid and now - self.last_valid > stale_s:
            return f"silent for {now - self.last_valid:.1f} s"
        if not self.last_valid:
            return "no valid status yet"
        return None


@dataclass(frozen=True)
class EventEntry:
    t: float  # wall time
    uav: str
    severity: str
    kind: str
    text: str


@dataclass(frozen=True)
class AckEntry:
    t: float
    uav: str
    cmd_id: str
    state: str  # accepted, done, rejected, failed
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
        self.events: deque[EventEntry] = deque(maxlen=self.config.events_kept)
        self.acks: deque[AckEntry] = deque(maxlen=self.config.acks_kept)
        self.frame: LocalFrame | None = None
        self.plan: PlanView | None = None
        self.plan_started: float | None = None  # monotonic time the planned routes began
        self.visited: set[int] = set()  # indices into plan.targets
        self.sync: dict[str, dict[int, set[str]]] = {}  # task -> step -> arrived ids
        self.task_members: dict[str, set[str]] = {}
        self.task_steps: dict[str, int] = {}  # task -> number of synchronised steps, when known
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

    # ----------------------------------------------------------------- inputs (feed)
    def _uav(self, uav_id: str) -> UavView:
        u = self.uavs.get(uav_id)
        if u is None:
            u = self.uavs[uav_id] = UavView(uav_id, trail=deque(maxlen=self.config.trail_points))
        return u

    def on_status(self, s: Any) -> None:
        """A decoded Status message (``couav.transport.messages.Status``)."""
        with self._lock:
            self.counters["status"] += 1
            u = self._uav(s.id)
            u.status = {k: getattr(s, k, None) for k in STATUS_FIELDS}
            u.last_valid = self._clock()
            u.garbage = None
            u.alive = True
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
                last = u.trail[-1] if u.trail else None
                if last is None or math.dist(last, u.enu[:2]) >= self.config.trail_min_step_m:
                    u.trail.append([round(u.enu[0], 2), round(u.enu[1], 2)])  # as the page gets it
                self._mark_visited(u.enu)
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
            if u.alive != alive or not alive:
                self._log(
                    uav_id,
                    "info" if alive else "critical",
                    "liveliness",
                    "appeared" if alive else "disappeared (liveliness token gone)",
                )
            u.alive = alive

    def on_ping(self, uav_id: str, rtt_ms: float | None) -> None:
        """One ground-link round trip (None: no answer in time)."""
        with self._lock:
            u = self.uavs.get(uav_id)
            if u is not None:
                u.pings.append(rtt_ms)

    def on_event(self, e: Any) -> None:
        with self._lock:
            self.counters["events"] += 1
            sev = str(getattr(e, "severity", "info")).lower()
            self._log(
                getattr(e, "id", "?"),
                sev if sev in SEVERITIES else "info",
                str(getattr(e, "kind", "event")),
                str(getattr(e, "message", "") or ""),
            )

    def on_ack(self, a: Any) -> None:
        with self._lock:
            self.counters["acks"] += 1
            self.acks.append(AckEntry(self._wall(), str(a.id or "?"), a.cmd_id, a.state, a.reason))

    def on_sync(self, task: str, step: int, uav_id: str) -> None:
        with self._lock:
            self.counters["sync"] += 1
            self.sync.setdefault(task, {}).setdefault(int(step), set()).add(uav_id)
            self.task_members.setdefault(task, set()).add(uav_id)

    def set_plan(self, plan: PlanView | None, started: bool = False) -> None:
        with self._lock:
            self.plan = plan
            self.visited = set()
            self.plan_started = self._clock() if started else None
            if plan is not None and plan.origin is not None:
                self.frame = LocalFrame(plan.origin)
                for u in self.uavs.values():  # re-project into the plan's frame
                    u.trail.clear()
                    u.enu = None

    def start_plan_clock(self) -> None:
        with self._lock:
            self.plan_started = self._clock()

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
        self.events.append(EventEntry(self._wall(), uav, severity, kind, text))

    def _mark_visited(self, p: tuple[float, float, float]) -> None:
        if not self.plan or not self.plan.targets:
            return
        r2 = self.config.visit_radius_m**2
        for i, (te, tn) in enumerate(self.plan.targets):
            if i not in self.visited and (p[0] - te) ** 2 + (p[1] - tn) ** 2 <= r2:
                self.visited.add(i)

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
        if u._last_power is not None:
            dt = float(vt) - u._last_power[0]
            if 0 < dt < 10:
                u.energy_flown_j += 0.5 * (p + u._last_power[1]) * dt
                u.energy_series.append([round(float(vt) - u._vt0, 1), round(u.energy_flown_j, 1)])
            elif (
                dt != 0
            ):  # a clock jump or a long gap is not integrated; the series' time goes on from here
                last_x = u.energy_series[-1][0] if u.energy_series else 0.0  # already rounded: fine
                u._vt0 = float(vt) - last_x
        u._last_power = (float(vt), p)

    # ----------------------------------------------------------------- derived views
    def comm_range(self) -> float:
        if self.plan and self.plan.comm_range_m:
            return self.plan.comm_range_m
        return self.config.comm_range_m

    def _active(self, now: float) -> list[UavView]:
        return [
            u
            for u in self.uavs.values()
            if u.enu is not None and u.lost_reason(now, self.config.stale_s) is None
        ]

    def links(self, now: float) -> list[dict]:
        """Every pair of active UAVs: distance, margin to the range, quality in [0, 1] and a
        class."""
        rng, weak = self.comm_range(), self.config.weak_link_fraction
        out = []
        for a, b in itertools.combinations(sorted(self._active(now), key=lambda u: u.id), 2):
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

    def _predicted_positions(
        self, active: list[UavView], taus: np.ndarray, now: float
    ) -> np.ndarray:
        """Positions (len(taus), m, 2) ahead: along the timed plan when it is flown, else the
        velocity."""
        routes = {r.uav: r for r in self.plan.routes} if self.plan else {}
        out = np.empty((len(taus), len(active), 2))
        for j, u in enumerate(active):
            r = routes.get(u.id)
            if r is not None and r.times and self.plan_started is not None:
                t = now - self.plan_started + taus
                ts = np.asarray(r.times)
                pts = np.asarray(r.points)
                out[:, j, 0] = np.interp(t, ts, pts[:, 0])
                out[:, j, 1] = np.interp(t, ts, pts[:, 1])
            else:  # no timed plan: extrapolate the current velocity (vx east, vy north)
                ve, vn = _f(u.status.get("vx")), _f(u.status.get("vy"))
                out[:, j, 0] = u.enu[0] + ve * taus
                out[:, j, 1] = u.enu[1] + vn * taus
        return out

    def graph_outlook(self, now: float) -> dict:
        """Is the fleet's link graph connected now, and when (within the look-ahead) would it break?

        All look-ahead steps at once: reachability by repeated squaring of the adjacency
        matrices (m is small), so the page's 4 Hz refresh stays cheap.
        """
        active = self._active(now)
        rng = self.comm_range()
        result = {
            "connected": True,
            "components": 1 if active else 0,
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

    def step_progress(self) -> list[dict]:
        out = []
        for task in sorted(set(self.sync) | set(self.task_members)):
            arrivals = self.sync.get(task, {})
            members = self.task_members.get(task, set())
            done = [k for k in sorted(arrivals) if members and members <= arrivals[k]]
            open_steps = [k for k in sorted(arrivals) if not (members and members <= arrivals[k])]
            current = open_steps[0] if open_steps else (done[-1] + 1 if done else 0)
            waited = sorted(members - arrivals.get(current, set())) if current in arrivals else []
            out.append(
                {
                    "task": task,
                    "members": sorted(members),
                    "steps_total": self.task_steps.get(task),
                    "steps_done": len(done),
                    "current_step": current,
                    "arrived": sorted(arrivals.get(current, set())),
                    "waiting_for": waited,
                }
            )
        return out

    def _energy(self, u: UavView) -> dict:
        """Predicted and flown energy, and the battery percent predicted at landing.

        The pack's usable energy is the configured capacity or, without one, measured: the
        energy flown so far over the percent it took (once at least 2 % went).
        """
        pred = None
        if self.plan:
            for r in self.plan.routes:
                if r.uav == u.id:
                    pred = r.energy_j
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
        return {
            "predicted_j": pred,
            "flown_j": round(u.energy_flown_j, 1),
            "left_at_landing_pct": left,
            "capacity_j": round(cap, 0) if cap else None,
            "capacity_measured": measured,
        }

    def to_json(self) -> dict:
        """The whole view, as the page and ``GET /api/state`` see it."""
        with self._lock:
            now = self._clock()
            links = self.links(now)
            quality: dict[str, float] = {}
            for (
                link
            ) in links:  # a UAV's link quality: its best link (to stay connected it needs one)
                for k in ("a", "b"):
                    quality[link[k]] = max(quality.get(link[k], 0.0), link["quality"])
            uavs = []
            for u in sorted(self.uavs.values(), key=lambda x: x.id):
                s = u.status
                lost = u.lost_reason(now, self.config.stale_s)
                vx, vy, vz = _f(s.get("vx")), _f(s.get("vy")), _f(s.get("vz"))  # east, north, up
                uavs.append(
                    {
                        "id": u.id,
                        **{k: _clean(s.get(k)) for k in STATUS_FIELDS},
                        "east": _r(u.enu[0]) if u.enu else None,
                        "north": _r(u.enu[1]) if u.enu else None,
                        "up": _r(u.enu[2]) if u.enu else None,
                        "speed": round(math.hypot(vx, vy), 2),
                        "climb": round(vz, 2),
                        "lost": lost is not None,
                        "lost_reason": lost,
                        "alive": u.alive,
                        "age_s": round(now - u.last_valid, 2) if u.last_valid else None,
                        "bad_payloads": u.bad_payloads,
                        "link_quality": quality.get(u.id),
                        "ground_link": _ground_link(u.pings),
                        "trail": list(u.trail),
                        "energy": self._energy(u),
                        "energy_series": list(u.energy_series),
                    }
                )
            plan = self.plan.to_json() if self.plan else None
            return {
                "wall_time": self._wall(),
                "origin": self.frame.origin.as_dict() if self.frame else None,
                "comm_range_m": self.comm_range(),
                "uavs": uavs,
                "links": links,
                "graph": self.graph_outlook(now),
                "plan": plan,
                "plan_elapsed_s": round(now - self.plan_started, 1)
                if self.plan_started is not None
                else None,
                "visited": sorted(self.visited),
                "steps": self.step_progress(),
                "events": [e.__dict__ for e in list(self.events)[-200:]],
                "acks": [a.__dict__ for a in list(self.acks)[-30:]],
                "task_errors": self.task_errors,
                "gui": self.gui,
                "counters": dict(self.counters),
                "tiles_url": self.tiles_url,
            }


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


def _r(x: float) -> float:
    return round(float(x), 2)


def _clean(v: Any) -> Any:
    """JSON-safe: NaN and infinities become null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
