"""Shared pieces of the log readers: warnings, unit scales, and building a flight record.

Every reader turns its messages into a few time series (position, battery, commanded
target, mode, armed) and hands them to :func:`assemble`, so all formats become the
same :class:`~couav.records.FlightRecord` by the same rules.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import LineString

from couav.errors import ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.records import Battery, Commanded, FlightRecord, RecordMeta


class LogWarning(UserWarning):
    """A log loaded, but something was missing or odd; the message says what was left out."""


def warn(msg: str) -> None:
    warnings.warn(msg, LogWarning, stacklevel=3)


# Unit strings (as FMTU/UNIT/MULT give them, or as a reader knows them) -> factor to SI.
UNIT_TO_SI = {
    "V": 1.0, "cV": 1e-2, "mV": 1e-3,
    "A": 1.0, "cA": 1e-2, "mA": 1e-3,
    "m": 1.0, "cm": 1e-2, "mm": 1e-3,
    "m/s": 1.0, "cm/s": 1e-2, "mm/s": 1e-3,
    "mAh": 1.0, "Ah": 1000.0,  # charge is kept in mAh, as the record's battery is
    "W": 1.0, "s": 1.0, "ms": 1e-3, "us": 1e-6, "μs": 1e-6,
}


def si_factor(unit: str, what: str) -> float:
    try:
        return UNIT_TO_SI[unit.strip()]
    except KeyError:
        raise ValidationError(f"{what}: unit {unit!r} is not one couav knows how to convert to SI") from None


@dataclass
class Series:
    """One quantity sampled at its own times (seconds on the vehicle clock)."""

    t: np.ndarray
    values: dict[str, np.ndarray]

    @classmethod
    def empty(cls) -> "Series":
        return cls(np.zeros(0), {})

    def __bool__(self) -> bool:
        return len(self.t) > 0

    def window(self, t0: float, t1: float) -> "Series":
        m = (self.t >= t0) & (self.t <= t1)
        return Series(self.t[m], {k: v[m] for k, v in self.values.items()})


@dataclass
class LogParts:
    """What a reader found in a log, before it becomes a record."""

    source_name: str
    position_geo: Series              # lat, lon, alt (deg, deg, m AMSL); optional vx, vy, vz
    battery: Series                   # voltage (V), current (A) and/or power (W)
    target_local: Series = field(default_factory=Series.empty)  # tx, ty, tz in ENU from `home`
    rel_alt: Series = field(default_factory=Series.empty)       # z: height above home, m
    modes: list[tuple[float, str]] = field(default_factory=list)
    armed_intervals: list[tuple[float, float]] = field(default_factory=list)
    home: GeoPoint | None = None
    mission_geo: list[tuple[float, float, float]] = field(default_factory=list)  # lat, lon, rel alt
    speed_mps: float | None = None
    meta: RecordMeta = field(default_factory=RecordMeta)
    max_gap_s: float = 1.0


def interp_gapped(t_out: np.ndarray, t_in: np.ndarray, v: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Linear interpolation that leaves NaN outside the samples and across gaps longer than max_gap_s."""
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


def reconstruct_waypoints(t: np.ndarray, target: np.ndarray, tol_m: float = 1.0, still_mps: float = 0.05,
                          min_hold_s: float = 1.0) -> tuple[list[list[float]], list[float]]:
    """Corners of the commanded (target) path, and how long the target stayed at each.

    The position controller's target slides along straight legs between the commanded
    points, so the commanded points are the corners of its path (Douglas-Peucker via
    shapely) plus the places where it stood still.
    """
    ok = np.all(np.isfinite(target), axis=1)
    t, p = t[ok], target[ok]
    if len(p) < 2:
        return ([p[0].tolist()] if len(p) else []), ([0.0] if len(p) else [])
    line = LineString(p)
    simple = np.asarray(line.simplify(tol_m, preserve_topology=False).coords)
    # hold time at each corner: time the target spent within tol of it, in one stretch
    waypoints, holds = [], []
    dt = np.gradient(t)
    speed = np.linalg.norm(np.gradient(p, axis=0), axis=1) / np.maximum(dt, 1e-6)
    for c in simple:
        d = np.linalg.norm(p - c, axis=1)
        near = d <= tol_m
        hold = float(np.sum(dt[near & (speed < still_mps)]))
        if waypoints and np.linalg.norm(np.asarray(waypoints[-1]) - c) < tol_m:
            holds[-1] = max(holds[-1], hold)
            continue
        waypoints.append([float(x) for x in c])
        holds.append(hold if hold >= min_hold_s else 0.0)
    return waypoints, holds


def assemble(parts: LogParts, t0: float | None = None, t1: float | None = None) -> FlightRecord:
    """One record from the parts of a log, between vehicle times t0 and t1 (an arming cycle)."""
    name = parts.source_name
    pos = parts.position_geo
    if not pos:
        raise ValidationError(f"{name}: the log has no position messages (GPS / global position): "
                              "a flight record needs a position")
    lo = pos.t[0] if t0 is None else t0
    hi = pos.t[-1] if t1 is None else t1
    pos = pos.window(lo, hi)
    if len(pos.t) < 2:
        raise ValidationError(f"{name}: fewer than two position fixes between t={lo:.1f} s and t={hi:.1f} s")
    bat = parts.battery.window(lo, hi) if parts.battery else parts.battery
    tgt = parts.target_local.window(lo, hi) if parts.target_local else parts.target_local
    rel = parts.rel_alt.window(lo, hi) if parts.rel_alt else parts.rel_alt

    # rows: every position fix and every battery sample
    t_abs = np.unique(np.concatenate([pos.t, bat.t if bat else np.zeros(0)]))
    t_abs = t_abs[(t_abs >= pos.t[0]) & (t_abs <= pos.t[-1])]
    gap = parts.max_gap_s
    home = parts.home or GeoPoint(float(pos.values["lat"][0]), float(pos.values["lon"][0]), float(pos.values["alt"][0]))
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
        warn(f"{name}: no battery data (voltage/current) in the log: the record has positions only, "
             "and no measured energy")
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
        warn(f"{name}: {int(np.sum(dts > gap))} gap(s) in the log between t={lo:.1f} s and t={hi:.1f} s "
             f"(longest {dts.max():.1f} s); no values are invented across them")

    meta = parts.meta
    meta.origin = home.as_dict()
    meta.source = meta.source or "converted"
    commanded = None
    if tgt:
        tp = np.column_stack([cols["tx"], cols["ty"], cols["tz"]])
        wps, holds = reconstruct_waypoints(cols["t"], tp)
        commanded = Commanded(parts.speed_mps, wps, holds)
    elif parts.mission_geo:
        la, lo_, al = (np.array(v) for v in zip(*parts.mission_geo))
        me, mn, _ = frame.to_enu(la, lo_, home.alt + al)
        commanded = Commanded(parts.speed_mps, [[float(a), float(b), float(c)] for a, b, c in zip(me, mn, al)], None)
    else:
        warn(f"{name}: no commanded path (no position targets or mission items): the record has no 'commanded'")
    meta.commanded = commanded
    rec = FlightRecord(cols, meta, name)
    return rec


def battery_meta(voltage: np.ndarray, capacity_mah: float | None) -> Battery | None:
    """Cells from the highest voltage seen (a LiPo cell is 4.2 V full, 3.3 V empty)."""
    v = voltage[np.isfinite(voltage)]
    if len(v) == 0:
        return None
    if not capacity_mah:
        return None
    cells = max(1, int(np.ceil(float(np.max(v)) / 4.25)))
    return Battery(cells, float(capacity_mah))
