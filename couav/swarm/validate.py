"""Everything checked about a task before any UAV moves.

:func:`problems_of` returns every problem of a task document, structural (from
:func:`couav.swarm.task.parse_task`) and semantic (here), each with its path, so a
user fixes a file in one pass. :func:`check_task` raises one
:class:`~couav.errors.ValidationError` carrying all of them; a task with any problem is never
distributed. Files are read by :mod:`couav.swarm.task_file`.
"""

from __future__ import annotations

import numpy as np

from couav.errors import Problem, ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.swarm.steps import barrier_count
from couav.swarm.task import Task, parse_task_indexed
from couav.transport.actions import Goby, Goto, Land, Rtl, Takeoff, TaskAction, Trajectory

FINAL_KINDS = ("land", "rtl")


def _path(index: int) -> str:
    return f"actions[{index}]"


Found = list[tuple[int, Problem]]
"""Problems with the index of the action each is about (they are reported in that order)."""


def _geodetic(a: TaskAction) -> bool:
    return isinstance(a, (Goto, Land)) and a.lat is not None


def _local(a: TaskAction) -> bool:
    return isinstance(a, (Goto, Land)) and a.north is not None


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def _sequence_problems(task: Task, skip: set[str]) -> Found:
    """First/last kinds, step order, and where synchronised actions may stand."""
    problems: Found = []
    for uav in task.uavs:
        if uav in skip:
            continue
        acts = task.indexed(uav)
        (i1, last) = acts[-1]
        # a hold before the take-off waits on the ground (a lower layer starting later)
        i0, first = next(((i, a) for i, a in acts if a.kind != "hold"), acts[0])
        if first.kind != "takeoff":
            message = (
                f"{uav}'s first action must be takeoff (holds on the ground may come before it),"
                f" got {first.kind}"
            )
            problems.append((i0, Problem(f"{_path(i0)}.kind", message)))
        if last.kind not in FINAL_KINDS:
            message = f"{uav}'s last action must be land or rtl, got {last.kind}"
            problems.append((i1, Problem(f"{_path(i1)}.kind", message)))
        prev: tuple[int, TaskAction] | None = None
        for i, a in acts:
            if prev is not None:
                j, p = prev
                if a.step < p.step:
                    message = (
                        f"steps out of order for {uav}: step {a.step} comes after step "
                        f"{p.step} ({_path(j)})"
                    )
                    problems.append((i, Problem(f"{_path(i)}.step", message)))
                elif a.step == p.step and p.sync:
                    message = (
                        f"step {a.step} of {uav} already ended at its synchronised action "
                        f"{_path(j)}; a synchronised action must be the last of its step"
                    )
                    problems.append((i, Problem(f"{_path(i)}.step", message)))
            prev = (i, a)
    return problems


def _sync_count_problems(task: Task) -> Found:
    counts = {u: sum(a.sync for a in task.actions_of(u)) for u in task.uavs}
    if len(set(counts.values())) <= 1:
        return []
    # The most common count (on a tie, the larger) is the reference; every UAV off it is named, at
    # its last action.
    ref = max(set(counts.values()), key=lambda c: (list(counts.values()).count(c), c))
    ref_uav = next(u for u, c in counts.items() if c == ref)
    problems = []
    for u, c in counts.items():
        if c != ref:
            acts = task.indexed(u)
            syncs = [(i, a) for i, a in acts if a.sync]
            at = (syncs[-1] if syncs else acts[-1])[0]
            message = (
                f"{u} has {c} synchronised actions but {ref_uav} has {ref}: every UAV must "
                "meet every barrier, or they wait forever"
            )
            problems.append((at, Problem(f"{_path(at)}.sync", message)))
    return problems


def _task_frame(task: Task) -> LocalFrame | None:
    if not task.origin:
        return None
    return LocalFrame(GeoPoint(task.origin.lat, task.origin.lon, task.origin.alt))


def planned_positions(task: Task) -> dict[int, tuple[float, float, float] | None]:
    """Where each action leaves its UAV (east, north, up) in the task frame, by action index.

    None where it cannot be known before flight (a lat/lon target without a task origin,
    or a goby after one). ``goby`` accumulates from the previous planned position.
    """
    frame = _task_frame(task)
    out: dict[int, tuple[float, float, float] | None] = {}
    for uav in task.uavs:
        e0, n0 = task.start_of(uav)
        pos: tuple[float, float, float] | None = (e0, n0, 0.0)
        for i, a in task.indexed(uav):
            alt = getattr(a, "alt", None)
            if isinstance(a, Takeoff):
                pos = None if pos is None else (pos[0], pos[1], a.alt)
            elif _geodetic(a):
                if frame is None:
                    pos = None
                else:
                    e, n, _ = frame.to_enu(a.lat, a.lon, task.origin.alt)
                    up = alt if alt is not None else (pos[2] if pos else None)
                    pos = None if up is None else (float(e), float(n), up)
            elif _local(a):
                up = alt if alt is not None else (pos[2] if pos else None)
                pos = None if up is None else (a.east, a.north, up)
            elif isinstance(a, Goby) and pos is not None:
                up = alt if alt is not None else pos[2] + (a.up or 0.0)
                pos = (pos[0] + a.east, pos[1] + a.north, up)
            elif isinstance(a, Trajectory):
                ends = _trajectory_points(a, frame)
                pos = None if ends is None else (*ends[-1], a.alt)
            elif isinstance(a, Rtl):
                pos = (e0, n0, pos[2] if pos else 0.0)
            if isinstance(a, Land) and pos is not None:
                pos = (pos[0], pos[1], 0.0)
            out[i] = pos
    return out


