"""From timed routes to trajectories a fleet can fly together: one time warp, rounded corners.

A plan's routes turn instantly at their waypoints and change speed in a step; a multirotor cannot:
at 1 m/s^2 a 90 degree turn at 4 m/s takes six seconds and passes metres from the corner. Flown
as they are, the UAVs fall behind their timelines at every corner, each by its own amount, and the
formation the plan verified comes apart. :func:`flyable` turns the routes into trajectories that
the vehicles can follow and that keep the plan's formation:

1. **One time warp for the whole fleet.** The fleet flies the plan at a rate ``rho`` (plan seconds
   per second, at most 1) that is the same for every UAV at every instant, so the UAVs' positions
   relative to each other are the plan's own at every instant: what the plan verified still holds,
   only later. ``rho`` starts and ends at 0 (the fleet starts and stops together), falls where a
   UAV must turn more sharply than its acceleration allows within ``max_deviation_m`` of the corner
   (a velocity change ``dv`` rounded at acceleration ``a`` passes ``dv^2 / 8a`` from the corner, so
   the fleet slows until ``rho |dv| <= sqrt(8 a d)``), and changes no faster than ``a`` lets the
   fastest UAV follow.
2. **Rounded corners.** Each warped route is smoothed by a moving average of width
   ``sqrt(8 a d) / a`` seconds, which turns every remaining velocity step into a ramp at ``a``
   passing within ``d`` of its corner, with the timing kept (the average is symmetric). Where
   corners close together still ask for more than ``a``, the warp slows there too, until none do.

The result is dense timed routes (``[t, x, y]`` every ``dt_s``), checked for connectivity exactly
like any plan (:func:`couav.plan.verifier.check_connectivity`), for the agents to fly against the
fleet's clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from couav.errors import Problem, ValidationError, number_or_problem
from couav.plan.routes import Route, TimedRoutes
from couav.plan.verifier import connected_throughout

PLAN_STEP_S = 0.02  # plan-time grid of the warp
MIN_SPEED = 0.1  # m/s: below this the fleet's fastest UAV does not limit how fast the warp changes
REFINE = 8  # passes that slow the warp where the smoothed trajectories still ask too much
ACCEL_SPAN_S = 0.5  # the trajectories' acceleration is judged over this span


@dataclass(frozen=True)
class FlightLimits:
    """What the trajectories may ask of the vehicles (SI units)."""

    accel_mps2: float  # a share of the vehicles' horizontal acceleration (the rest for tracking)
    max_deviation_m: float = 1.0  # how far a rounded corner may pass from the planned one
    dt_s: float = 0.25  # spacing of the trajectories' points
    target_deviation_m: float | None = None  # at a corner on a target, when it must pass closer
    target_radius_m: float = 0.5  # a corner within this of a target is on it

    def __post_init__(self) -> None:
        problems: list[Problem] = []
        number_or_problem(self.accel_mps2, "accel_mps2", problems, lo=0, lo_open=True, hi=50)
        number_or_problem(
            self.max_deviation_m, "max_deviation_m", problems, lo=0, lo_open=True, hi=100
        )
        number_or_problem(self.dt_s, "dt_s", problems, lo=0.01, hi=5)
        if self.target_deviation_m is not None:
            number_or_problem(
                self.target_deviation_m,
                "target_deviation_m",
                problems,
                lo=0,
                lo_open=True,
                hi=self.max_deviation_m,
            )
        number_or_problem(self.target_radius_m, "target_radius_m", problems, lo=0, hi=100)
        if problems:
            raise ValidationError(problems)

    @property
    def corner_dv(self) -> float:
        """The largest velocity change rounded within ``max_deviation_m`` (m/s)."""
        return math.sqrt(8.0 * self.accel_mps2 * self.max_deviation_m)

    @property
    def window_s(self) -> float:
        """The smoothing width (s)."""
        return self.corner_dv / self.accel_mps2


@dataclass(frozen=True, eq=False)
class Trajectories:
    """Flyable trajectories and how they relate to the plan."""

    routes: TimedRoutes  # dense [t, x, y] per UAV on the fleet's clock from the start
    plan_time: np.ndarray  # (K,) plan time at each of ``real_time``
    real_time: np.ndarray  # (K,) the fleet's clock, s
    plan_duration_s: float
    max_deviation_m: float  # farthest any trajectory passes from its warped route
    max_accel_mps2: float  # the largest acceleration any trajectory asks
    # the longest of the routes each flown alone within the same limits: what the vehicle itself
    # costs over the plan's instant turns, apart from what keeping the formation costs
    alone_duration_s: float | None = None

    @property
    def duration_s(self) -> float:
        return float(self.real_time[-1])

    def at_plan_time(self, tau) -> np.ndarray:
        """The fleet's clock when the plan reaches ``tau`` (s)."""
        return np.interp(tau, self.plan_time, self.real_time)


