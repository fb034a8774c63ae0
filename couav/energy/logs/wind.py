"""The steady wind a flight's own attitude measures.

A multirotor tilts its thrust both to accelerate over the ground and to hold off the drag of the
air moving past it. In level flight the thrust's horizontal part per unit mass is

    f_h = g tan(tilt) (along the tilt) = a_ground + c (v_ground - w)

with the rotors' drag linear in airspeed at a multirotor's speeds (blade flapping and induced
drag, coefficient c per second). Over a flight that moves in several directions, linear least
squares on the attitude (ATT), the ground velocity and its derivative gives c and the steady wind
w: a measurement from motion and attitude, with no energy in it, so a prediction may use a
held-out flight's own wind as it would use its measured take-off voltage.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

G = 9.80665
GRID_S = 0.1
MIN_AIRBORNE_S = 30.0  # fewer seconds of flight do not separate drag from a steady wind
DRAG_RANGE = (0.02, 2.0)  # 1/s: outside it the fit found no drag, only noise
MAX_WIND_MPS = 15.0


@dataclass(frozen=True)
class WindEstimate:
    """Steady wind over a flight (m/s toward east and north) and the drag coefficient it came
    with."""

    east_mps: float
    north_mps: float
    drag_per_s: float
    rms_mps2: float  # residual of the horizontal force balance
    seconds: float  # airborne time the estimate used

    def as_dict(self) -> dict:
        return {k: round(v, 4) for k, v in asdict(self).items()}


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    k = np.ones(n) / n
    return np.convolve(np.pad(x, (n // 2, n - 1 - n // 2), mode="edge"), k, mode="valid")


def thrust_tilt_ne(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Horizontal specific force (m/s^2, north and east) of a thrust that holds the vehicle level
    (thrust x cos(tilt) = m g), from ArduPilot's Euler angles (radians, yaw clockwise from
    north)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    lift = G / np.maximum(cr * cp, 0.5)
    f_n = -lift * (cr * sp * cy + sr * sy)
    f_e = -lift * (cr * sp * sy - sr * cy)
    return np.column_stack([f_n, f_e])


def wind_from_attitude(
    t: np.ndarray,
    vel_en: np.ndarray,
    airborne: np.ndarray,
    att_t: np.ndarray,
    roll: np.ndarray,
    pitch: np.ndarray,
    yaw: np.ndarray,
) -> WindEstimate | None:
    """The steady wind of one flight, or None when the flight cannot tell it (too short, too
    little movement in different directions, or a fit with no physical drag).

    ``t``, ``vel_en`` (east, north ground velocity, m/s) and ``airborne`` are the record's rows;
    the attitude (radians) is sampled at ``att_t`` on the same clock."""
    ok = np.all(np.isfinite(vel_en), axis=1) & np.isfinite(t)
    aok = np.isfinite(att_t) & np.isfinite(roll) & np.isfinite(pitch) & np.isfinite(yaw)
    if ok.sum() < 10 or aok.sum() < 10:
        return None
    lo = max(t[ok][0], att_t[aok][0])
    hi = min(t[ok][-1], att_t[aok][-1])
    if hi - lo < MIN_AIRBORNE_S:
        return None
    tg = np.arange(lo, hi, GRID_S)
    v = np.column_stack([np.interp(tg, t[ok], vel_en[ok, k]) for k in range(2)])
    v = np.column_stack([_smooth(v[:, k], 5) for k in range(2)])
    a = np.gradient(v, GRID_S, axis=0)
    # yaw is unwrapped before interpolating: 359 -> 1 degree is a small turn, not a spin
    ang = [np.interp(tg, att_t[aok], x[aok]) for x in (roll, pitch, np.unwrap(yaw[aok]))]
    f_ne = thrust_tilt_ne(*ang)
    f = np.column_stack([_smooth(f_ne[:, 1], 5), _smooth(f_ne[:, 0], 5)])  # east, north
    up = np.interp(tg, t, airborne.astype(float)) > 0.99
    # leave out take-off and landing (ground effect, the legs' contact) by 2 s on each side
    edge = int(round(2.0 / GRID_S))
    up &= np.convolve(up, np.ones(2 * edge + 1), mode="same") >= 2 * edge + 1
    if up.sum() * GRID_S < MIN_AIRBORNE_S:
        return None
    vu, yu = v[up], f[up] - a[up]
    # the flight must move along two directions, or drag and wind are one unknown
    if np.linalg.svd(vu - vu.mean(axis=0), compute_uv=False)[-1] / np.sqrt(len(vu)) < 0.5:
        return None
    n = len(vu)
    x = np.zeros((2 * n, 3))
    x[:n, 0], x[n:, 0] = vu[:, 0], vu[:, 1]
    x[:n, 1], x[n:, 2] = 1.0, 1.0
    y = np.concatenate([yu[:, 0], yu[:, 1]])
    p, *_ = np.linalg.lstsq(x, y, rcond=None)
    c = float(p[0])
    if not DRAG_RANGE[0] <= c <= DRAG_RANGE[1]:
        return None
    east, north = -float(p[1]) / c, -float(p[2]) / c
    if np.hypot(east, north) > MAX_WIND_MPS:
        return None
    rms = float(np.sqrt(np.mean((x @ p - y) ** 2)))
    return WindEstimate(east, north, c, rms, float(up.sum() * GRID_S))
