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

import msgspec
import numpy as np

from couav.geo import GeoPoint, LocalFrame
from couav.swarm.task import Task
from couav.transport.actions import Goto, Land, TaskAction, Trajectory
from couav.transport.fields import MAX_FLIGHT_ALT
from couav.transport.schemas import Geofence, MemberTargets, PlannedTarget, TaskAssignment


@dataclass(frozen=True)
class Step:
    """One UAV's actions between two barriers; ``barrier`` is False for the final run."""

    index: int
    uav: str
    actions: tuple[TaskAction, ...]
    barrier: bool
    indexes: tuple[int, ...] = ()  # each action's index in the task (``actions[i]``)


def split_steps(task: Task) -> dict[str, list[Step]]:
    """Each UAV's barrier steps, in order."""
    out: dict[str, list[Step]] = {}
    for uav in task.uavs:
        steps: list[Step] = []
        run: list[tuple[int, TaskAction]] = []
        for i, a in task.indexed(uav):
            run.append((i, a))
            if a.sync:
                steps.append(_step(len(steps), uav, run, True))
                run = []
        if run:
            steps.append(_step(len(steps), uav, run, False))
        out[uav] = steps
    return out


def _step(k: int, uav: str, run: list[tuple[int, TaskAction]], barrier: bool) -> Step:
    return Step(k, uav, tuple(a for _, a in run), barrier, tuple(i for i, _ in run))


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


def _task_action(a: TaskAction, frame: LocalFrame | None) -> TaskAction:
    if frame is not None and isinstance(a, Trajectory) and a.origin_lat is None:
        # the points are in the task frame: every agent flies them from the task's origin
        return msgspec.structs.replace(a, origin_lat=frame.origin.lat, origin_lon=frame.origin.lon)
    if frame is not None and isinstance(a, (Goto, Land)) and a.north is not None:
        # An absolute local target travels as lat/lon: every agent then agrees on the frame.
        la, lo, _ = frame.to_geodetic(a.east, a.north, 0.0)
        return msgspec.structs.replace(a, lat=float(la), lon=float(lo), north=None, east=None)
    return a


def fence_of(task: Task, frame: LocalFrame | None, home_alt: float | None = None):
    """The task's geofence as the agents take it (lat/lon, ceiling above the UAV's home
    ``home_alt``), in the task's frame (its origin, else ``frame``); None without one."""
    g = task.geofence
    if g is None or frame is None:
        return None
    o = frame.origin
    ceiling = g.max_alt if g.max_alt is not None else MAX_FLIGHT_ALT
    if home_alt is not None:  # the task's altitudes are above its origin, the agent's above home
        ceiling = min(max(ceiling + o.alt - home_alt, 1.0), MAX_FLIGHT_ALT)
    if g.polygon is not None:
        xy = np.array(g.polygon, float)
        lat, lon, _ = frame.to_geodetic(xy[:, 0], xy[:, 1], np.zeros(len(xy)))
        poly = tuple((float(a), float(b)) for a, b in zip(lat, lon))
        return Geofence(shape="polygon", polygon=poly, ceiling_m=ceiling)
    if g.center is not None:
        la, lo, _ = frame.to_geodetic(g.center.east, g.center.north, 0.0)
        return Geofence(
            shape="circle", lat=float(la), lon=float(lo), radius_m=g.radius, ceiling_m=ceiling
        )
    # a ceiling alone: a circle too wide to matter carries it
    return Geofence(shape="circle", lat=o.lat, lon=o.lon, radius_m=1e6, ceiling_m=ceiling)


def assignments(
    task: Task,
    task_id: str | None = None,
    members: list[str] | None = None,
    frame: LocalFrame | None = None,
    home_alts: dict[str, float] | None = None,
) -> dict[str, TaskAssignment]:
    """Every UAV's :class:`TaskAssignment` (``couav/<id>/task``).

    ``goto``/``land`` targets given as north/east are converted to lat/lon when the task
    has an ``origin``; without one they stay local and the agent reads them as metres
    from its own home point. The task's geofence and communication range travel with it
    (the fence in the task's frame: its origin, else ``frame``, the fleet's), so that the
    agents enforce them in flight.
    """
    tid = task_id or new_task_id(task.name)
    mem = tuple(members or task.uavs)
    origin = (
        LocalFrame(GeoPoint(task.origin.lat, task.origin.lon, task.origin.alt))
        if task.origin
        else None
    )
    now = time.time()
    plan = _plan_of(task, mem, origin) if task.policy == "replan" else None
    return {
        u: TaskAssignment(
            task_id=tid,
            uav_id=u,
            members=mem,
            policy=task.policy,
            actions=tuple(_task_action(a, origin) for a in task.actions_of(u)),
            t=now,
            geofence=fence_of(task, origin or frame, (home_alts or {}).get(u)),
            comm_range_m=task.comm_range_m,
            plan=plan,
        )
        for u in task.uavs
    }


def _plan_of(task: Task, members, frame: LocalFrame | None) -> tuple[MemberTargets, ...]:
    """Every member's go-to targets with the step each is flown in: what the survivors of a
    lost member re-plan from (policy ``replan``), the same in every assignment."""
    out = []
    for u in members:
        k, targets = 0, []
        for a in task.actions_of(u):
            a = _task_action(a, frame)
            if isinstance(a, Goto) and a.lat is not None and a.lon is not None:
                targets.append(PlannedTarget(k, a.lat, a.lon, a.alt))
            k += bool(a.sync)
        out.append(MemberTargets(uav=u, targets=tuple(targets)))
    return tuple(out)
