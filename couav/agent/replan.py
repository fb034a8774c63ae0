"""Re-planning a lost member's targets among the survivors (task policy ``replan``).

No one coordinates: every surviving agent computes the same re-plan from the same inputs and
flies its own part of it. The inputs are what every member was sent alike (the assignment's
``plan``: every member's go-to targets and the step each is flown in), the lost member and the
barrier it had not passed (from the barrier, which every member keeps alike), and the members
still in the task. Live positions would differ from agent to agent by the time each looks, so
each survivor starts where its own plan ends (its last target); a survivor without targets
takes no share.

The lost member's targets from that step on are planned for the survivors, starting from those
ends, without a return, keeping the link graph connected at the task's communication range and
verified: with couav's own planner (:class:`couav.plan.best.BestPlanner`, whose search is bounded
in work, not wall clock, so that every survivor computes the same plan), else with ``greedy`` (a
formation sweep: always connected, but it first spreads the formation to the full range, a detour
of hundreds of metres for a few targets). Each survivor flies its route's waypoints after its own
last target, before its landing. When neither planner can keep the fleet connected from there,
each target goes to the survivor whose end is nearest (ties by id), flown nearest first: every
target is still flown, the connectivity is not promised (the result says so).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from couav.errors import CouavError, ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.transport.schemas import MemberTargets

NO_RANGE_M = 1e6  # a task without a communication range: connectivity is no constraint


@dataclass(frozen=True)
class Share:
    """This survivor's part of a re-plan: where to fly, in order, and how it was decided."""

    points: tuple[tuple[float, float, float | None], ...]  # (lat, lon, m above home or None)
    targets: int  # how many targets the lost member left, all survivors together
    survivors: tuple[str, ...]
    connected: bool  # planned keeping the link graph connected
    how: str


def share_of(
    plan: tuple[MemberTargets, ...],
    lost: str,
    from_step: int,
    survivors: list[str] | tuple[str, ...],
    me: str,
    comm_range_m: float | None,
) -> Share:
    """``me``'s part of the re-plan of ``lost``'s targets from step ``from_step`` on."""
    by_uav = {m.uav: m.targets for m in plan}
    left = [t for t in by_uav.get(lost, ()) if t.step >= from_step]
    ends = {u: by_uav[u][-1] for u in sorted(survivors) if by_uav.get(u)}
    order = tuple(ends)
    if not left or me not in ends:
        return Share((), len(left), order, True, "nothing to take")
    frame = LocalFrame(GeoPoint(left[0].lat, left[0].lon, 0.0))

    def enu(t) -> np.ndarray:
        e, n, _ = frame.to_enu(t.lat, t.lon, 0.0)
        return np.array([float(e), float(n)])

    pts = np.array([enu(t) for t in left])
    starts = np.array([enu(ends[u]) for u in order])
    alt = ends[me].alt
    mine = order.index(me)
    try:
        algo, routes = _planned(pts, starts, comm_range_m or NO_RANGE_M)
        waypoints = routes[mine]
        connected, how = True, f"{algo} plan for {len(order)} survivors, connected"
    except (ValidationError, CouavError) as e:
        waypoints = _nearest(pts, starts)[mine]
        connected, how = False, f"nearest survivor per target (no connected plan: {e})"
    points = []
    for e, n in waypoints:
        la, lo, _ = frame.to_geodetic(float(e), float(n), 0.0)
        points.append((float(la), float(lo), alt))
    return Share(tuple(points), len(left), order, connected, how)


def _planned(
    pts: np.ndarray, starts: np.ndarray, comm_range: float
) -> tuple[str, list[np.ndarray]]:
    """The survivors' routes (waypoints after their starts) and the planner that made them."""
    from couav.plan.best import BestPlanner
    from couav.plan.planners import plan
    from couav.plan.problem import PlanningProblem

    problem = PlanningProblem(
        points=pts,
        n_uavs=len(starts),
        comm_range=comm_range,
        depot=(float(starts[0, 0]), float(starts[0, 1])),
        return_to_depot=False,
        starts=starts,
        tolerance=0.5,
    )
    try:
        algo, routes = "best", BestPlanner().routes(problem)
    except CouavError:  # no candidate verified (PlanningFailed): the formation sweep
        algo, routes = "greedy", plan(problem, "greedy").routes
    out = []
    for i, start in enumerate(starts):
        route: list[np.ndarray] = []
        for p in np.asarray(routes[i].xy, float):
            # the start, and equal consecutive positions (the formation's waits), are no targets
            if np.linalg.norm(p - (route[-1] if route else start)) > 0.5:
                route.append(p)
        out.append(np.array(route).reshape(-1, 2))
    return algo, out


def _nearest(pts: np.ndarray, starts: np.ndarray) -> list[np.ndarray]:
    d = np.linalg.norm(pts[:, None, :] - starts[None], axis=2)
    owner = np.argmin(d, axis=1)  # argmin takes the first: ties go to the smaller id
    out = []
    for i, start in enumerate(starts):
        todo = [p for p, o in zip(pts, owner) if o == i]
        here, route = start, []
        while todo:  # nearest first
            k = min(range(len(todo)), key=lambda j: math.dist(todo[j], here))
            here = todo.pop(k)
            route.append(here)
        out.append(np.array(route).reshape(-1, 2))
    return out
