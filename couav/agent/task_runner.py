"""Executes one UAV's part of a task, step by step, through the agent.

The agent hands each :class:`TaskAssignment` to a :class:`TaskRunner`, constructed with what
the agent offers it (:class:`AgentContext`). The runner turns each task action into the agent's own
actions (so geofence checks, completion and vehicle-time timeouts stay the agent's)
and, at the end of every synchronised action, arrives at the task's decentralised
barrier (:mod:`couav.agent.step_sync`) and waits until every live member has too.

Task-action semantics beyond one agent action:

- each action is flown as the agent flies the same action in a command
  (:func:`couav.agent.commands.expand`): ``north``/``east`` targets are metres from this UAV's
  home point (the swarm side sends lat/lon when the task has an origin), a ``land`` with a
  target flies there first, ``hold_s`` on takeoff/goto/goby hovers that long after;
- ``time_limit_s``: the action fails when it runs longer, in vehicle time.

A member lost under policy ``abort`` (at a barrier or mid-step) makes the runner stop
the current action, hold where it is, and fail with the reason; under ``continue`` the
runner goes on and reports the lost member as an event; under ``replan`` it goes on too, and
flies its own share of the lost member's remaining targets after its own last target, before it
lands: every survivor computes the same shares from the same inputs
(:mod:`couav.agent.replan`), with no one to coordinate them.

Pause and resume (:meth:`TaskRunner.pause`, :meth:`TaskRunner.resume`, the agent's
``pause``/``resume`` commands) suspend the task without ending it: the action under way
is cancelled and the UAV holds where it is; its time limit stops counting; the task
stays a live member of its barrier (the others simply wait at the next one). Several
parties may pause at once (``by``: the operator, the connectivity or collision
service); the task goes on when the last of them resumes: the suspended action is
issued again toward the same target (a ``goby`` toward the point it was heading for,
not a new offset from where it stopped; a ``hold_s`` hover for what was left of it).
"""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING, Any, Protocol

from couav.agent import commands as c
from couav.agent.step_sync import MemberLost, StepAborted, StepBarrier, TimelineSync
from couav.errors import CouavError, CouavTimeout
from couav.transport import actions as act
from couav.transport.actions import TaskAction
from couav.transport.schemas import TaskAssignment

if TYPE_CHECKING:  # pragma: no cover
    from couav.agent.autopilot import Autopilot, Telemetry
    from couav.agent.params import AgentParams
    from couav.geo import GeoPoint
    from couav.transport.bus import Bus

log = logging.getLogger(__name__)


class AgentContext(Protocol):
    """What the agent offers a task runner (the agent itself implements it).

    ``perform`` has the agent's semantics: geofence and ceiling checks, go-to completion by
    distance, takeoff by altitude, timeouts in vehicle time; it raises a
    :class:`~couav.errors.CouavError` saying why an action failed. The runner never commands
    the autopilot for motion itself (``perform`` keeps the fence checks and the flight record's
    commanded targets right); it reads ``telemetry()`` and uses the bus for the sync keys.
    """

    uav_id: str
    incarnation: str  # random per agent start (for SyncArrival.incarnation)

    @property
    def params(self) -> AgentParams: ...

    @property
    def home(self) -> GeoPoint | None: ...

    def telemetry(self) -> Telemetry: ...

    def set_step(self, task_id: str | None, step: int | None) -> None:
        """The task and step being executed now (``None, None`` when idle)."""

    def action_from_task(self, action: TaskAction, index: int) -> act.Action:
        """One task action checked against the agent (problems named ``actions[index]``)."""

    async def perform(self, action: act.Action) -> None:
        """Fly ``action`` to completion with the agent's checks; CouavError with the reason."""

    def emit_event(self, kind: str, severity: str, message: str, **data: Any) -> None:
        """Publish (and record) an event on ``couav/<id>/event``."""

    def alive_peers(self) -> frozenset[str]:
        """Ids of the other agents whose liveliness token is present now."""

    def fly_trajectories_with(self, sync: Any) -> dict | None:
        """The soft synchronisation the next trajectories fly with (``None``: none); returns
        what the last trajectory flown measured."""

    def expect(self, action: act.Action | None) -> None:
        """``action`` comes after the one about to be performed (a take-off may ready it; a
        trajectory with a land after it lands straight out of it)."""

    async def ready(self, action: act.Action) -> None:
        """Ready the autopilot for ``action``, the next one, while the barrier before it is
        waited for (a trajectory: its first point followed already)."""


