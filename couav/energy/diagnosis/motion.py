"""The motion a vehicle really flies, measured on a flight record, and the motion causes.

The same statistics are measured on a measured record and on its re-simulation (same estimator,
same commanded path), so an estimator's own bias cancels: a motion parameter is fitted as the
vehicle type's value times the median ratio of measured to re-simulated statistic over the
training flights (a difference, for the dwell). Statistics a flight cannot show (no climb, no
stop) are NaN and left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from couav.energy.metrics import airborne_interval
from couav.energy.model import VehicleType
from couav.energy.model.corner import turn_angle
from couav.records import FlightRecord

# the motion causes: name -> the statistics they are fitted on
MOTION_CAUSES = (
    "cruise_speed",
    "horizontal_accel",
    "vertical_speed",
    "landing",
    "dwell",
    "waypoint_stops",
    "corner_speed",
)
STILL_MPS = 0.3  # slower than this near a stop is standing still
NEAR_STOP_M = 3.0
SLOW_NEAR_M = 5.0  # around a stop, slower than SLOW_MPS counts as the stop's time
SLOW_MPS = 1.0
# the model overshooting the stops by this much more than measured: it brakes otherwise
# (diagnosis.core._braking_to_rest)
OVERSHOOT_M = 0.4
DESCENDING_MPS = 0.3  # descending faster than this: the landing has begun
DIP_SHARE = 0.6  # a speed below this share of cruise, then back up: a stop or a corner
# a corner's time: the time spent within CORNER_NEAR_M (horizontally) of a waypoint flown through
# whose heading changes by more than CORNER_TURN_DEG (docs/energy.md, "The corner speed")
CORNER_NEAR_M = 8.0
CORNER_TURN_DEG = 20.0


@dataclass
class MotionStats:
    """What one flight shows of its motion (NaN: the flight cannot show it)."""

    cruise_mps: float = math.nan  # 95th percentile of the horizontal speed, airborne
    cruise_ratio: float = math.nan  # that / the commanded speed
    accel_h_mps2: float = math.nan  # median acceleration out of a stop (20 % -> 70 % of cruise)
    takeoff_climb_mps: float = math.nan  # median climb speed through the take-off's middle
    climb_mps: float = math.nan  # 90th percentile of climb speed in the mission's climbs
    descent_mps: float = math.nan  # 90th percentile of descent speed in the mission's descents
    land_high_mps: float = math.nan  # median descent speed in the landing's upper part
    land_low_mps: float = math.nan  # and its last metre and a half
    land_slow_alt_m: float = math.nan  # height where the landing slows to its last speed
    stay_s: float = math.nan  # median time slow around a commanded stop, minus its hold
    last_stay_s: float = math.nan  # at the last stop: from arriving to the landing's descent
    overshoot_m: float = math.nan  # median distance past a commanded stop along its leg, slow
    corner_mps: float = math.nan  # upper quartile of the slowest speed at waypoints passed
    corner_s: float = math.nan  # median time within CORNER_NEAR_M of a corner flown through
    moving_s: float = math.nan  # time moving faster than SLOW_MPS between take-off and landing
    airborne_s: float = math.nan  # take-off to touch-down
    slow_s: float = math.nan  # time slower than SLOW_MPS between take-off and landing
    stops: int = 0  # commanded stops (holds, the last waypoint, every one when stopping)


def _series(r: FlightRecord):
    p = r.local_position()
    ok = np.all(np.isfinite(p), axis=1)
    t = r.t[ok]
    p = p[ok]
    if all(c in r for c in ("vx", "vy", "vz")):
        v = np.column_stack([r[c][ok] for c in ("vx", "vy", "vz")])
        if not np.all(np.isfinite(v)):
            v = None
    else:
        v = None
    if v is None:
        v = np.gradient(p, t, axis=0) if len(t) > 2 else np.zeros_like(p)
    return t, p, v


def _smooth(x: np.ndarray, t: np.ndarray, seconds: float) -> np.ndarray:
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    n = max(1, int(round(seconds / max(dt, 1e-3))))
    if n <= 1 or len(x) < n:
        return x
    k = np.ones(n) / n
    return np.convolve(np.pad(x, (n // 2, n - 1 - n // 2), mode="edge"), k, mode="valid")


def measure(r: FlightRecord, mission) -> MotionStats:
    """The motion statistics of record ``r`` flying ``mission`` (its commanded path, as the
    re-simulation flies it: ``couav.energy.calibration.resim.mission_from_commanded``)."""
    s = MotionStats()
    t, p, v = _series(r)
    if len(t) < 10:
        return s
    t0, t1 = airborne_interval(r)
    air = (t >= t0) & (t <= t1)
    if air.sum() < 10:
        return s
    h = _smooth(np.hypot(v[:, 0], v[:, 1]), t, 1.0)
    vz = _smooth(v[:, 2], t, 1.0)
    idx = np.flatnonzero(air)
    third = max(1, len(p) // 3)
    ground0 = float(np.percentile(p[:third, 2], 2))
    ground1 = float(np.percentile(p[-third:, 2], 2))
    z0 = p[:, 2] - ground0
    z1 = p[:, 2] - ground1
    cmd = mission.speed_mps
    s.cruise_mps = float(np.percentile(h[air], 95))
    s.airborne_s = float(t1 - t0)
    if cmd:
        s.cruise_ratio = s.cruise_mps / cmd
    wps = np.array(mission.waypoints, float)
    # the mission is between the first and the last horizontal movement: before it the take-off,
    # after it the landing
    moving = idx[h[idx] > SLOW_MPS]
    if len(moving) < 2:
        return s
    k1, k2 = moving[0], moving[-1]
    up = idx[idx <= k1]
    top = float(np.max(z0[up])) if len(up) else 0.0
    mid = up[(z0[up] > 0.2 * top) & (z0[up] < 0.8 * top)]
    if len(mid) >= 3 and top > 3.0:
        s.takeoff_climb_mps = float(np.median(vz[mid]))
    land = idx[idx >= k2]
    last_h = float(np.max(z1[land])) if len(land) else 0.0
    if last_h > 6.0:
        upper = land[(z1[land] < 0.9 * last_h) & (z1[land] > max(0.5 * last_h, 4.5))]
        if len(upper) >= 3:
            s.land_high_mps = float(np.median(-vz[upper]))
    lower = land[(z1[land] < 1.5) & (z1[land] > 0.3)]
    if len(lower) >= 3:
        s.land_low_mps = float(np.median(-vz[lower]))
    if np.isfinite(s.land_high_mps) and np.isfinite(s.land_low_mps):
        half = 0.5 * (s.land_high_mps + s.land_low_mps)
        slow = land[(-vz[land] < half) & (z1[land] > 0.3) & (z1[land] < 0.9 * last_h)]
        if len(slow) and s.land_high_mps > 1.3 * s.land_low_mps:
            s.land_slow_alt_m = float(z1[slow[0]])
    # the mission between take-off and landing
    mis = idx[(idx > k1) & (idx < k2)]
    if len(mis) > 10:
        dt = np.diff(t, append=t[-1])
        s.moving_s = float(np.sum(dt[mis][h[mis] > SLOW_MPS]))
        s.slow_s = float(t[k2] - t[k1]) - s.moving_s
        up = mis[vz[mis] > 0.4]
        dn = mis[vz[mis] < -0.4]
        if len(up) * float(np.median(np.diff(t))) > 3.0:
            s.climb_mps = float(np.percentile(vz[up], 90))
        if len(dn) * float(np.median(np.diff(t))) > 3.0:
            s.descent_mps = float(np.percentile(-vz[dn], 90))
        s.accel_h_mps2 = _accel_out_of_stops(t[mis], h[mis], s.cruise_mps)
        holds = np.array(mission.hold_s or [0.0] * len(wps), float)
        stop = (holds > 0) | bool(mission.stop_at_waypoints)
        stop[-1] = True
        s.stops = int(stop.sum())
        stays, stopped, past, corner_s = [], [], [], []
        for k, w in enumerate(wps):
            d = np.linalg.norm(p[mis] - w, axis=1)
            near = d < NEAR_STOP_M
            if not near.any():
                continue
            if stop[k] and k == len(wps) - 1:
                continue  # the last stop runs into the landing, which the mission leaves out
            if stop[k]:
                # the time spent slow around the stop (coming in, standing, leaving): what a
                # stop costs beyond its commanded hold
                slow = (d < SLOW_NEAR_M) & (h[mis] < SLOW_MPS)
                stays.append(_longest_run(t[mis], slow) - holds[k])
                came_from = wps[k - 1] if k > 0 else p[mis][0]
                past.append(_past(p[mis][slow], came_from, w))
            elif k < len(wps) - 1:
                stopped.append(float(np.min(h[mis][d < 2 * NEAR_STOP_M])))
                prev = wps[k - 1] if k > 0 else p[mis][0]
                if math.pi - turn_angle(prev, w, wps[k + 1]) > math.radians(CORNER_TURN_DEG):
                    within = np.hypot(*(p[mis, :2] - w[:2]).T) < CORNER_NEAR_M
                    corner_s.append(float(np.sum(dt[mis][within])))
        if stays:
            s.stay_s = float(np.median(stays))
        s.last_stay_s = _last_stay(t, p, h, vz, wps[-1], idx[idx >= k1], holds[-1])
        past = [x for x in past if np.isfinite(x)]
        if not past and len(wps) > 1:
            # a survey's only stop is its last: how far past it the vehicle goes before landing
            after = idx[idx >= k1]
            d = np.linalg.norm(p[after, :2] - wps[-1][:2], axis=1)
            slow = after[(d < SLOW_NEAR_M) & (h[after] < SLOW_MPS) & (vz[after] > -DESCENDING_MPS)]
            past = [x for x in [_past(p[slow], wps[-2], wps[-1])] if np.isfinite(x)]
        if past:
            s.overshoot_m = float(np.median(past))
        if corner_s:
            s.corner_s = float(np.median(corner_s))
        if stopped:
            # the upper quartile: the gentler turns, whose speed the lateral acceleration sets
            # (the sharpest are slowed by what the turn leaves of the leg, alike in any model)
            s.corner_mps = float(np.percentile(stopped, 75))
    return s


# how a corner's time moves with the corner factor, as a power (negative: a turn at a larger
# lateral acceleration is quicker); the model's own moved as factor^-0.045..-0.15 between 0.5 and
# 1.0 on the tests' surveys, and an exponent nearer 0 would let a small ratio run the fit away
CORNER_EXPONENT_BOUNDS = (-0.5, -0.04)


def corner_exponent(base_sims: list[MotionStats], probe_sims: list[MotionStats], f0, f1) -> float:
    """How the corner statistic of the model's re-simulations moves with the corner factor:
    log(statistic at ``f1`` / at ``f0``) / log(f1 / f0), median over the flights, bounded."""
    r = ratio(probe_sims, base_sims, "corner_s")
    lo, hi = CORNER_EXPONENT_BOUNDS
    if not np.isfinite(r) or f1 <= f0:
        return lo
    return float(np.clip(math.log(max(r, 1e-6)) / math.log(f1 / f0), lo, hi))


def _last_stay(t, p, h, vz, w, after, hold) -> float:
    """How long the vehicle stays at the last waypoint beyond its hold: from coming slow within
    NEAR_STOP_M of it to the landing's descent (a survey's only stop; NaN when not shown)."""
    d = np.linalg.norm(p[after, :2] - w[:2], axis=1)
    there = after[(d < NEAR_STOP_M) & (h[after] < SLOW_MPS)]
    if not len(there):
        return math.nan
    down = after[(after > there[0]) & (vz[after] < -DESCENDING_MPS)]
    if not len(down):
        return math.nan
    return float(t[down[0]] - t[there[0]]) - float(hold)


def _past(p: np.ndarray, came_from: np.ndarray, w: np.ndarray) -> float:
    """How far past the stop ``w`` the slow positions ``p`` around it go, along the leg that
    came from ``came_from`` (horizontal; NaN for a leg with no horizontal part)."""
    u = (w - came_from)[:2]
    n = float(np.hypot(*u))
    if n < 1.0 or not len(p):
        return math.nan
    return float(np.max((p[:, :2] - w[:2]) @ (u / n)))


def _longest_run(t: np.ndarray, mask: np.ndarray) -> float:
    best, start = 0.0, None
    for k, m in enumerate(mask):
        if m and start is None:
            start = k
        if (not m or k == len(mask) - 1) and start is not None:
            end = k if m else k - 1
            best = max(best, float(t[end] - t[start]))
            start = None
    return best


def _accel_out_of_stops(t: np.ndarray, h: np.ndarray, cruise: float) -> float:
    """Median acceleration each time the vehicle speeds up again after slowing below
    DIP_SHARE of the cruise speed: out of a standstill from 20 % to 70 % of the cruise speed, out
    of a corner flown through from 20 % to 70 % of the way from its slowest back to cruise (a
    survey flown through its corners never stands still)."""
    if not np.isfinite(cruise) or cruise < 1.0:
        return math.nan
    out = []
    below = h < DIP_SHARE * cruise
    k, n = 0, len(h)
    while k < n:
        if not below[k]:
            k += 1
            continue
        j = k
        while j < n and below[j]:
            j += 1
        if j >= n:
            break
        i = k + int(np.argmin(h[k:j]))
        low = 0.0 if h[i] < STILL_MPS else float(h[i])
        lo, hi = low + 0.2 * (cruise - low), low + 0.7 * (cruise - low)
        a = i + int(np.argmax(h[i:] >= lo)) if np.any(h[i:] >= lo) else n
        b = a + int(np.argmax(h[a:] >= hi)) if a < n and np.any(h[a:] >= hi) else n
        if b < n and t[b] > t[a] and np.all(h[a:b] >= STILL_MPS):
            out.append((h[b] - h[a]) / float(t[b] - t[a]))
        k = max(j, b if b < n else j)
    return float(np.median(out)) if out else math.nan


def ratio(meas: list[MotionStats], sims: list[MotionStats], name: str) -> float:
    """Median of measured / re-simulated statistic over the flights that show it (both sides
    positive: a speed or a time that a flight did not really show is left out)."""
    r = [
        getattr(a, name) / getattr(b, name)
        for a, b in zip(meas, sims)
        if np.isfinite(getattr(a, name))
        and np.isfinite(getattr(b, name))
        and getattr(a, name) > 0
        and getattr(b, name) > 0
    ]
    return float(np.median(r)) if r else math.nan


def difference(meas: list[MotionStats], sims: list[MotionStats], name: str) -> float:
    d = [
        getattr(a, name) - getattr(b, name)
        for a, b in zip(meas, sims)
        if np.isfinite(getattr(a, name)) and np.isfinite(getattr(b, name))
    ]
    return float(np.median(d)) if d else math.nan


def agreement(meas: list[MotionStats], sims: list[MotionStats], name: str, diff=False) -> float:
    """Share of the flights whose statistic is off the re-simulation's in the median's
    direction."""
    pairs = [
        (getattr(a, name), getattr(b, name))
        for a, b in zip(meas, sims)
        if np.isfinite(getattr(a, name)) and np.isfinite(getattr(b, name))
    ]
    if not pairs:
        return 0.0
    d = np.array([a - b for a, b in pairs])
    sign = np.sign(np.median(d))
    return float(np.mean(np.sign(d) == sign)) if sign else 0.0


# how far a statistic must be from the re-simulation's before it is a cause at all (the
# estimators' own spread on flights with nothing hidden is well inside these)
RELEVANT = {
    "cruise_speed": 0.05,
    "leg_time": 0.02,  # the time-moving fallback of cruise_speed
    "horizontal_accel": 0.30,
    "vertical_speed": 0.20,
    "landing": 0.35,
    "dwell": 1.0,  # s
    "waypoint_stops": 0.5,  # the corner speed halved (stops) or doubled (passes)
    # a corner's time 6.5 % off the re-simulation's: on the tests' independent truth turning at
    # couav's own factor it was off by -5.5 % .. +3.7 % (36 trials, docs/energy.md)
    "corner_speed": 0.065,
}
# the statistic each motion cause is measured by (its first, where it has several): how far the
# flights are from the model on it is reported with a cause not tried
STATISTIC = {
    "cruise_speed": "cruise_mps",
    "horizontal_accel": "accel_h_mps2",
    "vertical_speed": "takeoff_climb_mps",
    "landing": "land_high_mps",
    "waypoint_stops": "corner_mps",
    "corner_speed": "corner_s",
}
CORNER_FACTOR_BOUNDS = (0.05, 1.0)  # a turn uses at most the whole acceleration limit sideways


def fit_motion(
    cause: str,
    meas: list[MotionStats],
    sims: list[MotionStats],
    base: VehicleType,
    current: dict,
    speed_factor: float,
    corner_exp: float = CORNER_EXPONENT_BOUNDS[0],
) -> tuple[dict, float, dict] | None:
    """The vehicle-type overrides ``cause`` fits on these flights, the share of flights that
    agree, and the parameters as reported; None when the flights do not show it or it is within
    the estimators' own spread of the model's motion."""
    lim, mo = base.limits, base.motion
    get = lambda path, default: current.get(path, default)  # noqa: E731
    if cause == "cruise_speed":
        r = ratio(meas, sims, "cruise_mps")
        stat = "cruise_mps"
        if not np.isfinite(r) or abs(r - 1) < RELEVANT[cause]:
            # the top speed is right, but the legs still take longer (or shorter) than the model
            # flies them: the speed the vehicle keeps over its legs is what is off
            r = 1.0 / ratio(meas, sims, "moving_s")
            stat = "moving_s"
            if not np.isfinite(r) or abs(r - 1) < RELEVANT["leg_time"]:
                return None
        f = float(np.clip(speed_factor * r, 0.3, 1.5))
        return (
            {"motion.cruise_speed_factor": f},
            agreement(meas, sims, stat),
            {"cruise_speed_factor": f, "from": "top speed" if stat == "cruise_mps" else "leg time"},
        )
    if cause == "horizontal_accel":
        r = ratio(meas, sims, "accel_h_mps2")
        if not np.isfinite(r) or abs(math.log(r)) < math.log(1 + RELEVANT[cause]):
            return None
        a = float(np.clip(get("limits.accel_h_mps2", lim.accel_h_mps2) * r, 0.2, 15.0))
        return (
            {"limits.accel_h_mps2": a},
            agreement(meas, sims, "accel_h_mps2"),
            {"accel_h_mps2": a},
        )
    if cause == "vertical_speed":
        over, params, agree = {}, {}, []
        for stat, path, key in (
            ("takeoff_climb_mps", "limits.speed_up_mps", "speed_up_mps"),
            ("descent_mps", "limits.speed_down_mps", "speed_down_mps"),
        ):
            r = ratio(meas, sims, stat)
            if stat == "takeoff_climb_mps" and np.isfinite(ratio(meas, sims, "climb_mps")):
                r = float(np.nanmedian([r, ratio(meas, sims, "climb_mps")]))
            if np.isfinite(r) and abs(math.log(r)) >= math.log(1 + RELEVANT[cause]):
                default = lim.speed_up_mps if key == "speed_up_mps" else lim.speed_down_mps
                v = float(np.clip(get(path, default) * r, 0.2, 20.0))
                over[path] = v
                params[key] = v
                agree.append(agreement(meas, sims, stat))
        if not over:
            return None
        if "limits.speed_up_mps" in over:
            over["motion.takeoff_speed_mps"] = None  # the take-off climbs at the climb speed
        return over, float(np.min(agree)), params
    if cause == "landing":
        # either part of the landing off (its upper part, or its last metre and a half)
        rs = [ratio(meas, sims, k) for k in ("land_high_mps", "land_low_mps")]
        rs = [r for r in rs if np.isfinite(r) and r > 0]
        if not rs or max(abs(math.log(r)) for r in rs) < math.log(1 + RELEVANT[cause]):
            return None

        # a steady descent's speed is measured without bias: the landing is taken as measured,
        # fast down to where it slowed (to the ground when it never did)
        def med(k, default):
            v = [getattr(m, k) for m in meas if np.isfinite(getattr(m, k))]
            return float(np.median(v)) if v else default

        high = float(np.clip(med("land_high_mps", lim.land_speed_mps), 0.1, 10.0))
        low_v = float(np.clip(med("land_low_mps", lim.land_speed_mps), 0.1, 10.0))
        alts = [m.land_slow_alt_m for m in meas if np.isfinite(m.land_slow_alt_m)]
        low = float(np.clip(np.median(alts), 0.5, 50.0)) if len(alts) > len(meas) / 2 else 0.0
        over = {
            "motion.land_speed_high_mps": high,
            "motion.land_alt_low_m": low,
            "limits.land_speed_mps": low_v,
        }
        agree = max(agreement(meas, sims, k) for k in ("land_high_mps", "land_low_mps"))
        return (
            over,
            agree,
            {"land_speed_high_mps": high, "land_alt_low_m": low, "land_speed_mps": low_v},
        )
    if cause == "dwell":
        d = difference(meas, sims, "stay_s")
        if not np.isfinite(d):
            # no stop before the last (a survey flown through): what the last one shows, taken
            # as measured (the time missed per stop would put the whole flight's on one stop)
            d = difference(meas, sims, "last_stay_s")
            if not np.isfinite(d) or d < RELEVANT[cause]:
                return None
            dwell = float(min(get("motion.dwell_s", mo.dwell_s) + d, 600.0))
            return (
                {"motion.dwell_s": dwell},
                agreement(meas, sims, "last_stay_s"),
                {"dwell_s": dwell, "from": "last stop"},
            )
        if d < RELEVANT[cause]:
            return None
        # how long: every second of dwell adds a second per stop to a flight, so the flying time
        # the re-simulation misses per stop measures it without the shape of one stop in it
        # (which differs between a vehicle and the model even with no dwell at all); it also
        # takes whatever else the re-simulation misses of the time, shared over the stops
        per_stop = [
            (a.airborne_s - b.airborne_s) / a.stops
            for a, b in zip(meas, sims)
            if a.stops and np.isfinite(a.airborne_s) and np.isfinite(b.airborne_s)
        ]
        if per_stop:
            d = float(np.clip(np.median(per_stop), 0.0, 3.0 * d))
        dwell = float(min(get("motion.dwell_s", mo.dwell_s) + d, 600.0))
        return {"motion.dwell_s": dwell}, agreement(meas, sims, "stay_s"), {"dwell_s": dwell}
    if cause == "waypoint_stops":
        r = ratio(meas, sims, "corner_mps")
        if not np.isfinite(r) or abs(math.log(max(r, 1e-3))) < math.log(1 / RELEVANT[cause]):
            return None
        through = bool(r > 1)
        return (
            {"motion.pass_through": through},
            agreement(meas, sims, "corner_mps"),
            {"pass_through": through},
        )
    if cause == "corner_speed":
        return _fit_corner_speed(meas, sims, base, get, corner_exp)
    raise ValueError(cause)


def _fit_corner_speed(meas, sims, base: VehicleType, get, exponent: float):
    """The speed a vehicle keeps through the corners it flies through, from its lateral
    acceleration: ``motion.corner_accel_factor`` (PX4's MPC_XY_TRAJ_P), which the flight model's
    corner rule (``couav.energy.model.corner``) flies. Measured by the time a corner takes (within
    CORNER_NEAR_M of it: its braking, turn and speeding up again, which any two models of a
    trapezoidal approach share, where the slowest speed is where they differ most); that time moves
    as factor^exponent, the exponent measured on the model itself (``corner_exponent``): the
    factor times the measured / re-simulated ratio^(1 / exponent). Corners must show on more than
    half of the flights."""
    shown = [np.isfinite(a.corner_s) and np.isfinite(b.corner_s) for a, b in zip(meas, sims)]
    r = ratio(meas, sims, "corner_s")
    if sum(shown) <= len(meas) / 2 or not np.isfinite(r):
        return None
    if abs(math.log(max(r, 1e-3))) < math.log(1 / (1 - RELEVANT["corner_speed"])):
        return None
    lo, hi = CORNER_FACTOR_BOUNDS
    f0 = get("motion.corner_accel_factor", base.motion.corner_accel_factor)
    f = float(np.clip(f0 * r ** (1.0 / exponent), lo, hi))

    def med(stats):
        return float(np.median([x.corner_s for x in stats if np.isfinite(x.corner_s)]))

    return (
        {"motion.corner_accel_factor": f},
        agreement(meas, sims, "corner_s"),
        {"corner_accel_factor": f, "corner_s_measured": med(meas), "corner_s_model": med(sims)},
    )


__all__ = [
    "MotionStats",
    "MOTION_CAUSES",
    "measure",
    "fit_motion",
    "corner_exponent",
    "RELEVANT",
    "STATISTIC",
    "ratio",
]
