"""From timed routes to trajectories a fleet can fly together: time warps, rounded corners.

A plan's routes turn instantly at their waypoints and change speed in a step; a multirotor cannot:
at 1 m/s^2 a 90 degree turn at 4 m/s takes six seconds and passes metres from the corner. Flown
as they are, the UAVs fall behind their timelines at every corner, each by its own amount, and the
formation the plan verified comes apart. :func:`flyable` turns the routes into trajectories that
the vehicles can follow and that keep the plan's formation:

1. **One time warp for the whole fleet.** The fleet flies the plan at a rate ``rho`` (plan seconds
   per second) that is the same for every UAV at every instant, so the UAVs' positions relative
   to each other are the plan's own at every instant: what the plan verified still holds, only
   later. ``rho`` starts and ends at 0 (the fleet starts and stops together), falls where a UAV
   must turn more sharply than its acceleration allows within ``max_deviation_m`` of the corner
   (a velocity change ``dv`` rounded at acceleration ``a`` passes ``dv^2 / 8a`` from the corner, so
   the fleet slows until ``rho |dv| <= sqrt(8 a d)``), and changes no faster than ``a`` lets the
   fastest UAV follow. With ``FlightLimits.speed_max_mps`` the fleet makes up what its corners
   cost: behind the plan's schedule it flies faster than the plan (``rho > 1``, no UAV above that
   speed), closing the lag at ``CATCH_UP_SHARE`` of ``a`` and never ahead of the schedule; without
   it ``rho <= 1`` and every second a corner costs is lost for good.
2. **Rounded corners.** Each warped route is smoothed by a moving average of width
   ``sqrt(8 a d) / a`` seconds, which turns every remaining velocity step into a ramp at ``a``
   passing within ``d`` of its corner, with the timing kept (the average is symmetric). Where
   corners close together still ask for more than ``a``, the warp slows there too, until none do.
3. **Or a warp per UAV, verified** (``flyable(..., comm_range=)``): each UAV keeps to the plan's
   schedule on its own, slowing at its own corners only and catching up after them. The UAVs'
   lags then differ, so the formation is no longer the plan's: the trajectories are checked
   exactly for connectivity (:func:`couav.plan.verifier.check_connectivity`) and the fleet flies
   one warp over every stretch where they are cut. On the demo's plans (handoff relays at the
   edge of the range) that is most of the flight, and the close-up before each stretch costs more
   than the own timing gains: measured in docs/benchmarks.md, "Flight"; the demo flies one warp.

The result is dense timed routes (``[t, x, y]`` every ``dt_s``), for the agents to fly against the
fleet's clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from couav.errors import Problem, ValidationError, number_or_problem
from couav.plan.routes import Route, TimedRoutes
from couav.plan.verifier import check_connectivity, connected_throughout

PLAN_STEP_S = 0.02  # plan-time grid of the warp
MIN_SPEED = 0.1  # m/s: below this a UAV's planned speed does not limit how fast its warp changes
REFINE = 8  # passes that slow the warp where the smoothed trajectories still ask too much
ACCEL_SPAN_S = 0.5  # the trajectories' acceleration is judged over this span
RATE_MAX = 4.0  # plan s per s at most: a planned wait is cut at most this short by a UAV behind
RATE_MIN = 0.05  # plan s per s at least once under way: a UAV ahead of its schedule waits, slowly
CATCH_UP_SHARE = 0.5  # of the acceleration, for closing a lag (the rest for the corners ahead)
SNAP_S = 0.02  # UAVs this close in time (s) and rate are one state in a coupled stretch
MERGE_S = 15.0  # plan s before a coupled stretch in which the UAVs close up to the one behind
COUPLE_PAD_S = 2.0  # plan s either side of a moment out of range that the coupling covers
COUPLE_PASSES = 6  # verifications of coupled stretches before the whole flight is coupled


@dataclass(frozen=True)
class FlightLimits:
    """What the trajectories may ask of the vehicles (SI units)."""

    accel_mps2: float  # a share of the vehicles' horizontal acceleration (the rest for tracking)
    max_deviation_m: float = 1.0  # how far a rounded corner may pass from the planned one
    dt_s: float = 0.25  # spacing of the trajectories' points
    target_deviation_m: float | None = None  # at a corner on a target, when it must pass closer
    target_radius_m: float = 0.5  # a corner within this of a target is on it
    # the fastest a UAV behind its schedule may fly to catch up (within the vehicle's limit);
    # None: never faster than the plan, so that a lag is never made up
    speed_max_mps: float | None = None
    # the slowest cruise a schedule timed by the vehicles (couav.plan.handoff) asks of a UAV that
    # has time to spare before a sync point; it stops there for the rest. Slower, the vehicles
    # crawl below it (0.16-0.26 m/s flown where 0.35 m/s was planned: a hover)
    cruise_min_mps: float = 1.0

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
        if self.speed_max_mps is not None:
            number_or_problem(
                self.speed_max_mps, "speed_max_mps", problems, lo=0, lo_open=True, hi=100
            )
        number_or_problem(
            self.cruise_min_mps, "cruise_min_mps", problems, lo=0, lo_open=True, hi=100
        )
        if problems:
            raise ValidationError(problems)

    @property
    def corner_dv(self) -> float:
        """The largest velocity change rounded within ``max_deviation_m`` (m/s)."""
        return math.sqrt(8.0 * self.accel_mps2 * self.max_deviation_m)

    @property
    def target_corner_dv(self) -> float:
        """The largest velocity step rounded within ``target_deviation_m`` (m/s)."""
        dev = self.target_deviation_m or self.max_deviation_m
        return self.corner_dv * math.sqrt(dev / self.max_deviation_m)

    @property
    def window_s(self) -> float:
        """The smoothing width (s)."""
        return self.corner_dv / self.accel_mps2


@dataclass(frozen=True, eq=False)
class Trajectories:
    """Flyable trajectories and how they relate to the plan."""

    routes: TimedRoutes  # dense [t, x, y] per UAV on the fleet's clock from the start
    plan_time: np.ndarray  # (K, m) each UAV's plan time at each of ``real_time``
    real_time: np.ndarray  # (K,) the fleet's clock, s
    plan_duration_s: float
    max_deviation_m: float  # farthest any trajectory passes from its warped route
    max_accel_mps2: float  # the largest acceleration any trajectory asks
    # the longest of the routes each flown alone within the same limits: what the vehicle itself
    # costs over the plan's instant turns, apart from what keeping the formation costs
    alone_duration_s: float | None = None
    lag_s_max: float = 0.0  # the most any UAV is behind the plan's schedule (s)
    coupled_s: float = 0.0  # plan seconds flown with one warp for the fleet
    # with own timing: whether the exact connectivity check passed at the range asked (None: not
    # asked; one warp keeps the plan's formation, checked where the plan was)
    verified: bool | None = None

    @property
    def duration_s(self) -> float:
        return float(self.real_time[-1])

    def lag_s(self) -> np.ndarray:
        """(K, m) how far each UAV is behind the plan's schedule at each of ``real_time`` (s)."""
        return self.real_time[:, None] - self.plan_time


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
    """(K, m) upper bound of each UAV's warp rate at each plan time from its own corners (closer
    ones on targets)."""
    cap = np.full((len(tau), len(routes)), np.inf)
    strict = limits.target_corner_dv
    for j, r in enumerate(routes):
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
        np.minimum.at(cap[:, j], k, allowed[over] / dv[over])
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


