"""From a plan to flight steps: per-UAV waypoints with times, and where to synchronise.

The planner's routes are synchronised at every station (that is what makes
them checkable). In flight, a barrier at every waypoint costs waiting time;
this module keeps only the barriers that connectivity needs. Between two
sync points every UAV flies its own waypoints without stopping, all reaching
the sync point together. A window is accepted only if the exact connectivity
check passes on that unsynchronised motion, so the flight steps are as safe
as the plan. The conversion of ``FlightSteps`` into a couav task document
(couav.swarm) is done there, not here.

How a UAV is timed inside a window: without vehicle limits, at its own
constant speed (the longest path at nominal speed, the others slower), as if
a vehicle turned instantly: a schedule no multirotor flies, so
``couav.plan.trajectory.flyable`` slowed the whole fleet at every UAV's
corners (1.29-1.39 x that schedule on the demo's plans). With
``FlightLimits``, with the vehicle's own motion: each UAV's stations flown
alone as ``flyable`` flies them (its acceleration, its corners rounded,
closer on targets), slowed so that all reach the sync point together (the
slowest as it is). That schedule is one the vehicles can fly; the
connectivity check runs on it, sampled densely (``PROFILE_DT_S``).

A UAV's slack in a window is not spread as a crawl: it flies a cruise that
fills the window (its corners as slow as they were), no slower than
``FlightLimits.cruise_min_mps``, and stands at the sync point for what that
leaves. Stretched uniformly, a short leg beside a long one was flown at
0.3-0.4 m/s for seconds, which the vehicles flew at 0.13-0.26 m/s: a hover
that no plan asked. A one-station window whose own timings cut the
fleet is flown in lockstep, but a UAV that would crawl there cruises and stands
too, where the fleet stays connected so (``CRAWLERS_AFTER_STAND``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from couav.plan.problem import PlanningProblem
from couav.plan.routes import Route, TimedRoutes
from couav.plan.trajectory import FlightLimits, flyable
from couav.plan.verifier import connected_throughout

MAX_WINDOW = 64  # bounds the search cost; a sync every 64 stations at the least
# the timed schedule's samples: between two the motion is straight with a speed changing at most
# at the trajectories' acceleration a, so the piecewise-linear route through them is off it by at
# most a dt^2 / 8 along its path (1.0 cm at 0.9 m/s^2), two UAVs' distance by twice that
PROFILE_DT_S = 0.3
# where a UAV of a window flown in lockstep would crawl, it flies at the cruise floor instead
# and stands the rest, this share of it before: tried in this order, the first that keeps the
# fleet connected flies. After a window that ends standing, standing first (the two stands one,
# the flight into the next window unbroken), else going first: the trajectories' corner
# smoothing (~5 s wide) blurs short stands apart into crawls, which the vehicles fly slower still
CRAWLERS_AFTER_STAND = (1.0, 0.5, 0.0)
CRAWLERS_AFTER_MOTION = (0.0, 0.5, 1.0)


@dataclass(frozen=True, eq=False)
class FlightSteps:
    """Per UAV the ordered waypoints ``[t, x, y]`` (same count for all), and the sync indices.

    ``sync_points`` are waypoint indices (always including the first and the
    last) at which every UAV must arrive before any leaves. ``routes`` is the
    resulting schedule (no waiting between sync points), checked for
    connectivity; ``synchronised_duration_s`` is the plan's fully synchronised
    duration, for comparison.
    """

    waypoints: tuple[np.ndarray, ...]
    sync_points: tuple[int, ...]
    speed: float
    routes: TimedRoutes
    synchronised_duration_s: float
    # the same sync points timed as if a vehicle turned instantly (each UAV at constant speed in
    # a window): what ``routes`` is without vehicle limits, and shorter than anything flown
    instant_duration_s: float
    sync_times_s: tuple[float, ...]  # when the fleet is at each sync point, on ``routes``
    # (K, m) when each UAV is at each of its waypoints on ``routes`` (whose rows may be denser)
    station_times_s: np.ndarray

    @property
    def duration_s(self) -> float:
        return self.routes.duration_s


def common_stations(routes: TimedRoutes) -> np.ndarray:
    """All routes resampled at the union of their breakpoints: (K, m, 2)."""
    return routes.positions(routes.breakpoints())


def _drop_repeats(st: np.ndarray) -> np.ndarray:
    keep = np.ones(len(st), bool)
    keep[1:] = np.abs(np.diff(st, axis=0)).max(axis=(1, 2)) > 1e-12
    return st[keep]


def _schedule(st: np.ndarray, syncs: list[int], speed: float, t0: float = 0.0) -> TimedRoutes:
    """All UAVs leave a sync point together and reach the next one together.

    Within a window each UAV flies its own waypoints at its own constant speed
    (the longest path at nominal speed, the others slower), so nobody waits at
    intermediate waypoints. A one-step window is exactly the planned lockstep.
    """
    times = [np.full((1, st.shape[1]), t0)]
    t = t0
    for a, b in zip(syncs[:-1], syncs[1:]):
        seg = np.linalg.norm(np.diff(st[a : b + 1], axis=0), axis=2)  # (b-a, m)
        total = seg.sum(axis=0)
        T = float(total.max()) / speed
        frac = np.where(
            total > 0,
            np.cumsum(seg, axis=0) / np.where(total > 0, total, 1.0),
            (np.arange(1, b - a + 1) / (b - a))[:, None],
        )
        times.append(t + frac * T)
        t += T
    tt = np.concatenate(times)  # (K, m)
    return TimedRoutes(
        tuple(Route(np.column_stack([tt[:, j], st[: len(tt), j]])) for j in range(st.shape[1]))
    )


def _first_reached(x: np.ndarray, t: np.ndarray, at: np.ndarray) -> np.ndarray:
    """When the non-decreasing samples ``x`` (at times ``t``) first reach each of ``at``."""
    k = np.searchsorted(x, at, side="left").clip(1, len(x) - 1)
    x0, x1 = x[k - 1], x[k]
    f = np.where(x1 > x0, (at - x0) / np.where(x1 > x0, x1 - x0, 1.0), 1.0).clip(0, 1)
    out = t[k - 1] + f * (t[k] - t[k - 1])
    out[at <= x[0]] = t[0]
    return out


class _FlownAlone:
    """One UAV's stations flown alone at the nominal speed, timed as ``flyable`` flies them."""

    def __init__(self, path: np.ndarray, speed: float, limits: FlightLimits, targets) -> None:
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        tp = np.concatenate([[0.0], np.cumsum(seg)]) / speed
        self.speed = speed
        self.route = Route(np.column_stack([tp, path]))
        if tp[-1] <= 0.0:
            self.real = self.plan = np.zeros(1)
            self.times = np.zeros(len(path))
            return
        tj = flyable(TimedRoutes((self.route,)), replace(limits, speed_max_mps=None), targets)
        self.real, self.plan = tj.real_time, tj.plan_time[:, 0]
        # the first moment each station's plan time is reached
        k = np.searchsorted(self.plan, tp, side="left").clip(1, len(self.plan) - 1)
        p0, p1 = self.plan[k - 1], self.plan[k]
        f = np.where(p1 > p0, (tp - p0) / np.where(p1 > p0, p1 - p0, 1.0), 1.0).clip(0, 1)
        self.times = self.real[k - 1] + f * (self.real[k] - self.real[k - 1])
        self.times[0] = 0.0

    def positions(self, t: np.ndarray) -> np.ndarray:
        return self.route.position(np.interp(t, self.real, self.plan))

    def slowed(self, ta: float, tb: float, D: float, cruise_min: float) -> tuple[np.ndarray, ...]:
        """The profile from its time ``ta`` to ``tb`` flown in ``D`` s instead: the times from 0
        and the plan times of its samples. Slowed by a cruise (no sample faster than it, the
        slower ones as they were) that fills ``D``, never below ``cruise_min``: what that leaves
        of ``D`` is a stop at the end."""
        inner = (self.real > ta) & (self.real < tb)
        rt = np.concatenate([[ta], self.real[inner], [tb]])
        pt = np.interp(rt, self.real, self.plan)
        dt = np.diff(rt)
        dx = np.diff(pt) * self.speed  # the path flown in each sample
        s = dx / np.maximum(dt, 1e-12)

        def seconds(v: float) -> np.ndarray:
            return np.where(s > v, dx / v, dt)

        lo, hi = min(cruise_min, float(s.max())), float(s.max())
        if seconds(lo).sum() < D:
            hi = lo
        else:
            for _ in range(40):  # the cruise that fills D, to 1e-12 of the speed range
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if seconds(mid).sum() < D else (mid, hi)
        nt = np.concatenate([[0.0], np.cumsum(seconds(hi))])
        if nt[-1] < D - 1e-9:  # a stop where no cruise fits
            return np.append(nt, D), np.append(pt, pt[-1])
        return nt * (D / nt[-1]), pt


