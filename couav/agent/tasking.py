"""The seam between the agent and the task runner (swarm issue).

The agent subscribes to ``couav/<id>/task``; each decoded
:class:`~couav.transport.schemas.TaskAssignment` becomes one *normal* job in the
agent's command queue (so it starts after the commands queued before it, and
commands sent after it wait for it). The job does::

    runner = TaskRunner(autopilot, bus, ctx)     # couav.agent.task_runner.TaskRunner
    await runner.run(assignment)

Contract for ``TaskRunner.run``:

- Fly the UAV's actions step by step, calling ``await ctx.perform(action)`` for
  each one (``ctx.action_from_task(a, i)`` turns a ``TaskAction`` into a validated
  action). ``perform`` has the agent's semantics: geofence and ceiling checks,
  go-to completion by distance, takeoff by altitude, timeouts in vehicle time; it
  raises a :class:`~couav.errors.CouavError` saying why when an action fails.
- Call ``ctx.set_step(task_id, k)`` when step ``k`` starts; the agent publishes it
  in every status (``step``, ``task``) and resets it to ``None`` when ``run`` ends.
- Return normally when the task is complete. Raise a ``CouavError`` (its text is the
  reason) when it fails or is aborted by its policy.
- ``run`` may be cancelled at any ``await``: the agent cancels it when a hold, land
  or rtl command or an emergency (battery, geofence, link) takes over. Clean up in
  ``finally`` if needed, and let :class:`asyncio.CancelledError` propagate.
- Do not command the autopilot directly for motion (``ctx.perform`` keeps fence
  checks and the flight record's commanded targets right); reading
  ``autopilot.telemetry()`` and using ``bus`` for the sync keys is expected.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:  # pragma: no cover
    from couav.agent.autopilot import Autopilot, Telemetry
    from couav.agent.commands import Action
    from couav.agent.params import AgentParams
    from couav.geo import GeoPoint
    from couav.transport.actions import TaskAction
    from couav.transport.bus import Bus
from couav.transport.schemas import TaskAssignment


@runtime_checkable
class AgentContext(Protocol):
    """What the agent offers a task runner."""

    uav_id: str
    incarnation: str  # random per agent start (for SyncArrival.incarnation)

    @property
    def params(self) -> AgentParams: ...

    @property
    def home(self) -> GeoPoint | None: ...

    def telemetry(self) -> Telemetry: ...

    def set_step(self, task_id: str | None, step: int | None) -> None:
        """The task and step being executed now (``None, None`` when idle)."""

    def action_from_task(self, action: TaskAction, index: int) -> Action:
        """Validate one task action (problems named ``actions[index].<key>``); raises
        ValidationError."""

    async def perform(self, action: Action) -> None:
        """Fly ``action`` to completion with the agent's checks; raises CouavError with the
        reason."""

    def emit_event(self, kind: str, severity: str, message: str, **data: Any) -> None:
        """Publish (and record) an event on ``couav/<id>/event``."""

    def alive_peers(self) -> frozenset[str]:
        """Ids of the other agents whose liveliness token is present now."""

    def fly_trajectories_with(self, sync: Any) -> dict | None:
        """The soft synchronisation the next trajectories fly with (``None``: none); returns
        what the last trajectory flown measured."""


@runtime_checkable
class TaskRunner(Protocol):
    """Implemented by ``couav.agent.task_runner.TaskRunner`` (constructor
    ``(autopilot, bus, ctx)``)."""

    def __init__(self, autopilot: Autopilot, bus: Bus, ctx: AgentContext) -> None: ...

    async def run(self, assignment: TaskAssignment) -> None: ...


def load_task_runner() -> type | None:
    """The task runner class if the swarm package provides one, else None (tasks are then
    refused)."""
    import importlib

    try:
        module = importlib.import_module("couav.agent.task_runner")
    except ModuleNotFoundError as e:
        if e.name == "couav.agent.task_runner":
            return None
        raise
    return getattr(module, "TaskRunner", None)
