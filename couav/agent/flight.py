"""Flying one action to completion through the autopilot interface.

The autopilot acknowledges a command when it accepts it; *done* is for the agent
to see in telemetry: a go-to is done within the acceptance radius, a take-off at
its altitude, a landing on the ground. Time limits are counted on the vehicle's
clock (so a flight at 10x speed-up times out as the same flight would), with a
generous wall-clock cap in case that clock stalls. Time the agent's safety services hold or
steer the UAV (``held_s``) is not counted against a limit, and a command they end (``failure``:
refused, diverged beyond recovery) ends the wait with their reason.
"""

from __future__ import annotations

import asyncio
import contextvars
import logging
import math
import time
from collections.abc import Awaitable, Callable, Sequence

import numpy as np

from couav.agent import commands as c
from couav.agent.autopilot import Autopilot, CommandDenied, MissionItem, Telemetry
from couav.agent.fence import Fence
from couav.agent.params import AgentParams
from couav.agent.trajectory import ReferenceClock, TimedPath
from couav.errors import AutopilotError, CouavError, CouavTimeout
from couav.geo import GeoPoint, LocalFrame
from couav.transport import actions as act

log = logging.getLogger(__name__)

POLL_S = 0.05  # wall seconds between telemetry looks while waiting
TRAJECTORY_LEAD_S = 1.0  # a trajectory starts this long (vehicle s) after its action begins
# the same for a trajectory the autopilot was readied for (already following its first point:
# no mode switch to wait for, only the barrier's release heard by every member)
READY_LEAD_S = 0.3
READY_ABOVE_M = 2.0  # a take-off readies the trajectory after it once this high (clear of ground)
TRAJECTORY_TOLERANCE_S = 3.0  # behind a trajectory by more: the fleet slows
LAG_SMOOTH_S = 2.0  # vehicle s over which a UAV's lag is averaged before it slows anyone
SETPOINT_AHEAD_MAX_S = 1.0  # vehicle s: how far past the position's time a setpoint may be aimed
# A setpoint's velocity is the timeline's mean over the time to the next setpoint (the autopilot
# runs a moving setpoint on at its velocity until then): that time is the longest gap between this
# agent's setpoints lately (held, fading over SETPOINT_GAP_MEMORY_S: a gap too long costs little,
# one too short runs the target past a stand), at most SETPOINT_SPAN_MAX_S
SETPOINT_GAP_MEMORY_S = 5.0  # vehicle s
SETPOINT_SPAN_MAX_S = 3.0  # vehicle s
# activities an autopilot may switch to by itself (a failsafe): a command that is not one of them
# fails at once instead of waiting for its end
TAKEOVER = ("rtl", "land")
_STEP: contextvars.ContextVar[str | None] = contextvars.ContextVar("flight_step", default=None)
MIN_SPEED_FOR_ETA = 0.5