class _Profiled:
    """Each UAV's stations timed by its own motion (:class:`_FlownAlone`), and any window of
    them flown together: every UAV's timing stretched so that all reach the window's last
    station together (the slowest unstretched), sampled every ``PROFILE_DT_S`` on a grid common
    to the fleet with every station among the samples."""

    def __init__(self, st: np.ndarray, speed: float, limits: FlightLimits, targets) -> None:
        self.st = st
        self.cruise_min = limits.cruise_min_mps
        self.profiles = [_FlownAlone(st[:, j], speed, limits, targets) for j in range(st.shape[1])]
        self.times = np.column_stack([p.times for p in self.profiles])  # (K, m)

    def window(
        self, a: int, b: int, t0: float = 0.0, lockstep: bool = False, crawlers: float | None = None
    ) -> tuple[float, list[np.ndarray], np.ndarray]:
        """The window's duration and each UAV's rows ``[t, x, y]`` from ``t0``. ``lockstep`` (a
        one-station window): every UAV at the same fraction of its step at every moment, the
        slowest's (the plan's own formation, which the plan verified), instead of each its own;
        with ``crawlers``, a UAV whose step that would fly slower than ``cruise_min`` flies it at
        that speed instead and stands the rest of the window, ``crawlers`` of it before (0: it
        goes first and waits at the sync point, 1: waits first, 0.5: half and half, around the
        formation's own moment). Last, ``(b - a + 1, m)`` when each UAV is at each station."""
        own = self.times[b] - self.times[a]
        D = float(own.max())
        grid = np.arange(0.0, D, PROFILE_DT_S)
        rows = []
        at = np.zeros((b - a + 1, self.st.shape[1]))
        if lockstep and b == a + 1 and D > 0.0:
            s = int(np.argmax(own))
            p = self.profiles[s].positions(self.times[a, s] + grid)
            step = self.st[b, s] - self.st[a, s]
            frac = np.concatenate([[0.0], (p - self.st[a, s]) @ step / (step @ step), [1.0]])
            t = np.concatenate([[0.0], grid, [D]])
            for j in range(self.st.shape[1]):
                d = self.st[b, j] - self.st[a, j]
                L = float(np.hypot(*d))
                f = frac
                if crawlers is not None and 0.0 < L < self.cruise_min * D:
                    go = crawlers * (D - L / self.cruise_min)
                    f = np.clip((t - go) * self.cruise_min / L, 0.0, 1.0)
                    at[-1, j] = go + L / self.cruise_min - D  # there before the others
                rows.append(np.column_stack([t0 + t, self.st[a, j] + f[:, None] * d]))
            at[-1] += D
            return D, rows, t0 + at
        for j, prof in enumerate(self.profiles):
            if own[j] <= 0.0:
                p = self.st[a, j]
                rows.append(np.array([[t0, *p], [t0 + D, *p]]))
                at[1:, j] = D  # a UAV that does not move in the window is at all its stations
                continue
            nt, pt = prof.slowed(self.times[a, j], self.times[b, j], D, self.cruise_min)
            tv = _first_reached(pt, nt, prof.route.times[a : b + 1])
            tv[-1] = D  # at the sync point with the others (there since tv[-1] if it stops)
            at[:, j] = tv
            pos = prof.route.position(np.interp(grid, nt, pt))
            t = np.concatenate([tv, grid])
            xy = np.vstack([self.st[a : b + 1, j], pos])
            order = np.argsort(t, kind="stable")
            rows.append(np.column_stack([t0 + t[order], xy[order]]))
        return D, rows, t0 + at

    def schedule(self, syncs: list[int], connected) -> tuple[TimedRoutes, list[float], np.ndarray]:
        """The windows between ``syncs`` one after the other, when each sync point is reached and
        each UAV each station; ``connected(a, b)``: whether a one-station window flown with own
        timings keeps the fleet connected (else it is flown in lockstep)."""
        m = self.st.shape[1]
        parts: list[list[np.ndarray]] = [[] for _ in range(m)]
        at = [0.0]
        stations = np.zeros((len(self.st), m))
        stood = False
        for a, b in zip(syncs[:-1], syncs[1:]):
            lockstep, crawlers = b == a + 1 and not connected(a, b), None
            if lockstep:  # the first of these that keeps the fleet connected, else a crawl
                order = CRAWLERS_AFTER_STAND if stood else CRAWLERS_AFTER_MOTION
                crawlers = next((c for c in order if connected(a, b, c)), None)
            # own timing ends standing where there is time to spare, lockstep never
            stood = not lockstep or (crawlers is not None and crawlers < 1.0)
            D, rows, stations[a : b + 1] = self.window(a, b, at[-1], lockstep, crawlers)
            for j in range(m):
                parts[j].append(rows[j] if not parts[j] else rows[j][1:])
            at.append(at[-1] + D)
        if not parts[0]:
            one = tuple(Route(np.array([[0.0, *self.st[0, j]]])) for j in range(m))
            return TimedRoutes(one), at, stations
        return TimedRoutes(tuple(Route(np.vstack(p)) for p in parts)), at, stations


