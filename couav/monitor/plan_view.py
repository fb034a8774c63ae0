"""What the monitor draws of a plan: timed routes, target points, a geofence.

A plan reaches the monitor as a JSON document (from an application over the bus,
from ``couav demo``, or derived from a task file the operator started). This
module is that document's typed, validated form; the planner's own types stay in
``couav.plan`` and are converted with :func:`PlanView.from_plan` when available.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from couav.errors import Problem, ValidationError, number_or_problem
from couav.geo import GeoPoint

MAX_POINTS = 20000  # per document: enough for any real plan, small enough to bound memory


def _num(v: Any, path: str, problems: list[Problem]) -> float:
    """The number, or 0.0 standing in for it once its problem is noted (parsing goes on)."""
    got = number_or_problem(v, path, problems)
    return 0.0 if got is None else got


def _points(raw: Any, path: str, problems: list[Problem], dims: int) -> list[tuple[float, ...]]:
    if not isinstance(raw, list):
        problems.append(Problem(path, "must be a list of points"))
        return []
    if len(raw) > MAX_POINTS:
        problems.append(Problem(path, f"has {len(raw)} points, at most {MAX_POINTS} allowed"))
        return []
    out = []
    for i, p in enumerate(raw):
        if not isinstance(p, (list, tuple)) or len(p) not in (2, 3):
            problems.append(Problem(f"{path}[{i}]", "must be [east, north] or [east, north, up]"))
            continue
        vals = [_num(x, f"{path}[{i}][{j}]", problems) for j, x in enumerate(p)]
        if dims == 3 and len(vals) == 2:
            vals.append(0.0)
        out.append(tuple(vals[:dims]))
    return out


PROGRESS_LEGS = 16  # legs ahead of the current one a UAV's position is matched against
PROGRESS_TIE_M = 1.0  # a planned wait this much farther than the nearest leg is still "here"


@dataclass(frozen=True)
class RouteProgress:
    """A UAV's progress along its timed route: the leg it is on and the planned time reached."""

    leg: int = 0
    s: float = 0.0


@dataclass(frozen=True)
class RouteView:
    """One UAV's planned route in local ENU metres, optionally with planned times (s from start)."""

    uav: str
    points: tuple[tuple[float, float, float], ...]
    times: tuple[float, ...] | None = None
    energy_j: float | None = None  # predicted energy for the whole flight, arming to disarming
    # the prediction's energy drawn (J) when the flight reaches each point (the take-off is in
    # the first), and its seconds from the last point to the end (the way home, the landing):
    # from route_energy(); without them the whole energy is spread over the points' times
    energy_at: tuple[float, ...] | None = None
    end_s: float | None = None

    def position_at(self, t: float) -> tuple[float, float, float] | None:
        """Planned position ``t`` seconds after the start, by linear interpolation; None without
        times."""
        if not self.times or not self.points:
            return None
        ts, ps = self.times, self.points
        if t <= ts[0]:
            return ps[0]
        for i in range(1, len(ts)):
            if t <= ts[i]:
                span = ts[i] - ts[i - 1]
                f = 0.0 if span <= 0 else (t - ts[i - 1]) / span
                a, b = ps[i - 1], ps[i]
                return tuple(a[k] + f * (b[k] - a[k]) for k in range(3))  # type: ignore[return-value]
        return ps[-1]

    def progress(
        self, east: float, north: float, at: RouteProgress, dt: float, radius: float
    ) -> RouteProgress:
        """How far along its timed route a UAV at ``(east, north)`` is, as the planned time of
        the furthest point it reached (never back). Only the next few legs after the one it was
        on are candidates, so a route that crosses itself is not skipped ahead. A planned wait
        (a leg shorter than 0.5 m) advances with the vehicle time ``dt`` spent within ``radius``
        of it, up to its planned end."""
        ts, ps = self.times, self.points
        if not ts or not ps:
            return at
        if len(ps) == 1:
            return RouteProgress(0, max(at.s, ts[0]))
        legs = []  # (distance, leg, fraction along it, a planned wait)
        for j in range(at.leg, min(at.leg + PROGRESS_LEGS, len(ps) - 1)):
            (ax, ay, _), (bx, by, _) = ps[j], ps[j + 1]
            dx, dy = bx - ax, by - ay
            length2 = dx * dx + dy * dy
            wait = length2 < 0.25
            f = 0.0 if wait else min(max(((east - ax) * dx + (north - ay) * dy) / length2, 0), 1)
            legs.append((math.hypot(east - ax - f * dx, north - ay - f * dy), j, f, wait))
        nearest = min(leg[0] for leg in legs)
        # at a corner the legs on either side are as near as the wait there: the wait goes first
        waits = [g for g in legs if g[3] and g[0] <= min(nearest + PROGRESS_TIE_M, radius)]
        d, j, f, wait = waits[0] if waits else min(legs)
        if wait:  # waited for there only while there
            s = min(ts[j + 1], max(at.s, ts[j]) + dt) if d <= radius else ts[j]
        else:
            s = ts[j] + f * (ts[j + 1] - ts[j])
        return RouteProgress(j, max(at.s, s))

    def energy_so_far(self, at: RouteProgress) -> float | None:
        """The predicted energy drawn (J) at ``at`` along the points (no take-off before the
        first, no way home after the last: :meth:`energy_at` covers those)."""
        ts, es = self.times, self.energy_at
        if not ts or es is None or self.energy_j is None:
            if not ts or self.energy_j is None or not self.duration_s:
                return None
            return self.energy_j * min(max((at.s - ts[0]) / self.duration_s, 0.0), 1.0)
        j = min(at.leg, len(ts) - 1)
        if j + 1 >= len(ts):
            return es[-1]
        span = ts[j + 1] - ts[j]
        f = 1.0 if span <= 0 else min(max((at.s - ts[j]) / span, 0.0), 1.0)
        return es[j] + f * (es[j + 1] - es[j])

    @property
    def duration_s(self) -> float | None:
        return (self.times[-1] - self.times[0]) if self.times else None


