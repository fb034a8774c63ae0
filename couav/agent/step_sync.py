"""The decentralised step barrier: the agents of a task synchronise among themselves.

The paper's platform sends every "step done" to one central monitor, which counts and
then releases everyone: two hops, and no progress when the ground station is slow or
gone. Here each agent that finishes step ``k`` publishes a :class:`SyncArrival` on
``couav/sync/<task>/<k>/<id>``; every agent subscribes to its task's arrivals and
releases *itself* the moment it has seen every live member arrive: one hop from the
last arrival to every release, and the ground station only watches.

What makes it robust:

- **Membership** is the task's member list, refined by liveliness (``couav/alive/<id>``):
  a member whose token goes, or that never shows one within ``join_grace_s``, is dead.
  The task's policy decides: ``abort`` makes every waiter raise :class:`StepAborted`
  (the runner then holds the UAV), ``continue`` drops the member from every later
  barrier and reports it through ``on_member_lost``.
- **A late joiner** (an agent whose task starts after the others have arrived) missed
  their arrivals, published before its subscription existed. At its first barrier an
  agent therefore asks at once, as it arrives (a Zenoh query on
  ``couav/sync/<task>/<k>/*``, answered by every member's queryable that has arrived
  at ``k``): it is released one round trip after the others, who release on the
  arrival the query carries (or on its put). Only the first barrier needs it: a member
  arriving at a later step was released from the one before by our own arrival, which
  came after our subscription's declaration on the same path, so our subscription was
  known to it before it announced; and a member that announced before our query reached
  it answers the query. (A query whose route is not yet known, in a session that is
  just opening, gets no reply at once: the resync below is the fallback.)
- **Lost or early announcements**: arrivals of future steps are kept; while waiting,
  an agent asks the same query every ``resync_s``, so a lost sample is not lost for
  good, and the query itself carries the asker's own arrival.
- **Duplicates and late announcements** are idempotent: an arrival is a set member.
- **A restarted agent** comes back with a new ``incarnation``: its earlier run (and its
  place in the task) is gone, so an arrival with a different incarnation than the one
  first seen counts as that member's death, never as an arrival.
- **Several tasks** in flight use separate barriers: every key carries the task id.
- A member whose run of the task ends while its agent lives on (an action failed, an
  operator's command pre-empted it) is lost too: its agent's ``task_failed`` event says so.
- A member that has finished its whole task announces it (:meth:`StepBarrier.finish`,
  step = number of barriers); its later exit is not a death.

Only :mod:`couav.transport` is used, so the barrier runs (and is tested) without an
autopilot or a simulator.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Literal

from couav.errors import CouavError, CouavTimeout, ValidationError
from couav.transport import keys
from couav.transport.bus import Bus, Handle
from couav.transport.schemas import Event, SyncArrival, TimelineLag

log = logging.getLogger(__name__)

Policy = Literal["abort", "continue"]
TASK_ENDED_EVENTS = ("task_failed", "task_aborted")
"""Agent events (``data.task`` = the task id) that say a member's run of a task is over."""


class StepAborted(CouavError):
    """The task stopped at a barrier because a member died and the policy is ``abort``."""

    def __init__(self, task_id: str, step: int, reason: str) -> None:
        self.task_id, self.step, self.reason = task_id, step, reason
        super().__init__(f"task {task_id} aborted at step {step}: {reason}")


@dataclass(frozen=True)
class MemberLost:
    """A member dropped out of the task: ``step`` is the barrier it had not yet passed."""

    uav_id: str
    step: int
    reason: str


@dataclass(frozen=True)
class Release:
    """What :meth:`StepBarrier.arrive_and_wait` returns: step ``step`` is over for everyone."""

    step: int
    arrived_at: float  # time.monotonic() of this agent's own arrival
    released_at: float  # time.monotonic() of the release
    members: tuple[str, ...]  # the members the barrier waited for
    lost: tuple[str, ...] = ()  # members dropped (policy continue) so far
    known_at: float | None = (
        None  # time.monotonic() the last arrival was counted (on Zenoh's thread)
    )

    @property
    def waited_s(self) -> float:
        return self.released_at - self.arrived_at


@dataclass
class _Member:
    incarnation: str | None = None
    seen_alive: bool = False
    alive: bool = False
    finished: bool = False
    lost: MemberLost | None = None
    arrived: set[int] = field(default_factory=set)