class Flight:
    """Performs actions on one autopilot; tells ``on_command(target, speed)`` what is commanded."""

    def __init__(
        self,
        autopilot: Autopilot,
        params: Callable[[], AgentParams],
        on_command: Callable[[GeoPoint | None, float | None], None] = lambda t, s: None,
        on_speed: Callable[[float], None] = lambda s: None,
        next_telemetry: Callable[[], Awaitable[Telemetry]] | None = None,
        *,
        fences: Callable[[], Sequence[Fence]] | None = None,
        held_s: Callable[[], float] = lambda: 0.0,
        failure: Callable[[], CouavError | None] = lambda: None,
    ) -> None:
        self.ap = autopilot
        # the agent's next status snapshot: a wait shares the status loop's wake-ups instead of
        # polling on its own (None: poll every POLL_S)
        self._next_telemetry = next_telemetry
        self._params = params
        # the fences in force (the agent's parameter and the running task's)
        self._fences = fences or (
            lambda: [self.params.geofence] if self.params.geofence is not None else []
        )
        self._held_s = held_s  # vehicle s the safety services have held or steered the UAV
        self._failure = failure  # set when they end the command under way
        self._on_command = (
            on_command  # a new position target (None: none, e.g. holding) and its speed
        )
        self._on_speed = on_speed
        self.speed: float | None = None  # the commanded horizontal speed (None: the default speed)
        # a task's step sets this while its trajectory flies (soft synchronisation with the others)
        self.timeline_sync = None
        self.last_trajectory: dict | None = None  # what the last trajectory measured
        self.leg = False  # a go-to is being flown (the status says "leg", not the autopilot's hold)
        self.following = False  # a trajectory is being flown (ArduPilot follows it in GUIDED)
        self._readied: asyncio.Task | None = None  # holding a trajectory's first point (ready)
        self._upcoming: act.Trajectory | None = None  # the trajectory after the action under way
        self._land_next = False  # a land comes right after the trajectory under way
        # a trajectory ended still following its end point, for the land after it: whatever
        # else comes first stops following (stop_following) before it
        self._left_following = False
        # the trajectory readied and the fences it was checked against (its start checks no more)
        self._checked: tuple[act.Trajectory, list[Fence]] | None = None
        self.returning = 0  # land and RTL steps being flown: the autopilot was told to

    @property
    def params(self) -> AgentParams:
        return self._params()

    @property
    def fences(self) -> list[Fence]:
        return list(self._fences())

    @property
    def cruise_speed(self) -> float:
        return self.speed if self.speed is not None else self.params.default_speed

    # ---- waiting ----------------------------------------------------------------------------
    async def wait_until(
        self, done: Callable[[Telemetry], bool], vehicle_s: float, what: str
    ) -> Telemetry:
        """Poll telemetry until ``done``; :class:`CouavTimeout` after ``vehicle_s`` on the vehicle's
        clock (not counting the time the safety services hold the UAV)."""
        tel = self.ap.telemetry()
        t0 = tel.vehicle_time_s
        held0 = self._held_s()
        wall0 = time.monotonic()
        rate = None
        while True:
            if done(tel):
                return tel
            if not tel.connected:
                raise AutopilotError(f"{what}: the autopilot link was lost")
            self._not_taken_over(tel, what)
            failure = self._failure()
            if failure is not None:
                raise failure
            vt = tel.vehicle_time_s
            held = self._held_s() - held0
            wall = time.monotonic() - wall0
            if vt is not None and t0 is not None and wall > 1.0:
                rate = max(vt - t0, 1e-3) / wall  # vehicle s per wall s: the held time's wall cap
            wall_cap = 3.0 * vehicle_s + 10.0 + (held / rate if rate else held)
            if (
                vt is not None and t0 is not None and vt - t0 - held > vehicle_s
            ) or wall > wall_cap:
                raise CouavTimeout(f"{what} not done within {vehicle_s:.0f} s")
            tel = await self._next()

    async def _next(self) -> Telemetry:
        if self._next_telemetry is not None:
            return await self._next_telemetry()
        await asyncio.sleep(POLL_S)
        return self.ap.telemetry()

    def _not_taken_over(self, tel: Telemetry, what: str) -> None:
        """Raise if the autopilot is returning or landing by itself (a failsafe) while this step
        is not a return or a landing: the move cannot be finished, and waiting would only time
        out."""
        if tel.activity in TAKEOVER and _STEP.get() not in TAKEOVER:
            text = self.ap.recent_text(10.0)
            raise AutopilotError(
                f"{what}: the autopilot took over ({tel.mode}" + (f": {text})" if text else ")")
            )

    async def sleep_vehicle(self, seconds: float) -> None:
        """Wait ``seconds`` on the vehicle's clock."""
        t0 = self.ap.telemetry().vehicle_time_s
        if t0 is None:
            await asyncio.sleep(seconds)
            return
        wall0 = time.monotonic()
        nap = min(POLL_S, max(seconds / 20, 0.005))
        while True:
            vt = self.ap.telemetry().vehicle_time_s
            wall = time.monotonic() - wall0
            if (vt is not None and vt - t0 >= seconds) or wall > 3 * seconds + 10:
                return
            if vt is not None and vt > t0 and wall > 0.0:
                # the rest at the clock's rate seen so far: a poll of POLL_S wall s is 0.5 vehicle
                # s at 10x, and the demo's lower layers took off that much later than their waits
                rest = (seconds - (vt - t0)) / ((vt - t0) / wall)
                nap = min(POLL_S, max(rest, 0.001))
            await asyncio.sleep(nap)

    # ---- actions ----------------------------------------------------------------------------
    async def perform(self, action: act.Action) -> str | None:
        """Fly ``action`` to completion, step by step (:func:`~couav.agent.commands.expand`);
        returns what the last step has to say about it (a parameter read back), if anything."""
        if not isinstance(action, act.Takeoff):
            self._upcoming = None  # expected after a take-off only
        if not isinstance(action, act.Trajectory):
            self._land_next = False  # expected after a trajectory only
            await self.unready()
        said = None
        for step in c.expand(action, self.ap.telemetry().home):
            if self._left_following and not isinstance(step, act.Land):
                self._left_following = False
                await asyncio.shield(self.ap.stop_following())
            # per asyncio task: a command run beside the queue keeps its own step
            token = _STEP.set(step.kind)
            told = step.kind in TAKEOVER
            self.returning += told
            try:
                said = await getattr(self, f"_do_{step.kind}")(step) or said
            finally:
                _STEP.reset(token)
                self.returning -= told
        return said

    def expect(self, action: act.Action | None) -> None:
        """``action`` comes after the next one: a take-off readies a trajectory while it climbs
        (:meth:`ready`), so that even the last UAV to arrive at the barrier before it has its
        mode switch behind it (0.3-0.4 wall s at 10x, more than the barrier takes)."""
        self._upcoming = action if isinstance(action, act.Trajectory) else None
        # a trajectory with a land right after it lands out of its following (no hold between)
        self._land_next = isinstance(action, act.Land) and not action.has_target

    async def ready(self, action: act.Action) -> None:
        """Ready the autopilot for ``action`` while the fleet's barrier before it is waited for:
        for a trajectory, follow its first point from now on (offboard on PX4), so that the
        trajectory sets off at the barrier's release instead of one mode switch later (0.3-0.4
        wall s at 10x: 2-4 s of hover for every UAV at the start). Anything else: nothing."""
        tel = self.ap.telemetry()
        if not isinstance(action, act.Trajectory) or self._readied is not None:
            return
        if not tel.in_air or not tel.has_position or tel.home is None:
            return
        fences = self.fences
        c.check_target(action, tel.position, tel.home, self.params, fences=fences)
        self._checked = (action, fences)
        start = c.trajectory_frame(action, tel.home).point(
            *TimedPath(action.points, action.alt).at(0.0)[0]
        )
        self._on_command(start, None)
        # past the safety services (the guard), as the take-off it ends: their intent stays the
        # take-off's until the trajectory's own setpoints. Through them, the climb's altitude
        # span read as a conflict with the next layer's UAV climbing beside it, 10 m away, and
        # the collision service sidestepped both off their starts (bench seed 3: not connected)
        ap = getattr(self.ap, "unguarded", self.ap)
        await ap.follow(start, (0.0, 0.0, 0.0))
        self.following = True
        self._readied = asyncio.ensure_future(self._keep_following(ap, start))

    async def _keep_following(self, ap: Autopilot, point: GeoPoint) -> None:
        """The readied point, streamed as a trajectory's are (the autopilot's offboard loss
        timeout is a second of vehicle time) until the trajectory or another action comes."""
        while True:
            await asyncio.sleep(POLL_S)
            await ap.follow(point, (0.0, 0.0, 0.0))

    async def _unfollow_ready(self) -> bool:
        """Stop streaming the readied point; whether the autopilot had been readied."""
        ready, self._readied = self._readied, None
        self._checked = None
        if ready is None:
            return False
        ready.cancel()
        await asyncio.gather(ready, return_exceptions=True)
        return True

    async def unready(self) -> None:
        """Undo :meth:`ready` (another action comes instead of the trajectory): the autopilot
        leaves offboard, holding where it is."""
        if await self._unfollow_ready():
            self.following = False
            await asyncio.shield(self.ap.stop_following())

    async def _do_arm(self, a: act.Arm) -> None:
        if not self.ap.telemetry().armed:
            await self.ap.arm()
            await self.wait_until(lambda t: t.armed, 10.0, "arm")

    async def _do_disarm(self, a: act.Disarm) -> None:
        if self.ap.telemetry().in_air:
            raise AutopilotError("disarm refused: the UAV is in the air (land first)")
        await self.ap.disarm()
        await self.wait_until(lambda t: not t.armed, 10.0, "disarm")

    async def _do_takeoff(self, a: act.Takeoff) -> None:
        upcoming, self._upcoming = self._upcoming, None
        a = c.check_action(a, self.params)  # the default altitude where none is given
        tel = self.ap.telemetry()
        home = tel.home
        if home is None or not tel.has_position:
            raise AutopilotError("takeoff refused: no home position / GPS fix yet")
        c.check_target(a, tel.position, home, self.params, fences=self.fences)
        if (
            tel.in_air
        ):  # already flying: a take-off to an altitude is a climb or descent where it is
            await self.fly_to(
                GeoPoint(tel.lat, tel.lon, home.alt + a.alt), None, "takeoff (in the air)"
            )
            return
        self._on_command(GeoPoint(tel.lat, tel.lon, home.alt + a.alt), None)
        if not tel.armed:
            await self.ap.arm()
            await self.wait_until(lambda t: t.armed, 10.0, "arm for takeoff")
        try:
            await self.ap.takeoff(a.alt)
        except CommandDenied:
            # disarmed by its own preflight timeout before the take-off came (PX4: 10 vehicle s,
            # one wall second at 10x on a starved machine): armed once more, tried once more
            if (await self._next()).armed:
                raise
            await self.ap.arm()
            await self.wait_until(lambda t: t.armed, 10.0, "arm for takeoff")
            await self.ap.takeoff(a.alt)
        readying: list[asyncio.Task] = []

        def done(t: Telemetry) -> bool:
            if upcoming is not None and not readying and t.in_air and t.rel_alt >= READY_ABOVE_M:
                readying.append(asyncio.ensure_future(self.ready(upcoming)))
            return t.in_air and t.rel_alt >= a.alt - max(0.5, 0.05 * a.alt)

        try:
            await self.wait_until(done, a.alt / 0.5 + 30.0, f"takeoff to {a.alt:g} m")
        except BaseException:
            for r in readying:
                r.cancel()
            await asyncio.gather(*readying, return_exceptions=True)
            await self.unready()
            raise
        for r in readying:  # the take-off is done once the trajectory's start is followed
            try:
                await r
            except CouavError as e:  # not readied: the trajectory switches as it starts
                log.warning("takeoff: the trajectory after it not readied: %s", e)

    async def _do_goto(self, a: act.Goto) -> None:
        tel = self._flying("goto")
        target = c.check_target(a, tel.position, tel.home, self.params, fences=self.fences)
        await self.fly_to(target, a.speed, "goto")

    async def _do_goby(self, a: act.Goby) -> None:
        tel = self._flying("goby")
        target = c.check_target(a, tel.position, tel.home, self.params, fences=self.fences)
        await self.fly_to(target, a.speed, "goby")

    async def _do_set_speed(self, a: act.SetSpeed) -> None:
        self.speed = a.speed
        self._on_speed(a.speed)
        if self.ap.telemetry().in_air:
            await self.ap.set_speed(a.speed)

    async def _do_hold(self, a: act.Hold) -> None:
        tel = self.ap.telemetry()
        if not tel.in_air:
            if a.hold_s:
                await self.sleep_vehicle(a.hold_s)
            return
        self._on_command(tel.position, None)
        await self.ap.hold()
        await self.wait_until(lambda t: t.activity == "hold" or not t.in_air, 10.0, "hold")
        if a.hold_s:
            await self.sleep_vehicle(a.hold_s)

    async def _do_land(self, a: act.Land) -> None:
        tel = self.ap.telemetry()
        if not tel.in_air:
            return
        if tel.home is not None and tel.has_position:
            self._on_command(GeoPoint(tel.lat, tel.lon, tel.home.alt), None)
        if self._left_following:  # straight out of the trajectory before it
            self._left_following = False
            await self.ap.land_from_following()
        else:
            await self.ap.land()
        await self.wait_until(lambda t: not t.in_air, max(tel.rel_alt, 1.0) / 0.3 + 60.0, "land")

    async def _do_rtl(self, a: act.Rtl) -> None:
        tel = self.ap.telemetry()
        if not tel.in_air:
            return
        home = tel.home
        fences = self.fences
        if fences and home is not None and tel.has_position:
            # the autopilot's own return climbs to its return altitude (PX4 RTL_RETURN_ALT, 60 m
            # by default), which a fence's ceiling may forbid: fly home below it, then land
            top = min(f.ceiling_m for f in fences) - self.params.fence_margin_m
            alt = min(max(tel.rel_alt, 2.0), max(top, 2.0))
            await self.fly_to(GeoPoint(home.lat, home.lon, home.alt + alt), None, "return home")
            await self._do_land(act.Land())
            return
        eta = 120.0
        if home is not None and tel.has_position:
            self._on_command(home, None)
            e, n, _ = LocalFrame(home).to_enu(tel.lat, tel.lon, tel.alt)
            eta += (
                3.0 * math.hypot(e, n) / max(self.cruise_speed, MIN_SPEED_FOR_ETA)
                + max(tel.rel_alt, 0) / 0.3
            )
        await self.ap.rtl()
        await self.wait_until(lambda t: not t.in_air, eta, "return to launch")

    async def _do_mission(self, a: act.Mission) -> None:
        tel = self._flying("mission")
        c.check_target(a, tel.position, tel.home, self.params, fences=self.fences)
        items = [MissionItem(w.lat, w.lon, w.alt, w.speed, w.hold_s) for w in a.items]
        await self.ap.upload_mission(items)
        await self.ap.set_speed(
            self.cruise_speed
        )  # legs without a speed of their own fly at the cruise speed
        self._on_command(
            GeoPoint(items[0].lat, items[0].lon, tel.home.alt + items[0].rel_alt), None
        )
        await self.ap.start_mission()
        legs = 0.0
        prev = tel.position
        for w in items:
            p = GeoPoint(w.lat, w.lon, tel.home.alt + w.rel_alt)
            e, n, u = LocalFrame(prev).to_enu(p.lat, p.lon, p.alt)
            legs += math.sqrt(e * e + n * n + u * u) + (w.hold_s or 0.0) * self.cruise_speed
            prev = p
        last = [-1]

        def progressed(t: Telemetry) -> bool:
            pr = self.ap.mission_progress()
            if pr.current != last[0] and 0 <= pr.current < len(items):
                last[0] = (
                    pr.current
                )  # seen running: a "finished" left over from an earlier mission no longer counts
                w = items[pr.current]
                self._on_command(GeoPoint(w.lat, w.lon, tel.home.alt + w.rel_alt), w.speed)
            return last[0] >= 0 and pr.finished

        await self.wait_until(
            progressed, 3.0 * legs / max(self.cruise_speed, MIN_SPEED_FOR_ETA) + 60.0, "mission"
        )

    async def _do_trajectory(self, a: act.Trajectory) -> None:
        """Keep to ``a.points`` on the vehicle's clock (module :mod:`couav.agent.trajectory`): each
        tick the timeline's point and velocity at the reference time go to the autopilot; with
        ``self.timeline_sync`` (a task's step) the reference slows alike on every member's worst
        lag. Done once the reference has reached the end and the UAV its last point."""
        tel = self._flying("trajectory")
        home = tel.home
        frame = c.trajectory_frame(a, home)
        checked, self._checked = self._checked, None
        fences = self.fences
        if checked is None or checked[0] != a or not _same(checked[1], fences):
            # readied, it was checked while the fleet waited: here the check (30-45 ms for a
            # demo's 740 rows on a quiet machine, 0.3-0.5 vehicle s at 10x) would come out of
            # the start's lead, and the UAV begin behind its timeline
            c.check_target(a, tel.position, home, self.params, fences=fences)
        path = TimedPath(a.points, a.alt)
        clock = ReferenceClock(a.tolerance_s or TRAJECTORY_TOLERANCE_S)
        sync = self.timeline_sync
        readied = await self._unfollow_ready()
        default_lead = READY_LEAD_S if readied else TRAJECTORY_LEAD_S
        lead = a.lead_s if a.lead_s is not None else default_lead
        vt_start = (tel.stamp_s if tel.stamp_s is not None else tel.vehicle_time_s or 0.0) + lead
        limit = lead + 3.0 * path.duration_s + 60.0  # vehicle s
        r = self.params.acceptance_radius_m
        end = frame.point(*path.end)
        self._on_command(end, None)
        worst = 0.0
        own = 0.0
        last_vt = None
        last_sent = None  # the vehicle time of this trajectory's last setpoint
        spacing = 0.0  # the longest gap between its setpoints lately (vehicle s, fading)
        wall0 = time.monotonic()
        self.following = True
        held0 = self._held_s()
        land_next, self._land_next = self._land_next, False
        flown = False
        try:
            while True:
                tel = self.ap.telemetry()
                if not tel.connected:
                    raise AutopilotError("trajectory: the autopilot link was lost")
                self._not_taken_over(tel, "trajectory")
                failure = self._failure()
                if failure is not None:
                    raise failure
                held = self._held_s() - held0  # held or steered by the safety services
                # the position's own time: the reference is where the UAV should have been when
                # it was where telemetry says (an extrapolated clock runs ahead while the
                # vehicle's slips, and would read as lag)
                vt = tel.stamp_s if tel.stamp_s is not None else (tel.vehicle_time_s or 0.0)
                vt = max(vt, last_vt or vt)  # never back
                if (
                    vt - vt_start + lead - held > limit
                    or time.monotonic() - wall0 > 3 * (limit + held) + 10
                ):
                    raise CouavTimeout(f"trajectory not flown within {limit:.0f} s")
                here = np.array(frame.to_enu(tel.lat, tel.lon, tel.alt), float)
                if vt >= vt_start:
                    dt = vt - max(last_vt or vt_start, vt_start)
                    clock.advance(dt, [own])
                    if sync is not None:  # never ahead of the slowest member's reference
                        bound = sync.bound(vt)
                        if bound is not None:
                            clock.hold_to(bound, vt - vt_start)
                    # the position against the reference at its own stamp: taken before the
                    # advance it met the previous stamp's, a position period early (a vehicle
                    # second at 10x: every UAV read a second ahead, and a second behind read 0).
                    # Low-passed over LAG_SMOOTH_S: a telemetry hiccup is no reason to slow the
                    # fleet, a UAV really behind stays behind
                    raw = path.lag_s(clock.s, here)
                    keep = math.exp(-dt / LAG_SMOOTH_S) if dt > 0 else 1.0
                    own = keep * own + (1.0 - keep) * raw
                    worst = max(worst, abs(raw))
                    if sync is not None:
                        sync.publish(own, clock.s, vt, clock.wanted)
                last_vt = vt
                # the setpoint is aimed at the vehicle's now, not at the position's time: it takes
                # effect when it arrives, and the telemetry it answers is already that old
                # (measured at 10x: 0.2 s median, 0.6 s p90 of vehicle time), so aimed at the
                # position's time the vehicle trails its timeline by that much, every UAV by its
                # own amount
                # (the reference starts at vt_start: a position stamped before it, answered after
                # it, is aimed at what the reference has run since, not held at its start)
                now = tel.vehicle_time_s if tel.vehicle_time_s is not None else vt
                ahead = min(max(now - max(vt, vt_start), 0.0), SETPOINT_AHEAD_MAX_S)
                aimed = clock.s + clock.rate * ahead
                # its velocity carries it to where the reference will be when the next setpoint
                # comes (20 agents hosted at 10x on 2 cores: 0.2 vehicle s median, 2.6 s p90, up
                # to 7 s apart), not on at the instant's velocity past a stand or a corner
                if last_sent is not None:
                    since = max(now - last_sent, 0.0)
                    spacing = max(since, spacing * math.exp(-since / SETPOINT_GAP_MEMORY_S))
                last_sent = now
                span = min(spacing, SETPOINT_SPAN_MAX_S)
                point, velocity = path.at(aimed, clock.rate * span)
                await self.ap.follow(frame.point(*point), velocity * clock.rate)
                gap = here - path.end
                # done once the setpoint is the end and the UAV there: the reference itself
                # reaches the end up to SETPOINT_AHEAD_MAX_S later, which the UAV would hover
                if (
                    aimed >= path.duration_s
                    and math.hypot(gap[0], gap[1]) <= r
                    and abs(gap[2]) <= r + 0.5
                ):
                    flown = True
                    break
                await asyncio.sleep(POLL_S)
        finally:
            self.following = False
            self.last_trajectory = {
                "timeline_error_s_max": round(worst, 3),
                "held_s": round(clock.held_s, 3),
                "duration_s": round(path.duration_s, 3),
                **({"clock_skew_s": round(sync.skew_s, 3)} if sync is not None else {}),
                "offboard_restarts": getattr(self.ap, "offboard_restarts", 0),
            }
            if flown and land_next:  # the land after it leaves the following (_do_land)
                self._left_following = True
            else:
                await asyncio.shield(self.ap.stop_following())

    async def _do_set_autopilot_param(self, a: act.SetAutopilotParam) -> str:
        """Write, then read back: done says what the autopilot holds now."""
        await self.ap.set_param(a.name, a.value)
        got = await self.ap.get_param(a.name)
        if not math.isclose(float(got), float(a.value), rel_tol=1e-6, abs_tol=1e-6):
            raise AutopilotError(f"{a.name}: wrote {a.value!r}, the autopilot holds {got!r}")
        return f"{a.name} = {got!r} (read back)"

    # ---- helpers ----------------------------------------------------------------------------
    def _flying(self, what: str) -> Telemetry:
        tel = self.ap.telemetry()
        if not tel.in_air:
            raise AutopilotError(f"{what} refused: the UAV is not in the air (take off first)")
        if not tel.has_position or tel.home is None:
            raise AutopilotError(f"{what} refused: no position / home yet")
        return tel

    async def fly_to(self, target: GeoPoint, speed: float | None, what: str) -> None:
        """Fly straight to ``target`` (AMSL) and hover there; no fence check (callers check)."""
        speed = speed if speed is not None else self.cruise_speed
        tel = self.ap.telemetry()
        frame = LocalFrame(target)
        self._on_command(target, speed)
        self.leg = True
        try:
            await self._fly_to(target, speed, what, tel, frame)
        finally:
            self.leg = False

    async def _fly_to(self, target: GeoPoint, speed: float, what: str, tel, frame) -> None:
        await self.ap.goto(target.lat, target.lon, target.alt, speed)
        r = self.params.acceptance_radius_m
        e, n, u = frame.to_enu(tel.lat, tel.lon, tel.alt)
        dist = math.sqrt(e * e + n * n + u * u)

        def arrived(t: Telemetry) -> bool:
            e, n, u = frame.to_enu(t.lat, t.lon, t.alt)
            return math.hypot(e, n) <= r and abs(u) <= r + 0.5

        await self.wait_until(
            arrived,
            2.0 * dist / max(speed, MIN_SPEED_FOR_ETA) + 30.0,
            f"{what} to ({target.lat:.6f}, {target.lon:.6f})",
        )


def _same(a: Sequence[Fence], b: Sequence[Fence]) -> bool:
    """The same fences in force (the very objects: a parameter or task that changed made new)."""
    return len(a) == len(b) and all(x is y for x, y in zip(a, b))