def _missed_targets(visits, t, smooth, grid, limits) -> list[tuple[int, int, float]]:
    """(plan-time index, UAV, rate factor) where a smoothed trajectory passes a target it visits
    farther than ``target_deviation_m``: slowing there by the factor brings it closer."""
    out = []
    half = limits.window_s
    for j, k, q in visits:
        tc = t[k, j]
        lo = np.searchsorted(grid, tc - half, side="left")  # the grid (sorted) within half
        hi = np.searchsorted(grid, tc + half, side="right")
        if hi <= lo:
            continue
        gap = float(np.linalg.norm(smooth[lo:hi, j] - q, axis=1).min())
        want = limits.target_deviation_m
        if gap > 1.05 * want:
            out.append((k, j, max(min(want / gap, 0.95), 0.3)))
    return out


def _timing(
    tau: np.ndarray,
    speed: np.ndarray,
    cap: np.ndarray,
    coupled: np.ndarray,
    limits: FlightLimits,
) -> tuple[np.ndarray, np.ndarray]:
    """Each UAV's clock ``t`` and warp rate ``rho`` (both (K, m)) at each plan time ``tau``.

    A UAV flies at the rate that closes its lag behind the schedule (``t - tau``) at
    ``CATCH_UP_SHARE`` of the acceleration, no faster than ``limits.speed_max_mps`` (rate 1 without
    it) and than its corners ahead let it slow down in time for: d(rho^2)/dtau <= 2 a / speed.
    Where ``coupled``, the fleet flies one warp (every UAV at the same plan time: the plan's own
    formation), under every UAV's corners; in the ``MERGE_S`` before such a stretch the UAVs ahead
    slow to the one furthest behind, and once within ``SNAP_S`` of it they are one state."""
    n, m = speed.shape
    a = limits.accel_mps2
    vmax = limits.speed_max_mps
    if vmax is None:
        hi = np.ones((n, m))
    else:
        hi = np.where(speed > MIN_SPEED, vmax / np.maximum(speed, 1e-9), RATE_MAX)
        hi = np.minimum(hi, RATE_MAX)
    fleet_speed = speed.max(axis=1)
    c = np.minimum(cap, hi)
    c[coupled] = c[coupled].min(axis=1, keepdims=True)
    sp = np.where(coupled[:, None], fleet_speed[:, None], speed)
    dtau = np.diff(tau)
    step = 2.0 * a / np.maximum(sp[:-1], MIN_SPEED) * dtau[:, None]  # (n-1, m)
    step[coupled[:-1]] = step[coupled[:-1]].min(axis=1, keepdims=True)
    c2 = c**2
    c2[0] = c2[-1] = 0.0
    # the fastest each UAV may fly and still slow in time for every cap ahead:
    # back[k] = min over i >= k of c2[i] + sum(step[k:i])
    acc = np.vstack([np.zeros((1, m)), np.cumsum(step, axis=0)])
    back = np.minimum.accumulate((c2 + acc)[::-1], axis=0)[::-1] - acc
    back = np.maximum(back, 0.0)
    back[coupled] = back[coupled].min(axis=1, keepdims=True)
    where = np.flatnonzero(coupled)
    if len(where):
        nxt = where[np.minimum(np.searchsorted(where, np.arange(n)), len(where) - 1)]
        merging = (nxt >= np.arange(n)) & ((tau[nxt] - tau) <= MERGE_S)
    else:
        merging = np.zeros(n, bool)
    hi_l = hi.tolist() if vmax is not None else None
    sp_l, step_l, back_l = sp.tolist(), step.tolist(), back.tolist()
    coupled_l, merging_l, tau_l, dtau_l = coupled.tolist(), merging.tolist(), tau.tolist(), dtau
    ac2 = 2.0 * CATCH_UP_SHARE * a
    t = [0.0] * m
    r2 = [0.0] * m
    t_out = np.zeros((n, m))
    r_out = np.zeros((n, m))
    snapped = False
    for k in range(1, n):
        tk = tau_l[k - 1]
        dk = float(dtau_l[k - 1])
        lags = [tj - tk for tj in t]
        together = coupled_l[k] and snapped
        target = max(lags) if merging_l[k] and not together else 0.0
        for j in range(1 if together else m):
            e = lags[j] - target
            v = max(sp_l[k - 1][j], MIN_SPEED)
            want = 1.0 + math.copysign(math.sqrt(ac2 * abs(e) / v), e)
            top = 1.0 if hi_l is None else hi_l[k][j]
            want = min(max(want, RATE_MIN), top)
            prev = r2[j]
            s = step_l[k - 1][j]
            new = min(max(want * want, prev - s), prev + s, back_l[k][j])
            t[j] += 2.0 * dk / max(math.sqrt(prev) + math.sqrt(new), 1e-9)
            r2[j] = new
        if together:
            t[1:] = [t[0]] * (m - 1)
            r2[1:] = [r2[0]] * (m - 1)
        elif coupled_l[k]:
            lead = max(range(m), key=t.__getitem__)  # the one furthest behind
            if max(t) - min(t) <= SNAP_S and max(r2) - min(r2) <= SNAP_S:
                t = [t[lead]] * m
                r2 = [r2[lead]] * m
                snapped = True
        if not coupled_l[k]:
            snapped = False
        t_out[k] = t
        r_out[k] = r2
    return t_out, np.sqrt(r_out)


