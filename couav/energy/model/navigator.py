"""Waypoint missions flown by the position controller: take off, waypoints, return, land.

:class:`FleetNavigator` sequences missions for every vehicle of a :class:`FleetModel` (the
offline mode); :class:`Navigator` is the same sequencer for one :class:`Multirotor` (a MAVLink
vehicle's AUTO mode). A waypoint with no hold is flown through as PX4 does (``corner.py``): at the
corner speed that the turn, the next leg and the speeds allow, switching to the next leg inside the
acceptance radius (or once past the waypoint along its leg); a waypoint with a hold, the last one,
and every one when the vehicle type's motion does not pass through, must be reached and the vehicle
nearly stopped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from couav.energy.model.corner import ALT_SAME_M, corner_speed, pass_target, passed
from couav.energy.model.fleet import FleetModel
from couav.errors import Problem, ValidationError, check_number, number_or_problem


class Phase(IntEnum):
    IDLE = 0  # no mission running: the navigator leaves the vehicle alone
    TAKEOFF = 1
    MISSION = 2
    RETURN = 3
    LAND = 4
    LANDED = 5  # done (and disarmed if the navigator disarms on landing)
    PAUSED = 6  # braking or holding mid-mission; resume() continues


_IDLE, _TAKEOFF, _LAND, _LANDED = (
    int(Phase.IDLE),
    int(Phase.TAKEOFF),
    int(Phase.LAND),
    int(Phase.LANDED),
)


@dataclass
class WaypointMission:
    """What one vehicle is to fly, local ENU metres from home."""

    waypoints: list[list[float]]
    speed_mps: float | None = None  # None: the vehicle type's cruise speed
    speeds: list[float | None] | None = (
        None  # per waypoint: speed on the leg toward it (DO_CHANGE_SPEED)
    )
    hold_s: list[float] | None = None
    takeoff_alt_m: float | None = None  # None: the first waypoint's altitude
    land: bool = True  # land at the end (at home when return_home)
    return_home: bool = False
    acceptance_radius_m: float | None = None
    stop_at_waypoints: bool = False  # stop at every waypoint, as a go-to per point does (GUIDED)

    def __post_init__(self) -> None:
        problems: list[Problem] = []
        try:
            wps = np.array(self.waypoints, dtype=float)
        except (TypeError, ValueError):
            raise ValidationError(
                "must be a list of [east, north, up] points", "waypoints"
            ) from None
        if wps.ndim != 2 or wps.shape[1] != 3 or len(wps) == 0:
            raise ValidationError(
                "must be a non-empty list of [east, north, up] points", "waypoints"
            )
        for k, w in enumerate(wps):
            if not np.all(np.isfinite(w)):
                problems.append(
                    Problem(f"waypoints[{k}]", f"must be finite numbers, got {list(w)}")
                )
            elif w[2] < 0:
                problems.append(Problem(f"waypoints[{k}].z", f"is below the ground: {w[2]}"))
        self.waypoints = wps.tolist()
        for name in ("speeds", "hold_s"):
            lst = getattr(self, name)
            if lst is not None and len(lst) != len(wps):
                problems.append(Problem(name, f"has {len(lst)} entries for {len(wps)} waypoints"))
        for k, s in enumerate(self.speeds or []):
            if s is not None:
                number_or_problem(s, f"speeds[{k}]", problems, lo=0, lo_open=True)  # m/s
        for k, h in enumerate(self.hold_s or []):
            number_or_problem(h, f"hold_s[{k}]", problems, lo=0)  # s
        for name in ("speed_mps", "takeoff_alt_m", "acceptance_radius_m"):
            v = getattr(self, name)
            if v is not None:
                number_or_problem(v, name, problems, lo=0, lo_open=True)
        if problems:
            raise ValidationError(problems)

    def path_length_m(self, start=None) -> float:
        pts = np.array(self.waypoints)
        if start is not None:
            pts = np.vstack([start, pts])
        return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


@dataclass
class NavEvent:
    uav: int  # vehicle index in the fleet
    kind: str  # "takeoff_done", "reached", "mission_done", "landed"
    item: int  # waypoint index for "reached", else -1
    time_s: float


@dataclass
class _Plan:
    mission: WaypointMission
    home: np.ndarray
    wps: np.ndarray
    speeds: np.ndarray
    hold: np.ndarray
    stop: np.ndarray  # must stop at waypoint k (hold or last)
    radius: float
    events: list[NavEvent] = field(default_factory=list)

    def origin(self, k: int) -> np.ndarray:
        """Where leg ``k`` (toward waypoint ``k``) begins: the waypoint before, or the start."""
        return self.wps[k - 1] if k > 0 else self.home


class FleetNavigator:
    """Flies one :class:`WaypointMission` per vehicle of a fleet; call :meth:`step` after each
    ``fleet.step``."""

    def __init__(self, fleet: FleetModel, disarm_on_land: bool = True) -> None:
        self.fleet = fleet
        n = fleet.n
        self.disarm_on_land = disarm_on_land
        self.phase = np.full(n, Phase.IDLE, dtype=np.int64)
        self.item = np.full(n, -1, dtype=np.int64)
        self.hold_left = np.full(n, np.nan)
        self._plans: list[_Plan | None] = [None] * n
        self._paused_phase = np.full(n, Phase.IDLE, dtype=np.int64)
        self._screen = np.full(
            n, 1.0
        )  # a vehicle farther than this from its target has nothing to do
        self._watch = np.full(
            n, -1.0
        )  # per vehicle: the screen of its phase (-1 idle, inf while landing)
        self._changed = False

    # --- control --------------------------------------------------------------
    def start(self, i: int, mission: WaypointMission, item: int = 0) -> None:
        """Start ``mission`` on vehicle ``i`` at waypoint ``item`` (taking off first when on the
        ground)."""
        if not 0 <= item < len(mission.waypoints):
            raise ValidationError(
                f"mission has no item {item} (it has {len(mission.waypoints)})", "item"
            )
        f = self.fleet
        t = f.types[i]
        wps = np.array(mission.waypoints, float)
        motion = t.motion
        base = mission.speed_mps if mission.speed_mps is not None else t.limits.speed_h_mps
        # the speed the vehicle really cruises at: commanded x its profile's factor (the fleet
        # model clips it to the type's maximum)
        speeds = motion.cruise_speed_factor * np.array(
            [base if s is None else s for s in (mission.speeds or [None] * len(wps))], float
        )
        hold = np.array(mission.hold_s or [0.0] * len(wps), float)
        stop = (hold > 0) | bool(mission.stop_at_waypoints) | (not motion.pass_through)
        # a corner where the altitude changes is a stop (corner.py: its speed is 0), reached and
        # slowed to as any stop is, not let go of at the acceptance radius still moving
        stop[:-1] |= np.abs(np.diff(wps[:, 2])) > ALT_SAME_M
        stop[-1] = True
        hold = np.where(stop, hold + motion.dwell_s, hold)
        radius = mission.acceptance_radius_m or t.nav.acceptance_radius_m
        self._screen[i] = max(radius, 1.0)
        est = f.position[i] + f.estimate_error[i]  # the navigator knows the estimate, not the truth
        self._plans[i] = _Plan(mission, est, wps, speeds, hold, stop, radius)
        if not f.armed[i]:
            f.armed[i] = True
            f.target[i] = est
            f.v_ref[i] = f.a_ref[i] = f.vel_int[i] = 0.0
        self.item[i] = item
        self.hold_left[i] = np.nan
        if (
            f.position[i, 2] < 0.5
        ):  # on the ground (a land detector knows it, whatever the estimate says)
            alt = (
                mission.takeoff_alt_m
                if mission.takeoff_alt_m is not None
                else max(wps[item, 2], 1.0)
            )
            self._set_phase(i, Phase.TAKEOFF)
            f.goto(i, (est[0], est[1], alt), speed_up=t.motion.takeoff_speed_mps)
        else:
            self._goto_item(i, item)

    def pause(self, i: int) -> None:
        if self.phase[i] in (Phase.TAKEOFF, Phase.MISSION, Phase.RETURN):
            self._paused_phase[i] = self.phase[i]
            self._set_phase(i, Phase.PAUSED)
            self.fleet.hold(i)

    def resume(self, i: int) -> None:
        if self.phase[i] == Phase.PAUSED:
            self._set_phase(i, self._paused_phase[i])
            self._retarget(i)

    def stop(self, i: int) -> None:
        """Forget the mission: the vehicle keeps its current target."""
        self._set_phase(i, Phase.IDLE)

    def set_speed(self, i: int, speed_mps: float) -> None:
        """DO_CHANGE_SPEED: this speed from now on, for every remaining leg."""
        speed_mps = check_number(speed_mps, "speed_mps", lo=0, lo_open=True)  # m/s
        plan = self._plans[i]
        if plan is None:
            return
        plan.speeds[max(self.item[i], 0) :] = (
            speed_mps * self.fleet.types[i].motion.cruise_speed_factor
        )
        if self.phase[i] in (Phase.MISSION, Phase.RETURN):
            self._retarget(i)

    def events(self, i: int) -> list[NavEvent]:
        plan = self._plans[i]
        return [] if plan is None else plan.events

    @property
    def done(self) -> np.ndarray:
        return (self.phase == _LANDED) | (self.phase == _IDLE)

    # --- sequencing -----------------------------------------------------------
    def _set_phase(self, i: int, phase) -> None:
        self.phase[i] = phase
        self._changed = True
        p = int(phase)
        self._watch[i] = (
            np.inf if p == _LAND else (self._screen[i] if _TAKEOFF <= p < _LAND else -1.0)
        )

    def _goto_item(self, i: int, k: int) -> None:
        plan = self._plans[i]
        f = self.fleet
        self.item[i] = k
        self._set_phase(i, Phase.MISSION)
        target = plan.wps[k]
        if not plan.stop[k]:  # through it at the corner speed: a target beyond it on the leg
            t = f.types[i]
            origin = plan.origin(k)
            v = corner_speed(
                origin,
                target,
                plan.wps[k + 1],
                float(plan.speeds[k]),
                float(plan.speeds[k + 1]),
                t.limits.accel_h_mps2,
                plan.radius,
                t.motion.corner_accel_factor,
            )
            lag = 1.0 / t.controller.vel_shape_gain  # braked toward the corner speed
            target = pass_target(
                origin, target, v, plan.radius, t.limits.accel_h_mps2, t.controller.pos_gain, lag
            )
            # the screen must see the waypoint's circle from a target beyond it
            self._watch[i] = (
                self._screen[i] + plan.radius + float(np.linalg.norm(target - plan.wps[k]))
            )
        speed_h, speed_z = _straight_leg(
            plan.wps[k] - (f.position[i] + f.estimate_error[i]),
            float(plan.speeds[k]),
            float(f.default_speed_up[i]),
            float(f.default_speed_down[i]),
        )
        braked = None if plan.stop[k] else True
        if speed_z is None:
            f.goto(i, target, speed_h=speed_h, braked=braked)
        else:
            f.goto(i, target, speed_h=speed_h, speed_up=speed_z, speed_down=speed_z, braked=braked)

    def _retarget(self, i: int) -> None:
        ph = self.phase[i]
        plan = self._plans[i]
        f = self.fleet
        if ph == Phase.MISSION:
            self._goto_item(i, int(self.item[i]))
        elif ph == Phase.TAKEOFF:
            alt = (
                plan.mission.takeoff_alt_m
                if plan.mission.takeoff_alt_m is not None
                else max(plan.wps[0, 2], 1.0)
            )
            f.goto(
                i, (plan.home[0], plan.home[1], alt), speed_up=f.types[i].motion.takeoff_speed_mps
            )
        elif ph == Phase.RETURN:
            f.goto(i, (plan.home[0], plan.home[1], self._est_z(i)), speed_h=float(plan.speeds[-1]))

    def _landing_speed(self, i: int) -> None:
        """A two-stage landing (the type's motion): faster until the low altitude."""
        f = self.fleet
        high = f.types[i].motion.land_speed_high_mps
        if high is not None:
            low = self._est_z(i) - self._plans[i].home[2] <= f.types[i].motion.land_alt_low_m
            f.speed_down[i] = f.land_speed[i] if low else high

    def _est_z(self, i: int) -> float:
        return float(self.fleet.position[i, 2] + self.fleet.estimate_error[i, 2])

    def _emit(self, i: int, kind: str, item: int = -1) -> None:
        self._plans[i].events.append(NavEvent(i, kind, item, self.fleet.time_s))

    def _after_last(self, i: int) -> None:
        plan = self._plans[i]
        f = self.fleet
        self._emit(i, "mission_done")
        if plan.mission.return_home:
            self._set_phase(i, Phase.RETURN)
            f.goto(i, (plan.home[0], plan.home[1], self._est_z(i)), speed_h=float(plan.speeds[-1]))
        elif plan.mission.land:
            self._set_phase(i, Phase.LAND)
            f.land(i)
        else:
            self._set_phase(i, Phase.IDLE)  # hover at the last waypoint

    def step(self, dt: float) -> bool:
        """Advance every running mission by what the vehicles did in the last ``dt``; True if a
        phase changed."""
        f = self.fleet
        # Cheap vectorised screen (the distances come from the step kernel); the few vehicles with
        # something to do are handled one by one.
        near = f.target_dist < self._watch
        self._changed = False
        if near.any():
            for i in np.flatnonzero(near):
                self._step_one(int(i), float(f.target_dist[i]), float(f.speed[i]), dt)
        return self._changed

    def _step_one(self, i: int, dist: float, speed: float, dt: float) -> None:
        f = self.fleet
        plan = self._plans[i]
        ph = self.phase[i]
        slow = speed <= f.types[i].nav.arrive_speed_mps
        if ph == Phase.TAKEOFF:
            if abs(f.target[i, 2] - self._est_z(i)) < 0.5:
                self._emit(i, "takeoff_done")
                self._goto_item(i, int(self.item[i]))
        elif ph == Phase.MISSION:
            k = int(self.item[i])
            if not plan.stop[k]:
                est = f.position[i] + f.estimate_error[i]
                if passed(plan.origin(k), plan.wps[k], est, plan.radius):
                    self._emit(i, "reached", k)
                    self._goto_item(i, k + 1)
                return
            if dist >= plan.radius:
                return
            if not slow and math.isnan(self.hold_left[i]):
                return
            if math.isnan(self.hold_left[i]):
                self._emit(i, "reached", k)
                self.hold_left[i] = plan.hold[k]
            self.hold_left[i] -= dt
            if self.hold_left[i] <= 0.0:
                self.hold_left[i] = np.nan
                if k + 1 < len(plan.wps):
                    self._goto_item(i, k + 1)
                else:
                    self._after_last(i)
        elif ph == Phase.RETURN:
            if dist < plan.radius and slow:
                if plan.mission.land:
                    self._set_phase(i, Phase.LAND)
                    f.land(i)
                else:
                    self._set_phase(i, Phase.IDLE)
        elif ph == Phase.LAND:
            self._landing_speed(i)
            if f.on_ground[i]:
                self._set_phase(i, Phase.LANDED)
                self._emit(i, "landed")
                if self.disarm_on_land:
                    f.armed[i] = False


class Navigator:
    """The mission sequencer of one :class:`~couav.energy.model.multirotor.Multirotor`."""

    def __init__(self, vehicle, disarm_on_land: bool = True) -> None:
        self.vehicle = vehicle
        self._nav = FleetNavigator(vehicle.fleet, disarm_on_land) if vehicle._owner else None
        if self._nav is None:
            raise ValidationError(
                "a Navigator drives a Multirotor that owns its model; use FleetNavigator for a "
                "fleet"
            )
        self._seen = 0

    def start(self, mission: WaypointMission, item: int = 0) -> None:
        self._nav.start(0, mission, item)
        self._seen = 0  # a new mission has a new event list

    def pause(self) -> None:
        self._nav.pause(0)

    def resume(self) -> None:
        self._nav.resume(0)

    def stop(self) -> None:
        self._nav.stop(0)

    def set_speed(self, speed_mps: float) -> None:
        self._nav.set_speed(0, speed_mps)

    def step(self, dt: float) -> list[NavEvent]:
        """Sequence after the vehicle's step; returns the events of this step (e.g. waypoint
        reached)."""
        self._nav.step(dt)
        ev = self._nav.events(0)
        new, self._seen = ev[self._seen :], len(ev)
        return new

    @property
    def phase(self) -> Phase:
        return Phase(int(self._nav.phase[0]))

    @property
    def events(self) -> list[NavEvent]:
        """Every event of the current mission so far."""
        return list(self._nav.events(0))

    @property
    def current(self) -> int:
        """Index of the waypoint being flown to (-1 before a mission)."""
        return int(self._nav.item[0])

    @property
    def done(self) -> bool:
        return bool(self._nav.done[0])


__all__ = ["Phase", "WaypointMission", "NavEvent", "FleetNavigator", "Navigator"]


def _straight_leg(
    leg: np.ndarray, speed_h: float, speed_up: float, speed_down: float
) -> tuple[float, float | None]:
    """(horizontal, vertical speed) that fly a leg climbing or descending on its straight line,
    as PX4's and ArduCopter's missions do: the slower axis sets the pace and the other is slowed
    to arrive with it (a controller limiting each axis alone flies the horizontal part first and
    finishes the climb standing). ``None``: the vertical speeds as the vehicle type has them."""
    dh, dz = float(np.hypot(leg[0], leg[1])), float(leg[2])
    if dh < 0.5 or abs(dz) < 0.5 or speed_h <= 0:
        return speed_h, None
    vz = speed_up if dz > 0 else speed_down
    t_h, t_z = dh / speed_h, abs(dz) / vz
    if t_z > t_h:
        return dh / t_z, None
    return speed_h, abs(dz) / t_h
