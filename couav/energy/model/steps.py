"""A task of synchronised steps, flown the way couav's agents fly it: the fleet waits at barriers.

An agent flies a task one action at a time (``couav/agent/task_runner.py``): a take-off, then each
go-to to a stop (the autopilot's reposition: the target is the point itself), and at the end of a
synchronised action it waits at the step barrier until every member has arrived; then a landing.
So a UAV hovers at each barrier until the slowest arrives, and the fleet's flight is coupled: what
one UAV's leg costs in time, every UAV pays in hover. :class:`StepNavigator` flies exactly that with
the flight model, for the pre-flight energy prediction (``couav.energy.feasibility``):

- the *arrival rule* is the agent's (:class:`AgentRule`): a go-to is done inside
  ``arrive_radius_m`` horizontally and ``arrive_radius_m + 0.5`` vertically, at any speed (the
  vehicle keeps braking onto its target while the agent waits at the barrier); a take-off when
  ``alt - max(0.5, 5 % of alt)`` is reached;
- a barrier releases ``barrier_latency_s`` after the last member's arrival (how long an agent takes
  to see its arrival in telemetry, hear the last member and command the next leg, in vehicle
  seconds: at a simulator speed-up of K, K times the wall-clock latency);
- the landing is the vehicle type's (``motion.land_speed_high_mps`` above ``land_alt_low_m``,
  then ``limits.land_speed_mps``), and the vehicle stays armed on the ground ``disarm_after_s``
  before the autopilot disarms it (PX4 COM_DISARM_LAND), drawing its idle power.

It is a :class:`~couav.energy.model.navigator.FleetNavigator` for ``fly(..., navigator=)``: each
vehicle's :class:`~couav.energy.model.navigator.Mission` gives its go-to targets, speeds, holds and
take-off altitude; ``sync[i][k]`` says whether go-to ``k`` of vehicle ``i`` ends at a barrier (a
task's take-off is its first waypoint, above where the UAV stands: it is done as soon as the climb
is, and its flag is the take-off's). Barriers are counted per vehicle in order, so every member must
have the same number of them, as a task's steps do.

A waypoint may instead be the end of a timed trajectory (``timelines[i][k]``, a
:class:`~couav.energy.model.trajectory.Timeline`): the UAV flies it as its agent does, the
timeline's point and velocity given to the position controller at every instant, from
``trajectory_lead_s`` after the action began (the agents agree on that start: the barrier before it
releases them together) until the timeline's end has been reached by the arrival rule.

A vehicle may wait on the ground, disarmed, before its take-off (``ground_s[i]``: a task's hold
before the take-off, which lets the lower layers of a fleet start later so that all reach their
altitudes together): its mission starts that late.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from couav.energy.model.fleet import FleetModel
from couav.energy.model.navigator import FleetNavigator, Phase, WaypointMission
from couav.energy.model.trajectory import Timeline
from couav.errors import ValidationError

_WAIT = -1  # item value while a vehicle waits at a barrier (the go-to before it is done)
_TAKEOFF, _MISSION, _LAND, _LANDED = (
    int(p) for p in (Phase.TAKEOFF, Phase.MISSION, Phase.LAND, Phase.LANDED)
)


@dataclass(frozen=True)
class AgentRule:
    """How an agent decides an action is done and moves on (vehicle seconds, metres)."""

    arrive_radius_m: float = 1.0  # couav.agent.params.AgentParams.acceptance_radius_m
    barrier_latency_s: float = 0.0  # from the last arrival to every member's next command
    disarm_after_s: float = 2.0  # armed on the ground after touch-down (PX4 COM_DISARM_LAND)
    # a trajectory starts this long after its action begins: couav.agent.flight's READY_LEAD_S,
    # the lead of a trajectory after a barrier (the agent follows its first point already while
    # it waits there: no mode switch left to wait for)
    trajectory_lead_s: float = 0.3


class StepNavigator(FleetNavigator):
    """Flies each vehicle's go-tos to a stop and holds every vehicle at each barrier until all
    members have arrived (see the module docstring)."""

    def __init__(
        self,
        fleet: FleetModel,
        sync: Sequence[Sequence[bool]],
        rule: AgentRule | None = None,
        timelines: Sequence[Mapping[int, Timeline]] | None = None,
        ground_s: Sequence[float] | None = None,
    ) -> None:
        super().__init__(fleet, disarm_on_land=False)
        self.ground_s = [float(g) for g in ground_s] if ground_s is not None else [0.0] * fleet.n
        if len(self.ground_s) != fleet.n or not all(g >= 0.0 for g in self.ground_s):
            raise ValidationError(
                f"ground_s needs one wait >= 0 s per vehicle ({fleet.n}), got {ground_s!r}",
                "ground_s",
            )
        self._waiting: dict[int, tuple[WaypointMission, int]] = {}  # vehicle -> its start
        self.timelines = [dict(t) for t in timelines] if timelines is not None else []
        if timelines is not None and len(self.timelines) != fleet.n:
            raise ValidationError(
                f"{len(self.timelines)} timeline maps for {fleet.n} vehicles", "timelines"
            )
        self._following: dict[int, tuple[Timeline, float]] = {}  # vehicle -> (timeline, start)
        self._rows = None  # the followed timelines as arrays (_timeline_rows)
        self._cursor = np.zeros(fleet.n, dtype=np.int64)  # each one's segment last step
        if len(sync) != fleet.n:
            raise ValidationError(f"{len(sync)} sync lists for {fleet.n} vehicles", "sync")
        self.sync = [list(map(bool, s)) for s in sync]
        counts = {sum(s) for s in self.sync}
        if len(counts) > 1:
            raise ValidationError(
                f"every member needs the same number of barriers, got {sorted(counts)}", "sync"
            )
        self.rule = rule or AgentRule()
        n = fleet.n
        self.barrier = np.zeros(n, dtype=np.int64)  # barriers passed so far
        self.arrived = np.full(n, -1, dtype=np.int64)  # the barrier it waits at (-1: none)
        self._release_at: dict[int, float] = {}  # barrier -> vehicle time it releases
        self._touchdown = np.full(n, np.nan)
        self._next = np.zeros(n, dtype=np.int64)  # the go-to after the barrier

    @property
    def done(self) -> np.ndarray:
        out = ((self.phase == int(Phase.LANDED)) & ~self.fleet.armed) | (
            self.phase == int(Phase.IDLE)
        )
        out[list(self._waiting)] = False  # on the ground until its take-off
        return out

    def start(self, i: int, mission: WaypointMission, item: int = 0) -> None:
        if len(self.sync[i]) != len(mission.waypoints):
            raise ValidationError(
                f"vehicle {i}: {len(self.sync[i])} sync flags for "
                f"{len(mission.waypoints)} waypoints",
                "sync",
            )
        stop_everywhere = WaypointMission(
            mission.waypoints,
            speed_mps=mission.speed_mps,
            speeds=mission.speeds,
            hold_s=mission.hold_s,
            takeoff_alt_m=mission.takeoff_alt_m,
            land=mission.land,
            acceptance_radius_m=self.rule.arrive_radius_m,
            stop_at_waypoints=True,
        )
        if self.fleet.time_s + 1e-9 < self.ground_s[i]:  # the agent arms once its wait is over
            self._waiting[i] = (stop_everywhere, item)
            self.fleet.armed[i] = False
            return
        super().start(i, stop_everywhere, item)

    def _goto_item(self, i: int, k: int) -> None:
        tl = self.timelines[i].get(k) if self.timelines else None
        if tl is None:
            if self._following.pop(i, None) is not None:
                self._rows = None
            super()._goto_item(i, k)
            return
        self.item[i] = k
        self._set_phase(i, Phase.MISSION)
        self._following[i] = (tl, self.fleet.time_s + self.rule.trajectory_lead_s)
        self._rows, self._cursor[i] = None, 0
        self._follow(i)

    def _follow(self, i: int) -> None:
        """Give the controller the timeline's point and velocity at this instant."""
        tl, t0 = self._following[i]
        f = self.fleet
        point, velocity = tl.at(f.time_s - t0 + float(tl.points[0, 0]))
        f.goto(i, point, speed_h=float(f.max_speed_h[i]), velocity=velocity)

    def _follow_all(self) -> None:
        """:meth:`_follow` for every vehicle flying its timeline now, in one go-to: what a hundred
        go-tos of one step each set (a timeline's points are finite, checked when it was made).
        Each vehicle's segment is found from the last one (time only moves on): no search."""
        idx = [
            i
            for i in self._following
            if self.phase[i] == _MISSION and self.item[i] != _WAIT and self.arrived[i] < 0
        ]
        if not idx:
            return
        f = self.fleet
        row, T, P, length, start = self._timeline_rows()
        ii = np.array(idx)
        r = np.array([row[i] for i in idx])
        n = length[r]
        q = f.time_s - start[r] + T[r, 0]
        k = self._cursor[ii]
        while True:  # the last point at or before q, as Timeline.at's searchsorted finds it
            on = (k + 1 < n) & (T[r, np.minimum(k + 1, n - 1)] <= q)
            if not on.any():
                break
            k = k + on
        self._cursor[ii] = k
        ka = np.minimum(k, np.maximum(n - 2, 0))
        kb = np.minimum(ka + 1, T.shape[1] - 1)
        a, b = P[r, ka], P[r, kb]
        dt = T[r, kb] - T[r, ka]
        with np.errstate(divide="ignore", invalid="ignore"):
            v = (b - a) / dt[:, None]
            point = a + v * (q - T[r, ka])[:, None]
        first = (q <= T[r, 0]) | (n == 1)
        last = ~first & (q >= T[r, n - 1])
        flat = ~first & ~last & (dt <= 0)
        point[first], point[last], point[flat] = P[r[first], 0], P[r[last], n[last] - 1], b[flat]
        v[first | last | flat] = 0.0
        f.goto(ii, point, velocity=v)
        f.speed_h[idx] = f.max_speed_h[idx]

    def _timeline_rows(self):
        """The timelines being followed as padded arrays (rebuilt when one starts or ends):
        vehicle -> row, times (inf past the end), points, lengths, start times."""
        if self._rows is None:
            items = list(self._following.items())
            width = max(len(tl.points) for _, (tl, _) in items)
            T = np.full((len(items), width), np.inf)
            P = np.zeros((len(items), width, 3))
            length = np.empty(len(items), dtype=np.int64)
            start = np.empty(len(items))
            for r, (_, (tl, t0)) in enumerate(items):
                p = tl.points
                T[r, : len(p)], P[r, : len(p)] = p[:, 0], p[:, 1:]
                length[r], start[r] = len(p), t0
            self._rows = ({i: r for r, (i, _) in enumerate(items)}, T, P, length, start)
        return self._rows

    # --- the agent's rules ---------------------------------------------------------------------
    def _arrived(self, i: int) -> bool:
        f = self.fleet
        d = f.target[i] - (f.position[i] + f.estimate_error[i])
        r = self.rule.arrive_radius_m
        return math.hypot(d[0], d[1]) <= r and abs(d[2]) <= r + 0.5

    def _wait_at_barrier(self, i: int, then: int) -> None:
        self.arrived[i] = self.barrier[i]
        self._next[i] = then
        self.item[i] = _WAIT
        members = np.flatnonzero(~self.done)
        b = int(self.barrier[i])
        if all(self.arrived[j] == b for j in members):
            self._release_at[b] = self.fleet.time_s + self.rule.barrier_latency_s

    def _after_goto(self, i: int, k: int) -> None:
        """Go-to ``k`` is done (and its hold over): a barrier, the next go-to, or the landing."""
        nxt = k + 1 if k + 1 < len(self._plans[i].wps) else -1
        if self.sync[i][k]:
            self._wait_at_barrier(i, nxt)
        else:
            self._continue(i, nxt)

    def _continue(self, i: int, nxt: int) -> None:
        if nxt >= 0:
            self._goto_item(i, nxt)
        else:
            self._after_last(i)

    def step(self, dt: float) -> bool:
        f = self.fleet
        self._changed = False
        t = f.time_s
        for i, (mission, item) in list(self._waiting.items()):
            if t + 1e-9 >= self.ground_s[i]:
                del self._waiting[i]
                f.armed[i] = True
                super().start(i, mission, item)
                self._changed = True
        for b, at in list(self._release_at.items()):
            if t + 1e-9 >= at:
                del self._release_at[b]
                for j in np.flatnonzero(self.arrived == b):
                    self.arrived[j] = -1
                    self.barrier[j] = b + 1
                    self._emit(int(j), "released", b)
                    self._continue(int(j), int(self._next[j]))
        self._follow_all()
        for i in range(f.n):
            ph = self.phase[i]
            if ph == _TAKEOFF:
                alt = float(f.target[i, 2])
                if self._est_z(i) >= alt - max(0.5, 0.05 * alt):
                    self._emit(i, "takeoff_done")
                    self._goto_item(i, int(self.item[i]))
            elif ph == _MISSION and self.item[i] != _WAIT and self.arrived[i] < 0:
                k = int(self.item[i])
                plan = self._plans[i]
                if i in self._following:  # its point of this instant set above
                    tl, t0 = self._following[i]
                    if t - t0 < tl.duration_s or not self._arrived(i):
                        continue
                    del self._following[i]
                    self._rows = None
                if math.isnan(self.hold_left[i]):
                    if not self._arrived(i):
                        continue
                    self._emit(i, "reached", k)
                    self.hold_left[i] = plan.hold[k]
                if plan.hold[k] > 0:  # the task's hold_s: hover there, then go on
                    self.hold_left[i] -= dt
                    if self.hold_left[i] > 0.0:
                        continue
                self.hold_left[i] = np.nan
                self._after_goto(i, k)
            elif ph == _LAND:
                self._landing_speed(i)
                if f.on_ground[i]:
                    self._set_phase(i, Phase.LANDED)
                    self._emit(i, "landed")
                    self._touchdown[i] = t
                    self._changed = True
            elif ph == _LANDED and f.armed[i]:
                if t - self._touchdown[i] >= self.rule.disarm_after_s - 1e-9:
                    f.armed[i] = False
                    self._changed = True
        return self._changed


def step_navigator(
    sync: Sequence[Sequence[bool]],
    rule: AgentRule | None = None,
    timelines: Sequence[Mapping[int, Timeline]] | None = None,
    ground_s: Sequence[float] | None = None,
):
    """A navigator factory for ``fly(..., navigator=)``."""
    return lambda fleet: StepNavigator(fleet, sync, rule, timelines, ground_s)


__all__ = ["AgentRule", "StepNavigator", "step_navigator"]
