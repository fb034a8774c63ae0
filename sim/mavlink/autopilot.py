"""PX4-like flight-mode logic for one simulated multirotor.

The autopilot decides *where to go*: takeoff, hold, go-to, mission, return, land, and the
failsafes (battery, GPS loss, data-link loss, geofence). The airframe decides *how the
body gets there* (its position controller, wind, battery). Everything here runs on
vehicle time, so a mission flown at 10x speed-up is the same mission.

Commands return ``(MAV_RESULT, reason)``; ``reason`` goes out as a STATUSTEXT when a
command is refused, as PX4 does.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as C

from couav.energy.model import corner
from couav.geo import LocalFrame
from sim.mavlink import mission as msn
from sim.mavlink.airframe import Airframe
from sim.mavlink.logic import VehicleState
from sim.mavlink.params import ParamStore
from sim.mavlink.px4_modes import FlightMode

ACCEPTED = C.MAV_RESULT_ACCEPTED
DENIED = C.MAV_RESULT_DENIED
TEMPORARILY_REJECTED = C.MAV_RESULT_TEMPORARILY_REJECTED
UNSUPPORTED = C.MAV_RESULT_UNSUPPORTED
FAILED = C.MAV_RESULT_FAILED

ON_GROUND = C.MAV_LANDED_STATE_ON_GROUND
IN_AIR = C.MAV_LANDED_STATE_IN_AIR
TAKING_OFF = C.MAV_LANDED_STATE_TAKEOFF
LANDING = C.MAV_LANDED_STATE_LANDING

ALT_TOLERANCE_M = 0.3  # takeoff / altitude targets count as reached within this
MISSION_ALT_ACCEPT_M = 0.8

log = logging.getLogger(__name__)

Result = tuple[int, str]
STALL_S = 0.2  # wall s between two physics steps beyond which the simulator itself stalled
OFFBOARD_LOSS_VEHICLE_S = 1.0
"""Vehicle s without a setpoint after which offboard is lost (PX4's COM_OF_LOSS_T default):
a simulator that itself slows under load (its vehicle clock slips) has not waited that long."""
OFFBOARD_TIMEOUT_S = 1.0
"""... and wall s, counted up to what the simulator has read of its socket: the sender streams
on the wall clock (MAVSDK resends the last setpoint at 20 Hz of wall time whatever the
speed-up), and one starved for less than PX4's own second is late, not gone. At 1x both are
PX4's COM_OF_LOSS_T. Measured on the 20-UAV demo at 10x with twenty agents in one process at
a load of 4.4: the silences read were 0.50-1.37 wall s (median 0.56) and 1.0-1.8 vehicle s."""


# --- behaviours: one thing the vehicle is doing, advanced every step ---------------------------


class Behaviour:
    def start(self, ap: Px4FlightLogic) -> None: ...

    def update(self, ap: Px4FlightLogic, dt: float) -> bool:
        """Advance; True when done."""
        return False


@dataclass
class Climb(Behaviour):
    """Vertical takeoff (or altitude change) to ``alt`` above the local origin."""

    alt: float

    def start(self, ap):
        p = ap.pos
        self.target = np.array([p[0], p[1], self.alt])
        ap.body.goto(
            self.target,
            speed_h=ap.cruise_speed,
            speed_up=ap.p("MPC_TKO_SPEED"),
            speed_down=ap.p("MPC_Z_VEL_MAX_DN"),
        )

    def update(self, ap, dt):
        return abs(ap.pos[2] - self.alt) < ALT_TOLERANCE_M


@dataclass
class FlyTo(Behaviour):
    target: np.ndarray
    accept_radius: float = 1.0
    speed_h: float | None = None

    def start(self, ap):
        ap.body.goto(
            self.target,
            speed_h=self.speed_h or ap.cruise_speed,
            speed_up=ap.p("MPC_Z_VEL_MAX_UP"),
            speed_down=ap.p("MPC_Z_VEL_MAX_DN"),
        )

    def update(self, ap, dt):
        d = ap.pos - self.target
        return (
            float(np.hypot(d[0], d[1])) <= self.accept_radius and abs(d[2]) <= MISSION_ALT_ACCEPT_M
        )


@dataclass
class PassThrough(FlyTo):
    """A mission waypoint flown through, as PX4 flies one without a hold: at the corner speed
    toward ``next_wp`` (``couav.energy.model.corner``, the flight model's own rule), done inside
    the acceptance radius or once past the waypoint along its leg from ``origin``."""

    origin: np.ndarray | None = None
    next_wp: np.ndarray | None = None
    speed_out: float | None = None

    def start(self, ap):
        vt = ap.body.vehicle_type
        speed_in = self.speed_h or ap.cruise_speed
        v = corner.corner_speed(
            self.origin,
            self.target,
            self.next_wp,
            speed_in,
            self.speed_out or speed_in,
            vt.limits.accel_h_mps2,
            self.accept_radius,
            ap.p("MPC_XY_TRAJ_P"),
        )
        aim = corner.pass_target(
            self.origin,
            self.target,
            v,
            self.accept_radius,
            vt.limits.accel_h_mps2,
            vt.controller.pos_gain,
            1.0 / vt.controller.vel_shape_gain,
        )
        ap.body.goto(
            aim,
            speed_h=speed_in,
            speed_up=ap.p("MPC_Z_VEL_MAX_UP"),
            speed_down=ap.p("MPC_Z_VEL_MAX_DN"),
            braked=True,
        )

    def update(self, ap, dt):
        return corner.passed(self.origin, self.target, ap.pos, self.accept_radius)


@dataclass
class Wait(Behaviour):
    """Hover for ``seconds`` (None: forever), where it is or at ``at``."""

    seconds: float | None
    at: np.ndarray | None = None
    elapsed: float = 0.0

    def start(self, ap):
        if self.at is None:
            ap.body.hold()
        else:
            ap.body.goto(
                self.at,
                speed_h=ap.cruise_speed,
                speed_up=ap.p("MPC_Z_VEL_MAX_UP"),
                speed_down=ap.p("MPC_Z_VEL_MAX_DN"),
            )

    def update(self, ap, dt):
        self.elapsed += dt
        return self.seconds is not None and self.seconds >= 0 and self.elapsed >= self.seconds


@dataclass
class Descend(Behaviour):
    def start(self, ap):
        ap.landed_state = LANDING if ap.in_air else ap.landed_state
        self._fast = None
        self._retarget(ap)

    def _retarget(self, ap):
        height = ap.pos[2] - ap.home_local[2]
        fast = height > ap.p("MPC_LAND_ALT1")
        if fast != self._fast:
            self._fast = fast
            ap.body.land(ap.p("MPC_Z_VEL_MAX_DN") if fast else ap.p("MPC_LAND_SPEED"))

    def update(self, ap, dt):
        if ap.body.on_ground:
            ap.touched_down()
            return True
        self._retarget(ap)
        return False


class Offboard(Behaviour):
    """Follow the latest offboard setpoint: a position (go there) or a velocity (a target moving
    ahead)."""

    LOOKAHEAD_S = 2.0
    EXTRAPOLATE_S = 5.0  # vehicle s a moving setpoint is carried on without a new one

    def __init__(self) -> None:
        # the position commanded now (records' tx, ty, tz): a moving setpoint carried on; None
        # for a velocity setpoint
        self.target: np.ndarray | None = None

    def start(self, ap):
        self.update(ap, 0.0)

    def update(self, ap, dt):
        sp = ap.offboard_setpoint
        if sp is None:
            return False
        kind, vec, velocity = sp
        if kind == "position":
            if velocity is not None:
                # a moving setpoint: it moves on at its velocity until the next one arrives (at a
                # speed-up of K a setpoint stream K times sparser in vehicle time stays smooth)
                ahead = min(max(ap.t - ap.offboard_setpoint_t, 0.0), self.EXTRAPOLATE_S)
                vec = vec + velocity * ahead
            self.target = vec
            ap.body.goto(
                vec,
                speed_h=ap.p("MPC_XY_VEL_MAX"),
                speed_up=ap.p("MPC_Z_VEL_MAX_UP"),
                speed_down=ap.p("MPC_Z_VEL_MAX_DN"),
                velocity=velocity,
            )
        else:
            self.target = None
            p = ap.pos
            vh = float(np.hypot(vec[0], vec[1]))
            # far enough ahead that the position controller is speed-limited, not slowing down to
            # arrive
            target = p + vec * max(self.LOOKAHEAD_S, float(np.linalg.norm(vec)))
            target[2] = max(target[2], ap.home_local[2] - 1.0)
            ap.body.goto(
                target,
                speed_h=max(vh, 0.05),
                speed_up=max(vec[2], 0.05),
                speed_down=max(-vec[2], 0.05),
            )
        if ap.landed_state == ON_GROUND and ap.pos[2] - ap.home_local[2] > 0.3:
            ap.landed_state = IN_AIR
        return False


class Chain(Behaviour):
    """Behaviours one after another (RTL is climb, return, descend, wait, land)."""

    def __init__(self, steps: list[Behaviour]) -> None:
        self.steps = steps
        self.i = 0

    def start(self, ap):
        if self.steps:
            self.steps[0].start(ap)

    def update(self, ap, dt):
        while self.i < len(self.steps):
            if not self.steps[self.i].update(ap, dt):
                return False
            self.i += 1
            if self.i < len(self.steps):
                self.steps[self.i].start(ap)
        return True


class MissionRun(Behaviour):
    """Flies the stored mission from ``ap.mission_current``; reports current and reached items."""

    def __init__(self) -> None:
        self.sub: Behaviour | None = None
        self.reached_sent = False
        self.origin: np.ndarray | None = None  # where the leg being flown began

    def start(self, ap):
        self.sub = None
        self.origin = np.array(ap.pos, float)

    def _next_leg(self, ap) -> tuple[np.ndarray, float] | None:
        """The waypoint after the current one and the speed toward it, when the vehicle is to fly
        through the current one (PX4: the next item is a waypoint to fly on to); None: stop."""
        speed = ap.cruise_speed
        for item in ap.mission_items[ap.mission_current + 1 :]:
            if item.command == C.MAV_CMD_DO_CHANGE_SPEED:
                if item.param2 > 0:
                    speed = min(max(item.param2, 0.1), ap.p("MPC_XY_VEL_MAX"))
            elif item.command in msn.POSITIONED:
                if item.command != C.MAV_CMD_NAV_WAYPOINT:
                    return None
                return ap.item_local(item), speed
            elif item.command not in msn.NO_OP_COMMANDS:
                return None  # a delay, a return: the vehicle stops here first
        return None

    def update(self, ap, dt):
        items = ap.mission_items
        if ap.mission_finished or not items:
            return False  # a finished mission loiters, still in Mission mode
        if ap.body.on_ground and ap.landed_state == ON_GROUND:
            first = items[ap.mission_current]
            if first.command != C.MAV_CMD_NAV_TAKEOFF:
                # PX4 takes off by itself when a mission starts on the ground.
                if self.sub is None or not isinstance(self.sub, Climb):
                    ap.landed_state = TAKING_OFF
                    self.sub = Climb(ap.home_local[2] + max(ap.p("MIS_TAKEOFF_ALT"), 1.0))
                    self.sub.start(ap)
                self._advance_sub(ap, dt)
                return False
        if self.sub is None:
            self._begin_item(ap, items[ap.mission_current])
            self.reached_sent = False
            if ap.behaviour is not self:  # the item handed the vehicle to another behaviour (RTL)
                return False
        if self._advance_sub(ap, dt):
            self._item_done(ap)
        return False

    def _advance_sub(self, ap, dt) -> bool:
        done = self.sub.update(ap, dt) if self.sub is not None else True
        if done and isinstance(self.sub, Climb) and ap.landed_state == TAKING_OFF:
            ap.landed_state = IN_AIR
            self.sub = None
            return False
        return done

    def _begin_item(self, ap, item: msn.Item) -> None:
        cmd = item.command
        ap.on_mission_current(ap.mission_current)
        if cmd in (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_LOITER_UNLIM):
            radius = (
                item.param2
                if cmd == C.MAV_CMD_NAV_WAYPOINT and item.param2 > 0
                else ap.p("NAV_ACC_RAD")
            )
            hold = (
                item.param1 if cmd in (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_TIME) else None
            )
            hold = (
                max(0.0, hold)
                if hold is not None and math.isfinite(hold)
                else (None if cmd == C.MAV_CMD_NAV_LOITER_UNLIM else 0.0)
            )
            target = ap.item_local(item)
            through = self._next_leg(ap) if cmd == C.MAV_CMD_NAV_WAYPOINT and hold == 0.0 else None
            if through is None:
                goto = FlyTo(target, radius)
            else:
                next_wp, speed_out = through
                goto = PassThrough(target, radius, None, self.origin, next_wp, speed_out)
            self.sub = _ReachThenWait(goto, hold)
        elif cmd == C.MAV_CMD_NAV_TAKEOFF:
            alt = (
                ap.item_local(item)[2]
                if item.frame in msn.GLOBAL_FRAMES
                else ap.home_local[2] + item.z
            )
            ap.landed_state = TAKING_OFF if ap.body.on_ground else ap.landed_state
            self.sub = _TakeoffClimb(Climb(alt))
        elif cmd == C.MAV_CMD_NAV_LAND:
            target = ap.item_local(item) if (item.x or item.y) else ap.pos
            p = ap.pos
            self.sub = Chain(
                [FlyTo(np.array([target[0], target[1], p[2]]), ap.p("NAV_ACC_RAD")), Descend()]
            )
        elif cmd == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self.sub = None
            ap.mission_finished = True
            ap.start_rtl()
            return
        elif cmd == C.MAV_CMD_NAV_DELAY:
            self.sub = Wait(item.param1 if item.param1 >= 0 else 0.0)
        elif cmd == C.MAV_CMD_DO_CHANGE_SPEED:
            ap.change_speed(int(item.param1), item.param2)
            self.sub = None
        else:
            self.sub = None  # camera, gimbal, servo: nothing a point mass shows
        if self.sub is not None:
            self.sub.start(ap)

    def _item_done(self, ap) -> None:
        item = ap.mission_items[ap.mission_current]
        if not self.reached_sent:
            ap.on_item_reached(ap.mission_current)
        if item.command in msn.POSITIONED:
            goal = getattr(self.sub, "goto", None)
            self.origin = np.array(goal.target if goal is not None else ap.pos, float)
        self.sub = None
        if ap.mission_current + 1 < len(ap.mission_items):
            ap.mission_current += 1
        else:
            ap.mission_finished = True
            if item.command != C.MAV_CMD_NAV_LAND:
                # A finished mission loiters at its last waypoint (trailing DO items have no
                # position).
                last = next(
                    (it for it in reversed(ap.mission_items) if it.command in msn.POSITIONED), None
                )
                Wait(None, at=None if last is None else ap.item_local(last)).start(ap)
            ap.on_mission_current(ap.mission_current)

    def mark_reached(self, ap) -> None:
        if not self.reached_sent:
            self.reached_sent = True
            ap.on_item_reached(ap.mission_current)


class _ReachThenWait(Behaviour):
    """Fly to a waypoint; on arrival report it reached, then hover for its hold time."""

    def __init__(self, goto: FlyTo, hold: float | None) -> None:
        self.goto, self.hold, self.waiting = goto, hold, None

    def start(self, ap):
        self.goto.start(ap)

    def update(self, ap, dt):
        if self.waiting is None:
            if not self.goto.update(ap, dt):
                return False
            ap.mission_item_arrived()
            if self.hold == 0.0:
                return True
            self.waiting = Wait(
                self.hold, at=self.goto.target
            )  # loiter at the waypoint, as PX4 does
            self.waiting.start(ap)
        return self.waiting.update(ap, dt)


class _TakeoffClimb(Behaviour):
    def __init__(self, climb: Climb) -> None:
        self.climb = climb

    def start(self, ap):
        self.climb.start(ap)

    def update(self, ap, dt):
        if self.climb.update(ap, dt):
            if ap.landed_state == TAKING_OFF:
                ap.landed_state = IN_AIR
            return True
        return False


# --- the autopilot -----------------------------------------------------------------------


@dataclass
class Events:
    """Callbacks the MAVLink side turns into messages."""

    text: Callable[[int, str], None] = lambda severity, text: None
    mission_current: Callable[[int], None] = lambda seq: None
    item_reached: Callable[[int], None] = lambda seq: None
    home_changed: Callable[[], None] = lambda: None


class Px4FlightLogic(VehicleState):
    def __init__(
        self,
        body: Airframe,
        frame: LocalFrame,
        params: ParamStore,
        events: Events | None = None,
        gcs_silence: Callable[[], float] | None = None,
    ) -> None:
        self.body = body
        # Seconds since the last GCS heartbeat. The vehicle measures it in wall time: a GCS beats at
        # 1 Hz of wall time whatever the speed-up, so a vehicle-time timeout would fire at 10x.
        self.gcs_silence = gcs_silence or (lambda: self.t - self._last_gcs_heartbeat)
        self.frame = frame
        self.params = params
        self.events = events or Events()
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed_state = ON_GROUND
        self.home_local = np.array(body.gps().position, float)
        self.behaviour: Behaviour | None = None
        self.mission_items: list[msn.Item] = []
        self.fence_items: list[msn.Item] = []
        self.mission_current = 0
        self.mission_finished = False
        self.cruise_speed = self.p("MPC_XY_CRUISE")
        self.t = 0.0
        self._armed_at = 0.0
        self._landed_at: float | None = None
        self._last_gcs_heartbeat = 0.0
        self._dl_lost = False
        self._battery_level = 0  # 0 ok, 1 low, 2 critical, 3 emergency
        self._gps_lost = False
        self._fence_breached = False
        self._fence = None
        self.offboard_setpoint: tuple[str, np.ndarray, np.ndarray | None] | None = None
        self._offboard_at = -math.inf  # wall time of the last setpoint
        self.offboard_setpoint_t = 0.0
        self._offboard_vt = 0.0  # vehicle time of the last setpoint (a repeat too)
        self._stepped_at = -math.inf  # wall time of the last physics step
        # wall time up to which the simulator has read this vehicle's input (None: now, for a
        # logic stepped without sockets): setpoints still waiting in its socket are not late
        self.heard_at: float | None = None
        self.wall: Callable[[], float] = time.monotonic

    # --- small helpers (pos, p, in_air, home_local, home_geo, item_local: VehicleState)
    def _text(self, severity: int, text: str) -> None:
        self.events.text(severity, text)

    def _deny(self, text: str, result: int = DENIED) -> Result:
        self._text(C.MAV_SEVERITY_CRITICAL, text)
        return result, text

    def _set_behaviour(self, behaviour: Behaviour | None, landed_state: int | None = None) -> None:
        """Replace what the vehicle is doing; an interrupted takeoff or landing leaves it in air."""
        if landed_state is not None:
            self.landed_state = landed_state
        elif self.landed_state in (TAKING_OFF, LANDING):
            self.landed_state = IN_AIR
        self.behaviour = behaviour
        if behaviour is not None:
            behaviour.start(self)

    # --- hooks from behaviours -----------------------------------------------------
    def touched_down(self) -> None:
        self.landed_state = ON_GROUND
        self._landed_at = self.t
        self._text(C.MAV_SEVERITY_INFO, "Landing detected")

    def on_mission_current(self, seq: int) -> None:
        self.events.mission_current(seq)

    def on_item_reached(self, seq: int) -> None:
        self.events.item_reached(seq)

    def mission_item_arrived(self) -> None:
        if isinstance(self.behaviour, MissionRun):
            self.behaviour.mark_reached(self)

    # --- commands -------------------------------------------------------------
    def arm(self, force: bool = False) -> Result:
        if self.armed:
            return ACCEPTED, ""
        if self.in_air:
            return self._deny("Arming denied: vehicle in air")
        if not force:
            if not self.body.gps().ok:
                return self._deny("Arming denied: no GPS fix")
            if self.body.soc <= self.p("BAT_CRIT_THR"):
                return self._deny("Arming denied: battery critical")
            if self.mode in (
                FlightMode.MANUAL,
                FlightMode.STABILIZED,
                FlightMode.ACRO,
                FlightMode.ALTCTL,
                FlightMode.POSCTL,
            ):
                return self._deny("Arming denied: no RC in a manual mode")
        self.armed = True
        self._armed_at = self.t
        self._landed_at = None
        self.home_local = np.array(self.pos, float)  # PX4 sets home at arming
        self.events.home_changed()
        self._text(C.MAV_SEVERITY_INFO, "Armed by external command")
        return ACCEPTED, ""

    def disarm(self, force: bool = False) -> Result:
        if not self.armed:
            return ACCEPTED, ""
        if self.in_air and not force:
            return self._deny("Disarming denied: not landed")
        self._disarm(
            "Killed in flight: motors off" if self.in_air else "Disarmed by external command"
        )

        return ACCEPTED, ""

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.behaviour = None
        self._text(C.MAV_SEVERITY_INFO, why)

    def takeoff(self, alt_amsl: float | None = None) -> Result:
        if not self.armed:
            return self._deny("Takeoff denied: disarm")
        if not self.body.gps().ok:
            return self._deny("Takeoff denied: no position")
        rel = (
            (alt_amsl - self.home_geo.alt)
            if alt_amsl is not None and math.isfinite(alt_amsl)
            else self.p("MIS_TAKEOFF_ALT")
        )
        if not 0.5 <= rel <= 1000:
            return self._deny(f"Takeoff denied: altitude {rel:.1f} m above home is out of range")
        self.mode = FlightMode.TAKEOFF
        climb = Climb(self.home_local[2] + rel)
        self._set_behaviour(
            Chain([_TakeoffClimb(climb), _SwitchMode(FlightMode.HOLD, climb)]),
            TAKING_OFF if not self.in_air else IN_AIR,
        )
        return ACCEPTED, ""

    def land(self) -> Result:
        self.mode = FlightMode.LAND
        if self.in_air:
            self._set_behaviour(Descend())
        return ACCEPTED, ""

    def hold(self) -> Result:
        self.mode = FlightMode.HOLD
        if self.landed_state == TAKING_OFF and self.pos[2] - self.home_local[2] < 1.0:
            return (
                ACCEPTED,
                "",
            )  # too close to the ground to stop: the climb finishes, then it holds
        if self.in_air:
            self._set_behaviour(Wait(None))
        return ACCEPTED, ""

    def start_rtl(self) -> Result:
        if not self.body.gps().ok:
            return self._deny("RTL denied: no position")
        self.mode = FlightMode.RTL
        if not self.in_air:
            return ACCEPTED, ""
        home = self.home_local
        p = self.pos
        ret_alt = max(p[2], home[2] + self.p("RTL_RETURN_ALT"))
        desc_alt = min(ret_alt, home[2] + self.p("RTL_DESCEND_ALT"))
        delay = self.p("RTL_LAND_DELAY")
        steps: list[Behaviour] = [Climb(ret_alt), FlyTo(np.array([home[0], home[1], ret_alt]), 1.0)]
        if desc_alt < ret_alt - ALT_TOLERANCE_M:
            steps.append(Climb(desc_alt))
        if delay != 0:
            steps.append(Wait(None if delay < 0 else delay))
        steps.append(Descend())
        self._set_behaviour(Chain(steps))
        return ACCEPTED, ""

    def set_mode(self, mode: FlightMode) -> Result:
        if mode == FlightMode.HOLD or mode == FlightMode.POSCTL or mode == FlightMode.ALTCTL:
            if mode != FlightMode.HOLD and self.armed:
                return self._deny(f"Switching to {mode.label} denied: no RC")
            return self.hold() if mode == FlightMode.HOLD else self._plain_mode(mode)
        if mode == FlightMode.MISSION:
            return self.start_mission()
        if mode == FlightMode.RTL:
            return self.start_rtl()
        if mode == FlightMode.LAND:
            return self.land()
        if mode == FlightMode.TAKEOFF:
            return self.takeoff()
        if mode == FlightMode.OFFBOARD:
            if self.wall() - self._offboard_at > OFFBOARD_TIMEOUT_S:
                return self._deny("Switching to Offboard denied: no offboard setpoints")
            self.mode = FlightMode.OFFBOARD
            self._set_behaviour(Offboard())
            return ACCEPTED, ""
        return self._deny(f"Switching to {mode.label} denied: no RC")

    def _plain_mode(self, mode: FlightMode) -> Result:
        self.mode = mode
        return ACCEPTED, ""

    def reposition(self, target: np.ndarray | None, speed: float | None) -> Result:
        """DO_REPOSITION: go there and hold (PX4 shows Hold while it flies)."""
        if not self.armed or not self.in_air:
            return self._deny("Reposition denied: not flying")
        if not self.body.gps().ok:
            return self._deny("Reposition denied: no position")
        if speed is not None and speed > 0:
            self.cruise_speed = min(speed, self.p("MPC_XY_VEL_MAX"))
        self.mode = FlightMode.HOLD
        p = self.pos
        t = p.copy() if target is None else np.where(np.isfinite(target), target, p)
        self._set_behaviour(
            Chain([FlyTo(t, 0.5), Wait(None, at=t)])
        )  # PX4 loiters AT the reposition point
        return ACCEPTED, ""

    def change_speed(self, kind: int, speed: float) -> Result:
        if speed == -2:
            speed = self.p("MPC_XY_CRUISE")
        if speed < 0 and speed != -1 or not math.isfinite(speed):
            return self._deny(f"Speed change denied: bad speed {speed}")
        if speed == -1:
            return ACCEPTED, ""
        if kind in (0, 1):
            self.cruise_speed = min(max(speed, 0.1), self.p("MPC_XY_VEL_MAX"))
            self._retarget_speed()
        return ACCEPTED, ""

    def _retarget_speed(self) -> None:
        """Re-issue the current go-to so a new cruise speed applies to the leg in flight."""
        t = self.behaviour
        while isinstance(t, (Chain, MissionRun, _ReachThenWait)):
            if isinstance(t, Chain):
                t = t.steps[t.i] if t.i < len(t.steps) else None
            elif isinstance(t, MissionRun):
                t = t.sub
            else:
                t = t.goto if t.waiting is None else None
        if isinstance(t, FlyTo):
            t.start(self)

    def set_offboard_setpoint(self, kind: str, vec: np.ndarray, velocity=None) -> None:
        """SET_POSITION_TARGET_*: ``kind`` is "position" (local ENU; with ``velocity``, ENU m/s, a
        point of a trajectory moving so) or "velocity" (ENU m/s)."""
        new = (
            kind,
            np.asarray(vec, float),
            None if velocity is None else np.asarray(velocity, float),
        )
        old = self.offboard_setpoint
        repeat = (
            old is not None
            and old[0] == kind
            and np.array_equal(old[1], new[1])
            and (old[2] is None) == (new[2] is None)
            and (new[2] is None or np.array_equal(old[2], new[2]))
        )
        if not repeat:  # MAVSDK repeats the last setpoint at 20 Hz: that is no new point
            self.offboard_setpoint = new
            self.offboard_setpoint_t = self.t  # vehicle time it arrived
        self._offboard_at = self.wall()
        self._offboard_vt = self.t

    # --- mission ----------------------------------------------------------------
    def mission_changed(self, mission_type: int, items: list[msn.Item]) -> None:
        if mission_type == msn.MISSION:
            self.mission_items = list(items)
            self.mission_current = 0
            self.mission_finished = False
            if isinstance(self.behaviour, MissionRun):
                self.behaviour.start(self)
            self.on_mission_current(0)
        elif mission_type == msn.FENCE:
            self.fence_items = list(items)
            self._fence = _build_fence(self, items) if items else None
            self._fence_breached = False

    def start_mission(self, first: int | None = None) -> Result:
        if not self.mission_items:
            return self._deny("Mission start denied: no mission")
        if first is not None:
            if not 0 <= first < len(self.mission_items):
                return self._deny(f"Mission start denied: no item {first}")
            self.mission_current = first
            self.mission_finished = False
        elif self.mission_finished:
            self.mission_current = 0
            self.mission_finished = False
        self.mode = FlightMode.MISSION
        self._set_behaviour(MissionRun())
        self.on_mission_current(self.mission_current)
        return ACCEPTED, ""

    def set_mission_current(self, seq: int) -> Result:
        if not 0 <= seq < len(self.mission_items):
            return self._deny(f"Mission item {seq} does not exist")
        self.mission_current = seq
        self.mission_finished = False
        if isinstance(self.behaviour, MissionRun):
            self.behaviour.start(self)
        self.on_mission_current(seq)
        return ACCEPTED, ""

    # --- per step ---------------------------------------------------------------
    def gcs_heartbeat(self) -> None:
        self._last_gcs_heartbeat = self.t
        if self._dl_lost:
            self._dl_lost = False
            self._text(C.MAV_SEVERITY_INFO, "Data link regained")

    def step(self, dt: float) -> None:
        """Advance the flight logic by ``dt`` vehicle seconds, then the body."""
        self.t += dt
        wall = self.wall()
        stalled = wall - self._stepped_at
        if self._stepped_at > -math.inf and stalled > STALL_S:
            # the simulator itself did not run (a loaded machine): setpoints that waited in the
            # socket meanwhile are not late, so the offboard-loss timer does not count the stall
            self._offboard_at += stalled
        self._stepped_at = wall
        if self.behaviour is not None and self.armed:
            if self.behaviour.update(self, dt) and not isinstance(self.behaviour, MissionRun):
                self.behaviour = None
                if self.mode == FlightMode.TAKEOFF:
                    self.mode = FlightMode.HOLD
        self._failsafes()
        self.body.step(dt, self.armed)
        if not self.armed and self.in_air and self.body.on_ground:  # killed in flight: it fell
            self.landed_state = ON_GROUND

    def _offboard_silent(self) -> tuple[float, float] | None:
        """(wall s, vehicle s) since the last setpoint, once both clocks call it lost: the wall
        counted only up to what the simulator has read of its socket (a simulator busy stepping
        twenty vehicles at 10x has not looked), the vehicle clock by its own time."""
        heard = self.wall() if self.heard_at is None else self.heard_at
        gap_wall, gap_vt = heard - self._offboard_at, self.t - self._offboard_vt
        if gap_wall > OFFBOARD_TIMEOUT_S and gap_vt > OFFBOARD_LOSS_VEHICLE_S:
            return gap_wall, gap_vt
        return None

    def _failsafes(self) -> None:
        silent = self._offboard_silent() if self.mode == FlightMode.OFFBOARD else None
        if silent is not None:
            gap_wall, gap_vt = silent
            log.warning(
                "offboard setpoints lost: none for %.2f wall s (stalls taken out), %.2f vehicle s",
                gap_wall,
                gap_vt,
            )
            self._text(
                C.MAV_SEVERITY_CRITICAL,
                f"Failsafe: offboard lost {gap_wall:.2f}s/{gap_vt:.1f}vs, holding",
            )
            self.offboard_setpoint = None
            self.hold()
        if not self.armed:
            return
        if self.landed_state == ON_GROUND:
            since = self._landed_at if self._landed_at is not None else self._armed_at
            limit = (
                self.p("COM_DISARM_LAND")
                if self._landed_at is not None
                else self.p("COM_DISARM_PRFLT")
            )
            if limit >= 0 and self.t - since >= limit:
                self._disarm(
                    "Disarmed by auto disarm on land"
                    if self._landed_at is not None
                    else "Disarmed by auto preflight disarming"
                )
                return
        if not self.in_air:
            return
        # GPS loss: no position to hold, so land where it is (PX4 descends).
        gps_ok = self.body.gps().ok
        if not gps_ok and not self._gps_lost:
            self._gps_lost = True
            self._text(C.MAV_SEVERITY_CRITICAL, "Failsafe: no global position, landing")
            self.land()
        elif gps_ok and self._gps_lost:
            self._gps_lost = False
        # Battery.
        soc = self.body.soc
        level = (
            3
            if soc <= self.p("BAT_EMERGEN_THR")
            else 2
            if soc <= self.p("BAT_CRIT_THR")
            else 1
            if soc <= self.p("BAT_LOW_THR")
            else 0
        )
        if level > self._battery_level:
            self._battery_level = level
            act = int(self.p("COM_LOW_BAT_ACT"))
            name = {1: "low", 2: "critical", 3: "emergency"}[level]
            self._text(
                C.MAV_SEVERITY_WARNING if level == 1 else C.MAV_SEVERITY_CRITICAL,
                f"Battery {name}: {soc * 100:.0f}% remaining",
            )
            if level == 2 and act in (1, 3) and self.mode not in (FlightMode.RTL, FlightMode.LAND):
                self.start_rtl()
            elif level == 3 and act in (2, 3) and self.mode != FlightMode.LAND:
                self.land()
        elif level < self._battery_level:
            self._battery_level = level
        # Data link.
        if not self._dl_lost and self.gcs_silence() > self.p("COM_DL_LOSS_T"):
            self._dl_lost = True
            act = int(self.p("NAV_DLL_ACT"))
            self._text(C.MAV_SEVERITY_CRITICAL, "Data link lost")
            if act == 1:
                self.hold()
            elif act == 2:
                self.start_rtl()
            elif act == 3:
                self.land()
        # Geofence.
        if self._fence is not None:
            inside = self._fence(self.body.gps().position)
            if not inside and not self._fence_breached:
                self._fence_breached = True
                act = int(self.p("GF_ACTION"))
                self._text(C.MAV_SEVERITY_CRITICAL, "Geofence breached")
                if act == 2:
                    self.hold()
                elif act == 3:
                    self.start_rtl()
                elif act == 5:
                    self.land()
            elif inside:
                self._fence_breached = False

    @property
    def battery_level(self) -> int:
        return self._battery_level

    @property
    def target(self) -> np.ndarray | None:
        """Where the current go-to leads (for records' tx, ty, tz)."""
        t = self.behaviour
        while isinstance(t, (Chain, MissionRun, _ReachThenWait, _TakeoffClimb)):
            if isinstance(t, Chain):
                t = t.steps[t.i] if t.i < len(t.steps) else None
            elif isinstance(t, MissionRun):
                t = t.sub
            elif isinstance(t, _TakeoffClimb):
                t = t.climb
            else:
                t = t.goto if t.waiting is None else None
        return getattr(t, "target", None)


@dataclass
class _SwitchMode(Behaviour):
    """After a takeoff: switch to Hold and hover at the takeoff point (unless the mode changed
    meanwhile)."""

    mode: FlightMode
    climb: Climb

    def update(self, ap, dt):
        if ap.mode == FlightMode.TAKEOFF:
            ap.mode = self.mode
            ap._set_behaviour(Wait(None, at=self.climb.target))
            return False
        return True


def _build_fence(ap: Px4FlightLogic, items: list[msn.Item]):
    """Fence items -> a predicate on local ENU positions (inside every inclusion, outside every
    exclusion)."""
    from shapely.geometry import Point, Polygon

    inclusions, exclusions = [], []
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in (
            C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        ):
            n = int(it.param1)
            verts = []
            for v in items[i : i + n]:
                e, nn, _ = ap.frame.to_enu(v.lat, v.lon, ap.frame.origin.alt)
                verts.append((float(e), float(nn)))
            (
                inclusions
                if it.command == C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
                else exclusions
            ).append(Polygon(verts))
            i += max(n, 1)
            continue
        if it.command in (
            C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
        ):
            e, nn, _ = ap.frame.to_enu(it.lat, it.lon, ap.frame.origin.alt)
            shape = Point(float(e), float(nn)).buffer(it.param1, 64)
            (
                inclusions if it.command == C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION else exclusions
            ).append(shape)
        i += 1

    def inside(pos) -> bool:
        pt = Point(float(pos[0]), float(pos[1]))
        return all(s.contains(pt) for s in inclusions) and not any(
            s.contains(pt) for s in exclusions
        )

    return inside
