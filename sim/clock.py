"""The simulated clock: fixed physics steps in vehicle time, paced against the wall clock.

Vehicle time advances only in whole steps of ``dt``; step n is due at wall time
``start + n*dt/speedup``. When the process falls behind (a loaded machine), it catches up
at most ``max_lag_s`` of wall time and lets the rest slip, so that vehicle time runs
slower for a while instead of the loop starving its sockets (MAVSDK's heartbeat timeout
is wall time). Vehicle time is what every MAVLink timestamp carries.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from couav.errors import check_number


@dataclass
class SimClock:
    speedup: float = 1.0
    dt: float = 0.02
    max_lag_s: float = 0.25
    wall: callable = field(default=time.monotonic, repr=False)

    def __post_init__(self) -> None:
        self.speedup = check_number(self.speedup, "speedup", lo=0, lo_open=True, hi=1000)
        self.dt = check_number(self.dt, "dt", lo=0, lo_open=True, hi=0.1)  # s, the physics step
        self.steps = 0
        self.slipped_s = 0.0  # wall seconds given up to keep up, for diagnostics
        self._start = self.wall()

    @property
    def now(self) -> float:
        """Vehicle seconds since start."""
        return self.steps * self.dt

    def boot_ms(self) -> int:
        return int(self.now * 1000.0)

    def boot_us(self) -> int:
        return int(self.now * 1e6)

    def wall_elapsed(self) -> float:
        return self.wall() - self._start

    def steps_due(self) -> int:
        """How many steps to run now to be on time (after letting excess lag slip)."""
        wall_now = self.wall()
        due_at = self._start + self.steps * self.dt / self.speedup
        lag = wall_now - due_at
        if lag > self.max_lag_s:
            slip = lag - self.max_lag_s
            self._start += slip
            self.slipped_s += slip
        target = int((self.wall() - self._start) * self.speedup / self.dt + 1e-6)
        return max(0, target - self.steps)

    def advance(self, n: int = 1) -> None:
        self.steps += n

    def wall_until_next_step(self) -> float:
        return max(0.0, self._start + (self.steps + 1) * self.dt / self.speedup - self.wall())
