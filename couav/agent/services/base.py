"""The one contract of a safety service: what it sees, what it may decide.

A service is a small object with a ``name``, its ``config`` and one method::

    decide(own: Own, peers: Peers, intent: Intent, now: float) -> Decision

``own`` is this UAV now, ``peers`` the latest status of every other live UAV (vectorised: one
row per peer), ``intent`` what the UAV is commanded to do now, whatever produced it (a go-to, a
point of a trajectory, a hold, or a manoeuvre the autopilot flies on its own), and ``now`` the
vehicle clock. Every position is in one local east-north-up frame (metres; the agent's home is
its origin), every time in vehicle seconds. ``decide`` does no I/O; a service may keep a little
memory between calls (hysteresis, how often it re-issued a target), nothing else. Services that
can refuse a new command before it is accepted also implement ``admit(own, peers, intent)``.

A :class:`Decision` is one of: go on (:data:`GO`), hold with a reason, pace (fly on to the same
target, slower), sidestep to a point (fly there now instead, at a speed), refuse with a reason, or
a fence action. The guard
(:mod:`couav.agent.services.guard`) combines the services' decisions and flies the result.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

Verdict = Literal["go", "hold", "pace", "sidestep", "refuse", "fence", "reissue", "unrecoverable"]
IntentKind = Literal["none", "hold", "goto", "follow", "autopilot"]
"""``none``: on the ground or nothing commanded; ``hold``: hover at ``target``; ``goto``: fly
straight to ``target`` at ``speed``; ``follow``: a point of a trajectory (``target``, moving at
``velocity``); ``autopilot``: a manoeuvre the autopilot flies on its own (take-off, landing,
return, a mission), which the agent cannot steer."""


@dataclass(frozen=True, slots=True)
class Own:
    """This UAV now: ENU metres and m/s in the agent's frame, vehicle seconds."""

    uav_id: str
    pos: np.ndarray  # (3,)
    vel: np.ndarray  # (3,)
    in_air: bool
    vt: float  # vehicle time of the snapshot, s
    rate: float = 1.0  # vehicle seconds per wall second (the simulator's speed-up; 1 in the field)
    period_s: float = 0.1  # vehicle seconds between two decisions (the status period)
    command_lag_s: float = 0.05  # vehicle seconds a command takes to reach the autopilot
    accel: float = 1.0  # the vehicle's horizontal acceleration limit, m/s^2
    task: str | None = None
    step: int | None = None


@dataclass(frozen=True, slots=True)
class Peers:
    """Every other live UAV's latest status, one row each, in the agent's frame.

    Positions are extrapolated to now along the peer's velocity (by ``age_s``). ``target`` is
    NaN where a peer reports none; ``speed`` NaN where it reports no commanded speed."""

    ids: tuple[str, ...]
    pos: np.ndarray  # (n, 3) m, extrapolated to now
    vel: np.ndarray  # (n, 3) m/s
    target: np.ndarray  # (n, 3) m, NaN: none
    speed: np.ndarray  # (n,) m/s, NaN: none
    age_s: np.ndarray  # (n,) vehicle seconds since the status was sent
    in_air: np.ndarray  # (n,) bool
    avoids: np.ndarray  # (n,) bool: its agent takes its share of every avoidance
    held: np.ndarray  # (n,) bool: held by its own services, or its task paused
    task: tuple[str | None, ...] = ()
    step: tuple[int | None, ...] = ()

    @property
    def n(self) -> int:
        return len(self.ids)

    @classmethod
    def none(cls) -> Peers:
        z = np.zeros((0, 3))
        e = np.zeros(0)
        b = np.zeros(0, bool)
        return cls((), z, z, z, e, e, b, b, b)

    def index(self, uav_id: str) -> int:
        return self.ids.index(uav_id)

    def of_task(self, task: str) -> Peers:
        """The peers flying ``task`` (a task's own communication range joins its members only)."""
        keep = np.array([t == task for t in self.task], bool)
        if keep.all():
            return self
        ids = tuple(u for u, k in zip(self.ids, keep) if k)
        return Peers(
            ids,
            self.pos[keep],
            self.vel[keep],
            self.target[keep],
            self.speed[keep],
            self.age_s[keep],
            self.in_air[keep],
            self.avoids[keep],
            self.held[keep],
            tuple(t for t, k in zip(self.task, keep) if k),
            tuple(s for s, k in zip(self.step, keep) if k),
        )


@dataclass(frozen=True, slots=True)
class Intent:
    """What the UAV is commanded to do now (see :data:`IntentKind`)."""

    kind: IntentKind = "none"
    target: np.ndarray | None = None  # ENU m
    speed: float | None = None  # m/s
    velocity: np.ndarray | None = None  # follow: the trajectory's velocity, m/s
    start: np.ndarray | None = None  # where the move began (ENU m), for divergence
    what: str = ""  # what produced it, for messages ("goto", "trajectory", "land", ...)
    since_vt: float = 0.0  # vehicle time it was set

    @property
    def steerable(self) -> bool:
        """Whether the agent flies it (and so may steer, hold or sidestep it)."""
        return self.kind in ("hold", "goto", "follow")

    @property
    def moving(self) -> bool:
        return self.kind in ("goto", "follow")

    def preferred_velocity(self, pos: np.ndarray, accel: float, hold_gain: float = 0.5):
        """The horizontal velocity (2,) the intent asks for at ``pos``: toward the target at its
        speed, slowing to arrive (as a position controller does); toward the hold point at a
        gentle ``hold_gain`` (1/s); a trajectory's own velocity plus its pull to the point."""
        if self.target is None or not self.steerable:
            return np.zeros(2)
        d = self.target[:2] - pos[:2]
        dist = float(math.hypot(d[0], d[1]))
        if self.kind == "follow":
            v = (self.velocity[:2] if self.velocity is not None else np.zeros(2)) + 0.5 * d
            return v
        speed = self.speed or 0.0
        if self.kind == "hold":
            speed = min(hold_gain * dist, speed or 2.0)
        else:
            speed = min(speed, math.sqrt(2.0 * accel * dist))
        return d / dist * speed if dist > 1e-6 else np.zeros(2)


@dataclass(frozen=True, slots=True)
class Decision:
    """A service's answer: go on, hold, pace (on to ``point``, the intent's target, at the slower
    ``speed``), sidestep to ``point`` at ``speed``, refuse, a fence action, or (divergence)
    re-issue the intent / give up on it."""

    verdict: Verdict = "go"
    by: str = ""  # the service's name
    reason: str = ""
    point: np.ndarray | None = None  # sidestep: where to fly now; fence: where the action goes
    speed: float | None = None
    data: Mapping[str, Any] = field(default_factory=dict)

    @property
    def go(self) -> bool:
        return self.verdict == "go"


GO = Decision()


class Service(Protocol):
    """What the guard asks of every service (see the module docstring)."""

    name: str

    def decide(self, own: Own, peers: Peers, intent: Intent, now: float) -> Decision: ...


def horizontal(v: np.ndarray) -> float:
    return float(math.hypot(float(v[0]), float(v[1])))
