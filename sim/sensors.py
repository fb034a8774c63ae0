"""GPS of the simulated world: white noise plus a slowly wandering bias, at a fixed rate.

The bias is a Gauss-Markov process (std ``bias_std_m``, correlation ``bias_tau_s``), like the
slow error of a real receiver; on top, independent white noise per fix. Velocity gets white noise
only. The true state is never changed: the world keeps both.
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
    noise_h_m: float = 0.3          # white noise std per horizontal axis
    noise_v_m: float = 0.6
    bias_h_m: float = 1.0           # wandering bias std per horizontal axis
    bias_v_m: float = 1.5
    bias_tau_s: float = 60.0
    vel_noise_mps: float = 0.1
    satellites: int = 12
    eph_m: float = 1.2              # reported horizontal accuracy (GPS_RAW_INT eph, as m)
    epv_m: float = 1.8

    def __post_init__(self) -> None:
        for name in ("noise_h_m", "noise_v_m", "bias_h_m", "bias_v_m", "vel_noise_mps", "eph_m", "epv_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValidationError(f"must be a number >= 0, got {v!r}", f"gps.{name}")
        for name in ("rate_hz", "bias_tau_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValidationError(f"must be a positive number, got {v!r}", f"gps.{name}")

    @classmethod
    def perfect(cls) -> "GpsSpec":
        return cls(noise_h_m=0.0, noise_v_m=0.0, bias_h_m=0.0, bias_v_m=0.0, vel_noise_mps=0.0)


class Gps:
    """GPS receivers of n vehicles. :meth:`update` takes a fix when one is due and keeps the last."""

    def __init__(self, specs: GpsSpec | list[GpsSpec], n: int = 1, seed: int | np.random.SeedSequence = 0) -> None:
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
        self.position = np.full((self.n, 3), np.nan)   # last measured position, ENU m
        self.velocity = np.full((self.n, 3), np.nan)
        self.fix_time = np.full(self.n, -np.inf)
        self.fixes = 0
        self._next_due = -np.inf            # no receiver has a fix due before this time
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
        self.bias[k] = self.bias[k] * decay + self.bias_std[k] * np.sqrt(1.0 - decay ** 2) * z[0]
        self.position[k] = true_position[k] + self.bias[k] + self.noise[k] * z[1]
        self.velocity[k] = true_velocity[k] + self.vel_noise[k] * z[2]
        self.fix_time[k] = t
        self.fixes += 1
        self._next_due = float(np.min(self.fix_time + self.period)) - 1e-9
        return due

    def series(self, t: np.ndarray, true_position: np.ndarray, true_velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fixes of every receiver at each time of ``t`` (T,) at once: (T, n, 3) positions and velocities.

        The same draws in the same order as calling :meth:`update` at those times, so the same values.
        """
        t = np.asarray(t, float)
        T = len(t)
        z = self.rng.standard_normal((T, 3, self.n, 3))
        gaps = np.empty((T, self.n))
        if T:
            gaps[0] = np.where(np.isfinite(self.fix_time), t[0] - self.fix_time, self.period)
            gaps[1:] = np.diff(t)[:, None]
        decay = np.exp(-gaps[..., None] / self.tau[None])
        kicks = self.bias_std[None] * np.sqrt(1.0 - decay ** 2) * z[:, 0]
        bias = ar1(self.bias, np.ascontiguousarray(np.broadcast_to(decay, kicks.shape)), kicks)
        pos = true_position + bias + self.noise[None] * z[:, 1]
        vel = true_velocity + self.vel_noise[None] * z[:, 2]
        if T:
            self.bias = bias[-1].copy()
            self.position, self.velocity = pos[-1].copy(), vel[-1].copy()
            self.fix_time[:] = t[-1]
            self.fixes += T
            self._next_due = float(np.min(self.fix_time + self.period)) - 1e-9
        return pos, vel


__all__ = ["GpsSpec", "Gps"]
