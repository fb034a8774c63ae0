"""Divergence: the UAV against the leg it is commanded along.

The deviation is the horizontal distance from the UAV to the straight segment from where its
move began to its target. Over ``threshold_m``, while it is not making its way to the target
(closing on it at less than half the leg's speed: pushed off and hovering, redirected behind
the agent's back, its move interrupted), the service re-issues the target; after
``max_reissues`` tries it gives up (``unrecoverable``): the command fails, and inside a task the
UAV leaves it, so that its members go on as their policy says (``replan``: they re-plan its
targets among themselves). A UAV off its segment but flying to its target at speed is left
alone: its position controller flies straight to the target from where the wind left it. The
guard does not ask while another service steers or holds the UAV (the leg then starts again
where that ends), nor while the UAV turns onto a move just issued (its speed over its
acceleration: a sidestep at 5 m/s across the leg takes 5 s and 12 m to undo at 1 m/s^2).
"""

from __future__ import annotations

import math

import numpy as np

from couav.agent.services.base import GO, Decision, Intent, Own, Peers
from couav.agent.services.config import DivergenceConfig

PROGRESS = 0.5  # closing on the target faster than this share of the leg's speed: on its way


def deviation(pos, start, target) -> float:
    """Horizontal distance (m) from ``pos`` to the segment ``start`` -> ``target``."""
    p, a, b = (np.asarray(x, float)[:2] for x in (pos, start, target))
    ab = b - a
    n = float(ab @ ab)
    t = 0.0 if n < 1e-12 else float(np.clip((p - a) @ ab / n, 0.0, 1.0))
    return float(np.linalg.norm(p - (a + ab * t)))


def closing_speed(pos, vel, target) -> float:
    d = (np.asarray(target, float) - np.asarray(pos, float))[:2]
    n = float(np.linalg.norm(d))
    v = np.asarray(vel, float)[:2]
    return float(np.linalg.norm(v)) if n < 1e-9 else float(v @ d / n)


class DivergenceWatch:
    """The service (see the module docstring)."""

    name = "divergence"

    def __init__(self, config: DivergenceConfig) -> None:
        self.config = config
        self._leg: tuple | None = None  # the leg judged: (start, target) as tuples
        self._tries = 0
        self._last = -math.inf

    def decide(self, own: Own, peers: Peers, intent: Intent, now: float) -> Decision:
        c = self.config
        if intent.kind != "goto" or intent.target is None or intent.start is None:
            return GO
        leg = (tuple(intent.start[:2]), tuple(intent.target[:2]))
        if leg != self._leg:
            self._leg, self._tries, self._last = leg, 0, -math.inf
        speed = intent.speed or 1.0
        # a move just (re)issued is not judged until the controller can have turned the UAV
        # toward it: killing a velocity across the leg takes speed / accel seconds
        vh = math.hypot(float(own.vel[0]), float(own.vel[1]))
        turning = max(vh, speed) / own.accel + own.period_s + own.command_lag_s
        if now - intent.since_vt < turning:
            return GO
        dev = deviation(own.pos, intent.start, intent.target)
        if dev <= c.threshold_m or closing_speed(own.pos, own.vel, intent.target) >= (
            PROGRESS * speed
        ):
            return GO
        if now - self._last < max(c.settle_s, turning):
            return GO
        self._last = now
        data = {"deviation_m": round(dev, 2), "tries": self._tries}
        if self._tries < c.max_reissues:
            self._tries += 1
            return Decision(
                "reissue",
                self.name,
                f"{dev:.1f} m off its commanded leg and not on its way: target re-issued "
                f"({self._tries}/{c.max_reissues})",
                data=data,
            )
        return Decision(
            "unrecoverable",
            self.name,
            f"{dev:.1f} m off its commanded leg after {c.max_reissues} re-issues: giving up",
            data=data,
        )
