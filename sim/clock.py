"""The simulated clock: fixed physics steps in vehicle time, paced against the wall clock.

Vehicle time advances only in whole steps of ``dt``; step n is due at wall time
``start + n*dt/speedup``. When the process falls behind (a loaded machine), it catches up
at most ``max_lag_s`` of *vehicle* time and lets the rest slip, so that vehicle time runs
slower for a while instead of jumping. A catch-up is stepped without reading a socket or
sending telemetry: bounded in wall time (0.25 s at 10x, the earlier rule) it let a starved
simulator fly 2.5 vehicle seconds blind, and a vehicle following a stream of setpoints
saw them arrive in bursts a vehicle second late (measured in ``couav demo``: 1 % of the loop's
turns stepped a whole vehicle second at once). Bounded in vehicle time, a stall costs every
vehicle the same small slice at any speed-up, and the clients' latency, which is wall time,
is not multiplied by the speed-up while the machine is starved. Vehicle time is what every
MAVLink timestamp carries.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from couav.errors import check_number


@dataclass
class SimClock:
    speedup: float = 1.0
    dt: float = 0.02
    max_lag_s: float = 0.2  # vehicle s caught up at once after a stall; the rest slips
    wall: callable = field(default=time.monotonic, repr=False)

    def __post_init__(self) -> None:
        self.speedup = check_number(self.speedup, "speedup", lo=0, lo_open=True, hi=1000)
        self.dt = check_number(self.dt, "dt", lo=0, lo_open=True, hi=0.1)  # s, the physics step
        self.max_lag_s = check_number(self.max_lag_s, "max_lag_s", lo=self.dt, hi=10)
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
        max_lag = self.max_lag_s / self.speedup  # in wall s
        if lag > max_lag:
            slip = lag - max_lag
            self._start += slip
            self.slipped_s += slip
        target = int((self.wall() - self._start) * self.speedup / self.dt + 1e-6)
        return max(0, target - self.steps)

    def advance(self, n: int = 1) -> None:
        self.steps += n

    def wall_until_next_step(self) -> float:
        return max(0.0, self._start + (self.steps + 1) * self.dt / self.speedup - self.wall())