ROUTE_MATCH_M = 6.0  # a predicted flight passes a route's point within this (corners are cut)


def route_energy(points, track, radius: float = ROUTE_MATCH_M) -> tuple[tuple[float, ...], float]:
    """The predicted energy drawn (J) when a predicted flight reaches each of a route's points,
    and its seconds from the last point to the end of the flight.

    ``track`` is a prediction's flight (``couav.energy.feasibility.UAVVerdict.track``: rows
    ``[t, east, north, up, energy so far, phase]``). Points are matched in order, each at the
    flight's closest pass after the previous one (horizontally; the first after the take-off); a
    point repeated (a planned wait) where the flight leaves it."""
    import numpy as np

    from couav.energy.model.navigator import Phase

    tr = np.asarray(track, float)
    if tr.ndim != 2 or tr.shape[1] < 6 or not len(tr):
        raise ValidationError("a predicted flight is rows [t, east, north, up, energy, phase]")
    t, xy, e, phase = tr[:, 0], tr[:, 1:3], tr[:, 4], tr[:, 5].astype(int)
    flying = np.nonzero(phase > int(Phase.TAKEOFF))[0]
    k = max(int(flying[0]) - 1, 0) if len(flying) else 0  # the top of the climb
    out: list[float] = []
    prev = None
    for p in points:
        here = np.asarray(p[:2], float)
        d = np.linalg.norm(xy[k:] - here, axis=1)
        if prev is not None and np.linalg.norm(here - prev) < 0.5:  # a wait: until it leaves
            out_of_reach = np.nonzero(d > radius)[0]
            k += max(int(out_of_reach[0]) - 1, 0) if len(out_of_reach) else len(d) - 1
        else:
            within = np.nonzero(d <= radius)[0]
            i = int(within[0]) if len(within) else int(np.argmin(d))
            while i + 1 < len(d) and d[i + 1] < d[i]:  # on to the closest pass
                i += 1
            k += i
        out.append(float(e[k]))
        prev = here
    landed = np.nonzero(phase[k:] == int(Phase.LANDED))[0]
    end = k + int(landed[0]) if len(landed) else len(t) - 1
    return tuple(out), float(t[end] - t[k])


