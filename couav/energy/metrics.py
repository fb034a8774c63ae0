"""What a flight costs and covers, measured the same way for simulated and measured records."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from couav.errors import ValidationError
from couav.records import FlightRecord


@dataclass(frozen=True)
class FlightSummary:
    """Totals of one flight: the quantities the paper's model works on."""

    name: str
    time_s: float
    distance_m: float  # horizontal path length of the positions, as the paper measured it (GPS)
    energy_j: float  # NaN when the record has no battery data
    climb_m: float = 0.0  # total ascent

    @property
    def mean_power_w(self) -> float:
        return self.energy_j / self.time_s if self.time_s > 0 else float("nan")


def positions(record: FlightRecord) -> np.ndarray:
    try:
        return record.local_position()
    except Exception as e:  # a geodetic record without an origin or fixes
        raise ValidationError(f"{record.name}: no usable position ({e})") from None


def path_length(xy: np.ndarray) -> float:
    ok = np.all(np.isfinite(xy), axis=1)
    p = xy[ok]
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0


def cumulative_distance(record: FlightRecord) -> np.ndarray:
    """Horizontal distance flown up to each row (held across rows without a position)."""
    xy = positions(record)[:, :2]
    ok = np.all(np.isfinite(xy), axis=1)
    step = np.zeros(len(xy))
    idx = np.flatnonzero(ok)
    if len(idx) > 1:
        step[idx[1:]] = np.linalg.norm(np.diff(xy[idx], axis=0), axis=1)
    return np.cumsum(step)


def cumulative_energy(record: FlightRecord) -> np.ndarray:
    """Energy drawn from the battery up to each row, J (trapezoids over rows with a power value)."""
    p = record.power()
    t = record.t
    ok = np.isfinite(p)
    out = np.full(len(t), np.nan)
    if ok.sum() < 2:
        return out
    tt, pp = t[ok], p[ok]
    e = np.concatenate([[0.0], np.cumsum(0.5 * (pp[1:] + pp[:-1]) * np.diff(tt))])
    return np.interp(t, tt, e)


def summarize(record: FlightRecord) -> FlightSummary:
    pos = positions(record)
    if not np.any(np.all(np.isfinite(pos), axis=1)):
        raise ValidationError(f"{record.name}: the record has no position in any row")
    e = cumulative_energy(record)
    z = pos[:, 2]
    zf = z[np.isfinite(z)]
    climb = float(np.sum(np.clip(np.diff(zf), 0, None))) if len(zf) > 1 else 0.0
    return FlightSummary(
        record.name,
        float(record.t[-1] - record.t[0]),
        path_length(pos[:, :2]),
        float(e[-1]) if np.isfinite(e[-1]) else float("nan"),
        climb,
    )


# median |second difference| of the heights above this: a noisy altimeter (a GPS altitude jumps
# by a metre from fix to fix, and would be "airborne" on the ground; a barometer's few cm are not)
NOISY_HEIGHT_M = 0.3
DENOISE_S = 1.0


def _noisy(z: np.ndarray) -> bool:
    return len(z) >= 5 and float(np.median(np.abs(np.diff(z, 2)))) > NOISY_HEIGHT_M


def _median(z: np.ndarray, t: np.ndarray) -> np.ndarray:
    from scipy.ndimage import median_filter

    dt = float(np.median(np.diff(t)))
    n = max(3, int(round(DENOISE_S / max(dt, 1e-3))) | 1)
    return median_filter(z, size=n, mode="nearest")


def airborne_interval(record: FlightRecord, min_height_m: float = 0.5) -> tuple[float, float]:
    """First and last time the vehicle was above the ground by ``min_height_m`` (the whole record
    when never).

    The ground is found at each end separately (the lowest height in the first and in the last
    third of the record): a barometer drifts by a metre over a flight, and a simulated record ends
    at touch-down with hardly a sample on the ground, so one ground for the whole record would cut
    one side's take-off and landing at another height than the other's.
    """
    z = positions(record)[:, 2]
    ok = np.isfinite(z)
    if ok.sum() < 2:
        return float(record.t[0]), float(record.t[-1])
    grounds = None
    if _noisy(z[ok]):
        # an altimeter that cannot tell the ground from half a metre above it: its heights over a
        # second's median, never airborne while disarmed, and the ground where it stood disarmed
        # (the lowest of noisy heights is well below the ground)
        z = z.copy()
        z[ok] = _median(z[ok], record.t[ok])
        if "armed" in record:
            armed = np.nan_to_num(np.asarray(record["armed"], float)) > 0.5
            if (ok & armed).sum() >= 2:
                on = np.flatnonzero(ok & armed)
                before = ok & ~armed & (np.arange(len(z)) < on[0])
                after = ok & ~armed & (np.arange(len(z)) > on[-1])
                if before.sum() >= 5 and after.sum() >= 5:
                    grounds = float(np.median(z[before])), float(np.median(z[after]))
                ok &= armed
    idx = np.flatnonzero(ok)
    third = max(1, len(idx) // 3)
    if grounds is None:
        # a record that starts (ends) on the ground with fewer rows there than 2 % of a third reads
        # its ground off a climbing (descending) row: its first (last) row is lower then
        grounds = (
            min(float(np.percentile(z[idx[:third]], 2)), float(z[idx[0]])),
            min(float(np.percentile(z[idx[-third:]], 2)), float(z[idx[-1]])),
        )
    ground0, ground1 = grounds
    up0 = ok & (z - ground0 > min_height_m)
    up1 = ok & (z - ground1 > min_height_m)
    if not up0.any() or not up1.any():
        return float(record.t[0]), float(record.t[-1])
    t0, t1 = float(record.t[np.flatnonzero(up0)[0]]), float(record.t[np.flatnonzero(up1)[-1]])
    if t1 <= t0:
        return float(record.t[0]), float(record.t[-1])
    return t0, t1


def summarize_airborne(record: FlightRecord) -> FlightSummary:
    """Totals from take-off to touch-down: time on the ground armed is not flying time."""
    t0, t1 = airborne_interval(record)
    s = summarize(record.slice((record.t >= t0) & (record.t <= t1)))
    return s