def _segment_velocities(w: np.ndarray) -> np.ndarray:
    """(K-1, 2) the velocity of each segment of one route's ``[t, x, y]`` rows (a wait: 0)."""
    dt = np.diff(w[:, 0])
    step = np.diff(w[:, 1:], axis=0)
    return np.where(dt[:, None] > 1e-12, step / np.maximum(dt, 1e-12)[:, None], 0.0)


def _velocities(routes: TimedRoutes, tau: np.ndarray) -> np.ndarray:
    """(K, m, 2) each UAV's planned velocity on the segment holding each plan time."""
    out = np.zeros((len(tau), len(routes), 2))
    for j, r in enumerate(routes):
        w = r.waypoints
        if len(w) < 2:
            continue
        v = _segment_velocities(w)
        inside = (tau >= w[0, 0]) & (tau < w[-1, 0])
        k = np.clip(np.searchsorted(w[:, 0], tau[inside], side="right") - 1, 0, len(v) - 1)
        out[inside, j] = v[k]
    return out


def _on_targets(w: np.ndarray, targets: np.ndarray, radius: float) -> tuple[np.ndarray, ...]:
    """(row, target) of every row of ``w`` (``[t, x, y]``) within ``radius`` of a target, in
    row then target order."""
    near = cKDTree(targets).query_ball_point(w[:, 1:], radius * (1.0 + 1e-9) + 1e-12)
    rows = np.repeat(np.arange(len(w)), [len(q) for q in near])
    if not len(rows):
        return rows, rows
    cols = np.concatenate([np.sort(q) for q in near if q]).astype(int)
    keep = np.linalg.norm(w[rows, 1:] - targets[cols], axis=1) <= radius
    return rows[keep], cols[keep]


def _corner_caps(
    routes: TimedRoutes, tau: np.ndarray, limits: FlightLimits, targets: np.ndarray | None
) -> np.ndarray:
    """Upper bound of the warp rate at each plan time from every UAV's corners (closer ones on
    targets)."""
    cap = np.ones(len(tau))
    strict = limits.corner_dv * math.sqrt(
        (limits.target_deviation_m or limits.max_deviation_m) / limits.max_deviation_m
    )
    for r in routes:
        w = r.waypoints
        if len(w) < 2:
            continue
        v = _segment_velocities(w)
        # velocity steps at every breakpoint, from rest before the first and to rest after the last
        before = np.vstack([np.zeros(2), v])
        after = np.vstack([v, np.zeros(2)])
        dv = np.linalg.norm(after - before, axis=1)
        on_target = np.zeros(len(w), bool)
        if targets is not None and len(targets) and limits.target_deviation_m is not None:
            on_target[_on_targets(w, targets, limits.target_radius_m)[0]] = True
        allowed = np.where(on_target, strict, limits.corner_dv)
        over = dv > allowed
        k = np.clip(np.searchsorted(tau, w[over, 0]), 0, len(tau) - 1)
        np.minimum.at(cap, k, allowed[over] / dv[over])
    return cap


def _target_visits(routes, tau, targets, limits) -> list[tuple[int, int, np.ndarray]]:
    """(UAV, plan-time index, target) for every waypoint of a route that is on a target."""
    if targets is None or not len(targets) or limits.target_deviation_m is None:
        return []
    out = []
    for j, r in enumerate(routes):
        w = r.waypoints
        rows, cols = _on_targets(w, targets, limits.target_radius_m)
        ks = np.clip(np.searchsorted(tau, w[rows, 0]), 0, len(tau) - 1)
        out += [(j, int(k), targets[q]) for k, q in zip(ks.tolist(), cols.tolist())]
    return out


