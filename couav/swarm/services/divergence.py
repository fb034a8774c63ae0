"""Divergence: the actual track against the planned leg.

The deviation is the distance from the UAV to the straight segment it was sent along.
Over the threshold, and while the UAV is not making its way to the target (closing on it
at less than ``progress`` of the leg's speed: pushed off and hovering, redirected by
someone else, its move interrupted), the service re-issues the target; when re-issuing
has not brought it back after ``max_reissues`` tries, it asks the planner to replan the
remaining targets from the current positions (a hook: :class:`PlanReplanner` adapts
:func:`couav.plan.replan.replan`). A UAV off its segment but flying to its target at
speed is left alone: its autopilot is bringing it back (a position controller flies
straight to the target from where the wind left it), and a re-issue would change nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from couav.swarm.services.state import Leg, UAVState


def deviation(pos, leg: Leg) -> float:
    """Horizontal distance (m) from ``pos`` to the segment ``leg.start`` -> ``leg.target``."""
    p, a, b = (np.asarray(x, float)[:2] for x in (pos, leg.start, leg.target))
    ab = b - a
    L = float(ab @ ab)
    t = 0.0 if L < 1e-12 else float(np.clip((p - a) @ ab / L, 0.0, 1.0))
    return float(np.linalg.norm(p - (a + ab * t)))


def closing_speed(s: UAVState) -> float:
    """How fast (m/s, horizontally) ``s`` closes on its leg's target now (negative: moving away)."""
    assert s.leg is not None
    d = (s.leg.target - s.pos)[:2]
    n = float(np.linalg.norm(d))
    return float(np.linalg.norm(np.asarray(s.vel, float)[:2])) if n < 1e-9 else float(np.asarray(s.vel, float)[:2] @ d / n)


@dataclass(frozen=True)
class Decision:
    uav_id: str
    action: str  # "reissue" or "replan"
    deviation: float


@dataclass
class DivergenceTracker:
    """Decides per UAV, across calls: re-issue at most ``max_reissues`` times per leg, then replan."""

    threshold: float = 3.0  # m
    max_reissues: int = 2
    settle_s: float = 3.0  # after a re-issue, give the UAV this long before judging again
    progress: float = 0.5  # closing on its target faster than this fraction of the leg speed: on its way

    def __post_init__(self) -> None:
        self._tries: dict[str, tuple[int, int, float]] = {}  # uav -> (leg id, tries, last time)

    def decide(self, states: list[UAVState], now: float) -> list[Decision]:
        out = []
        for s in states:
            if s.leg is None or s.held:
                continue
            dev = deviation(s.pos, s.leg)
            if dev <= self.threshold or closing_speed(s) >= self.progress * s.leg.speed:
                continue
            leg_id, tries, last = self._tries.get(s.uav_id, (id(s.leg), 0, -1e9))
            if leg_id != id(s.leg):
                tries, last = 0, -1e9
            if now - last < self.settle_s:
                continue
            action = "reissue" if tries < self.max_reissues else "replan"
            self._tries[s.uav_id] = (id(s.leg), tries + 1, now)
            out.append(Decision(s.uav_id, action, dev))
        return out

    def forget(self, uav_id: str) -> None:
        self._tries.pop(uav_id, None)


class PlanReplanner:
    """Adapter from the divergence service to :mod:`couav.plan`: replans the unvisited targets
    of ``problem`` from the current positions and hands the new plan to ``apply``."""

    def __init__(self, problem: Any, visited: Callable[[], np.ndarray], apply: Callable[[Any, Any, np.ndarray], Any],
                 algo: str = "best") -> None:
        self.problem, self.visited, self.apply, self.algo = problem, visited, apply, algo

    def __call__(self, positions: Mapping[str, np.ndarray]) -> Any:
        from couav.plan.replan import replan

        pos = np.array([np.asarray(positions[u], float)[:2] for u in sorted(positions)])
        new_plan, sub, idx = replan(self.problem, pos, self.visited(), self.algo)
        return self.apply(new_plan, sub, idx)
