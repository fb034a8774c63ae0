"""ArduCopter's flight logic for one simulated multirotor: modes, command rules, failsafes.

The rules are ArduCopter 4.0's, read from its source (``ArduCopter/mode.h``, ``mode.cpp``,
``GCS_Mavlink.cpp``, ``AP_Arming_Copter.cpp``, ``events.cpp``, ``AP_BattMonitor``,
``AC_Fence``) and written again here; the texts are ArduPilot's own:

- It boots in INITIAL_MODE (STABILIZE). Arming is refused with "Arm: ..." (the pre-arm check that
  failed; while disarmed the failing check is repeated as "PreArm: ..." every 30 s), and in a
  mode that may not be armed. A take-off (MAV_CMD_NAV_TAKEOFF) is taken only armed, on the
  ground, in a mode with a user take-off (GUIDED; LOITER and POSHOLD climb as a pilot would):
  anywhere else it FAILS, without a text, as ArduPilot refuses it.
- Position and velocity targets (SET_POSITION_TARGET_*) are flown only in GUIDED and ignored in
  every other mode. MAV_CMD_DO_REPOSITION came with 4.1: UNSUPPORTED here.
- A mode change that fails answers FAILED with ArduPilot's text; selecting the mode the vehicle
  is in changes nothing (a GUIDED destination stays).
- No RC is simulated: the pilot modes (STABILIZE, ALT_HOLD, ...) are accepted; on the ground
  the vehicle stays down, as with the throttle stick low (so DISARM_DELAY disarms it), and in
  the air it hovers where it is, as with the sticks centred.
- Failsafes: battery (BATT_LOW_*/BATT_CRT_* -> BATT_FS_LOW_ACT/BATT_FS_CRT_ACT), ground
  station (FS_GCS_ENABLE after FS_GCS_TIMEOUT of wall time without its heartbeat, once one was
  heard), fence (FENCE_ENABLE: FENCE_TYPE's ceiling, circle around home and uploaded polygons
  -> FENCE_ACTION), position lost in flight (EKF failsafe: LAND). On the ground a failsafe
  disarms instead.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as C

from couav.geo import LocalFrame
from sim.mavlink import mission as msn
from sim.mavlink.airframe import Airframe
from sim.mavlink.ardupilot.auto import AutoMission, starts_with_takeoff
from sim.mavlink.ardupilot.modes import RULES, CopterMode, mode_name
from sim.mavlink.ardupilot.wpnav import (
    CopterClimb,
    CopterLand,
    CopterTakeoff,
    Hover,
    PosVelTarget,
    VelocityTarget,
    WpLeg,
    WpNav,
)
from sim.mavlink.autopilot import (
    ACCEPTED,
    DENIED,
    FAILED,
    IN_AIR,
    LANDING,
    ON_GROUND,
    TAKING_OFF,
    UNSUPPORTED,
    Behaviour,
    Chain,
    Events,
    _build_fence,
)
from sim.mavlink.command import MavCommand
from sim.mavlink.logic import VehicleState
from sim.mavlink.params import ParamStore

M = CopterMode
Result = tuple[int, str]
FORCE_ARM = (2989.0, 21196.0)  # ArduPilot's magic force-arm value, and MAVLink's
FORCE_DISARM = 21196.0
PREARM_REPORT_S = 30.0  # AP_Arming's PREARM_DISPLAY_PERIOD
FENCE_GIVE_UP_M = 100.0  # AC_FENCE_GIVE_UP_DISTANCE: farther outside than this, just land
EKF_FAILSAFE_S = 1.0  # position lost this long in flight (the EKF's variance check)
FENCE_ALT, FENCE_CIRCLE, FENCE_POLYGON = 1, 2, 4


class ArduCopter(VehicleState):
    """One vehicle's ArduCopter. ``step(dt)`` advances the logic and then the body."""

    def __init__(
        self,
        body: Airframe,
        frame: LocalFrame,
        params: ParamStore,
        events: Events | None = None,
        gcs_silence: Callable[[], float] | None = None,
    ) -> None:
        self.body = body
        self.frame = frame
        self.params = params
        self.events = events or Events()
        self.gcs_silence = gcs_silence or (lambda: math.inf)
        self.wall: Callable[[], float] = time.monotonic
        self.armed = False
        boot = int(self.p("INITIAL_MODE"))
        self.mode = M(boot) if boot in {int(m) for m in RULES} else M.STABILIZE
        self.landed_state = ON_GROUND
        self.home_local = np.array(body.gps().position, float)
        self.behaviour: Behaviour | None = None
        self._posvel_sent: tuple[np.ndarray, np.ndarray] | None = None  # the last posvel target
        self.wpnav = WpNav(self)
        self.mission_items: list[msn.Item] = []
        self.fence_items: list[msn.Item] = []
        self.mission_current = 0  # the navigation command being flown (0: none yet)
        self.mission_finished = False
        self.auto_armed = False
        self.t = 0.0
        self._landed_at: float | None = 0.0  # landed and armed since (auto-disarm)
        self._prearm_at = -math.inf
        self._gcs_heard = False
        self.gcs_failsafe = False
        self.battery_failsafe = 0  # 0 none, 1 low, 2 critical
        self._low_volt_since: float | None = None
        self._crit_volt_since: float | None = None
        self.ekf_failsafe = False
        self._no_position_since: float | None = None
        self.fence_breaches = 0
        self._polygon = None
        params.on_set("WPNAV_SPEED", lambda n, v: self.wpnav.init())

    # --- the vehicle's state (pos, p, in_air, home_local, home_geo, item_local: VehicleState)
    @property
    def cruise_speed(self) -> float:
        return self.wpnav.speed_h

    @property
    def mode_label(self) -> str:
        return mode_name(self.mode)

    @property
    def state_key(self) -> tuple:
        return (self.mode, self.armed, self.landed_state)

    def stopping_point(self) -> np.ndarray:
        """Where braking at WPNAV_ACCEL would stop the vehicle (AC_PosControl's stopping
        point), in the estimate's frame."""
        model = getattr(self.body, "model", None)
        if model is None:
            return np.array(self.pos, float)
        return np.array(model.fleet.stopping_point(model.index), float)

    def controller_target(self) -> np.ndarray:
        """The position controller's target (where a new leg starts, as AC_WPNav takes it)."""
        model = getattr(self.body, "model", None)
        return np.array(model.target if model is not None else self.pos, float)

    @property
    def target(self) -> np.ndarray | None:
        if not self.armed or self.behaviour is None:
            return None
        return self.controller_target()

    # --- battery ---------------------------------------------------------------------------
    @property
    def consumed_mah(self) -> float:
        return (1.0 - self.body.soc) * self.body.capacity_mah

    @property
    def battery_remaining_pct(self) -> int:
        """As ArduPilot computes it: from what was drawn and BATT_CAPACITY."""
        cap = self.p("BATT_CAPACITY")
        if cap <= 0:
            return -1
        return int(round(max(0.0, min(100.0, 100.0 * (1.0 - self.consumed_mah / cap)))))

    @property
    def battery_level(self) -> int:
        return self.battery_failsafe

    # --- MAVLink faces -----------------------------------------------------------------------
    def heartbeat(self) -> tuple[int, int, int]:
        """GCS_MAVLINK_Copter::base_mode, custom_mode, vehicle_system_status."""
        base = (
            C.MAV_MODE_FLAG_STABILIZE_ENABLED
            | C.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        )
        if RULES[self.mode].requires_position or self.mode == M.LAND:
            base |= C.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= C.MAV_MODE_FLAG_SAFETY_ARMED
        if self.battery_failsafe or self.gcs_failsafe or self.ekf_failsafe:
            status = C.MAV_STATE_CRITICAL
        elif not self.in_air:
            status = C.MAV_STATE_STANDBY
        else:
            status = C.MAV_STATE_ACTIVE
        return base, int(self.mode), status

    @property
    def armable(self) -> bool:
        return self._arming_problem() is None

    def mission_status(self, periodic: bool) -> tuple[int, int, int, int]:
        """MISSION_CURRENT as ArduCopter 4.0 fills it: the navigation command only (its total,
        state and mode fields came later: "not provided")."""
        return self.mission_current, 65535, C.MISSION_STATE_UNKNOWN, 0

    # --- texts and events ------------------------------------------------------------------
    def text(self, severity: int, text: str) -> None:
        self.events.text(severity, text)

    def item_reached(self, seq: int) -> None:
        self.events.item_reached(seq)

    def set_mission_index(self, seq: int) -> None:
        self.mission_current = seq
        self.events.mission_current(seq)

    # --- commands ----------------------------------------------------------------------------
    def command(self, cmd: MavCommand) -> Result | None:
        """A flight command's MAV_RESULT (GCS_MAVLINK_Copter::handle_command_*); None: not
        one the flight logic takes."""
        c, p = cmd.command, cmd.params
        if c == C.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] >= 0.5:
                return self.arm(any(abs(p[1] - f) < 0.5 for f in FORCE_ARM))
            return self.disarm(abs(p[1] - FORCE_DISARM) < 0.5)
        if c == C.MAV_CMD_NAV_TAKEOFF:
            if cmd.frame is not None and cmd.frame not in (
                C.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            ):
                return DENIED, "takeoff altitude must be relative to home"
            return self.user_takeoff(p[6], must_navigate=p[2] == 0)
        if c == C.MAV_CMD_NAV_LAND:
            return self._mode_result(M.LAND)
        if c == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._mode_result(M.RTL)
        if c == C.MAV_CMD_NAV_LOITER_UNLIM:
            return self._mode_result(M.LOITER)
        if c == C.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return FAILED, "only custom modes"
            return self._mode_result(int(p[1]))
        if c == C.MAV_CMD_DO_CHANGE_SPEED:
            if not p[1] > 0:
                return FAILED, "speed must be positive"
            self.change_speed(int(p[0]), p[1])
            return ACCEPTED, ""
        if c == C.MAV_CMD_MISSION_START:
            if p[0] != 0 or p[1] != 0:
                return DENIED, "first/last item not supported"
            if not self.set_mode(M.AUTO):
                return FAILED, "AUTO refused"
            self.auto_armed = True
            return ACCEPTED, ""
        if c == C.MAV_CMD_DO_SET_MISSION_CURRENT:
            return self.set_mission_current(int(p[0]))
        if c == C.MAV_CMD_DO_FENCE_ENABLE:
            self.params.set("FENCE_ENABLE", 1 if p[0] >= 0.5 else 0, force=True)
            return ACCEPTED, ""
        if c == C.MAV_CMD_CONDITION_YAW:
            return ACCEPTED, ""  # the flight model turns toward where it flies
        if c in (C.MAV_CMD_DO_REPOSITION, C.MAV_CMD_DO_PAUSE_CONTINUE):
            return UNSUPPORTED, "not in ArduCopter 4.0"
        return None

    def _mode_result(self, mode: int) -> Result:
        return (ACCEPTED, "") if self.set_mode(mode) else (FAILED, "mode change refused")

    def set_mode_message(self, base_mode: int, custom_mode: int) -> None:
        if base_mode & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.set_mode(custom_mode)

    def arm(self, force: bool = False) -> Result:
        if self.armed:
            return ACCEPTED, ""
        if self.in_air:
            return FAILED, "falling"
        problem = self._arming_problem(mandatory_only=force or self.p("ARMING_CHECK") == 0)
        if problem is not None:
            self.text(C.MAV_SEVERITY_CRITICAL, f"Arm: {problem}")
            return FAILED, problem
        self.armed = True
        self._landed_at = self.t
        self.auto_armed = False
        if self.body.gps().ok:
            self.home_local = np.array(self.pos, float)  # home is where it arms (not locked)
            self.events.home_changed()
        self.text(C.MAV_SEVERITY_INFO, "Arming motors")
        self._enter(self.mode)
        return ACCEPTED, ""

    def disarm(self, force: bool = False) -> Result:
        if not self.armed:
            return ACCEPTED, ""
        if self.in_air and not force:
            return FAILED, "flying"
        self._disarm()
        return ACCEPTED, ""

    def _disarm(self) -> None:
        self.armed = False
        self.auto_armed = False
        self.behaviour = None
        self.text(C.MAV_SEVERITY_INFO, "Disarming motors")

    def _arming_problem(self, mandatory_only: bool = False) -> str | None:
        """The first pre-arm check that fails (AP_Arming_Copter), or None."""
        rules = RULES[self.mode]
        fence_needs_position = self.p("FENCE_ENABLE") >= 1 and (
            int(self.p("FENCE_TYPE")) & (FENCE_CIRCLE | FENCE_POLYGON)
        )
        gps_ok = self.body.gps().ok
        if not mandatory_only and rules.requires_position and not gps_ok:
            return "GPS 1: Bad fix"
        if rules.requires_position and not gps_ok:
            return "Need Position Estimate"
        if fence_needs_position and not gps_ok:
            return "Fence enabled, need position estimate"
        if not mandatory_only:
            if self.gcs_failsafe:
                return "GCS failsafe on"
            if self.battery_failsafe:
                return "Battery failsafe"
            arm_volt, arm_mah = self.p("BATT_ARM_VOLT"), self.p("BATT_ARM_MAH")
            if arm_volt > 0 and self.body.voltage < arm_volt:
                return "Battery 1 below minimum arming voltage"
            if arm_mah > 0 and self.p("BATT_CAPACITY") - self.consumed_mah < arm_mah:
                return "Battery 1 below minimum arming capacity"
        if not (rules.allows_arming or self._auto_armable()):
            return f"{mode_name(self.mode)} mode not armable"
        return None

    def _auto_armable(self) -> bool:
        return self.mode == M.AUTO and int(self.p("AUTO_OPTIONS")) & 1 == 1

    def user_takeoff(self, alt_rel: float, must_navigate: bool = True) -> Result:
        """Mode::do_user_takeoff: FAILED (no text) unless armed, landed, in a mode with a user
        take-off, and the altitude above where the vehicle is."""
        rules = RULES[self.mode]
        if not self.armed or self.in_air or not math.isfinite(alt_rel):
            return FAILED, "take-off refused"
        if not (rules.user_takeoff or (rules.takeoff_unnavigated and not must_navigate)):
            return FAILED, "take-off refused in this mode"
        alt = self.home_local[2] + alt_rel
        if alt <= self.pos[2] + 0.1:
            return FAILED, "take-off altitude below the vehicle"
        self.auto_armed = True
        self.begin_takeoff()
        if self.mode == M.GUIDED:
            self._set(Chain([CopterTakeoff(alt), _HoverAtEnd()]))
        else:
            self._set(Chain([_ClimbThenFly(alt), Hover()]))
        return ACCEPTED, ""

    def change_speed(self, kind: int, speed: float) -> None:
        """DO_CHANGE_SPEED (4.0 hands it to AC_WPNav whatever the mode): 0, 1 horizontal, 2 up,
        3 down, m/s; the leg in flight speeds up or slows at once."""
        if kind == 2:
            self.wpnav.speed_up = speed
        elif kind == 3:
            self.wpnav.speed_down = speed
        else:
            self.wpnav.speed_h = speed
        leg = self._current_leg()
        if leg is not None and leg.leg is not None and leg.leg.sliding:
            leg.leg.speed_h, leg.leg.speed_up, leg.leg.speed_down = (
                self.wpnav.speed_h,
                self.wpnav.speed_up,
                self.wpnav.speed_down,
            )

    def _current_leg(self) -> WpLeg | None:
        b = self.behaviour
        while True:
            if isinstance(b, Chain):
                b = b.steps[b.i] if b.i < len(b.steps) else None
            elif isinstance(b, AutoMission):
                b = b.nav
            elif isinstance(b, CopterTakeoff):
                b = b.leg
            else:
                break
        return b if isinstance(b, WpLeg) else None

    def position_target(self, kind: str, vec: np.ndarray, velocity=None) -> None:
        """SET_POSITION_TARGET_*: flown in GUIDED only (ModeGuided::set_destination /
        set_velocity / set_destination_posvel), ignored in any other mode, as ArduCopter does. A
        position with a velocity is a moving target (:class:`PosVelTarget`); MAVSDK's repeats
        of the same one (20 Hz of wall time, sparse in vehicle time at a speed-up) only keep it
        alive instead of pulling it back to where it was sent."""
        if self.mode != M.GUIDED or not self.armed:
            return
        if kind == "position" and velocity is not None:
            b = self.behaviour
            sent = (np.asarray(vec, float), np.asarray(velocity, float))
            if isinstance(b, PosVelTarget):
                if self._posvel_sent is not None and all(
                    np.array_equal(a, c) for a, c in zip(sent, self._posvel_sent, strict=True)
                ):
                    b.at_wall = self.wall()
                else:
                    b.set(*sent, self.wall())
            else:
                self._set(PosVelTarget(*sent, self.wall()))
            self._posvel_sent = sent
            return
        if kind == "position":
            dest = np.asarray(vec, float)
            self._set(Chain([WpLeg(dest), Hover(at=dest)]))
        else:
            b = self.behaviour
            if isinstance(b, VelocityTarget) and not b.stopped:
                b.velocity, b.at_wall = np.asarray(vec, float), self.wall()
            else:
                self._set(VelocityTarget(vec, self.wall()))

    # --- modes -------------------------------------------------------------------------------
    def set_mode(self, number: int) -> bool:
        """Copter::set_mode: True when the vehicle is in ``number`` afterwards."""
        try:
            mode = M(int(number))
        except ValueError:
            self.text(C.MAV_SEVERITY_WARNING, "No such mode")
            return False
        if mode == self.mode:
            return True
        rules = RULES.get(mode)
        if rules is None:
            self.text(C.MAV_SEVERITY_WARNING, "Flight mode change failed")
            return False
        if rules.requires_position and not self.body.gps().ok:
            self.text(C.MAV_SEVERITY_WARNING, f"Mode change failed: {mode.name} requires position")
            return False
        if mode == M.AUTO:
            if len(self.mission_items) < 2:
                self.text(C.MAV_SEVERITY_WARNING, "Flight mode change failed")
                return False
            if self.armed and not self.in_air and not starts_with_takeoff(self.mission_items):
                self.text(C.MAV_SEVERITY_CRITICAL, "Auto: Missing Takeoff Cmd")
                self.text(C.MAV_SEVERITY_WARNING, "Flight mode change failed")
                return False
        self.mode = mode
        if self.landed_state in (TAKING_OFF, LANDING):
            self.landed_state = IN_AIR
        self._enter(mode)
        return True

    def _enter(self, mode: CopterMode) -> None:
        """A mode's init: what the vehicle starts doing."""
        if not self.armed:
            self.behaviour = None
            return
        if mode in (M.GUIDED, M.AUTO):
            self.wpnav.init()
        if mode == M.AUTO:
            if self.mission_finished:
                self.mission_current, self.mission_finished = 0, False
            if self.in_air:
                self.auto_armed = True
            self._set(AutoMission())
        elif mode == M.RTL:
            self._set(self.rtl_behaviour() if self.in_air else None)
        elif mode == M.LAND:
            self._set(CopterLand() if self.in_air else None)
        elif self.in_air:
            self._set(Hover())  # GUIDED, LOITER, BRAKE and the pilot modes: stop and hold
        else:
            self._set(None)

    def _set(self, behaviour: Behaviour | None) -> None:
        self.behaviour = behaviour
        if behaviour is not None:
            behaviour.start(self)

    def rtl_behaviour(self) -> Behaviour:
        """ModeRTL: climb to max(RTL_ALT, here + RTL_CLIMB_MIN) (no higher than a fence ceiling
        allows), return at RTL_SPEED (0: WPNAV_SPEED), hover RTL_LOIT_TIME over home, then land
        (or hover at RTL_ALT_FINAL)."""
        p, home, pos = self.p, self.home_local, self.stopping_point()
        here = pos[2] - home[2]
        ret = max(p("RTL_ALT") / 100.0, here + max(p("RTL_CLIMB_MIN"), 0) / 100.0, here)
        if self.p("FENCE_ENABLE") >= 1 and int(self.p("FENCE_TYPE")) & FENCE_ALT:
            ret = max(min(ret, p("FENCE_ALT_MAX") - p("FENCE_MARGIN")), here)
        self.wpnav.init(p("RTL_SPEED") / 100.0 if p("RTL_SPEED") > 0 else None)
        top = np.array([pos[0], pos[1], home[2] + ret])
        over_home = np.array([home[0], home[1], home[2] + ret])
        steps: list[Behaviour] = [WpLeg(top), WpLeg(over_home)]
        steps.append(Hover(at=over_home, seconds=max(p("RTL_LOIT_TIME"), 0) / 1000.0))
        final = p("RTL_ALT_FINAL") / 100.0
        if final > 0:
            low = np.array([home[0], home[1], home[2] + final])
            steps += [WpLeg(low), Hover(at=low)]
        else:
            steps.append(CopterLand())
        return Chain(steps)

    # --- missions ----------------------------------------------------------------------------
    def mission_changed(self, mission_type: int, items: list[msn.Item]) -> None:
        if mission_type == msn.MISSION:
            self.mission_items = list(items)
            self.mission_current, self.mission_finished = 0, False
            if isinstance(self.behaviour, AutoMission):
                self._set(AutoMission())
            self.events.mission_current(0)
        elif mission_type == msn.FENCE:
            self.fence_items = list(items)
            self._polygon = _build_fence(self, items) if items else None

    def set_mission_current(self, seq: int) -> Result:
        """AP_Mission::set_current_cmd: jump to ``seq`` now when running, else resume from it."""
        if not 1 <= seq < len(self.mission_items):
            if seq == 0 and len(self.mission_items) > 1:
                seq = 1
            else:
                return FAILED, f"no mission item {seq}"
        self.mission_current, self.mission_finished = seq, False
        if isinstance(self.behaviour, AutoMission):
            self._set(AutoMission())
        self.events.mission_current(seq)
        return ACCEPTED, ""

    def mission_complete(self) -> None:
        """ModeAuto::exit_mission: hover where it ended, or disarm when that is the ground."""
        self.mission_finished = True
        if self.in_air and not self.body.on_ground:
            self._set(Hover())
        else:
            self._touchdown(disarm=True)

    # --- hooks from behaviours ---------------------------------------------------------------
    def begin_takeoff(self) -> None:
        if not self.in_air:
            self.landed_state = TAKING_OFF
            self._landed_at = None

    def takeoff_done(self) -> None:
        if self.landed_state == TAKING_OFF:
            self.landed_state = IN_AIR

    def landing(self) -> None:
        if self.in_air:
            self.landed_state = LANDING

    # --- per step ------------------------------------------------------------------------------
    def gcs_heartbeat(self) -> None:
        self._gcs_heard = True

    def step(self, dt: float) -> None:
        self.t += dt
        if self.armed and self.behaviour is not None:
            if self.behaviour.update(self, dt):
                self._behaviour_done()
        self._land_detector()
        self._failsafes()
        self.body.step(dt, self.armed)
        if not self.armed and self.in_air and self.body.on_ground:  # killed in flight: it fell
            self.landed_state = ON_GROUND

    def _behaviour_done(self) -> None:
        finished, self.behaviour = self.behaviour, None
        landing = self.mode in (M.LAND, M.RTL) and self.body.on_ground
        if landing or isinstance(finished, CopterLand):
            self._touchdown(disarm=True)

    def _land_detector(self) -> None:
        if not self.armed:
            return
        if self.in_air and self.landed_state != TAKING_OFF and self.body.on_ground:
            landing_mode = self.mode in (M.LAND, M.RTL) or (
                self.mode == M.AUTO and self.landed_state == LANDING
            )
            self._touchdown(disarm=landing_mode)
        if not self.in_air:
            if self.mode in (M.LAND, M.RTL):
                self._disarm()  # ModeLand/ModeRTL disarm once the land detector says landed
                return
            if self._landed_at is None:
                self._landed_at = self.t
            delay = self.p("DISARM_DELAY")
            if delay > 0 and self.t - self._landed_at >= delay:
                self._disarm()

    def _touchdown(self, disarm: bool) -> None:
        self.landed_state = ON_GROUND
        self._landed_at = self.t
        if disarm and self.armed:
            self._disarm()

    def _failsafes(self) -> None:
        self._prearm_report()
        self._fence()
        if not self.armed:
            return
        self._position_failsafe()
        self._battery()
        self._gcs()

    def _prearm_report(self) -> None:
        if self.armed or self.t - self._prearm_at < PREARM_REPORT_S:
            return
        problem = self._arming_problem(mandatory_only=self.p("ARMING_CHECK") == 0)
        if problem is not None:
            self._prearm_at = self.t
            self.text(C.MAV_SEVERITY_CRITICAL, f"PreArm: {problem}")

    def _failsafe_action(self, action: int, why: str) -> None:
        """Copter::do_failsafe_action after a failsafe: on the ground disarm, else land or
        return (SmartRTL is not simulated: its fallbacks are taken)."""
        if not self.in_air:
            self._disarm()
            return
        if action in (1, 4):
            self.set_mode(M.LAND)
        elif action in (2, 3):
            if self.mode != M.LAND and not self.set_mode(M.RTL):
                self.set_mode(M.LAND)
        elif action == 5:
            self.text(C.MAV_SEVERITY_CRITICAL, f"{why}: terminating")
            self._disarm()

    def _position_failsafe(self) -> None:
        if self.body.gps().ok or not self.in_air:
            self._no_position_since = None
            if self.ekf_failsafe and self.body.gps().ok:
                self.ekf_failsafe = False
            return
        if self._no_position_since is None:
            self._no_position_since = self.t
        if not self.ekf_failsafe and self.t - self._no_position_since >= EKF_FAILSAFE_S:
            self.ekf_failsafe = True
            self.text(C.MAV_SEVERITY_CRITICAL, "EKF variance")
            if RULES[self.mode].requires_position:
                self.set_mode(M.LAND)

    def _battery(self) -> None:
        """AP_BattMonitor::check_failsafes, then Copter::handle_battery_failsafe."""
        p = self.p
        if p("BATT_MONITOR") == 0:
            return
        v, remaining = self.body.voltage, p("BATT_CAPACITY") - self.consumed_mah
        timer = max(p("BATT_LOW_TIMER"), 0)

        def below(volt: float, since: float | None) -> tuple[bool, float | None]:
            if volt <= 0 or v >= volt:
                return False, None
            since = self.t if since is None else since
            return self.t - since >= timer, since

        crit_v, self._crit_volt_since = below(p("BATT_CRT_VOLT"), self._crit_volt_since)
        low_v, self._low_volt_since = below(p("BATT_LOW_VOLT"), self._low_volt_since)
        level = 0
        if crit_v or (p("BATT_CRT_MAH") > 0 and remaining < p("BATT_CRT_MAH")):
            level = 2
        elif low_v or (p("BATT_LOW_MAH") > 0 and remaining < p("BATT_LOW_MAH")):
            level = 1
        if level <= self.battery_failsafe:
            return
        self.battery_failsafe = level
        name = "critical" if level == 2 else "low"
        self.text(
            C.MAV_SEVERITY_WARNING,
            f"Battery 1 is {name} {v:.2f}V used {self.consumed_mah:.0f} mAh",
        )
        act = int(p("BATT_FS_CRT_ACT") if level == 2 else p("BATT_FS_LOW_ACT"))
        if act:
            self._failsafe_action(act, "Battery")

    def _gcs(self) -> None:
        enabled = int(self.p("FS_GCS_ENABLE"))
        if not enabled or not self._gcs_heard:
            return
        silent = self.gcs_silence() >= self.p("FS_GCS_TIMEOUT")
        if not silent:
            if self.gcs_failsafe:
                self.gcs_failsafe = False
                self.text(C.MAV_SEVERITY_WARNING, "GCS Failsafe Cleared")
            return
        if self.gcs_failsafe:
            return
        self.gcs_failsafe = True
        self.text(C.MAV_SEVERITY_WARNING, "GCS Failsafe")
        if enabled == 2 and self.mode == M.AUTO:
            return  # continue the mission
        self._failsafe_action({1: 2, 2: 2, 3: 2, 4: 1, 5: 1}.get(enabled, 2), "GCS")

    def _fence(self) -> None:
        """AC_Fence::check and Copter::fence_check: new breaches act, once each."""
        if self.p("FENCE_ENABLE") < 1:
            self.fence_breaches = 0
            return
        kinds = int(self.p("FENCE_TYPE"))
        pos, home = self.pos, self.home_local
        outside = {}
        if kinds & FENCE_ALT:
            outside[FENCE_ALT] = pos[2] - home[2] - self.p("FENCE_ALT_MAX")
        if kinds & FENCE_CIRCLE:
            outside[FENCE_CIRCLE] = math.hypot(*(pos[:2] - home[:2])) - self.p("FENCE_RADIUS")
        if kinds & FENCE_POLYGON and self._polygon is not None and not self._polygon(pos):
            outside[FENCE_POLYGON] = 1.0
        breached = sum(k for k, d in outside.items() if d > 0)
        new = breached & ~self.fence_breaches
        self.fence_breaches = breached
        if not new or not self.armed:
            return
        names = [n for k, n in ((1, "Alt"), (2, "Circle"), (4, "Polygon")) if new & k]
        self.text(C.MAV_SEVERITY_CRITICAL, f"Fence Breached: {', '.join(names)}")
        action = int(self.p("FENCE_ACTION"))
        if action == 0:
            return
        if not self.in_air:
            self._disarm()
            return
        if max(outside.get(k, 0.0) for k in (1, 2, 4) if new & k) > FENCE_GIVE_UP_M:
            self.set_mode(M.LAND)
        elif action == 2:
            self.set_mode(M.LAND)
        elif action == 4:
            if not self.set_mode(M.BRAKE):
                self.set_mode(M.LAND)
        elif not self.set_mode(M.RTL):
            self.set_mode(M.LAND)


class _HoverAtEnd(Behaviour):
    """After a GUIDED take-off: hold at the take-off point (ModeGuided switches to position
    control at the take-off's destination)."""

    def start(self, cop) -> None:
        cop.wpnav.fly(cop.controller_target())


class _ClimbThenFly(CopterClimb):
    def update(self, cop, dt) -> bool:
        if super().update(cop, dt):
            cop.takeoff_done()
            return True
        return False


__all__ = ["ArduCopter"]