def flight_steps(
    problem: PlanningProblem,
    routes: TimedRoutes,
    limits: FlightLimits | None = None,
) -> FlightSteps:
    """Waypoints and few sync points (longest windows first) that keep the fleet connected.

    From each sync point the longest window (``MAX_WINDOW`` stations) is tried first; if it fails
    the exact connectivity check, the next sync point is searched by doubling the window until
    one fails, then halving between the last that passed and the first that failed: a handful
    of checks per sync point, not one per station (a check costs its window's breakpoints, one
    per UAV per station, times the pairs near each other). Every window chosen passed the check.

    With ``limits``, the UAVs are timed inside a window by their own motion (module doc); a
    one-station window whose own timings would cut the fleet is flown in lockstep at the slowest's
    pace (the planned formation). ``instant_duration_s`` is the same sync points timed as without.
    """
    st = _drop_repeats(common_stations(routes))
    K = len(st)
    profiled = None if limits is None else _Profiled(st, problem.speed, limits, problem.points)

    def connected(a: int, b: int, own: bool = False, crawlers: float | None = None) -> bool:
        """Stations a..b unsynchronised (or, with ``crawlers``, in lockstep but for those)."""
        if problem.n_uavs == 1 or (b <= a + 1 and not own and crawlers is None):
            return True  # one step is the planned lockstep (or, with ``own``, flown so if cut)
        if profiled is None:
            trial = _schedule(st[a : b + 1], [0, b - a], problem.speed)
        else:
            w = profiled.window(a, b, lockstep=crawlers is not None, crawlers=crawlers)
            trial = TimedRoutes(tuple(Route(r) for r in w[1]))
        return connected_throughout(trial, problem.comm_range, problem.connectivity)

    syncs = [0]
    a = 0
    while a < K - 1:
        last = min(a + MAX_WINDOW, K - 1)
        good, step = a + 1, 1
        bad = last + 1
        if connected(a, last):  # a formation that holds needs no search
            good = last
        while good < last:
            e = min(good + step, last)
            if not connected(a, e):
                bad = e
                break
            good, step = e, 2 * step
        while bad - good > 1:
            mid = (good + bad) // 2
            good, bad = (mid, bad) if connected(a, mid) else (good, mid)
        syncs.append(good)
        a = good
    instant = _schedule(st, syncs, problem.speed)
    if profiled is None:
        sched, at = instant, instant[0].times[syncs].tolist()
        stations = np.column_stack([r.times for r in instant])
    else:
        sched, at, stations = profiled.schedule(
            syncs, lambda a, b, c=None: connected(a, b, own=c is None, crawlers=c)
        )
    wps = tuple(np.array(r.waypoints) for r in _schedule(st, list(range(K)), problem.speed))
    return FlightSteps(
        wps,
        tuple(syncs),
        problem.speed,
        sched,
        routes.duration_s,
        instant.duration_s,
        tuple(at),
        stations,
    )
