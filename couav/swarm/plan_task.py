"""From a fleet plan to a task: the planner's flight steps as synchronised actions.

``couav.plan.handoff.flight_steps`` keeps only the barriers that connectivity
needs; here each remaining window becomes one task step. Within a window every
UAV flies its own waypoints at its own constant speed (the planner's schedule),
so all reach the barrier together and nobody waits at intermediate waypoints.
UAVs fly on altitude layers (``alt_m + layer * layer_m``) so that routes crossing
in plan view never meet in the air: a layer each by default, or the plan's own
(:mod:`couav.plan.layers`: apart only where two UAVs come near each other).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from couav.errors import ValidationError
from couav.geo import GeoPoint
from couav.plan.handoff import FlightSteps
from couav.plan.routes import TimedRoutes
from couav.swarm.task import EastNorth, Origin, Task, TaskGeofence
from couav.swarm.validate import validate_task
from couav.transport.actions import (
    TaskAction,
    TaskGoto,
    TaskHold,
    TaskLand,
    TaskTakeoff,
    TaskTrajectory,
)

MIN_SPEED = 0.2  # m/s: below this an autopilot's speed setpoint means little; such legs are waits
LAYER_M = 3.0
"""Altitude step between UAVs: wider than the agents' collision band (``vertical_sep_m`` 1 +
``altitude_uncertainty_m`` 1, :mod:`couav.agent.services.config`), so that crossing routes on
neighbouring layers are no conflict; at 2 m they were, and the UAVs sidestepped each other."""


def task_from_steps(
    steps: FlightSteps,
    uav_ids: Sequence[str],
    origin: GeoPoint,
    *,
    alt_m: float = 10.0,
    layer_m: float = LAYER_M,
    name: str = "search",
    policy: str = "abort",
    geofence: TaskGeofence | None = None,
    return_home: bool = True,
    sync_every_waypoint: bool = False,
    layers: Sequence[int] | None = None,
) -> Task:
    """One takeoff, the plan's waypoints (a step per sync window), then home and land.

    ``layers``: each UAV's altitude layer (``alt_m + layers[j] * layer_m``,
    :func:`couav.plan.layers.layers`); default a layer each, in order.

    ``sync_every_waypoint``: a barrier at every waypoint, not only where connectivity needs one.
    Right when the UAVs stop at every waypoint anyway (an agent flies each goto on its own):
    the stops cost each UAV a different time, so without a barrier the fleet drifts from the
    planned relative motion within a window; with one, every leg is flown as planned.
    """
    m = len(steps.waypoints)
    if len(uav_ids) != m:
        raise ValidationError(
            f"the plan has {m} routes but {len(uav_ids)} UAV ids were given", "uav_ids"
        )
    sync_at = (
        set(range(1, len(steps.waypoints[0])))
        if sync_every_waypoint
        else set(steps.sync_points[1:])
    )
    actions: list[TaskAction] = []
    level = _levels(layers, m)
    for j, uav in enumerate(uav_ids):
        wp = steps.waypoints[j]
        alt = alt_m + level[j] * layer_m
        # when the schedule actually flown is at each waypoint
        timed = steps.station_times_s[:, j]
        step = 0
        actions.append(TaskTakeoff(uav=uav, step=step, sync=True, alt=alt))
        step += 1
        for k in range(1, len(wp)):
            dt = float(timed[k] - timed[k - 1])
            dist = float(np.linalg.norm(wp[k, 1:] - wp[k - 1, 1:]))
            speed = max(dist / dt, MIN_SPEED) if dt > 1e-9 else steps.speed
            sync = k in sync_at
            actions.append(
                TaskGoto(
                    uav=uav,
                    step=step,
                    sync=sync,
                    alt=alt,
                    east=float(wp[k, 1]),
                    north=float(wp[k, 2]),
                    speed=round(min(speed, steps.speed), 3),
                )
            )
            if sync:
                step += 1
        if return_home:
            home = wp[0]
            actions.append(
                TaskGoto(
                    uav=uav,
                    step=step,
                    sync=True,
                    alt=alt,
                    east=float(home[1]),
                    north=float(home[2]),
                    speed=steps.speed,
                )
            )
            step += 1
        actions.append(TaskLand(uav=uav, step=step, sync=False))
    starts = [w[0, 1:] for w in steps.waypoints]
    return _task(actions, uav_ids, starts, origin, name, policy, geofence)


def _levels(layers: Sequence[int] | None, m: int) -> list[int]:
    """Each UAV's layer: ``layers`` checked (one whole number >= 0 per UAV), or one each."""
    if layers is None:
        return list(range(m))
    try:
        level = [int(v) for v in layers]
        ok = len(level) == m and all(v >= 0 and v == x for v, x in zip(level, layers))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValidationError(
            f"layers must be {m} whole numbers >= 0, got {list(layers)}", "layers"
        )
    return level


