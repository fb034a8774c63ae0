"""A task split into barrier steps, and each UAV's own part of it.

Barrier step ``k`` of a UAV is its run of actions up to and including its ``k``-th
synchronised action (0-based); the actions after its last synchronised one form a
final step that ends without a barrier. No UAV begins barrier step ``k+1`` before
every member has finished step ``k`` (enforced by the agents, :mod:`couav.agent.step_sync`).
Validation guarantees that every UAV has the same number of synchronised actions.
"""

from __future__ import annotations

import re
import secrets
import time
from dataclasses import dataclass

from couav.geo import GeoPoint, LocalFrame
from couav.swarm.task import Action, Task
from couav.transport.messages import TaskAction, TaskAssignment


@dataclass(frozen=True)
class Step:
    """One UAV's actions between two barriers; ``barrier`` is False for the final run."""

    index: int
    uav: str
    actions: tuple[Action, ...]
    barrier: bool


def split_steps(task: Task) -> dict[str, list[Step]]:
    """Each UAV's barrier steps, in order."""
    out: dict[str, list[Step]] = {}
    for uav in task.uavs:
        steps: list[Step] = []
        run: list[Action] = []
        for a in task.actions_of(uav):
            run.append(a)
            if a.sync:
                steps.append(Step(len(steps), uav, tuple(run), True))
                run = []
        if run:
            steps.append(Step(len(steps), uav, tuple(run), False))
        out[uav] = steps
    return out


def barrier_count(task: Task) -> int:
    """How many barriers the task has (the same for every UAV of a valid task)."""
    counts = {sum(a.sync for a in task.actions_of(u)) for u in task.uavs}
    return max(counts) if counts else 0


def new_task_id(name: str) -> str:
    """A key-safe id unique to one run of a task: the name's slug and a random suffix."""
    slug = re.sub(r"[^a-z0-9_-]+", "-", name.lower()).strip("-_") or "task"
    if not slug[0].isalpha():
        slug = "t" + slug
    return f"{slug[:22]}-{secrets.token_hex(4)}"


def _task_action(a: Action, frame: LocalFrame | None) -> TaskAction:
    lat, lon, north, east = a.lat, a.lon, a.north, a.east
    if frame is not None and a.kind in ("goto", "land") and a.has_local_target:
        # An absolute local target travels as lat/lon: every agent then agrees on the frame.
        la, lo, _ = frame.to_geodetic(a.east, a.north, 0.0)
        lat, lon, north, east = float(la), float(lo), None, None
    return TaskAction(
        kind=a.kind,
        step=a.step,
        sync=a.sync,
        alt=a.alt,
        lat=lat,
        lon=lon,
        north=north,
        east=east,
        speed=a.speed,
        hold_s=a.hold_s,
        time_limit_s=a.time_limit_s,
    )


def assignments(
    task: Task, task_id: str | None = None, members: list[str] | None = None
) -> dict[str, TaskAssignment]:
    """Every UAV's :class:`TaskAssignment` (``couav/<id>/task``).

    ``goto``/``land`` targets given as north/east are converted to lat/lon when the task
    has an ``origin``; without one they stay local and the agent reads them as metres
    from its own home point.
    """
    tid = task_id or new_task_id(task.name)
    mem = tuple(members or task.uavs)
    frame = (
        LocalFrame(GeoPoint(task.origin.lat, task.origin.lon, task.origin.alt))
        if task.origin
        else None
    )
    now = time.time()
    return {
        u: TaskAssignment(
            task_id=tid,
            uav_id=u,
            members=mem,
            policy=task.policy,
            actions=tuple(_task_action(a, frame) for a in task.actions_of(u)),
            t=now,
        )
        for u in task.uavs
    }