@dataclass(frozen=True)
class PlanView:
    name: str = "plan"
    origin: GeoPoint | None = None
    routes: tuple[RouteView, ...] = ()
    targets: tuple[tuple[float, float], ...] = ()
    geofence: tuple[tuple[float, float], ...] = ()  # polygon, ENU metres
    comm_range_m: float | None = None

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "origin": self.origin.as_dict() if self.origin else None,
            "routes": [
                {
                    "uav": r.uav,
                    "points": [list(p) for p in r.points],
                    "times": list(r.times) if r.times else None,
                    "energy_j": r.energy_j,
                    "energy_at": list(r.energy_at) if r.energy_at is not None else None,
                    "end_s": r.end_s,
                }
                for r in self.routes
            ],
            "targets": [list(p) for p in self.targets],
            "geofence": [list(p) for p in self.geofence],
            "comm_range_m": self.comm_range_m,
        }

    @classmethod
    def from_json(cls, d: Mapping) -> PlanView:
        """Validate a plan document; every problem is reported at once with its path."""
        problems: list[Problem] = []
        if not isinstance(d, Mapping):
            raise ValidationError("a plan must be a JSON object")
        name = d.get("name", "plan")
        if not isinstance(name, str) or not 0 < len(name) <= 64:
            problems.append(Problem("name", "must be a string of 1..64 characters"))
            name = "plan"
        origin = None
        if d.get("origin") is not None:
            o = d["origin"]
            try:
                origin = GeoPoint(float(o["lat"]), float(o["lon"]), float(o.get("alt", 0.0)))
            except (TypeError, KeyError, ValueError, ValidationError) as e:
                problems.append(Problem("origin", f"must be {{lat, lon, alt}}: {e}"))
        routes = []
        raw_routes = d.get("routes", [])
        if not isinstance(raw_routes, list):
            problems.append(Problem("routes", "must be a list"))
            raw_routes = []
        for i, r in enumerate(raw_routes):
            p = f"routes[{i}]"
            if not isinstance(r, Mapping):
                problems.append(Problem(p, "must be an object"))
                continue
            uav = r.get("uav")
            if not isinstance(uav, str) or not uav:
                problems.append(Problem(f"{p}.uav", "must be a UAV id"))
                uav = "?"
            pts = _points(r.get("points", []), f"{p}.points", problems, 3)
            times = None
            if r.get("times") is not None:
                raw_t = r["times"]
                if not isinstance(raw_t, list) or len(raw_t) != len(pts):
                    problems.append(Problem(f"{p}.times", "must be a list with one time per point"))
                else:
                    times = tuple(_num(t, f"{p}.times[{j}]", problems) for j, t in enumerate(raw_t))
                    if any(b < a for a, b in zip(times, times[1:])):
                        problems.append(Problem(f"{p}.times", "must not decrease"))
            energy = None
            if r.get("energy_j") is not None:
                energy = _num(r["energy_j"], f"{p}.energy_j", problems)
            energy_at, end_s = _energy_at(r, p, len(pts), times, energy, problems)
            routes.append(
                RouteView(uav, tuple(pts), times, energy, energy_at, end_s)  # type: ignore[arg-type]
            )
        targets = _points(d.get("targets", []), "targets", problems, 2)
        fence = _points(d.get("geofence", []) or [], "geofence", problems, 2)
        if fence and len(fence) < 3:
            problems.append(Problem("geofence", "a polygon needs at least 3 points"))
        rng = d.get("comm_range_m")
        if rng is not None:
            rng = number_or_problem(rng, "comm_range_m", problems, lo=0, lo_open=True)
        if problems:
            raise ValidationError(problems)
        return cls(name, origin, tuple(routes), tuple(targets), tuple(fence), rng)  # type: ignore[arg-type]


def _energy_at(r: Mapping, p: str, n: int, times, energy, problems: list[Problem]):
    """A route's ``energy_at`` and ``end_s``, checked: one rising figure per point, up to the
    route's whole energy, with the times and the whole energy they divide."""
    raw, end = r.get("energy_at"), r.get("end_s")
    if raw is None:
        if end is not None:
            problems.append(Problem(f"{p}.end_s", "comes with energy_at"))
        return None, None
    if not isinstance(raw, list) or len(raw) != n:
        problems.append(Problem(f"{p}.energy_at", "must be a list with one energy per point"))
        return None, None
    es = tuple(_num(x, f"{p}.energy_at[{j}]", problems) for j, x in enumerate(raw))
    if times is None or energy is None:
        problems.append(Problem(f"{p}.energy_at", "needs the route's times and energy_j"))
    elif any(b < a for a, b in zip(es, es[1:])) or es[0] < 0 or es[-1] > energy * (1 + 1e-9):
        problems.append(Problem(f"{p}.energy_at", "must rise from 0 up to energy_j"))
    end_s = None if end is None else number_or_problem(end, f"{p}.end_s", problems, lo=0)
    return es, end_s


def plan_view_from_routes(
    routes,
    targets,
    uav_ids: list[str],
    *,
    alt: float = 0.0,
    name: str = "plan",
    origin: GeoPoint | None = None,
    geofence=(),
    comm_range_m: float | None = None,
    energy_j: list[float] | None = None,
) -> PlanView:
    """A :class:`PlanView` of ``couav.plan`` timed routes (``TimedRoutes``: rows ``[t, x, y]`` per
    UAV).

    ``x, y`` of the planner are east, north metres in the same local frame; ``alt`` is the
    flight altitude above home drawn for every waypoint.
    """
    if len(uav_ids) != len(routes):
        raise ValidationError(f"{len(routes)} routes but {len(uav_ids)} UAV ids", path="uav_ids")
    views = []
    for i, (uav, r) in enumerate(zip(uav_ids, routes)):
        w = r.waypoints
        views.append(
            RouteView(
                uav,
                tuple((float(x), float(y), float(alt)) for _, x, y in w),
                tuple(float(t) for t in w[:, 0]),
                energy_j[i] if energy_j else None,
            )
        )
    return PlanView(
        name=name,
        origin=origin,
        routes=tuple(views),
        targets=tuple((float(p[0]), float(p[1])) for p in targets),
        geofence=tuple((float(p[0]), float(p[1])) for p in geofence),
        comm_range_m=comm_range_m,
    )