def _trajectory_points(a: Trajectory, frame: LocalFrame | None) -> list[tuple[float, float]] | None:
    """A trajectory's points (east, north) in the task frame; None when they cannot be known
    (an origin of their own and no task origin to relate it to)."""
    pts = [(float(e), float(n)) for _, e, n in a.points]
    if a.origin_lat is None:
        return pts
    if frame is None:
        return None
    origin = np.array(frame.to_enu(a.origin_lat, a.origin_lon, frame.origin.alt)[:2], float)
    return [(e + origin[0], n + origin[1]) for e, n in pts]


def _geofence_problems(task: Task) -> Found:
    fence = task.geofence
    if fence is None:
        return []
    problems: Found = []
    horizontal = fence.polygon is not None or fence.center is not None
    positions = planned_positions(task)
    for i, a in task.indexed():

        def problem(key: str, message: str, i: int = i) -> None:
            problems.append((i, Problem(f"{_path(i)}.{key}", message)))

        pos = positions.get(i)
        if pos is None:
            if horizontal and (_geodetic(a) or _local(a) or isinstance(a, Goby)):
                problem(
                    "lat" if _geodetic(a) else "north",
                    "target cannot be checked against the geofence: lat/lon targets need the "
                    "task's origin",
                )
            continue
        e, n, up = pos
        if isinstance(a, Trajectory) and horizontal:
            frame = _task_frame(task)
            pts = np.array(_trajectory_points(a, frame) or [], float).reshape(-1, 2)
            outside = np.flatnonzero(~fence.covers_horizontal(pts[:, 0], pts[:, 1]))
            if len(outside):
                k = int(outside[0])
                pe, pn = pts[k]
                problem(
                    f"points[{k}]",
                    f"point (east {pe:.1f} m, north {pn:.1f} m) is outside the geofence",
                )
        where = f"(east {e:.1f} m, north {n:.1f} m)"
        moves = isinstance(a, (Goto, Goby, Rtl)) or _geodetic(a) or _local(a)
        if moves and not fence.contains_horizontal(e, n):
            key = "lat" if _geodetic(a) else "north" if _local(a) or isinstance(a, Goby) else "kind"
            problem(key, f"target {where} is outside the geofence")
        if isinstance(a, Takeoff) and not fence.contains_horizontal(e, n):
            problem("kind", f"{a.uav} starts {where} outside the geofence")
        sets_alt = isinstance(a, (Takeoff, Trajectory)) or getattr(a, "alt", None) is not None
        if sets_alt and fence.max_alt is not None and up > fence.max_alt:
            problem("alt", f"altitude {up:g} m is above the geofence's max_alt {fence.max_alt:g} m")
        low = fence.min_alt is not None and isinstance(a, (Goto, Goby)) and up < fence.min_alt
        if sets_alt and low:
            problem("alt", f"altitude {up:g} m is below the geofence's min_alt {fence.min_alt:g} m")
    return problems


def semantic_problems(task: Task, incomplete: set[str] | None = frozenset()) -> Found:
    """Problems of the well-formed part of a task (kinds in sequence, barriers, geofence).

    ``incomplete``: UAVs with an action that did not parse, whose sequence is not judged
    (None: an action's UAV is unknown, so nothing across UAVs is judged either).
    """
    if not task.actions:
        return []
    replan = (
        [
            Problem(
                "origin",
                "policy replan needs the task's origin (every member's targets on one map)",
            )
        ]
        if task.policy == "replan" and task.origin is None
        else []
    )
    if incomplete is None:
        return replan + _geofence_problems(task)
    problems = replan + _sequence_problems(task, incomplete) + _geofence_problems(task)
    if not incomplete:
        problems += _sync_count_problems(task)
    return problems


def _all_problems(doc: object) -> tuple[Task | None, list[Problem]]:
    task, found, incomplete = parse_task_indexed(doc)
    if task is not None:
        found = found + semantic_problems(task, incomplete)
    # by action, the document's own keys first; within an action as they were found
    return task, [p for _, p in sorted(found, key=lambda x: x[0])]


def problems_of(doc: object) -> list[Problem]:
    """Every problem of a task document, ordered by action index (top-level keys first)."""
    return _all_problems(doc)[1]


def check_task(doc: object, policy: str | None = None) -> Task:
    """The :class:`Task` of ``doc``, or :class:`ValidationError` with every problem."""
    task, problems = _all_problems(doc)
    if problems:
        raise ValidationError(problems)
    return task.with_policy(policy) if policy else task


def validate_task(task: Task) -> Task:
    """Check a :class:`Task` built in code (e.g. by a planner) with the file rules."""
    return check_task(task.to_dict())


def describe(task: Task) -> str:
    """One line a person reads after a task passed: who flies, how many actions and barriers."""
    return (
        f"{task.name}: {len(task.uavs)} UAVs ({', '.join(task.uavs)}), {len(task.actions)} "
        "actions, "
        f"{barrier_count(task)} synchronised steps, policy {task.policy}"
    )