class StepBarrier:
    """One agent's side of the barriers of one task. Use ``async with`` (or
    :meth:`start`/:meth:`close`).

    ``steps`` is the number of barriers of the task (the same for every member); it lets
    :meth:`finish` announce the end of the task.
    """

    def __init__(
        self,
        bus: Bus,
        task_id: str,
        uav_id: str,
        members: Iterable[str],
        *,
        incarnation: str,
        policy: Policy = "abort",
        steps: int | None = None,
        join_grace_s: float = 5.0,
        resync_s: float = 0.25,
        on_member_lost: Callable[[MemberLost], None] | None = None,
    ) -> None:
        self.bus = bus
        self.task_id = keys.validate_task_id(task_id)
        self.uav_id = keys.validate_uav_id(uav_id)
        self.members = tuple(keys.validate_uav_id(m) for m in members)
        if self.uav_id not in self.members:
            raise ValidationError(
                f"{uav_id!r} is not a member of task {task_id} ({', '.join(self.members)})",
                "members",
            )
        if policy not in ("abort", "continue"):
            raise ValidationError(f"must be abort or continue, got {policy!r}", "policy")
        self.policy: Policy = policy
        self.incarnation = incarnation
        self.steps = steps
        self.join_grace_s = join_grace_s
        self.resync_s = resync_s
        self.on_member_lost = on_member_lost
        self._m: dict[str, _Member] = {m: _Member() for m in self.members}
        me = self._m[self.uav_id]
        me.incarnation, me.seen_alive, me.alive = incarnation, True, True
        self.current = 0  # the step this agent is in (next barrier it will arrive at)
        self.failure: StepAborted | None = None
        # The waiter's wake-up: a future per wait, resolved on the loop. Cheaper than an
        # asyncio.Event awaited through wait_for (that wraps the wait in a task: two more loop
        # iterations per wake-up), and with N agents every agent is woken once per barrier.
        self._wakeup: asyncio.Future[None] | None = None
        self._aborted: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._handles: list[Handle] = []
        self._grace: asyncio.TimerHandle | None = None
        self._started_at = 0.0
        self._waiting: int | None = None  # the step being waited at, if any
        self._known_at: float | None = None
        self._first_arrival = True
        # Arrivals are counted on Zenoh's threads under this lock and the event loop is woken
        # only when the awaited barrier completes (or a member is lost): with N agents each
        # sees N arrivals per step, and a loop wake-up per arrival costs more than the count.
        self._lock = threading.RLock()
        self.lost: dict[str, MemberLost] = {}
        self._unreported: list[MemberLost] = []  # losses not yet passed to on_member_lost

    # ---- lifecycle ------------------------------------------------------------------------

    async def start(self) -> StepBarrier:
        self._loop = asyncio.get_running_loop()
        self._aborted = asyncio.Event()
        self._started_at = time.monotonic()
        self._handles.append(
            self.bus.subscribe(keys.sync_task(self.task_id), SyncArrival, self._on_arrival)
        )
        self._handles.append(self.bus.watch_liveliness(keys.all_alive(), self._on_liveliness))
        # A member whose agent lives on but whose run of this task ended (an action failed, an
        # operator's hold pre-empted it) will never arrive either: its agent's event says so.
        for m in self.members:
            if m != self.uav_id:
                self._handles.append(self.bus.subscribe(keys.event(m), Event, self._on_event))
        # One queryable for all our arrivals of this task, declared up front: a declaration at
        # arrival time would travel to every peer on the critical path of the release.
        self._handles.append(
            self.bus.queryable(
                keys.sync_member(self.task_id, self.uav_id), SyncArrival, self._answer
            )
        )
        self._grace = self._loop.call_later(self.join_grace_s, self._grace_over)
        return self

    def close(self) -> None:
        if self._grace is not None:
            self._grace.cancel()
        for h in self._handles:
            h.close()
        self._handles.clear()

    async def __aenter__(self) -> StepBarrier:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    # ---- what others tell us ----------------------------------------------------------------

    def _wake(self) -> None:
        """Wake the waiter (from any thread)."""
        if self._loop is None:
            return
        try:
            self._loop.call_soon_threadsafe(self._resolve_wakeup)
        except RuntimeError:  # the loop is closed: nobody waits any more
            pass

    def _resolve_wakeup(self) -> None:
        """Wake the waiter (on the loop)."""
        fut = self._wakeup
        if fut is not None and not fut.done():
            fut.set_result(None)

    def _on_arrival(self, key: str, msg: SyncArrival) -> None:
        with self._lock:
            self._record(msg)

    def _record(self, msg: SyncArrival) -> None:
        """Count an arrival (lock held)."""
        if msg.task_id != self.task_id or msg.id == self.uav_id:
            return
        m = self._m.get(msg.id)
        if m is None or m.lost is not None:
            return  # not a member, or already dropped (a restarted agent cannot rejoin)
        if m.incarnation is None:
            m.incarnation = msg.incarnation
        elif msg.incarnation != m.incarnation:
            self._lose(
                msg.id, f"{msg.id} restarted (new incarnation): its earlier run of the task is gone"
            )
            return
        if self.steps is not None and msg.step >= self.steps:
            m.finished = True
        if msg.step not in m.arrived:
            m.arrived.add(msg.step)
            if self._waiting is not None and not self.missing(self._waiting):
                self._known_at = time.monotonic()
                self._wake()

    def _on_event(self, key: str, ev: Event) -> None:
        if ev.kind in TASK_ENDED_EVENTS and ev.data.get("task") == self.task_id:
            with self._lock:
                m = self._m.get(ev.id)
                if m is not None and not m.finished and ev.id != self.uav_id:
                    self._lose(ev.id, f"{ev.id}'s run of the task ended: {ev.message}")

    def _on_liveliness(self, key: str, alive: bool) -> None:
        try:
            uav = keys.parse_uav_id(key, "alive")
        except ValidationError:
            return
        with self._lock:
            m = self._m.get(uav)
            if m is None or uav == self.uav_id:
                return
            m.alive = alive
            if alive:
                m.seen_alive = True
            elif not m.finished:
                self._lose(
                    uav,
                    f"{uav} died (its liveliness token went away) during step {self._step_of(uav)}",
                )

    def _grace_over(self) -> None:
        with self._lock:
            for uav, m in self._m.items():
                if not m.seen_alive and m.lost is None and not m.finished:
                    self._lose(
                        uav,
                        f"{uav} never came alive within {self.join_grace_s:g} s of the task's "
                        "start",
                    )

    def _step_of(self, uav: str) -> int:
        """The step a member is in: one past the last barrier it is known to have passed."""
        m = self._m[uav]
        k = 0
        while k in m.arrived:
            k += 1
        return k

    def _lose(self, uav: str, reason: str) -> None:
        """Drop a member (lock held); the callback runs on the event loop."""
        m = self._m[uav]
        if m.lost is not None:
            return
        m.lost = MemberLost(uav, self._step_of(uav), reason)
        self.lost[uav] = m.lost
        log.warning("task %s: %s", self.task_id, reason)
        if self.policy == "abort" and self.failure is None:
            self.failure = StepAborted(self.task_id, self.current, reason)
            if self._loop is not None and self._aborted is not None:
                try:
                    self._loop.call_soon_threadsafe(self._aborted.set)
                except RuntimeError:
                    pass
        if self.on_member_lost is not None and self._loop is not None:
            self._unreported.append(m.lost)
            try:
                self._loop.call_soon_threadsafe(self._report_lost)
            except RuntimeError:
                pass
        self._wake()

    def _report_lost(self) -> None:
        """Pass the losses not yet reported to ``on_member_lost`` (on the loop).

        Also called before a release or an abort is returned: a release that relied on a
        loss (policy continue) comes after the loss's report, whichever was scheduled first.
        """
        with self._lock:
            todo, self._unreported = self._unreported, []
        for lost in todo:
            try:
                self.on_member_lost(lost)  # type: ignore[misc]
            except Exception:  # a callback's bug must not break the barrier
                log.exception("on_member_lost callback failed")

    # ---- queries: catch up on arrivals that were published before we listened -----------------

    def _arrival(self, step: int) -> SyncArrival:
        return SyncArrival(
            task_id=self.task_id,
            step=step,
            id=self.uav_id,
            t=time.time(),
            incarnation=self.incarnation,
        )

    def _answer(self, key: str, request: SyncArrival) -> SyncArrival | None:
        """A peer at ``request.step`` asks who has arrived there: count it, and answer if we
        have."""
        with self._lock:
            self._record(request)
            mine = request.step in self._m[self.uav_id].arrived
        return self._arrival(request.step) if mine else None

    async def _catch_up(self, step: int) -> None:
        try:
            replies = await self.bus.query(
                keys.sync_step(self.task_id, step),
                self._arrival(step),
                SyncArrival,
                timeout=max(self.resync_s, 0.2),
            )
        except CouavError as e:
            log.debug("catch-up query failed: %s", e)
            return
        with self._lock:
            for r in replies:
                self._record(r.msg)
            if self._waiting == step and not self.missing(step):
                self._resolve_wakeup()

    # ---- the barrier ----------------------------------------------------------------------

    def required(self) -> tuple[str, ...]:
        """The members a barrier waits for now: those not lost (policy continue)."""
        return tuple(m for m in self.members if self._m[m].lost is None)

    def arrived(self, member: str, step: int) -> bool:
        """Whether ``member``'s arrival at barrier ``step`` has been seen."""
        m = self._m.get(member)
        return m is not None and step in m.arrived

    def flying(self) -> tuple[str, ...]:
        """The members still in the task: not lost, not finished with it."""
        return tuple(m for m in self.required() if not self._m[m].finished)

    def missing(self, step: int) -> tuple[str, ...]:
        return tuple(
            m
            for m in self.required()
            if m != self.uav_id and step not in self._m[m].arrived and not self._m[m].finished
        )

    async def aborted(self) -> StepAborted:
        """Wait until the task is aborted (a runner races this against the action it flies)."""
        if self._aborted is None:
            raise CouavError("StepBarrier.start() was not called")
        await self._aborted.wait()
        assert self.failure is not None
        return self.failure

    def check(self) -> None:
        """Raise :class:`StepAborted` if the task has been aborted (for a runner between
        actions)."""
        if self.failure is not None:
            raise self.failure

    async def arrive_and_wait(self, step: int, timeout: float | None = None) -> Release:
        """Announce that this agent finished ``step`` and wait until every live member has.

        Raises :class:`StepAborted` (policy abort, a member died) or :class:`CouavTimeout`
        naming the members still missing after ``timeout`` seconds.
        """
        loop = self._loop
        if loop is None:
            raise CouavError("StepBarrier.start() was not called")
        if step != self.current:
            raise ValidationError(
                f"arrived at step {step} but this agent is in step {self.current}", "step"
            )
        self.check()
        arrived_at = time.monotonic()
        with self._lock:
            self._m[self.uav_id].arrived.add(step)
            self._waiting = step
            self._known_at = None
        self.bus.put(keys.sync(self.task_id, step, self.uav_id), self._arrival(step), express=True)
        deadline = None if timeout is None else arrived_at + timeout
        next_query = arrived_at + self.resync_s
        if self._first_arrival:
            # Arrivals published before our subscription reached their publisher are missed,
            # and only this first barrier can have such (see the module docstring): ask now,
            # a round trip, not at the first resync.
            self._first_arrival = False
            with self._lock:
                missed = bool(self.missing(step))
            if missed:
                asyncio.ensure_future(self._catch_up(step))
        while True:
            # The wake-up is armed before the state is checked: a wake-up that runs after the
            # check resolves this future, one that ran before it is seen by the check.
            wakeup = self._wakeup = loop.create_future()
            if self.failure is not None:
                self._report_lost()
                raise self.failure
            with self._lock:
                done = not self.missing(step)
                if done:
                    self.current = step + 1
                    self._waiting = None
                    now = time.monotonic()
                    release = Release(
                        step,
                        arrived_at,
                        now,
                        self.required(),
                        tuple(self.lost),
                        self._known_at or now,
                    )
            if done:
                self._report_lost()
                return release
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                raise CouavTimeout(
                    f"task {self.task_id} step {step}: still waiting for "
                    f"{', '.join(self.missing(step))} after {timeout:g} s"
                )
            if now >= next_query:
                next_query = now + self.resync_s
                asyncio.ensure_future(self._catch_up(step))
            wake_at = min(next_query, deadline) if deadline is not None else next_query
            timer = loop.call_later(max(0.0, wake_at - time.monotonic()), self._resolve_wakeup)
            try:
                await wakeup
            finally:
                timer.cancel()

    def finish(self) -> None:
        """Announce that this agent completed its whole task (its later exit is not a death)."""
        final = self.steps if self.steps is not None else self.current
        self.bus.put(
            keys.sync(self.task_id, final, self.uav_id), self._arrival(final), express=True
        )

    def status(self) -> dict[str, object]:
        """Who has arrived where, for logs and events."""
        return {
            u: {
                "arrived": sorted(m.arrived),
                "alive": m.alive,
                "lost": m.lost.reason if m.lost else None,
            }
            for u, m in self._m.items()
        }


