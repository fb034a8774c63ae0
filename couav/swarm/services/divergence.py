"""Divergence: the actual track against the planned leg.

The deviation is the distance from the UAV to the straight segment it was sent along.
Over the threshold, and while the UAV is not making its way to the target (closing on it
at less than ``progress`` of the leg's speed: pushed off and hovering, redirected by
someone else, its move interrupted), or, when ``slow_fraction`` is set, when it is on its
line but slow (its progress along the leg over a window below that fraction of the leg's
speed: a weak battery, a speed limit, head wind), the service re-issues the target; when re-issuing
has not brought it back after ``max_reissues`` tries, it asks the planner to replan the
remaining targets from the current positions (a hook: :class:`PlanReplanner` adapts
:func:`couav.plan.replan.replan`). A UAV off its segment but flying to its target at
speed is left alone: its autopilot is bringing it back (a position controller flies
straight to the target from where the wind left it), and a re-issue would change nothing.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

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
    return (
        float(np.linalg.norm(np.asarray(s.vel, float)[:2]))
        if n < 1e-9
        else float(np.asarray(s.vel, float)[:2] @ d / n)
    )


@dataclass(frozen=True)
class Decision:
    uav_id: str
    action: str  # "reissue" or "replan"
    deviation: float
    slow: bool = False  # on its line but behind (see DivergenceTracker.slow_fraction)


@dataclass
class DivergenceTracker:
    """Decides per UAV, across calls: re-issue at most ``max_reissues`` times per leg, then
    replan."""

    threshold: float = 3.0  # m
    max_reissues: int = 2
    settle_s: float = 3.0  # after a re-issue, give the UAV this long before judging again
    progress: float = (
        0.5  # closing on its target faster than this fraction of the leg speed: on its way
    )
    # A slow UAV (on its line, but behind): its progress along the leg over the last
    # ``slow_window_s`` vehicle seconds below ``slow_fraction`` of the leg's speed. Off (None) by
    # default. Not judged while it speeds up (the first speed/accel + window seconds of a leg, or
    # after a hold), nor within its braking distance of the target.
    slow_fraction: float | None = None
    slow_window_s: float = 5.0  # vehicle seconds
    accel: float = 1.0  # m/s², what a leg's start and end are allowed for

    def __post_init__(self) -> None:
        self._tries: dict[str, tuple[int, int, float]] = {}  # uav -> (leg id, tries, last time)
        self._along: dict[
            str, tuple[int, float, list[tuple[float, float]]]
        ] = {}  # uav -> (leg id, vt0, (vt, progress))

    def slow(self, s: UAVState) -> bool:
        """Is ``s`` on its leg but slower than ``slow_fraction`` of the leg's speed? (Needs
        ``s.vt``.)"""
        if self.slow_fraction is None or s.leg is None or s.vt is None:
            return False
        leg = s.leg
        line = (leg.target - leg.start)[:2]
        length = float(np.linalg.norm(line))
        key = id(leg)
        rec = self._along.get(s.uav_id)
        if rec is None or rec[0] != key or s.held:
            rec = (key, s.vt, [])  # a new leg, or held: it must speed up again before it is judged
            self._along[s.uav_id] = rec
        if s.held or length < 1e-9:
            return False
        _, vt0, hist = rec
        along = float((np.asarray(s.pos, float) - leg.start)[:2] @ line / length)
        hist.append((s.vt, along))
        while (
            len(hist) > 1 and hist[1][0] <= s.vt - self.slow_window_s
        ):  # keep one sample a window back
            hist.pop(0)
        v = leg.speed
        if (
            s.vt - vt0 < v / self.accel + self.slow_window_s
            or length - along < v * v / (2 * self.accel) + self.threshold
        ):
            return False
        (t_a, a_a), (t_b, a_b) = hist[0], hist[-1]
        if t_b - t_a < 0.8 * self.slow_window_s:
            return False
        return (a_b - a_a) / (t_b - t_a) < self.slow_fraction * v

    def decide(self, states: list[UAVState], now: float) -> list[Decision]:
        out = []
        for s in states:
            if s.leg is None:
                continue
            slow = self.slow(s)
            if s.held:
                continue
            dev = deviation(s.pos, s.leg)
            off = dev > self.threshold and closing_speed(s) < self.progress * s.leg.speed
            if not (off or slow):
                continue
            leg_id, tries, last = self._tries.get(s.uav_id, (id(s.leg), 0, -1e9))
            if leg_id != id(s.leg):
                tries, last = 0, -1e9
            if now - last < self.settle_s:
                continue
            action = "reissue" if tries < self.max_reissues else "replan"
            self._tries[s.uav_id] = (id(s.leg), tries + 1, now)
            out.append(Decision(s.uav_id, action, dev, slow and not off))
        return out

    def forget(self, uav_id: str) -> None:
        self._tries.pop(uav_id, None)


class PlanReplanner:
    """Adapter from the divergence service to :mod:`couav.plan`: replans the unvisited targets
    of ``problem`` from the current positions and hands the new plan to ``apply``."""

    def __init__(
        self,
        problem: Any,
        visited: Callable[[], np.ndarray],
        apply: Callable[[Any, Any, np.ndarray], Any],
        algo: str = "best",
    ) -> None:
        self.problem, self.visited, self.apply, self.algo = problem, visited, apply, algo

    def __call__(self, positions: Mapping[str, np.ndarray]) -> Any:
        from couav.plan.replan import replan

        pos = np.array([np.asarray(positions[u], float)[:2] for u in sorted(positions)])
        new_plan, sub, idx = replan(self.problem, pos, self.visited(), self.algo)
        return self.apply(new_plan, sub, idx)
