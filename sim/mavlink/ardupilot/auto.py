"""ArduCopter's AUTO mode: AP_Mission running the stored mission, as ModeAuto flies it.

Item 0 is home and is never flown. Commands run from item 1 (or the item the mission was left
at): DO commands between two navigation commands run when the first of them is done;
MISSION_CURRENT carries the navigation command being flown; each command is reported in
MISSION_ITEM_REACHED when it is done (a waypoint also with "Reached command #N"). A waypoint
without a delay whose next navigation command has a position is "fast": the leg's target runs
into it and on without stopping. On the ground, armed, the mission waits until it is started
(MAV_CMD_MISSION_START, in place of the pilot raising the throttle) and its first command must
be a take-off. A finished mission hovers where it ended, still in AUTO; one that ended on the
ground disarms.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as C

from sim.mavlink import mission as msn
from sim.mavlink.ardupilot.wpnav import CopterLand, CopterTakeoff, Hover, WpLeg
from sim.mavlink.autopilot import Behaviour, Chain

NAV = msn.NAV_COMMANDS | {C.MAV_CMD_NAV_DELAY}  # what AP_Mission::is_nav_cmd flies here
# the next navigation command a waypoint may be flown through into (mode_auto.cpp do_nav_wp)
_FLY_ON_INTO = frozenset(
    {
        C.MAV_CMD_NAV_WAYPOINT,
        C.MAV_CMD_NAV_LOITER_UNLIM,
        C.MAV_CMD_NAV_LOITER_TIME,
        C.MAV_CMD_NAV_LAND,
    }
)


def starts_with_takeoff(items: list[msn.Item]) -> bool:
    """AP_Mission::starts_with_takeoff_cmd: the first navigation command after home."""
    for it in items[1:]:
        if it.command in NAV:
            return it.command == C.MAV_CMD_NAV_TAKEOFF
    return False


class AutoMission(Behaviour):
    """Runs ``cop.mission_items`` from ``cop.mission_current``; ``cop`` reports progress."""

    def __init__(self) -> None:
        self.nav: Behaviour | None = None
        self.index: int | None = None  # the navigation command being flown

    def start(self, cop) -> None:
        self.nav, self.index = None, None

    def update(self, cop, dt) -> bool:
        if cop.mission_finished:
            return False
        if self.nav is None:
            if not (cop.armed and cop.auto_armed):
                return False  # on the ground until MISSION_START (the pilot's throttle)
            self._advance(cop, max(cop.mission_current, 1))
            return False
        if self.nav.update(cop, dt):
            done = self.index
            if cop.mission_items[done].command == C.MAV_CMD_NAV_WAYPOINT:
                cop.text(C.MAV_SEVERITY_INFO, f"Reached command #{done}")
            cop.item_reached(done)
            self._advance(cop, done + 1)
        return False

    def _advance(self, cop, first: int) -> None:
        items = cop.mission_items
        for k in range(first, len(items)):
            it = items[k]
            if it.command not in NAV:
                self._do(cop, it)
                cop.item_reached(k)
                continue
            self.index = k
            cop.set_mission_index(k)
            self.nav = self._nav(cop, k)
            self.nav.start(cop)
            return
        self.nav, self.index = None, None
        cop.mission_complete()

    def _do(self, cop, it: msn.Item) -> None:
        if it.command == C.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0:
            cop.change_speed(int(it.param1), it.param2)
        # camera, gimbal, servo, ROI: nothing a point mass shows

    def _nav(self, cop, k: int) -> Behaviour:
        it = cop.mission_items[k]
        cmd = it.command
        if cmd == C.MAV_CMD_NAV_TAKEOFF:
            alt = cop.home_local[2] + max(it.z, 0.0)
            if cop.pos[2] >= alt - 0.5 and cop.in_air:
                return Hover(seconds=0.0)
            cop.begin_takeoff()
            return CopterTakeoff(alt)
        if cmd == C.MAV_CMD_NAV_DELAY:
            return Hover(seconds=max(it.param1, 0.0))
        if cmd == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return cop.rtl_behaviour()
        dest = self._location(cop, it)
        if cmd == C.MAV_CMD_NAV_LAND:
            p = cop.pos
            steps: list[Behaviour] = []
            if it.x or it.y:
                steps.append(WpLeg(np.array([dest[0], dest[1], p[2]])))
            steps.append(CopterLand())
            return Chain(steps)
        if cmd == C.MAV_CMD_NAV_LOITER_UNLIM:
            return Chain([WpLeg(dest), Hover(at=dest)])
        # AP_Mission keeps a waypoint's delay and a loiter's time in whole seconds (uint16 p1)
        delay = float(int(min(max(it.param1, 0.0), 65535.0))) if np.isfinite(it.param1) else 0.0
        if cmd == C.MAV_CMD_NAV_LOITER_TIME:
            return Chain([WpLeg(dest), Hover(at=dest, seconds=delay)])
        fast = delay == 0.0 and self._flies_on(cop, k)
        if delay == 0.0:
            return WpLeg(dest, stop=not fast)
        return Chain([WpLeg(dest), Hover(at=dest, seconds=delay)])

    @staticmethod
    def _location(cop, it: msn.Item) -> np.ndarray:
        """An item's position; 0/0 is where the vehicle is, as AP_Mission takes it."""
        if it.x == 0 and it.y == 0:
            p = cop.pos
            alt = cop.home_local[2] + it.z if it.frame in msn.RELATIVE_FRAMES else None
            return np.array([p[0], p[1], p[2] if alt is None else alt])
        return cop.item_local(it)

    @staticmethod
    def _flies_on(cop, k: int) -> bool:
        for it in cop.mission_items[k + 1 :]:
            if it.command in NAV:
                return it.command in _FLY_ON_INTO and bool(it.x or it.y)
        return False

    @property
    def target(self):
        return getattr(self.nav, "target", None)


__all__ = ["AutoMission", "NAV", "starts_with_takeoff"]