def _missed_targets(routes, visits, t, tau, smooth, grid, limits) -> list[tuple[int, float]]:
    """(plan-time index, rate factor) where a smoothed trajectory passes a target it visits
    farther than ``target_deviation_m``: slowing there by the factor brings it closer."""
    out = []
    half = limits.window_s
    for j, k, q in visits:
        tc = t[k]
        lo = np.searchsorted(grid, tc - half, side="left")  # the grid (sorted) within half
        hi = np.searchsorted(grid, tc + half, side="right")
        if hi <= lo:
            continue
        gap = float(np.linalg.norm(smooth[lo:hi, j] - q, axis=1).min())
        want = limits.target_deviation_m
        if gap > 1.05 * want:
            out.append((k, max(min(want / gap, 0.95), 0.3)))
    return out


def _profile(cap: np.ndarray, fastest: np.ndarray, limits: FlightLimits) -> np.ndarray:
    """The largest warp rate under ``cap`` that starts and ends at 0 and changes no faster than the
    acceleration lets the fastest UAV follow: d(rho^2)/dtau <= 2 a / speed."""
    n = len(cap)
    rho2 = np.minimum(cap, 1.0) ** 2
    rho2[0] = rho2[-1] = 0.0
    step = 2.0 * limits.accel_mps2 / np.maximum(fastest, MIN_SPEED) * PLAN_STEP_S
    for k in range(1, n):
        rho2[k] = min(rho2[k], rho2[k - 1] + step[k - 1])
    for k in range(n - 2, -1, -1):
        rho2[k] = min(rho2[k], rho2[k + 1] + step[k])
    return np.sqrt(rho2)


