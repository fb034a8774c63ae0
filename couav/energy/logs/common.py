"""Shared pieces of the log readers: warnings, unit scales, and building a flight record.

Every reader turns its messages into a few time series (position, battery, commanded
target, mode, armed) and hands them to :func:`assemble`, so all formats become the
same :class:`~couav.records.FlightRecord` by the same rules.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from couav.errors import ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.records import Battery, Commanded, FlightRecord, RecordMeta


class LogWarning(UserWarning):
    """A log loaded, but something was missing or odd; the message says what was left out."""


def warn(msg: str) -> None:
    warnings.warn(msg, LogWarning, stacklevel=3)


# Unit strings (as FMTU/UNIT/MULT give them, or as a reader knows them) -> factor to SI.
UNIT_TO_SI = {
    "V": 1.0,
    "cV": 1e-2,
    "mV": 1e-3,
    "A": 1.0,
    "cA": 1e-2,
    "mA": 1e-3,
    "m": 1.0,
    "cm": 1e-2,
    "mm": 1e-3,
    "m/s": 1.0,
    "cm/s": 1e-2,
    "mm/s": 1e-3,
    "mAh": 1.0,
    "Ah": 1000.0,  # charge is kept in mAh, as the record's battery is
    "W": 1.0,
    "s": 1.0,
    "ms": 1e-3,
    "us": 1e-6,
    "μs": 1e-6,
}


def si_factor(unit: str, what: str) -> float:
    try:
        return UNIT_TO_SI[unit.strip()]
    except KeyError:
        raise ValidationError(
            f"{what}: unit {unit!r} is not one couav knows how to convert to SI"
        ) from None


@dataclass
class Series:
    """One quantity sampled at its own times (seconds on the vehicle clock)."""

    t: np.ndarray
    values: dict[str, np.ndarray]

    @classmethod
    def empty(cls) -> Series:
        return cls(np.zeros(0), {})

    def __bool__(self) -> bool:
        return len(self.t) > 0

    def window(self, t0: float, t1: float) -> Series:
        m = (self.t >= t0) & (self.t <= t1)
        return Series(self.t[m], {k: v[m] for k, v in self.values.items()})


@dataclass
class LogParts:
    """What a reader found in a log, before it becomes a record."""

    source_name: str
    position_geo: Series  # lat, lon, alt (deg, deg, m AMSL); optional vx, vy, vz
    battery: Series  # voltage (V), current (A) and/or power (W)
    target_local: Series = field(
        default_factory=Series.empty
    )  # tx, ty, tz in ENU from `home`; optional
    # ex, ey, ez: the autopilot's own position estimate
    rel_alt: Series = field(default_factory=Series.empty)  # z: height above home, m
    modes: list[tuple[float, str]] = field(default_factory=list)
    armed_intervals: list[tuple[float, float]] = field(default_factory=list)
    home: GeoPoint | None = None
    mission_geo: list[tuple[float, float, float]] = field(default_factory=list)  # lat, lon, rel alt
    speed_mps: float | None = None
    meta: RecordMeta = field(default_factory=RecordMeta)
    max_gap_s: float = 1.0
    attitude: Series = field(default_factory=Series.empty)  # Roll, Pitch, Yaw (rad); optional


def interp_gapped(
    t_out: np.ndarray, t_in: np.ndarray, v: np.ndarray, max_gap_s: float
) -> np.ndarray:
    """Linear interpolation that leaves NaN outside the samples and across gaps longer than
    max_gap_s."""
    out = np.full(len(t_out), np.nan)
    ok = np.isfinite(v)
    t_in, v = t_in[ok], v[ok]
    if len(t_in) == 0:
        return out
    if len(t_in) == 1:
        out[np.abs(t_out - t_in[0]) <= max_gap_s / 2] = v[0]
        return out
    out = np.interp(t_out, t_in, v, left=np.nan, right=np.nan)
    j = np.searchsorted(t_in, t_out)
    j = np.clip(j, 1, len(t_in) - 1)
    gap = (t_in[j] - t_in[j - 1]) > max_gap_s
    exact = np.isin(t_out, t_in)
    out[gap & ~exact] = np.nan
    return out


STOP_HOLD_MIN_S = (
    0.1  # a stop with no dwell after arrival: still a stop (the model stops where hold > 0)
)


def simplify_3d(points: np.ndarray, tol_m: float) -> np.ndarray:
    """Douglas-Peucker in 3-D (shapely's simplify ignores heights, so a climb's corner would be
    lost)."""
    keep = np.zeros(len(points), bool)
    keep[[0, -1]] = True
    todo = [(0, len(points) - 1)]
    while todo:
        a, b = todo.pop()
        if b - a < 2:
            continue
        d = points[b] - points[a]
        n = float(np.linalg.norm(d))
        rel = points[a + 1 : b] - points[a]
        if n < 1e-9:
            dist = np.linalg.norm(rel, axis=1)
        else:
            dist = np.linalg.norm(np.cross(rel, d / n), axis=1)
        k = int(np.argmax(dist))
        if dist[k] > tol_m:
            m = a + 1 + k
            keep[m] = True
            todo += [(a, m), (m, b)]
    return points[keep]


GRID_S = 0.1


def _target_stops(t: np.ndarray, p: np.ndarray, tol_m: float, still_mps: float, min_still_s: float):
    """The target on a uniform grid, and the [first, last] grid rows of each stretch where it stood
    still."""
    tg = np.arange(t[0], t[-1] + 1e-9, GRID_S)
    P = np.column_stack([np.interp(tg, t, p[:, k]) for k in range(3)])
    if len(tg) < 3:
        return tg, P, []
    still = np.linalg.norm(np.gradient(P, GRID_S, axis=0), axis=1) < still_mps
    stops: list[list[int]] = []
    k = 0
    while k < len(still):
        if not still[k]:
            k += 1
            continue
        j = k
        while j + 1 < len(still) and still[j + 1]:
            j += 1
        if (j - k + 1) * GRID_S >= min_still_s:
            if stops and np.linalg.norm(P[k] - P[stops[-1][1]]) < tol_m:
                stops[-1][1] = j
            else:
                stops.append([k, j])
        k = j + 1
    return tg, P, stops


def reconstruct_waypoints(
    t: np.ndarray,
    target: np.ndarray,
    tol_m: float = 1.0,
    still_mps: float = 0.05,
    min_still_s: float = 0.5,
    position: np.ndarray | None = None,
    radius_m: float = 2.0,
    arrive_mps: float = 0.5,
) -> tuple[list[list[float]], list[float]]:
    """The commanded points of a flight from the position controller's target, and the hold at each.

    An autopilot's target slides along straight legs and stands still at each commanded point
    until the next command, so the commanded points are where the target stood still (in time
    order: a point on a straight line between two others is a stop too, which a corner search
    misses) plus the corners of its path between them (3-D Douglas-Peucker: points passed
    without stopping). The hold at a stop is the time from the vehicle's arrival (within
    ``radius_m`` and slower than ``arrive_mps``, as the flight model counts it) to the target's
    departure; without ``position`` it is the time the target stood still.
    """
    t_rows = np.asarray(t, float)
    ok = np.all(np.isfinite(target), axis=1)
    t, p = t_rows[ok], target[ok]
    if len(p) < 2:
        return ([p[0].tolist()] if len(p) else []), ([0.0] if len(p) else [])
    tg, P, stops = _target_stops(t, p, tol_m, still_mps, min_still_s)
    dt = GRID_S
    if len(tg) < 3:
        return [p[0].tolist(), p[-1].tolist()], [0.0, 0.0]
    pos_ok = False
    if position is not None:
        ok_p = np.all(np.isfinite(position), axis=1)
        pos_ok = ok_p.sum() > 1
        if pos_ok:  # the vehicle on the same grid: where it was, how fast
            X = np.column_stack([np.interp(tg, t_rows[ok_p], position[ok_p, c]) for c in range(3)])
            vel = np.linalg.norm(np.gradient(X, dt, axis=0), axis=1)
    waypoints: list[list[float]] = []
    holds: list[float] = []

    def corners(a: int, b: int) -> None:
        """Points passed without stopping between grid rows a and b (exclusive)."""
        if b - a < 3:
            return
        seg = P[a : b + 1]
        if np.ptp(seg, axis=0).max() < tol_m:
            return
        for c in simplify_3d(seg, tol_m)[1:-1]:
            waypoints.append([float(x) for x in c])
            holds.append(0.0)

    prev = 0
    if not stops or stops[0][0] > 0:
        waypoints.append([float(x) for x in P[0]])
        holds.append(0.0)
    for a, b in stops:
        corners(prev, a)
        c = P[(a + b) // 2]
        hold = (b - a + 1) * dt
        if pos_ok:
            near = (np.linalg.norm(X - c, axis=1) <= radius_m) & (vel <= arrive_mps)
            lo = prev  # since the vehicle left the previous stop
            arrived = np.flatnonzero(near[lo : b + 1])
            hold = (b + 1 - (lo + arrived[0])) * dt if len(arrived) else 0.0
        waypoints.append([float(x) for x in c])
        holds.append(max(float(hold), STOP_HOLD_MIN_S) if a > 0 else float(hold))
        prev = b
    if prev < len(P) - 1:
        corners(prev, len(P) - 1)
        if np.linalg.norm(P[-1] - P[prev]) >= tol_m or not stops:
            waypoints.append([float(x) for x in P[-1]])
            holds.append(0.0)
    return waypoints, holds


def assemble(parts: LogParts, t0: float | None = None, t1: float | None = None) -> FlightRecord:
    """One record from the parts of a log, between vehicle times t0 and t1 (an arming cycle)."""
    name = parts.source_name
    pos = parts.position_geo
    if not pos:
        raise ValidationError(
            f"{name}: the log has no position messages (GPS / global position): "
            "a flight record needs a position"
        )
    lo = pos.t[0] if t0 is None else t0
    hi = pos.t[-1] if t1 is None else t1
    pos = pos.window(lo, hi)
    if len(pos.t) < 2:
        raise ValidationError(
            f"{name}: fewer than two position fixes between t={lo:.1f} s and t={hi:.1f} s"
        )
    bat = parts.battery.window(lo, hi) if parts.battery else parts.battery
    tgt = parts.target_local.window(lo, hi) if parts.target_local else parts.target_local
    rel = parts.rel_alt.window(lo, hi) if parts.rel_alt else parts.rel_alt

    # rows: every position fix and every battery sample
    t_abs = np.unique(np.concatenate([pos.t, bat.t if bat else np.zeros(0)]))
    t_abs = t_abs[(t_abs >= pos.t[0]) & (t_abs <= pos.t[-1])]
    gap = parts.max_gap_s
    home = parts.home or GeoPoint(
        float(pos.values["lat"][0]), float(pos.values["lon"][0]), float(pos.values["alt"][0])
    )
    frame = LocalFrame(home)
    e, n, u = frame.to_enu(pos.values["lat"], pos.values["lon"], pos.values["alt"])
    cols: dict[str, np.ndarray] = {"t": t_abs - t_abs[0]}
    cols["x"] = interp_gapped(t_abs, pos.t, np.asarray(e), gap)
    cols["y"] = interp_gapped(t_abs, pos.t, np.asarray(n), gap)
    if rel:
        cols["z"] = interp_gapped(t_abs, rel.t, rel.values["z"], gap)
    else:
        cols["z"] = interp_gapped(t_abs, pos.t, np.asarray(u), gap)
    for k in ("vx", "vy", "vz"):
        if k in pos.values:
            cols[k] = interp_gapped(t_abs, pos.t, pos.values[k], gap)
    if bat:
        for k in ("voltage", "current", "power"):
            if k in bat.values:
                cols[k] = interp_gapped(t_abs, bat.t, bat.values[k], gap)
    else:
        warn(
            f"{name}: no battery data (voltage/current) in the log: the record has positions only, "
            "and no measured energy"
        )
    if tgt:
        for k in ("tx", "ty", "tz"):
            cols[k] = interp_gapped(t_abs, tgt.t, tgt.values[k], gap)
    if parts.modes:
        mt = np.array([m[0] for m in parts.modes])
        idx = np.searchsorted(mt, t_abs, side="right") - 1
        names = np.array([m[1] for m in parts.modes] + [""], dtype=object)
        cols["mode"] = names[np.where(idx >= 0, idx, -1)]
    if parts.armed_intervals:
        armed = np.zeros(len(t_abs))
        for a, b in parts.armed_intervals:
            armed[(t_abs >= a) & (t_abs <= b)] = 1.0
        cols["armed"] = armed
    dts = np.diff(t_abs)
    if len(dts) and dts.max() > gap:
        warn(
            f"{name}: {int(np.sum(dts > gap))} gap(s) in the log between t={lo:.1f} s and "
            f"t={hi:.1f} s "
            f"(longest {dts.max():.1f} s); no values are invented across them"
        )

    meta = parts.meta
    _measured_wind(parts, lo, hi, t_abs, cols, meta)
    _hover_thrust_demand(rel, t_abs, cols, meta)
    meta.origin = home.as_dict()
    meta.source = meta.source or "converted"
    commanded = None
    if tgt:
        tp = np.column_stack([cols["tx"], cols["ty"], cols["tz"]])
        # arrival at each stop from the autopilot's own position estimate when the log has it: the
        # controller and the commanding agent act on it, and GPS fixes lag it (0.2 s in the field
        # logs)
        if "ex" in tgt.values:
            t_est = tgt.t - t_abs[0]
            xyz = np.column_stack([tgt.values[k] for k in ("ex", "ey", "ez")])
            wps, holds = reconstruct_waypoints(
                t_est, np.column_stack([tgt.values[k] for k in ("tx", "ty", "tz")]), position=xyz
            )
        else:
            xyz = np.column_stack([cols["x"], cols["y"], cols["z"]])
            wps, holds = reconstruct_waypoints(cols["t"], tp, position=xyz)
        commanded = Commanded(parts.speed_mps, wps, holds)
    elif parts.mission_geo:
        la, lo_, al = (np.array(v) for v in zip(*parts.mission_geo))
        me, mn, _ = frame.to_enu(la, lo_, home.alt + al)
        commanded = Commanded(
            parts.speed_mps, [[float(a), float(b), float(c)] for a, b, c in zip(me, mn, al)], None
        )
    else:
        warn(
            f"{name}: no commanded path (no position targets or mission items): the record has "
            "no 'commanded'"
        )
    meta.commanded = commanded
    rec = FlightRecord(cols, meta, name)
    return rec


def _measured_wind(parts: LogParts, lo: float, hi: float, t_abs, cols: dict, meta) -> None:
    """The flight's steady wind from its attitude (logs/wind.py) as the record's measured
    ``wind_x``/``wind_y`` columns, and how it was found in ``meta.extra["wind_from_attitude"]``."""
    from .wind import wind_from_attitude

    att = parts.attitude.window(lo, hi) if parts.attitude else parts.attitude
    if not att or "vx" not in cols or "vy" not in cols:
        return
    z = cols["z"]
    zok = np.isfinite(z)
    if zok.sum() < 10:
        return
    ground = np.nanpercentile(z, 2)
    est = wind_from_attitude(
        cols["t"],
        np.column_stack([cols["vx"], cols["vy"]]),
        np.where(zok, z - ground, 0.0) > 1.0,
        att.t - t_abs[0],
        att.values["Roll"],
        att.values["Pitch"],
        att.values["Yaw"],
    )
    if est is None:
        return
    cols["wind_x"] = np.full(len(cols["t"]), est.east_mps)
    cols["wind_y"] = np.full(len(cols["t"]), est.north_mps)
    meta.extra["wind_from_attitude"] = est.as_dict()


HOVER_MIN_S = 2.0


def _hover_thrust_demand(rel: Series, t_abs, cols: dict, meta) -> None:
    """How hard the motors worked to hold the vehicle still in the air: the mean of throttle x
    voltage^2 over the hover rows (airborne, below 0.4 m/s over the ground and 0.2 m/s vertically)
    in ``meta.extra["hover_thrust_demand"]``.

    A rotor's thrust goes as its speed squared, and its speed as throttle x voltage (ArduCopter with
    MOT_THST_BAT_MAX 0 does not compensate the voltage), so in hover, where thrust is weight, the
    demand measures the take-off weight up to the airframe's thrust constant: flights of one
    airframe compare by it (:func:`couav.energy.calibration.effects.with_hover_masses`)."""
    if not rel or "thr" not in rel.values or "voltage" not in cols or "vx" not in cols:
        return
    t = cols["t"]
    thr = np.interp(t_abs, rel.t, rel.values["thr"])
    z = cols["z"]
    if np.isfinite(z).sum() < 10:
        return
    vz = cols.get("vz", np.zeros(len(t)))
    still = (
        (z - np.nanpercentile(z, 2) > 1.0)
        & (np.hypot(cols["vx"], cols["vy"]) < 0.4)
        & (np.abs(vz) < 0.2)
        & np.isfinite(cols["voltage"])
        & (thr > 0.05)
    )
    dt = np.gradient(t)
    seconds = float(np.sum(dt[still]))
    if seconds < HOVER_MIN_S:
        return
    demand = float(np.sum((thr * cols["voltage"] ** 2 * dt)[still]) / seconds)
    meta.extra["hover_thrust_demand"] = {
        "throttle_v2": round(demand, 4),
        "seconds": round(seconds, 1),
    }


def battery_meta(voltage: np.ndarray, capacity_mah: float | None) -> Battery | None:
    """Cells from the highest voltage seen (a LiPo cell is 4.2 V full, 3.3 V empty)."""
    v = voltage[np.isfinite(voltage)]
    if len(v) == 0:
        return None
    if not capacity_mah:
        return None
    cells = max(1, int(np.ceil(float(np.max(v)) / 4.25)))
    return Battery(cells, float(capacity_mah))