def _smooth(p: np.ndarray, width: int) -> np.ndarray:
    """Symmetric moving average over ``width`` samples along axis 0, narrowing toward the ends so
    that it starts and ends exactly where ``p`` does (the fleet is at rest there: the warp starts
    and stops at 0)."""
    n = len(p)
    half = np.minimum(width // 2, np.minimum(np.arange(n), np.arange(n)[::-1]))
    c = np.cumsum(np.concatenate([np.zeros((1,) + p.shape[1:]), p]), axis=0)
    i = np.arange(n)
    return (c[i + half + 1] - c[i - half]) / (2 * half + 1)[(...,) + (None,) * (p.ndim - 1)]


def _trajectories(routes, tau, speed, cap0, coupled, limits, visits) -> Trajectories:
    """One timing (:func:`_timing`), smoothed into trajectories, slowed where they still ask
    too much of the vehicles or pass a target too far off."""
    n, m = len(tau), len(routes)
    cap = cap0.copy()
    fine_dt = min(limits.dt_s, 0.05)
    width = max(int(round(limits.window_s / fine_dt)) | 1, 1)
    h = max(int(round(ACCEL_SPAN_S / fine_dt)), 1)
    for _ in range(REFINE):
        t, rho = _timing(tau, speed, cap, coupled, limits)
        grid = np.arange(0.0, t[-1].max() + fine_dt, fine_dt)
        tau_at = np.column_stack([np.interp(grid, t[:, j], tau) for j in range(m)])
        warped = np.stack([r.position(tau_at[:, j]) for j, r in enumerate(routes)], axis=1)
        smooth = _smooth(warped, width)
        # the acceleration the controller sees: second differences over ACCEL_SPAN_S (the grid's own
        # would count the warp's sample-sized kinks, which the vehicle's jerk limit smooths away)
        acc = np.zeros((len(grid), m))
        if len(grid) > 2 * h:
            a2 = (smooth[2 * h :] - 2 * smooth[h:-h] + smooth[: -2 * h]) / (h * fine_dt) ** 2
            acc[h:-h] = np.linalg.norm(a2, axis=2)
        over = acc > 1.05 * limits.accel_mps2
        far = _missed_targets(visits, t, smooth, grid, limits)
        if not over.any() and not far:
            break
        # slow the warp where the trajectories still ask too much (by how much they do), or pass
        # a target too far off
        g, j = np.nonzero(over)
        k = np.clip(np.searchsorted(tau, tau_at[g, j]), 0, n - 1)
        np.minimum.at(cap, (k, j), rho[k, j] * np.sqrt(limits.accel_mps2 / acc[g, j]))
        for k, j, factor in far:
            cap[k, j] = min(cap[k, j], rho[k, j] * factor)
    rows = np.arange(0, len(grid), max(int(round(limits.dt_s / fine_dt)), 1))
    if rows[-1] != len(grid) - 1:
        rows = np.append(rows, len(grid) - 1)
    # each trajectory ends where its UAV comes to rest (the smoothing's half width after its warp
    # ends), not when the last of the fleet does
    ends = np.searchsorted(grid[rows], t[-1] + (width // 2 + 1) * fine_dt)
    dense = TimedRoutes(
        tuple(
            Route(np.column_stack([grid[rows], smooth[rows, j]])[: max(ends[j], 1) + 1])
            for j in range(m)
        )
    )
    deviation = float(np.linalg.norm(smooth - warped, axis=2).max()) if len(grid) else 0.0
    lag = grid[rows][:, None] - tau_at[rows]
    return Trajectories(
        dense,
        plan_time=tau_at[rows],
        real_time=grid[rows],
        plan_duration_s=float(tau[-1]),
        max_deviation_m=deviation,
        max_accel_mps2=float(acc.max()) if acc.size else 0.0,
        lag_s_max=float(lag.max()) if lag.size else 0.0,
        coupled_s=float(np.count_nonzero(coupled) * PLAN_STEP_S),
    )


def flyable(
    routes: TimedRoutes,
    limits: FlightLimits,
    targets: np.ndarray | None = None,
    *,
    comm_range: float | None = None,
    connectivity: str = "fleet",
) -> Trajectories:
    """Trajectories for ``routes`` that every vehicle can fly within ``limits`` (module doc); a
    corner on one of ``targets`` ((n, 2) m) passes within ``limits.target_deviation_m`` of it.

    Without ``comm_range``, one warp for the fleet. With it, each UAV keeps to the plan's schedule
    on its own (its own corners, catching up within ``limits.speed_max_mps``), checked exactly for
    connectivity at ``comm_range``; where the check finds the fleet cut, the fleet flies one warp
    over that stretch, and if that still does not verify after ``COUPLE_PASSES``, over the whole
    flight (``verified`` says whether the last one passed)."""
    T = routes.duration_s
    n = max(int(math.ceil(T / PLAN_STEP_S)), 1) + 1
    tau = np.linspace(0.0, T, n)
    speed = np.linalg.norm(_velocities(routes, tau), axis=2)
    pts = None if targets is None else np.asarray(targets, float).reshape(-1, 2)
    cap0 = _corner_caps(routes, tau, limits, pts)
    visits = _target_visits(routes, tau, pts, limits)
    coupled = np.full(n, comm_range is None or len(routes) == 1)
    for attempt in range(COUPLE_PASSES + 2):
        tj = _trajectories(routes, tau, speed, cap0, coupled, limits, visits)
        if comm_range is None:
            return tj
        cut = check_connectivity(tj.routes, comm_range, connectivity)
        if not cut or coupled.all():
            return replace(tj, verified=not cut)
        if attempt >= COUPLE_PASSES:
            coupled[:] = True
            continue
        for v in cut:
            span = [v.time, v.until if v.until is not None else v.time]
            at = [np.interp(span, tj.real_time, tj.plan_time[:, j]) for j in range(len(routes))]
            lo, hi = min(x[0] for x in at) - COUPLE_PAD_S, max(x[1] for x in at) + COUPLE_PAD_S
            coupled |= (tau >= lo) & (tau <= hi)
    return tj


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
