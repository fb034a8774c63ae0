"""Sensors and navigation of the simulated world: a GPS, and the estimate an autopilot flies.

GPS: the bias is a Gauss-Markov process (std ``bias_std_m``, correlation ``bias_tau_s``), like the
slow error of a real receiver; on top, independent white noise per fix. Velocity gets white noise
only. The true state is never changed: the world keeps both.

Estimate (:class:`NavEstimator`): what an EKF makes of that GPS plus a barometer, and what the
vehicle reports (GLOBAL_POSITION_INT) and its position controller flies. Horizontally the GPS error
low-passed (time constant ``gps_tau_s``): the bias stays (nothing else knows the absolute position),
the white noise is mostly smoothed away (the IMU carries the estimate between fixes). Vertically a
barometer's slow Gauss-Markov drift (``baro_std_m``, ``baro_tau_s``), not the GPS's metres (PX4
takes height from the baro by default). The estimate's error does not depend on where the vehicle
is, so the offline mode can draw its whole series before flying.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from couav.errors import ValidationError
from sim.wind import ar1


@dataclass(frozen=True)
class GpsSpec:
    rate_hz: float = 5.0
    noise_h_m: float = 0.3  # white noise std per horizontal axis
    noise_v_m: float = 0.6
    bias_h_m: float = 1.0  # wandering bias std per horizontal axis
    bias_v_m: float = 1.5
    bias_tau_s: float = 60.0
    vel_noise_mps: float = 0.1
    satellites: int = 12
    eph_m: float = 1.2  # reported horizontal accuracy (GPS_RAW_INT eph, as m)
    epv_m: float = 1.8

    def __post_init__(self) -> None:
        for name in (
            "noise_h_m",
            "noise_v_m",
            "bias_h_m",
            "bias_v_m",
            "vel_noise_mps",
            "eph_m",
            "epv_m",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValidationError(f"must be a number >= 0, got {v!r}", f"gps.{name}")
        for name in ("rate_hz", "bias_tau_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValidationError(f"must be a positive number, got {v!r}", f"gps.{name}")

    @classmethod
    def perfect(cls) -> GpsSpec:
        return cls(noise_h_m=0.0, noise_v_m=0.0, bias_h_m=0.0, bias_v_m=0.0, vel_noise_mps=0.0)


class Gps:
    """GPS receivers of n vehicles. :meth:`update` takes a fix when one is due and keeps the
    last."""

    def __init__(
        self, specs: GpsSpec | list[GpsSpec], n: int = 1, seed: int | np.random.SeedSequence = 0
    ) -> None:
        specs = [specs] * n if isinstance(specs, GpsSpec) else list(specs)
        self.n = len(specs)
        self.specs = specs
        self.period = np.array([1.0 / s.rate_hz for s in specs])
        self.noise = np.array([[s.noise_h_m, s.noise_h_m, s.noise_v_m] for s in specs])
        self.bias_std = np.array([[s.bias_h_m, s.bias_h_m, s.bias_v_m] for s in specs])
        self.tau = np.array([s.bias_tau_s for s in specs])[:, None]
        self.vel_noise = np.array([s.vel_noise_mps for s in specs])[:, None]
        self.rng = np.random.default_rng(seed)
        self.bias = self.bias_std * self.rng.standard_normal((self.n, 3))
        self.position = np.full((self.n, 3), np.nan)  # last measured position, ENU m
        self.error = np.full((self.n, 3), np.nan)  # its error: measured - true at the fix
        self.velocity = np.full((self.n, 3), np.nan)
        self.fix_time = np.full(self.n, -np.inf)
        self.fixes = 0
        self._next_due = -np.inf  # no receiver has a fix due before this time
        self._none = np.zeros(self.n, dtype=bool)

    def update(self, t: float, true_position: np.ndarray, true_velocity: np.ndarray) -> np.ndarray:
        """Take the fixes due at time ``t``; returns the mask of vehicles that got a new fix."""
        if t < self._next_due:
            return self._none
        due = t - self.fix_time >= self.period - 1e-9
        if not due.any():
            return due
        k = np.flatnonzero(due)
        dt = np.where(np.isfinite(self.fix_time[k]), t - self.fix_time[k], self.period[k])[:, None]
        decay = np.exp(-dt / self.tau[k])
        z = self.rng.standard_normal((3, self.n, 3))[:, k]  # fixed draw count per fix: reproducible
        self.bias[k] = self.bias[k] * decay + self.bias_std[k] * np.sqrt(1.0 - decay**2) * z[0]
        self.error[k] = self.bias[k] + self.noise[k] * z[1]
        self.position[k] = true_position[k] + self.error[k]
        self.velocity[k] = true_velocity[k] + self.vel_noise[k] * z[2]
        self.fix_time[k] = t
        self.fixes += 1
        self._next_due = float(np.min(self.fix_time + self.period)) - 1e-9
        return due

    def error_series(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fix errors of every receiver at each time of ``t`` (T,) at once: (T, n, 3) position and
        velocity.

        The same draws in the same order as calling :meth:`update` at those times, so the same
        values (a fix's error does not depend on where the vehicle is).
        """
        t = np.asarray(t, float)
        T = len(t)
        z = self.rng.standard_normal((T, 3, self.n, 3))
        gaps = np.empty((T, self.n))
        if T:
            gaps[0] = np.where(np.isfinite(self.fix_time), t[0] - self.fix_time, self.period)
            gaps[1:] = np.diff(t)[:, None]
        decay = np.exp(-gaps[..., None] / self.tau[None])
        kicks = self.bias_std[None] * np.sqrt(1.0 - decay**2) * z[:, 0]
        bias = ar1(self.bias, np.ascontiguousarray(np.broadcast_to(decay, kicks.shape)), kicks)
        err = bias + self.noise[None] * z[:, 1]
        verr = self.vel_noise[None] * z[:, 2]
        if T:
            self.bias = bias[-1].copy()
            self.error = err[-1].copy()
            self.fix_time[:] = t[-1]
            self.fixes += T
            self._next_due = float(np.min(self.fix_time + self.period)) - 1e-9
        return err, verr

    def series(
        self, t: np.ndarray, true_position: np.ndarray, true_velocity: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Fixes at each time of ``t`` (T,) of vehicles at ``true_position`` (T, n, 3): (T, n, 3)
        positions and velocities."""
        err, verr = self.error_series(t)
        pos, vel = true_position + err, true_velocity + verr
        if len(err):
            self.position, self.velocity = pos[-1].copy(), vel[-1].copy()
        return pos, vel


@dataclass(frozen=True)
class EstimateSpec:
    """The autopilot's position estimate (EKF with GPS and baro): what it reports and what it
    flies."""

    gps_tau_s: float = 1.0  # horizontal: the GPS error low-passed with this time constant
    baro_std_m: float = 0.3  # vertical: barometer drift std
    baro_tau_s: float = 120.0  # and its correlation time

    def __post_init__(self) -> None:
        v = self.baro_std_m
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValidationError(f"must be a number >= 0, got {v!r}", "estimate.baro_std_m")
        for name in ("gps_tau_s", "baro_tau_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValidationError(f"must be a positive number, got {v!r}", f"estimate.{name}")


class NavEstimator:
    """Navigation errors (estimate - true position, ENU m) of n vehicles, updated at their GPS
    fixes.

    At a fix ``gap`` s after the previous one, horizontally ``e = a e + (1 - a) g``,
    ``a = exp(-gap / gps_tau_s)`` with ``g`` the fix's error (the first fix sets ``e = g``; while
    the GPS is lost ``e`` is held); vertically the baro drift
    ``b = b exp(-gap / tau) + std sqrt(1 - exp(-2 gap / tau)) N(0, 1)``, started in its stationary
    distribution.
    """

    def __init__(
        self,
        specs: EstimateSpec | list[EstimateSpec],
        n: int = 1,
        seed: int | np.random.SeedSequence = 0,
    ) -> None:
        specs = [specs] * n if isinstance(specs, EstimateSpec) else list(specs)
        self.n = len(specs)
        self.specs = specs
        self.gps_tau = np.array([s.gps_tau_s for s in specs])
        self.baro_std = np.array([s.baro_std_m for s in specs])
        self.baro_tau = np.array([s.baro_tau_s for s in specs])
        self.rng = np.random.default_rng(seed)
        self.error = np.zeros((self.n, 3))
        self.error[:, 2] = self.baro_std * self.rng.standard_normal(self.n)
        self._have = np.zeros(self.n, dtype=bool)  # a horizontal fix has been used
        self._last = np.full(self.n, -np.inf)  # time of the last update

    def update(
        self, t: float, due: np.ndarray, gps_error: np.ndarray, gps_ok: np.ndarray | bool = True
    ) -> None:
        """Vehicles ``due`` (mask) took a GPS fix at ``t`` with error ``gps_error`` (n, 3)."""
        self.error[:] = self._advance(
            t,
            np.asarray(due, bool),
            gps_error,
            np.broadcast_to(gps_ok, (self.n,)),
            self.rng.standard_normal(self.n),
        )

    def _advance(self, t, due, gps_error, ok, z) -> np.ndarray:
        e = self.error.copy()
        k = np.flatnonzero(due)
        gap = np.where(np.isfinite(self._last[k]), t - self._last[k], 0.0)
        b = np.exp(-gap / self.baro_tau[k])
        e[k, 2] = e[k, 2] * b + self.baro_std[k] * np.sqrt(1.0 - b * b) * z[k]
        use = k[ok[k]]
        if len(use):
            gain = np.where(
                self._have[use], 1.0 - np.exp(-(t - self._last[use]) / self.gps_tau[use]), 1.0
            )
            e[use, :2] = (1.0 - gain[:, None]) * e[use, :2] + gain[:, None] * gps_error[
                use, :2
            ]  # as series()
            self._have[use] = True
        self._last[k] = t
        return e

    def series(self, t: np.ndarray, gps_error: np.ndarray) -> np.ndarray:
        """(T, n, 3) errors after fixes at each time of ``t`` (T,) with errors ``gps_error`` (T, n,
        3): the same values as :meth:`update` at those times (every vehicle due at every time, GPS
        never lost)."""
        t = np.asarray(t, float)
        T = len(t)
        out = np.empty((T, self.n, 3))
        if not T:
            return out
        z = self.rng.standard_normal((T, self.n))
        gaps = np.empty((T, self.n))
        gaps[0] = np.where(np.isfinite(self._last), t[0] - self._last, 0.0)
        gaps[1:] = np.diff(t)[:, None]
        b = np.exp(-gaps / self.baro_tau[None])
        kicks = self.baro_std[None] * np.sqrt(1.0 - b * b) * z
        out[:, :, 2] = ar1(self.error[:, 2].copy(), b, kicks)
        # e_j = (1 - g_j) e_{j-1} + g_j x_j, the first fix of a fresh estimator taking g = 1
        gain = 1.0 - np.exp(-gaps / self.gps_tau[None])
        gain[0] = np.where(self._have, gain[0], 1.0)
        keep = np.ascontiguousarray(np.broadcast_to((1.0 - gain)[..., None], (T, self.n, 2)))
        out[:, :, :2] = ar1(self.error[:, :2].copy(), keep, gain[..., None] * gps_error[:, :, :2])
        self.error = out[-1].copy()
        self._have[:] = True
        self._last[:] = t[-1]
        return out


__all__ = ["GpsSpec", "Gps", "EstimateSpec", "NavEstimator"]
