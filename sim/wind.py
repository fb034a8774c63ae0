"""True wind of the simulated world: a steady vector plus seeded gusts.

Gusts are a first-order Gauss-Markov (Ornstein-Uhlenbeck) process per axis and per vehicle, the
simplest process with the Dryden spectrum's shape at low order: standard deviation ``gust_std_mps``,
correlation time ``gust_tau_s``. Exact discretisation, so the statistics do not depend on dt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from couav.errors import ValidationError


@numba.njit(cache=True)
def ar1(x0, decay, kicks):
    """x[k] = decay[k] * x[k-1] + kicks[k] along axis 0, from x[-1] = x0: a Gauss-Markov series,
    fast."""
    out = np.empty_like(kicks)
    x = x0.copy()
    for k in range(kicks.shape[0]):
        x = decay[k] * x + kicks[k]
        out[k] = x
    return out


@dataclass(frozen=True)
class WindSpec:
    speed_mps: float = 0.0  # steady wind speed
    from_deg: float = 0.0  # where it blows FROM, degrees clockwise from north (meteorological)
    gust_std_mps: float = 0.0  # horizontal gust standard deviation per axis
    gust_tau_s: float = 5.0  # gust correlation time
    vertical_ratio: float = 0.5  # vertical gust std / horizontal gust std

    def __post_init__(self) -> None:
        for name, lo in (("speed_mps", 0.0), ("gust_std_mps", 0.0), ("vertical_ratio", 0.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= lo):
                raise ValidationError(f"must be a number >= {lo}, got {v!r}", f"wind.{name}")
        if not (
            isinstance(self.gust_tau_s, (int, float))
            and math.isfinite(self.gust_tau_s)
            and self.gust_tau_s > 0
        ):
            raise ValidationError(
                f"must be a positive number of seconds, got {self.gust_tau_s!r}", "wind.gust_tau_s"
            )
        if not (isinstance(self.from_deg, (int, float)) and math.isfinite(self.from_deg)):
            raise ValidationError(
                f"must be a number of degrees, got {self.from_deg!r}", "wind.from_deg"
            )

    @classmethod
    def parse(cls, text: str, gust_std_mps: float = 0.0) -> WindSpec:
        """``SPEED,FROM_DEG`` as on the command line."""
        try:
            speed, frm = (float(x) for x in text.split(","))
        except ValueError:
            raise ValidationError(
                f"wind must be SPEED,FROM_DEG (m/s, degrees), got {text!r}", "wind"
            ) from None
        return cls(speed, frm, gust_std_mps)

    @property
    def steady_enu(self) -> np.ndarray:
        """Velocity of the air (m/s ENU, toward where it goes)."""
        r = math.radians(self.from_deg)
        return np.array([-self.speed_mps * math.sin(r), -self.speed_mps * math.cos(r), 0.0])


class WindField:
    """The wind each of n vehicles feels; :meth:`step` advances the gusts and returns (n, 3)."""

    def __init__(
        self, specs: WindSpec | list[WindSpec], n: int = 1, seed: int | np.random.SeedSequence = 0
    ) -> None:
        specs = [specs] * n if isinstance(specs, WindSpec) else list(specs)
        self.n = len(specs)
        self.steady = np.stack([s.steady_enu for s in specs])
        self.std = np.array(
            [[s.gust_std_mps, s.gust_std_mps, s.gust_std_mps * s.vertical_ratio] for s in specs]
        )
        self.tau = np.array([s.gust_tau_s for s in specs])[:, None]
        self.rng = np.random.default_rng(seed)
        self.gust = self.std * self.rng.standard_normal(
            (self.n, 3)
        )  # start in the stationary distribution
        self._dt = None

    def step(self, dt: float) -> np.ndarray:
        if dt != self._dt:
            self._decay = np.exp(-dt / self.tau)
            self._kick = self.std * np.sqrt(1.0 - self._decay**2)
            self._dt = dt
        self.gust *= self._decay
        self.gust += self._kick * self.rng.standard_normal((self.n, 3))
        return self.steady + self.gust

    def series(self, dt: float, steps: int) -> np.ndarray:
        """The next ``steps`` results of :meth:`step` at once, (steps, n, 3): same draws, same
        values."""
        decay = np.exp(-dt / self.tau)  # (n, 1)
        kick = self.std * np.sqrt(1.0 - decay**2)  # (n, 3)
        z = self.rng.standard_normal((steps, self.n, 3))
        g = ar1(self.gust, np.ascontiguousarray(np.broadcast_to(decay, z.shape)), kick * z)
        if steps:
            self.gust = g[-1].copy()
        return self.steady + g

    @property
    def current(self) -> np.ndarray:
        return self.steady + self.gust


__all__ = ["WindSpec", "WindField"]