def _task(actions, uav_ids, starts, origin: GeoPoint, name, policy, geofence) -> Task:
    """The validated task of ``actions``, its UAVs starting at ``starts`` ((east, north) each)."""
    task = Task(
        actions=tuple(actions),
        name=name,
        policy=policy,
        origin=Origin(lat=origin.lat, lon=origin.lon, alt=origin.alt),
        geofence=geofence,
        start={
            u: EastNorth(east=float(starts[j][0]), north=float(starts[j][1]))
            for j, u in enumerate(uav_ids)
        },
    )
    return validate_task(task)


def task_from_trajectories(
    trajectories: TimedRoutes,
    uav_ids: Sequence[str],
    origin: GeoPoint,
    *,
    alt_m: float = 10.0,
    layer_m: float = LAYER_M,
    name: str = "search",
    policy: str = "abort",
    geofence: TaskGeofence | None = None,
    tolerance_s: float | None = None,
    climb_in_trajectory: bool = False,
    layers: Sequence[int] | None = None,
    climb_speed_mps: float | None = None,
    shared_alt: bool = False,
    land_together: bool = False,
) -> Task:
    """One takeoff (a barrier: the fleet starts its trajectories together), each UAV's trajectory
    (``couav.plan.trajectory.flyable``: dense ``[t, x, y]`` on the fleet's clock), then land.
    The trajectories keep the formation the plan verified as long as every UAV keeps to its
    timeline: the agents slow together when one falls behind (soft synchronisation).

    Every UAV takes off to its own layer (``alt_m + j * layer_m``), so that the fleet is apart in
    altitude before anyone moves: climbing through the others' layers as the trajectories set off
    side by side, the agents' collision avoidance sidestepped them at the start and the formation
    came apart (the demo's seed 4: 11 s out of range). With ``climb_speed_mps`` (the autopilot's
    take-off climb rate) a lower UAV waits on the ground, disarmed, for as long as the highest
    climbs farther (a hold before its take-off), so that the fleet reaches its layers together:
    else the lower ones hover at the barrier while the highest climbs (4 s for the demo's 4 UAVs
    on 3 m layers); the fleet meets on the ground first (a step of its own), so that the waits
    count from one moment. With ``climb_in_trajectory`` every UAV takes off to ``alt_m`` and
    climbs to its layer as its trajectory starts instead (for fleets flown without collision
    avoidance). ``layers``: as for :func:`task_from_steps`. With ``shared_alt`` the trajectories'
    altitudes are above ``origin``'s (``Trajectory.origin_alt``), not above each UAV's home: every
    home is a fix taken at arming, and layers above them are apart by the layer step less the
    homes' difference (a live 20-UAV demo: 1.89 m for 3 m, inside the collision band). With
    ``land_together`` the trajectories end at a barrier and the fleet lands as one from there:
    landing each as its own trajectory ended, a UAV late on its timeline stayed high in the
    stack while its neighbour below descended away from it (the 20-UAV demo at 10x, seed 4:
    uav6 still on its trajectory at 31 m while uav1 went down from 16 to 9 m, 4.6 m out of
    range by the truth)."""
    if len(trajectories) != len(uav_ids):
        raise ValidationError(
            f"{len(trajectories)} trajectories but {len(uav_ids)} UAV ids were given", "uav_ids"
        )
    level = _levels(layers, len(uav_ids))
    if climb_speed_mps is not None and not climb_speed_mps > 0:
        raise ValidationError(f"must be above 0 m/s, got {climb_speed_mps!r}", "climb_speed_mps")
    actions: list[TaskAction] = []
    top = alt_m + max(level) * layer_m
    staggered = bool(climb_speed_mps) and not climb_in_trajectory
    first = 1 if staggered else 0  # the take-off's step
    for j, uav in enumerate(uav_ids):
        alt = alt_m + level[j] * layer_m
        rows = trajectories[j].waypoints
        if staggered:
            # on the ground together first (a barrier there costs no hover): each agent's task
            # starts when it reaches it (0.9 s apart on the demo), and each wait counts from there.
            # The meeting holds no longer than its barrier: a member whose task began after the
            # others announced asks for their arrivals as it arrives (the first-barrier query)
            actions.append(TaskHold(uav=uav, step=0, sync=True, hold_s=0.0))
            wait = (top - alt) / climb_speed_mps
            if wait > 0:
                actions.append(TaskHold(uav=uav, step=1, sync=False, hold_s=round(wait, 2)))
        actions.append(
            TaskTakeoff(uav=uav, step=first, sync=True, alt=alt_m if climb_in_trajectory else alt)
        )
        actions.append(
            TaskTrajectory(
                uav=uav,
                step=first + 1,
                sync=land_together,
                alt=alt,
                points=tuple(
                    (round(float(t), 3), round(float(x), 3), round(float(y), 3)) for t, x, y in rows
                ),
                tolerance_s=tolerance_s,
                origin_alt=origin.alt if shared_alt else None,
            )
        )
        actions.append(TaskLand(uav=uav, step=first + (2 if land_together else 1), sync=False))
    starts = [r.xy[0] for r in trajectories]
    return _task(actions, uav_ids, starts, origin, name, policy, geofence)