def _real_time(tau: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """The fleet's clock at each plan time: the integral of dtau / rho (rho ~ sqrt at the ends)."""
    # rho^2 is linear in tau on each step (the profile's ramps): the exact integral of 1 / rho
    a, b = rho[:-1], rho[1:]
    dt = 2.0 * np.diff(tau) / np.maximum(a + b, 1e-9)
    return np.concatenate([[0.0], np.cumsum(dt)])


def _smooth(p: np.ndarray, width: int) -> np.ndarray:
    """Symmetric moving average over ``width`` samples along axis 0, narrowing toward the ends so
    that it starts and ends exactly where ``p`` does (the fleet is at rest there: the warp starts
    and stops at 0)."""
    n = len(p)
    half = np.minimum(width // 2, np.minimum(np.arange(n), np.arange(n)[::-1]))
    c = np.cumsum(np.concatenate([np.zeros((1,) + p.shape[1:]), p]), axis=0)
    i = np.arange(n)
    return (c[i + half + 1] - c[i - half]) / (2 * half + 1)[(...,) + (None,) * (p.ndim - 1)]


def flyable(
    routes: TimedRoutes, limits: FlightLimits, targets: np.ndarray | None = None
) -> Trajectories:
    """Trajectories for ``routes`` that every vehicle can fly within ``limits`` (module doc); a
    corner on one of ``targets`` ((n, 2) m) passes within ``limits.target_deviation_m`` of it."""
    T = routes.duration_s
    n = max(int(math.ceil(T / PLAN_STEP_S)), 1) + 1
    tau = np.linspace(0.0, T, n)
    vel = _velocities(routes, tau)
    fastest = np.linalg.norm(vel, axis=2).max(axis=1)
    pts = None if targets is None else np.asarray(targets, float).reshape(-1, 2)
    cap = _corner_caps(routes, tau, limits, pts)
    visits = _target_visits(routes, tau, pts, limits)
    fine_dt = min(limits.dt_s, 0.05)
    width = max(int(round(limits.window_s / fine_dt)) | 1, 1)
    for _ in range(REFINE):
        rho = _profile(cap, fastest, limits)
        t = _real_time(tau, rho)
        grid = np.arange(0.0, t[-1] + fine_dt, fine_dt)
        tau_at = np.interp(grid, t, tau)
        warped = routes.positions(tau_at)  # (G, m, 2)
        smooth = _smooth(warped, width)
        # the acceleration the controller sees: second differences over ACCEL_SPAN_S (the grid's own
        # would count the warp's sample-sized kinks, which the vehicle's jerk limit smooths away)
        h = max(int(round(ACCEL_SPAN_S / fine_dt)), 1)
        acc = np.zeros(len(grid))
        if len(grid) > 2 * h:
            a2 = (smooth[2 * h :] - 2 * smooth[h:-h] + smooth[: -2 * h]) / (h * fine_dt) ** 2
            acc[h:-h] = np.linalg.norm(a2, axis=2).max(axis=1)
        over = acc > 1.05 * limits.accel_mps2
        far = _missed_targets(routes, visits, t, tau, smooth, grid, limits)
        if not over.any() and not far:
            break
        # slow the warp where the trajectories still ask too much (by how much they do), or pass
        # a target too far off
        for g in np.flatnonzero(over):
            k = int(np.clip(np.searchsorted(tau, tau_at[g]), 0, n - 1))
            cap[k] = min(cap[k], rho[k] * math.sqrt(limits.accel_mps2 / acc[g]))
        for k, factor in far:
            cap[k] = min(cap[k], rho[k] * factor)
    rows = np.arange(0, len(grid), max(int(round(limits.dt_s / fine_dt)), 1))
    if rows[-1] != len(grid) - 1:
        rows = np.append(rows, len(grid) - 1)
    dense = TimedRoutes(
        tuple(Route(np.column_stack([grid[rows], smooth[rows, j]])) for j in range(len(routes)))
    )
    deviation = float(np.linalg.norm(smooth - warped, axis=2).max()) if len(grid) else 0.0
    return Trajectories(
        dense,
        plan_time=tau_at[rows],
        real_time=grid[rows],
        plan_duration_s=T,
        max_deviation_m=deviation,
        max_accel_mps2=float(acc.max()) if len(acc) else 0.0,
    )


def alone_duration_s(
    routes: TimedRoutes, limits: FlightLimits, targets: np.ndarray | None = None
) -> float:
    """The longest of ``routes`` each made flyable on its own (:func:`flyable` of one route): the
    fleet's trajectories last longer by what flying them together costs, every UAV slowing at
    every UAV's corners."""
    return max(flyable(TimedRoutes((r,)), limits, targets).duration_s for r in routes)


def _without_final_wait(w: np.ndarray, still_m: float = 0.5) -> np.ndarray:
    """A route's rows without the wait at its end: the last rows that stay within ``still_m`` of
    the first of them (a handoff window ends so, a crawl of centimetres for seconds)."""
    k = len(w) - 1
    while k > 0 and np.all(np.linalg.norm(w[k - 1 :, 1:] - w[k - 1, 1:], axis=1) <= still_m):
        k -= 1
    return w[: k + 1]


def with_return(
    routes: TimedRoutes,
    homes,
    speed: float,
    comm_range: float | None = None,
    connectivity: str = "fleet",
) -> TimedRoutes:
    """``routes`` each followed by a straight flight back to its ``homes`` row ((m, 2) m), all
    arriving together: the longest way back at ``speed``, the others slower (as the handoff's
    windows are flown), so the fleet comes home as one, with nobody hovering for the others.

    With ``comm_range``, a route that ends before the others' (or ends waiting, or crawling
    within half a metre, where it stopped: the handoff's routes all end together) sets off home
    at once (slower, to
    arrive with them) instead of hovering at its end until the last one ends, when the fleet stays
    connected so from the moment the first route stops (checked exactly, as a plan is; before it
    both ways fly the routes themselves); otherwise, and without ``comm_range``, it waits.
    """
    h = np.asarray(homes, float).reshape(len(routes), 2)
    T = routes.duration_s
    dist = [float(np.linalg.norm(r.xy[-1] - h[j])) for j, r in enumerate(routes)]
    back = max(dist) / speed
    waiting = []
    for j, r in enumerate(routes):
        rows = [r.waypoints]
        if r.end_time < T:  # a route that ended early waits for the others' end
            rows.append([[T, *r.xy[-1]]])
        rows.append([[T + back, *h[j]]])
        waiting.append(Route(np.vstack(rows)))
    waits = TimedRoutes(tuple(waiting))
    moving = [_without_final_wait(r.waypoints) for r in routes]
    if comm_range is None or all(w[-1, 0] >= T for w in moving):
        return waits
    home_at = max(w[-1, 0] + d / speed for w, d in zip(moving, dist))
    early = TimedRoutes(
        tuple(Route(np.vstack([w, [[home_at, *h[j]]]])) for j, w in enumerate(moving))
    )
    # until the first route stops moving the early way is the routes themselves, as is the
    # waiting way: only what follows differs (a hundred UAVs' schedule is ~100,000 breakpoints)
    t0 = min(float(w[-1, 0]) for w in moving)
    tail = TimedRoutes(
        tuple(Route(np.vstack([[[t0, *r.position(t0)]], r.waypoints[r.times > t0]])) for r in early)
    )
    return early if connected_throughout(tail, comm_range, connectivity) else waits


__all__ = ["FlightLimits", "Trajectories", "alone_duration_s", "flyable", "with_return"]