class TimelineSync:
    """Soft synchronisation of a task's trajectory step, without a coordinator.

    Each member publishes, a few times a second on ``couav/<id>/timeline``, its lag behind its
    timeline, its reference time ``s`` and the rate its own lag asks of it (with its vehicle and
    wall times); every member hears the others'. A member never lets its own reference run more
    than ``SLACK_S`` ahead of any other's (each carried forward to now on the vehicle clock at
    that rate): a member that slows its reference
    because its UAV is behind (:class:`~couav.agent.trajectory.ReferenceClock`) holds everyone's,
    so the fleet slows together and keeps the formation. This assumes the members' vehicle clocks
    are one clock (GPS time in the field, one simulator here); :attr:`skew_s` measures how far
    they are apart (vehicle time against wall time, per message)."""

    STALE_S = 2.0  # wall s: an older message no longer counts (the member is gone or silent)
    EVERY_S = 0.1  # wall s between this member's own messages
    # vehicle s a reference may run ahead of the slowest member's (the default). It is what keeps
    # the members' references together: the barrier releases them up to a vehicle second apart,
    # and a reference that started late never catches up, so at 1 s twenty members flew the
    # whole flight up to 1.0 s (4 m at 4 m/s) apart (the 20-UAV demo at 1x, seed 3)
    SLACK_S = 0.25

    @classmethod
    def slack_for(cls, tolerance_s: float | None) -> float:
        """The slack of a trajectory that asks ``tolerance_s`` (None: the agent's default): a
        third of it, at most ``SLACK_S``. Members sat the whole slack apart (twenty at 10x: the
        references' spread 1.00 s median), so a fleet kept tighter keeps its references so too."""
        return cls.SLACK_S if tolerance_s is None else min(cls.SLACK_S, tolerance_s / 3.0)

    def __init__(
        self, bus: Bus, task_id: str, step: int, uav_id: str, members, slack_s: float = SLACK_S
    ) -> None:
        self.bus, self.task_id, self.step, self.uav_id = bus, task_id, step, uav_id
        self.slack_s = slack_s
        self.members = frozenset(members) - {uav_id}
        self._heard: dict[str, tuple[TimelineLag, float]] = {}  # member -> (message, monotonic)
        self._lock = threading.Lock()
        self._sent = -math.inf
        self._own: tuple[float, float] | None = None  # this member's latest (vehicle, wall) time
        self._rate = 1.0  # vehicle s per wall s, from this member's own times
        self._first: tuple[float, float] | None = None
        self.worst_heard = 0.0  # the largest lag heard from another member
        self.skew_s = 0.0  # the largest clock difference seen between this member and another
        self._handle = bus.subscribe(keys.all_timelines(), TimelineLag, self._on_lag)

    def _on_lag(self, key: str, msg: TimelineLag) -> None:
        if msg.task_id != self.task_id or msg.step != self.step or msg.id not in self.members:
            return
        with self._lock:
            self._heard[msg.id] = (msg, time.monotonic())
            self.worst_heard = max(self.worst_heard, msg.lag_s)
            if self._own is not None:
                vt, t = self._own
                skew = abs((msg.vt - vt) - self._rate * (msg.t - t))
                self.skew_s = max(self.skew_s, skew)

    def _fresh(self) -> list[TimelineLag]:
        now = time.monotonic()
        return [m for m, at in self._heard.values() if now - at <= self.STALE_S]

    def lags(self) -> list[float]:
        """The other members' latest lags (s), those heard in the last ``STALE_S``."""
        with self._lock:
            return [m.lag_s for m in self._fresh()]

    def bound(self, vt: float) -> float | None:
        """The latest reference time this member may have at vehicle time ``vt``: the slowest
        member's, carried forward to ``vt`` at the rate its own lag asks, plus ``SLACK_S``; None
        when no one is heard.

        Carried forward at the clock's rate instead, a member slowed to half speed drew the
        others a message period ahead, and its next message cut them back: at 10x a message
        every vehicle second against a look every half, so every member it bounded flew rate 0
        and 1 by turns (its velocity fed forward on and off, its aimed setpoint a second of the
        timeline back and forth) and ran a quarter of a second past the slack."""
        with self._lock:
            fresh = self._fresh()
        if not fresh:
            return None
        return min(m.s + m.rate * max(vt - m.vt, 0.0) for m in fresh) + self.slack_s

    def publish(self, lag_s: float, s: float, vt: float | None, rate: float = 1.0) -> None:
        now = time.monotonic()
        wall = time.time()
        vt = max(float(vt or 0.0), 0.0)
        with self._lock:
            if self._first is None:
                self._first = (vt, wall)
            elif wall - self._first[1] > 1.0:
                self._rate = (vt - self._first[0]) / (wall - self._first[1])
            self._own = (vt, wall)
        if now - self._sent < self.EVERY_S:
            return
        self._sent = now
        msg = TimelineLag(
            task_id=self.task_id,
            step=self.step,
            id=self.uav_id,
            lag_s=max(min(float(lag_s), 86_400.0), -86_400.0),
            s=max(float(s), 0.0),
            vt=vt,
            t=wall,
            rate=min(max(float(rate), 0.0), 1.0),
        )
        self.bus.put(keys.timeline(self.uav_id), msg, block=False)

    def close(self) -> None:
        self._handle.close()
