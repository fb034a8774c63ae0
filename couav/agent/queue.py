"""The agent's command queue: a FIFO of normal jobs, and pre-emption by urgent ones.

The paper's agent appends commands to a first-in-first-out queue and runs them one
after another; the exception monitor's high-priority commands jump it. Here a
:class:`Job` is anything the agent runs to completion (a command, a task, an
emergency action). Normal jobs run in arrival order. A job with ``rank > 0``
pre-empts: the running job is cancelled and every waiting job is dropped (each
reported failed, saying what pre-empted it), because a hold, a landing or a return
means "stop what you were told"; resuming an old plan afterwards would be a
surprise. A pre-empting job must rank at least as high as the one running, so an
operator's hold cannot interrupt an emergency landing on a critical battery.

Every job ends in exactly one report: ``done``, or ``failed`` with a reason (``refused`` when the
agent's safety services ended it: the exception's ``ack_state``).
"""

from __future__ import annotations

import asyncio
import collections
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from couav.errors import CouavError

log = logging.getLogger(__name__)

NORMAL = 0
OPERATOR = 1  # hold, land, rtl from the ground; link-loss reactions (the operator may take over)
SAFETY = 2  # geofence, GPS and autopilot-link reactions
CRITICAL = 3  # critical battery


class QueueRefused(Exception):
    """The queue would not take a job; ``str(e)`` is the reason for the ack."""


@dataclass(eq=False)
class Job:
    job_id: str
    kind: str
    run: Callable[[], Awaitable[None]]
    rank: int = NORMAL
    target: Any = (
        None  # where the job leaves the UAV (GeoPoint), for checking what is queued after it
    )
    epoch: int | None = None  # autopilot link epoch when accepted
    data: Any = None
    cancel_reason: str | None = field(default=None, repr=False)

    @property
    def label(self) -> str:
        return f"{self.kind} ({self.job_id})"


Report = Callable[[Job, str, str], None]  # job, "done" | "failed" | "refused", reason


class CommandQueue:
    def __init__(self, report: Report, max_pending: int = 1000) -> None:
        self._report = report
        self._pending: collections.deque[Job] = collections.deque()
        self._wake = asyncio.Event()
        self._max = max_pending
        self.current: Job | None = None
        self._task: asyncio.Task | None = None

    # ---- inspection ---------------------------------------------------------------------
    @property
    def pending(self) -> list[Job]:
        return list(self._pending)

    def __len__(self) -> int:
        return len(self._pending)

    @property
    def busy(self) -> bool:
        return self.current is not None or bool(self._pending)

    def planned_end(self) -> Any:
        """The target of the last job that has one (where the UAV will be when the queue is
        flown)."""
        for job in reversed(
            [self.current, *self._pending] if self.current else list(self._pending)
        ):
            if job is not None and job.target is not None:
                return job.target
        return None

    # ---- submission ---------------------------------------------------------------------
    def submit(self, job: Job) -> None:
        """Queue a normal job, or pre-empt with a ranked one; raises :class:`QueueRefused`."""
        if job.rank <= NORMAL:
            if len(self._pending) >= self._max:
                raise QueueRefused(f"the command queue is full ({self._max} waiting)")
            self._pending.append(job)
        else:
            cur = self.current
            if cur is not None and cur.rank > job.rank:
                raise QueueRefused(
                    f"{cur.label} is in progress and outranks {job.kind}: "
                    f"{cur.data if isinstance(cur.data, str) else 'emergency'}"
                )
            reason = f"pre-empted by {job.label}"
            self._drop_pending(reason)
            self._pending.appendleft(job)
            self._cancel_current(reason)
        self._wake.set()

    def drop_all(self, reason: str) -> int:
        """Cancel the running job and drop every waiting one; returns how many were affected."""
        n = len(self._pending) + (self.current is not None)
        self._drop_pending(reason)
        self._cancel_current(reason)
        return n

    def _drop_pending(self, reason: str) -> None:
        while self._pending:
            self._report(self._pending.popleft(), "failed", reason)

    def _cancel_current(self, reason: str) -> None:
        if self.current is not None and self._task is not None and not self._task.done():
            if self.current.cancel_reason is None:
                self.current.cancel_reason = reason
            self._task.cancel()

    # ---- execution ----------------------------------------------------------------------
    async def run(self) -> None:
        """Run jobs forever (until cancelled; a job running then is reported failed)."""
        while True:
            while not self._pending:
                self._wake.clear()
                await self._wake.wait()
            job = self._pending.popleft()
            self.current = job
            self._task = asyncio.create_task(job.run(), name=f"job-{job.job_id}")
            try:
                await asyncio.wait({self._task})
            except asyncio.CancelledError:
                self._task.cancel()
                self._report(job, "failed", job.cancel_reason or "the agent is stopping")
                self.current = None
                raise
            task, self._task, self.current = self._task, None, None
            if task.cancelled():
                self._report(job, "failed", job.cancel_reason or "cancelled")
            elif task.exception() is not None:
                exc = task.exception()
                reason = str(exc) or type(exc).__name__
                if not isinstance(
                    exc, CouavError
                ):  # an expected failure is a CouavError; anything else is a bug
                    log.error("job %s crashed", job.label, exc_info=exc)
                self._report(job, getattr(exc, "ack_state", "failed"), reason)
            else:
                self._report(job, "done", "")

    def close(self, reason: str = "the agent is stopping") -> None:
        self.drop_all(reason)
