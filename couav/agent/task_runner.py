"""Executes one UAV's part of a task, step by step, through the agent.

The agent hands each :class:`TaskAssignment` to :class:`TaskRunner` (the seam is
:mod:`couav.agent.tasking`). The runner turns each task action into the agent's own
actions (so geofence checks, completion and vehicle-time timeouts stay the agent's)
and, at the end of every synchronised action, arrives at the task's decentralised
barrier (:mod:`couav.agent.step_sync`) and waits until every live member has too.

Task-action semantics beyond one agent action:

- ``goto``/``land`` with ``north``/``east``: metres from this UAV's home point (the
  swarm side sends lat/lon when the task has an origin);
- ``land`` with a target: fly there, then land;
- ``hold_s`` on takeoff/goto/goby: hover that long after reaching the target;
- ``speed`` on goto/goby: that leg's speed; on rtl: the cruise speed for the return;
- ``time_limit_s``: the action fails when it runs longer, in vehicle time.

A member lost under policy ``abort`` (at a barrier or mid-step) makes the runner stop
the current action, hold where it is, and fail with the reason; under ``continue`` the
runner goes on and reports the lost member as an event.
"""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING

from couav.agent.step_sync import MemberLost, StepAborted, StepBarrier
from couav.errors import CouavError, CouavTimeout
from couav.geo import LocalFrame
from couav.transport.messages import TaskAction, TaskAssignment

if TYPE_CHECKING:  # pragma: no cover
    from couav.agent.autopilot import Autopilot
    from couav.agent.tasking import AgentContext
    from couav.transport.bus import Bus

log = logging.getLogger(__name__)


class TaskRunner:
    """One task on one agent (constructed per assignment by the agent)."""

    def __init__(self, autopilot: "Autopilot", bus: "Bus", ctx: "AgentContext", *, join_grace_s: float = 10.0) -> None:
        self.autopilot = autopilot
        self.bus = bus
        self.ctx = ctx
        self.join_grace_s = join_grace_s
        self.barrier: StepBarrier | None = None

    # ---- one task action -> the agent's actions ----------------------------------------------

    def _expand(self, a: TaskAction, index: int) -> list:
        """The agent actions that make up task action ``a`` (validated; ValidationError names ``actions[i]``)."""
        ctx = self.ctx
        kind = a.kind
        out = []
        if kind in ("goto", "land") and a.north is not None and a.east is not None:
            home = ctx.home
            if home is None:
                raise CouavError(f"actions[{index}]: a north/east target needs the home position, not known yet")
            lat, lon, _ = LocalFrame(home).to_geodetic(a.east, a.north, 0.0)
            a = TaskAction(kind=kind, step=a.step, sync=a.sync, alt=a.alt, lat=float(lat), lon=float(lon),
                           speed=a.speed, hold_s=a.hold_s, time_limit_s=a.time_limit_s)
        if kind == "land" and a.lat is not None and a.lon is not None:
            out.append(ctx.action_from_task(TaskAction(kind="goto", step=a.step, sync=False, lat=a.lat, lon=a.lon,
                                                       speed=a.speed), index))
            out.append(ctx.action_from_task(TaskAction(kind="land", step=a.step, sync=False), index))
            return out
        if kind == "rtl" and a.speed is not None:
            out.append(ctx.action_from_task(TaskAction(kind="set_speed", step=a.step, sync=False, speed=a.speed), index))
            a = TaskAction(kind="rtl", step=a.step, sync=a.sync)
        hold_after = a.hold_s if kind in ("takeoff", "goto", "goby") else None
        main = TaskAction(kind=kind, step=a.step, sync=a.sync, alt=a.alt if kind in ("takeoff", "goto") else None,
                          lat=a.lat, lon=a.lon, north=a.north if kind == "goby" else None,
                          east=a.east if kind == "goby" else None,
                          speed=a.speed if kind in ("goto", "goby") else None,
                          hold_s=a.hold_s if kind == "hold" else None)
        out.append(ctx.action_from_task(main, index))
        if hold_after:
            out.append(ctx.action_from_task(TaskAction(kind="hold", step=a.step, sync=False, hold_s=hold_after), index))
        return out

    async def _timed(self, coro, limit_s: float | None, what: str) -> None:
        """Run ``coro``; fail it when it takes longer than ``limit_s`` of vehicle time."""
        if not limit_s:
            await coro
            return
        task = asyncio.ensure_future(coro)
        t0 = self.ctx.telemetry().vehicle_time_s
        try:
            while not task.done():
                await asyncio.wait({task}, timeout=0.05)
                vt = self.ctx.telemetry().vehicle_time_s
                if t0 is not None and vt is not None and vt - t0 > limit_s and not task.done():
                    task.cancel()
                    raise CouavTimeout(f"{what} took longer than its time limit {limit_s:g} s (vehicle time)")
            task.result()
        finally:
            if not task.done():
                task.cancel()

    async def _perform(self, a: TaskAction, index: int) -> None:
        """Fly one task action, stopping at once if the task is aborted meanwhile."""
        assert self.barrier is not None
        actions = self._expand(a, index)

        async def fly() -> None:
            for action in actions:
                await self.ctx.perform(action)

        work = asyncio.ensure_future(self._timed(fly(), a.time_limit_s, f"actions[{index}] ({a.kind})"))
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

    async def _hold_after_abort(self, index: int) -> None:
        tel = self.ctx.telemetry()
        if not tel.in_air:
            return
        try:
            await self.ctx.perform(self.ctx.action_from_task(TaskAction(kind="hold", step=0, sync=False), index))
        except CouavError as e:  # the abort's reason matters more; say the hold failed too
            log.error("hold after abort failed: %s", e)

    # ---- the task ---------------------------------------------------------------------------

    def _on_lost(self, lost: MemberLost) -> None:
        assert self.barrier is not None
        self.ctx.emit_event("member_lost", "warning", lost.reason, task=self.barrier.task_id, uav=lost.uav_id,
                            step=lost.step, policy=self.barrier.policy)

    async def run(self, assignment: TaskAssignment) -> None:
        ctx = self.ctx
        steps = sum(1 for a in assignment.actions if a.sync)
        self.barrier = StepBarrier(self.bus, assignment.task_id, ctx.uav_id, assignment.members,
                                   incarnation=ctx.incarnation, policy=assignment.policy, steps=steps,
                                   join_grace_s=self.join_grace_s, on_member_lost=self._on_lost)
        k = 0
        index = 0
        async with self.barrier as barrier:
            try:
                for index, a in enumerate(assignment.actions):
                    ctx.set_step(assignment.task_id, k)
                    barrier.check()
                    await self._perform(a, index)
                    if a.sync:
                        ctx.emit_event("step_arrived", "info", f"finished step {k}, waiting for the others",
                                       task=assignment.task_id, step=k)
                        release = await barrier.arrive_and_wait(k)
                        ctx.emit_event("step_released", "info", f"step {k} released", task=assignment.task_id,
                                       step=k, waited_s=round(release.waited_s, 3), lost=list(release.lost))
                        k += 1
                barrier.finish()
            except StepAborted as e:
                ctx.emit_event("task_aborted", "warning", str(e), task=assignment.task_id, step=k, reason=e.reason)
                await self._hold_after_abort(index)
                raise
            finally:
                ctx.set_step(None, None)
