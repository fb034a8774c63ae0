"""From a plan to flight steps: per-UAV waypoints with times, and where to synchronise.

The planner's routes are synchronised at every station (that is what makes
them checkable). In flight, a barrier at every waypoint costs waiting time;
this module keeps only the barriers that connectivity needs. Between two
sync points every UAV flies its own waypoints without stopping, at its own
constant speed chosen so that all reach the sync point together (the one
with the longest path at nominal speed). A window is accepted only if
the exact connectivity check passes on that unsynchronised motion, so the
flight steps are as safe as the plan. The conversion of ``FlightSteps`` into a
couav task document (couav.swarm) is done there, not here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from couav.plan.problem import PlanningProblem
from couav.plan.routes import Route, TimedRoutes
from couav.plan.verifier import connected_throughout

MAX_WINDOW = 64  # bounds the search cost; a sync every 64 stations at the least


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


def flight_steps(problem: PlanningProblem, routes: TimedRoutes) -> FlightSteps:
    """Waypoints and few sync points (longest windows first) that keep the fleet connected.

    From each sync point the longest window (``MAX_WINDOW`` stations) is tried first; if it fails
    the exact connectivity check, the next sync point is searched by doubling the window until
    one fails, then halving between the last that passed and the first that failed: a handful
    of checks per sync point, not one per station (a check costs its window's breakpoints, one
    per UAV per station, times the pairs near each other). Every window chosen passed the check.
    """
    st = _drop_repeats(common_stations(routes))
    K = len(st)

    def connected(a: int, b: int) -> bool:  # the fleet flies stations a..b unsynchronised
        if b <= a + 1 or problem.n_uavs == 1:
            return True  # one step is the planned lockstep
        trial = _schedule(st[a : b + 1], [0, b - a], problem.speed)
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
    sched = _schedule(st, syncs, problem.speed)
    wps = tuple(np.array(r.waypoints) for r in _schedule(st, list(range(K)), problem.speed))
    return FlightSteps(wps, tuple(syncs), problem.speed, sched, routes.duration_s)