class TaskRunner:
    """One task on one agent, constructed per assignment by the agent: ``await run(assignment)``
    flies it (returns when complete; raises CouavError when it fails or its policy aborts it)
    and may be cancelled at any await (a hold, land, rtl or emergency takes over)."""

    def __init__(
        self, autopilot: Autopilot, bus: Bus, ctx: AgentContext, *, join_grace_s: float = 10.0
    ) -> None:
        self.autopilot = autopilot
        self.bus = bus
        self.ctx = ctx
        self.join_grace_s = join_grace_s
        self.barrier: StepBarrier | None = None
        self.task_id: str | None = None
        self.pausers: set[str] = set()  # who holds the task paused now (empty: it runs)
        self._running = asyncio.Event()
        self._running.set()
        self._action: asyncio.Task | None = None  # the agent action under way
        self._suspended: asyncio.Task | None = None  # the action a pause cancelled
        self._pause_hold: asyncio.Task | None = None
        self._paused_vt0: float | None = None  # vehicle time the current pause began
        self._paused_vt = 0.0  # vehicle seconds spent paused before it
        self._assignment: TaskAssignment | None = None
        self._actions: list[TaskAction] = []  # the task's actions, a re-plan's share inserted
        self._index = 0  # the action being flown
        self._extra_at = 0  # where a re-plan's share goes: before the closing landing
        self._replans: list[asyncio.Task] = []  # re-plans being computed (off the event loop)

    # ---- pause and resume --------------------------------------------------------------------

    @property
    def paused(self) -> bool:
        return bool(self.pausers)

    def _vt(self) -> float | None:
        return self.ctx.telemetry().vehicle_time_s

    def paused_vt(self) -> float:
        """Vehicle seconds this task has spent paused so far (time limits do not count them)."""
        vt = self._vt()
        current = vt - self._paused_vt0 if self._paused_vt0 is not None and vt is not None else 0.0
        return self._paused_vt + max(current, 0.0)

    async def pause(self, by: str = "operator") -> None:
        """Suspend the task for ``by``; returns once the UAV is told to hold (CouavError if it
        cannot)."""
        first = not self.pausers
        self.pausers.add(by)
        if not first:
            return
        self._running.clear()
        self._paused_vt0 = self._vt()
        action = self._action
        if action is not None and not action.done():
            self._suspended = action
            action.cancel()
            await asyncio.gather(action, return_exceptions=True)
        self.ctx.emit_event(
            "task_paused", "info", f"task {self.task_id} paused by {by}", task=self.task_id, by=by
        )
        hold = asyncio.ensure_future(self.ctx.perform(act.Hold()))
        self._pause_hold = hold
        await asyncio.shield(hold)

    async def resume(self, by: str = "operator") -> bool:
        """Lift ``by``'s pause; True if the task runs again (False: others still hold it)."""
        self.pausers.discard(by)
        if self.pausers:
            return False
        if self._running.is_set():
            return True
        hold, self._pause_hold = self._pause_hold, None
        if hold is not None and not hold.done():
            hold.cancel()
            await asyncio.gather(hold, return_exceptions=True)
        if self._paused_vt0 is not None:
            vt = self._vt()
            self._paused_vt += max((vt - self._paused_vt0) if vt is not None else 0.0, 0.0)
            self._paused_vt0 = None
        self.ctx.emit_event(
            "task_resumed", "info", f"task {self.task_id} resumed by {by}", task=self.task_id, by=by
        )
        self._running.set()
        return True

    def _resumable(self, action, target, hold_vt0: float | None):
        """What to issue on resume for ``action`` interrupted by a pause: the same target, what was
        left."""
        if isinstance(action, act.Goby) and target is not None:
            home = self.ctx.home
            return (
                act.Goto(
                    lat=target.lat, lon=target.lon, alt=target.alt - home.alt, speed=action.speed
                )
                if home is not None
                else action
            )
        if isinstance(action, act.Hold) and action.hold_s and hold_vt0 is not None:
            now = self._paused_vt0 if self._paused_vt0 is not None else self._vt()
            done = now - hold_vt0 if now is not None else 0.0
            return act.Hold(hold_s=max(action.hold_s - max(done, 0.0), 0.0))
        return action

    def _target_of(self, action):
        """Where a relative move would end, from where it starts now (for re-issuing it after a
        pause)."""
        if not isinstance(action, act.Goby):
            return None
        tel, home = self.ctx.telemetry(), self.ctx.home
        if home is None or not tel.has_position:
            return None
        return c.motion_target(action, tel.position, home)

    async def _fly(self, actions: list) -> None:
        """Perform ``actions`` in order; an action a pause cancels is issued again once resumed."""
        i = 0
        target = hold_vt0 = None
        fresh = True
        while i < len(actions):
            await self._running.wait()
            action = actions[i]
            if fresh:
                target = self._target_of(action)
            hold_vt0 = self._vt() if isinstance(action, act.Hold) else None
            work = asyncio.ensure_future(self.ctx.perform(action))
            self._action = work
            try:
                await asyncio.wait({work})
            except asyncio.CancelledError:
                work.cancel()
                raise
            finally:
                self._action = None
            if work.cancelled() and self._suspended is work:
                self._suspended = None
                actions[i] = self._resumable(action, target, hold_vt0)
                fresh = False
                continue
            work.result()
            i += 1
            fresh = True

    # ---- one task action -> the agent's actions ----------------------------------------------

    def _expand(self, a: TaskAction, index: int) -> list:
        """The agent actions that make up task action ``a`` (checked; ValidationError names
        ``actions[i]``)."""
        action = self.ctx.action_from_task(a, index)
        try:
            return c.expand(action, self.ctx.home)
        except CouavError as e:
            raise CouavError(f"actions[{index}]: {e}") from None

    async def _timed(self, coro, limit_s: float | None, what: str) -> None:
        """Run ``coro``; fail it when it takes longer than ``limit_s`` of vehicle time."""
        if not limit_s:
            await coro
            return
        task = asyncio.ensure_future(coro)
        t0 = self.ctx.telemetry().vehicle_time_s
        p0 = self.paused_vt()
        try:
            while not task.done():
                await asyncio.wait({task}, timeout=0.05)
                vt = self.ctx.telemetry().vehicle_time_s
                active = (
                    vt - t0 - (self.paused_vt() - p0) if t0 is not None and vt is not None else 0.0
                )
                if active > limit_s and not task.done():
                    task.cancel()
                    raise CouavTimeout(
                        f"{what} took longer than its time limit {limit_s:g} s (vehicle time)"
                    )
            task.result()
        finally:
            if not task.done():
                task.cancel()

    async def _perform(self, a: TaskAction, index: int) -> None:
        """Fly one task action, stopping at once if the task is aborted meanwhile."""
        assert self.barrier is not None
        actions = self._expand(a, index)

        work = asyncio.ensure_future(
            self._timed(self._fly(actions), a.time_limit_s, f"actions[{index}] ({a.kind})")
        )
        aborted = asyncio.ensure_future(self.barrier.aborted())
        try:
            await asyncio.wait({work, aborted}, return_when=asyncio.FIRST_COMPLETED)
            if work.done():
                work.result()
            else:
                self.barrier.check()
        finally:
            for t in (work, aborted):
                if not t.done():
                    t.cancel()
            await asyncio.gather(work, aborted, return_exceptions=True)

    async def _trajectory(self, a, index: int, assignment: TaskAssignment, k: int) -> None:
        """A trajectory of a task: flown with the step's other members (soft synchronisation);
        what it measured goes out as a ``trajectory_flown`` event."""
        sync = TimelineSync(
            self.bus,
            assignment.task_id,
            k,
            self.ctx.uav_id,
            assignment.members,
            slack_s=TimelineSync.slack_for(a.tolerance_s),
        )
        self.ctx.fly_trajectories_with(sync)
        try:
            await self._perform(a, index)
        finally:
            figures = self.ctx.fly_trajectories_with(None) or {}
            sync.close()
        self.ctx.emit_event(
            "trajectory_flown",
            "info",
            f"trajectory of step {k} flown: at most {figures.get('timeline_error_s_max', 0):g} s "
            f"off its timeline, the fleet held {figures.get('held_s', 0):g} s",
            task=assignment.task_id,
            step=k,
            worst_heard_s=round(sync.worst_heard, 3),
            **figures,
        )

    def _upcoming(self, index: int) -> act.Action | None:
        """The trajectory at ``index``, as the agent flies it (else None; a trajectory the agent
        refuses is refused when it is flown, with its reason)."""
        if index >= len(self._actions) or not isinstance(self._actions[index], act.Trajectory):
            return None
        try:
            return self.ctx.action_from_task(self._actions[index], index)
        except CouavError:
            return None

    def _land_after(self, index: int) -> act.Action | None:
        """The land right after the trajectory at ``index`` with no barrier between (else None):
        the trajectory ends without its hold, the land's mode switch ends it."""
        if self._actions[index].sync or index + 1 >= len(self._actions):
            return None
        nxt = self._actions[index + 1]
        if not isinstance(nxt, act.Land) or nxt.has_target:
            return None
        try:
            return self.ctx.action_from_task(nxt, index + 1)
        except CouavError:
            return None

    async def _ready(self, index: int) -> None:
        """Ready the autopilot for a trajectory that comes after the barrier about to be waited
        for (unless the action before it has): the wait then covers its switch into offboard."""
        action = self._upcoming(index)
        if action is None:
            return
        try:
            await self.ctx.ready(action)
        except CouavError as e:  # not ready: the trajectory switches as it starts
            log.warning("%s: not readied for its trajectory: %s", self.ctx.uav_id, e)

    async def _hold_after_abort(self, index: int) -> None:
        tel = self.ctx.telemetry()
        if not tel.in_air:
            return
        try:
            await self.ctx.perform(act.Hold())
        except CouavError as e:  # the abort's reason matters more; say the hold failed too
            log.error("hold after abort failed: %s", e)

    # ---- the task ---------------------------------------------------------------------------

    def _on_lost(self, lost: MemberLost) -> None:
        assert self.barrier is not None
        a = self._assignment
        self.ctx.emit_event(
            "member_lost",
            "warning",
            lost.reason,
            task=self.barrier.task_id,
            uav=lost.uav_id,
            step=lost.step,
            policy=a.policy if a is not None else self.barrier.policy,
        )
        if a is not None and a.policy == "replan" and a.plan is not None:
            task = asyncio.get_running_loop().create_task(self._replan(a, lost))
            self._replans.append(task)

    async def _replan(self, a: TaskAssignment, lost: MemberLost) -> None:
        """Take this UAV's share of ``lost``'s remaining targets (module docstring). The plan is
        computed in a thread (up to a second or two for tens of targets): the agent's status,
        safety services and commands go on meanwhile, and the closing landing waits for it."""
        from couav.agent.replan import share_of

        assert self.barrier is not None
        survivors = [u for u in self.barrier.flying() if u != lost.uav_id]
        # lost waiting at a barrier it had reached: that step's targets are behind it
        start = lost.step + 1 if self.barrier.arrived(lost.uav_id, lost.step) else lost.step
        try:
            share = await asyncio.to_thread(
                share_of, a.plan, lost.uav_id, start, survivors, self.ctx.uav_id, a.comm_range_m
            )
        except Exception as e:  # a planner's failure must not end the task: say so, go on
            log.error("re-plan of %s failed", lost.uav_id, exc_info=e)
            self.ctx.emit_event(
                "task_replan_failed",
                "critical",
                f"re-planning the targets of {lost.uav_id} failed: {type(e).__name__}: {e}",
                task=a.task_id,
                uav=lost.uav_id,
            )
            return
        late = self._index >= self._extra_at  # its closing landing has begun
        step = self._actions[min(self._extra_at, len(self._actions) - 1)].step
        moves = [
            act.task_action(
                "goto", uav=self.ctx.uav_id, step=step, sync=False, lat=la, lon=lo, alt=alt
            )
            for la, lo, alt in share.points
        ]
        if moves and not late:
            self._actions[self._extra_at : self._extra_at] = moves
            self._extra_at += len(moves)
        self.ctx.emit_event(
            "task_replanned",
            "warning" if share.connected else "critical",
            f"{lost.uav_id} lost at step {lost.step}: its {share.targets} remaining targets "
            f"re-planned for {', '.join(share.survivors)} ({share.how}); this UAV flies "
            + (f"{len(moves)} of the waypoints" if not late else "none (it is landing already)"),
            task=a.task_id,
            uav=lost.uav_id,
            step=lost.step,
            targets=share.targets,
            mine=0 if late else len(moves),
            survivors=list(share.survivors),
            connected=share.connected,
        )

    async def run(self, assignment: TaskAssignment) -> None:
        ctx = self.ctx
        self.task_id = assignment.task_id
        steps = sum(1 for a in assignment.actions if a.sync)
        self.barrier = StepBarrier(
            self.bus,
            assignment.task_id,
            ctx.uav_id,
            assignment.members,
            incarnation=ctx.incarnation,
            # replan: the barrier goes on without the lost member, as under continue
            policy="continue" if assignment.policy == "replan" else assignment.policy,
            steps=steps,
            join_grace_s=self.join_grace_s,
            on_member_lost=self._on_lost,
        )
        k = 0
        index = 0
        self._assignment = assignment
        self._actions = list(assignment.actions)
        self._extra_at = _closing(self._actions)
        async with self.barrier as barrier:
            try:
                while index < len(self._actions):
                    if index >= self._extra_at and self._replans:  # a share goes before landing
                        await asyncio.gather(*self._replans)
                        self._replans.clear()
                        continue
                    a = self._actions[index]
                    self._index = index
                    ctx.set_step(assignment.task_id, k)
                    barrier.check()
                    if isinstance(a, act.Trajectory):
                        land = self._land_after(index)
                        if land is not None:  # landed straight out of the trajectory
                            ctx.expect(land)
                        await self._trajectory(a, index, assignment, k)
                    else:
                        upcoming = self._upcoming(index + 1) if a.sync else None
                        if upcoming is not None:  # a take-off may ready it as it climbs
                            ctx.expect(upcoming)
                        await self._perform(a, index)
                    if a.sync:
                        ctx.emit_event(
                            "step_arrived",
                            "info",
                            f"finished step {k}, waiting for the others",
                            task=assignment.task_id,
                            step=k,
                        )
                        await self._ready(index + 1)
                        release = await barrier.arrive_and_wait(k)
                        ctx.emit_event(
                            "step_released",
                            "info",
                            f"step {k} released",
                            task=assignment.task_id,
                            step=k,
                            waited_s=round(release.waited_s, 3),
                            lost=list(release.lost),
                        )
                        k += 1
                    index += 1
                barrier.finish()
            except StepAborted as e:
                ctx.emit_event(
                    "task_aborted",
                    "warning",
                    str(e),
                    task=assignment.task_id,
                    step=k,
                    reason=e.reason,
                )
                await self._hold_after_abort(index)
                raise
            finally:
                ctx.set_step(None, None)
                if self._pause_hold is not None and not self._pause_hold.done():
                    self._pause_hold.cancel()
                for replanning in self._replans:  # the task ended: its re-plan has no use
                    replanning.cancel()
                self._replans.clear()


def _closing(actions: list[TaskAction]) -> int:
    """Where the closing landing (the trailing ``land``/``rtl`` actions) begins: a re-plan's
    share is flown before it."""
    i = len(actions)
    while i > 0 and actions[i - 1].kind in ("land", "rtl"):
        i -= 1
    return i
