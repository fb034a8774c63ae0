"""Plan feasibility: will each UAV's battery carry it through its route?

``predict_plan`` flies every UAV's route with the flight model (one fleet, one call) using the
fitted physics model of its vehicle type, and returns per UAV the energy with its uncertainty, the
battery left at landing and a verdict; for a plan that fails, what would make it feasible. The
planning and swarm code call this before a task starts; ``couav energy predict`` prints it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from couav.energy.estimators.physics import PRIOR_REL_SIGMA, ModelWarning, PhysicsModel
from couav.energy.model import VehicleType, WaypointMission, list_vehicle_types, load_vehicle_type
from couav.energy.model.fly import fly
from couav.energy.model.steps import AgentRule, step_navigator
from couav.energy.model.trajectory import Timeline
from couav.energy.serial import plain
from couav.errors import Problem, ValidationError

RESERVE = 0.20  # battery share to land with
CONFIDENCE = 2.0  # verdicts hold at this many sigma of the energy prediction


@dataclass
class UAVRoute:
    uav_id: str
    vehicle_type: str
    waypoints: list[list[float]]  # ENU m from home, in order
    speed_mps: float | None = None
    hold_s: list[float] | None = None
    payload_kg: float = 0.0
    start: list[float] | None = None  # default: home, on the ground
    speeds: list[float] | None = None  # per waypoint: speed on the leg toward it (None: speed_mps)
    stop_at_waypoints: bool = False  # stop at every waypoint, as an agent's go-to per point does
    # per waypoint: a step barrier after reaching it (a task's synchronised actions); with these
    # the fleet is flown as its agents fly a task (couav.energy.model.steps)
    sync: list[bool] | None = None
    # waypoint index -> the timed trajectory ending there ([[t, east, north, up], ...], t from its
    # start): flown along its timeline, not as a go-to
    timelines: dict[int, list[list[float]]] | None = None
    soc: float = 1.0  # the battery's state of charge at take-off (0-1), e.g. from its status
    ground_s: float = 0.0  # on the ground, disarmed, this long before the take-off (a task's hold)


@dataclass
class UAVVerdict:
    uav_id: str
    vehicle_type: str
    feasible: bool
    energy_j: float
    energy_sigma_j: float
    flight_time_s: float
    distance_m: float
    battery_left_pct: float  # expected state of charge at landing
    battery_left_low_pct: float  # at CONFIDENCE sigma more energy
    charge_used_mah: float
    capacity_mah: float
    reason: str = ""
    suggestions: list[str] = field(default_factory=list)
    # the predicted flight, for a display that follows it (the monitor's energy line): rows
    # [t s, east, north, up m, energy J drawn so far, navigator Phase], about one a second; not
    # in as_dict()
    track: np.ndarray | None = field(default=None, repr=False, compare=False)


@dataclass
class Feasibility:
    feasible: bool
    uavs: list[UAVVerdict]
    reserve_pct: float
    confidence_sigma: float
    suggestions: list[str]
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        d = plain(dataclasses.replace(self, uavs=[_untracked(v) for v in self.uavs]))
        for v in d["uavs"]:
            del v["track"]
        return d


def _untracked(v: UAVVerdict) -> UAVVerdict:
    return dataclasses.replace(v, track=None)


def _track(tr, i: int, energy_j: float) -> np.ndarray:
    """Vehicle ``i``'s predicted flight with the energy drawn so far (the recorded power
    integrated, scaled to the model's own total)."""
    t, p = tr.t, tr.power_w[:, i]
    e = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(t))])
    if e[-1] > 0:
        e *= energy_j / e[-1]
    return np.column_stack([t, tr.position[:, i, :], e, tr.phase[:, i]])


def _models_by_type(models) -> dict[str, PhysicsModel]:
    if models is None:
        return {}
    if isinstance(models, PhysicsModel):
        return {models.vehicle.name: models}
    if isinstance(models, Mapping):
        return dict(models)
    return {m.vehicle.name: m for m in models}


def predict_plan(
    routes: Sequence[UAVRoute],
    models=None,
    reserve: float = RESERVE,
    confidence_sigma: float = CONFIDENCE,
    suggest: bool = True,
    agent_rule: AgentRule | None = None,
) -> Feasibility:
    """Energy per UAV with uncertainty, battery left at landing, verdict, and what would fix a
    failure.

    Routes with ``sync`` flags are a task of steps: they are flown together, each UAV hovering at
    every barrier until the slowest has arrived, with the agents' ``agent_rule`` (arrival radius,
    barrier latency, time armed on the ground after landing)."""
    if not routes:
        raise ValidationError("the plan has no UAV routes", "uavs")
    by_type = _models_by_type(models)
    notes: list[str] = []
    problems = []
    vehicles: list[VehicleType] = []
    sigmas: list[float] = []
    leashed: set[int] = set()  # routes flown with ArduCopter's sliding target
    for i, r in enumerate(routes):
        if by_type:
            m = by_type.get(r.vehicle_type)
            if m is None:
                problems.append(
                    Problem(
                        f"uavs[{i}].vehicle_type",
                        f"{r.uav_id}: the model knows vehicle type(s) "
                        f"{sorted(by_type)}, not {r.vehicle_type!r}",
                    )
                )
                continue
            # the model's vehicle with its fitted effects, navigated as the fitted flights'
            # autopilot did
            v = m.flown_vehicle()
            vehicles.append(v)
            if m.navigation == "leash":
                leashed.add(len(vehicles) - 1)
            sigmas.append(m.energy_rel_sigma)
        else:
            if r.vehicle_type not in list_vehicle_types() and not Path(r.vehicle_type).exists():
                problems.append(
                    Problem(
                        f"uavs[{i}].vehicle_type",
                        f"{r.uav_id}: unknown vehicle type "
                        f"{r.vehicle_type!r} (known: {list_vehicle_types()})",
                    )
                )
                continue
            vehicles.append(load_vehicle_type(r.vehicle_type))
            sigmas.append(PRIOR_REL_SIGMA)
    if problems:
        raise ValidationError(problems)
    if not by_type:
        notes.append(
            "no fitted model: the vehicle types' nominal parameters, with a "
            f"{PRIOR_REL_SIGMA:.0%} prior "
            "uncertainty that no measured flight has checked"
        )
        warnings.warn(notes[-1], ModelWarning, stacklevel=2)
    verdicts = _fly(routes, vehicles, sigmas, reserve, confidence_sigma, leashed, agent_rule)
    suggestions: list[str] = []
    if suggest and not all(v.feasible for v in verdicts):
        for i, (v, r, veh, s) in enumerate(zip(verdicts, routes, vehicles, sigmas)):
            if not v.feasible:
                v.suggestions = _suggest(v, r, veh, s, reserve, confidence_sigma, i in leashed)
                suggestions += [f"{v.uav_id}: {x}" for x in v.suggestions]
    return Feasibility(
        all(v.feasible for v in verdicts),
        verdicts,
        100 * reserve,
        confidence_sigma,
        suggestions,
        notes,
    )


def route_missions(routes: Sequence[UAVRoute]) -> list[WaypointMission]:
    """Each route as the flight model's mission (bad fields refused with ``uavs[i]`` paths)."""
    out = []
    for i, r in enumerate(routes):
        try:
            out.append(
                WaypointMission(
                    r.waypoints,
                    speed_mps=r.speed_mps,
                    speeds=r.speeds,
                    hold_s=r.hold_s,
                    land=True,
                    stop_at_waypoints=r.stop_at_waypoints,
                )
            )
        except ValidationError as e:
            raise ValidationError(
                [Problem(f"uavs[{i}].{p.path}", f"{r.uav_id}: {p.message}") for p in e.problems]
            ) from None
    return out


def route_navigator(routes: Sequence[UAVRoute], rule: AgentRule | None = None):
    """The sequencer that flies ``routes`` as couav flies them: a task's steps with the agents'
    barriers (``sync`` flags, timelines), else each route on its own."""
    return _navigator(frozenset(), routes, rule)


def _navigator(leashed, routes=(), rule: AgentRule | None = None):
    from couav.energy.model.leash import leash_navigator
    from couav.energy.model.navigator import FleetNavigator

    if any(r.sync or r.timelines for r in routes):  # a task: flown as the agents fly it
        timelines = [{int(k): Timeline(v) for k, v in (r.timelines or {}).items()} for r in routes]
        return step_navigator(
            [r.sync or [False] * len(r.waypoints) for r in routes],
            rule,
            timelines,
            ground_s=[r.ground_s for r in routes],
        )
    return leash_navigator(sorted(leashed)) if leashed else FleetNavigator


def _fly(routes, vehicles, sigmas, reserve, k, leashed=frozenset(), rule=None) -> list[UAVVerdict]:
    starts = [r.start if r.start is not None else [0.0, 0.0, 0.0] for r in routes]
    longest = sum(_length(r) for r in routes) / max(0.5, min(r.speed_mps or 1.0 for r in routes))
    tr = fly(
        vehicles,
        route_missions(routes),
        dt=0.2,
        payload_kg=[r.payload_kg for r in routes],
        start=starts,
        soc=[r.soc for r in routes],
        max_time_s=max(1800.0, 4 * longest),
        record_every=5,
        navigator=_navigator(leashed, routes, rule),
    )
    out = []
    for i, (r, veh, s) in enumerate(zip(routes, vehicles, sigmas)):
        e = float(tr.energy_j[i])
        cap = veh.battery.capacity_mah
        soc_end = float(tr.soc[-1, i])
        used = r.soc - soc_end
        low = r.soc - used * (1.0 + k * s)
        empty = bool(
            np.any(tr.voltage[:, i] < veh.battery.min_cell_v * veh.battery.cells * 0.98)
            & (soc_end <= 0.01)
        )
        reason = ""
        feasible = low >= reserve and not empty and soc_end > 0.01
        if (
            soc_end <= 0.01
        ):  # ran dry: how much charge the route needs, from a pack too big to run dry
            big = veh.with_overrides({"battery.capacity_mah": cap * 20})
            t2 = fly(
                [big],
                [route_missions([r])[0]],
                dt=0.2,
                payload_kg=r.payload_kg,
                start=[starts[i]],
                max_time_s=max(1800.0, 4 * longest),
                record_every=5,
                navigator=_navigator({0} if i in leashed else set(), [r], rule),
            )
            used = (1.0 - float(t2.soc[-1, 0])) * 20
            e = float(t2.energy_j[0])
            low = r.soc - used * (1.0 + k * s)
            tr_end, dist_pos = float(t2.end_s[0]), t2.position[:, 0, :2]
            track = _track(t2, 0, e)
        else:
            tr_end, dist_pos = float(tr.end_s[i]), tr.position[:, i, :2]
            track = _track(tr, i, e)
        dist = float(np.sum(np.linalg.norm(np.diff(dist_pos, axis=0), axis=1)))
        if not feasible:
            reason = (
                "the battery runs empty before landing"
                if soc_end <= 0.01
                else f"lands with {100 * low:.0f} % at {k:g} sigma, below the {100 * reserve:.0f} "
                "% reserve"
            )
        out.append(
            UAVVerdict(
                r.uav_id,
                r.vehicle_type,
                feasible,
                e,
                e * s,
                tr_end,
                dist,
                100 * max(0.0, r.soc - used),
                100 * low,
                used * cap,
                cap,
                reason,
                track=track,
            )
        )
    return out


def _length(r: UAVRoute) -> float:
    p = np.array(([r.start] if r.start else [[0, 0, 0]]) + list(r.waypoints), float)
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def _at_speed(r: UAVRoute, speed: float) -> UAVRoute:
    """The same route and battery flown at one speed, straight through its waypoints."""
    return dataclasses.replace(
        r, speed_mps=speed, speeds=None, stop_at_waypoints=False, sync=None, timelines=None
    )


def _suggest(
    v: UAVVerdict,
    r: UAVRoute,
    veh: VehicleType,
    s: float,
    reserve: float,
    k: float,
    leash: bool = False,
) -> list[str]:
    out = []
    if r.soc < 0.99:  # a partly charged battery: a full one may be all it takes
        full = _fly(
            [dataclasses.replace(r, soc=1.0)], [veh], [s], reserve, k, {0} if leash else set()
        )
        if full[0].feasible:
            out.append(
                f"a full battery (now {100 * r.soc:.0f} %): it lands with "
                f"{full[0].battery_left_low_pct:.0f} % at {k:g} sigma"
            )
    need = v.charge_used_mah * (1 + k * s) / (1 - reserve)
    if need <= 4 * v.capacity_mah:
        out.append(
            f"a bigger battery: at least {math.ceil(need / 100) * 100:.0f} mAh (now "
            f"{v.capacity_mah:.0f} mAh)"
        )
    share = v.charge_used_mah * (1 + k * s) / ((1 - reserve) * v.capacity_mah)
    n = max(2, math.ceil(share))
    out.append(
        f"more UAVs: split this route over {n} UAVs of type {veh.name} (each flies about 1/{n} "
        "of it)"
    )
    # a lower speed, if one makes it: fly the same route at slower speeds
    cruise = r.speed_mps or veh.limits.speed_h_mps
    for f in (0.8, 0.6):
        slower = _at_speed(r, cruise * f)
        try:
            w = _fly([slower], [veh], [s], reserve, k, {0} if leash else set())[0]
        except ValidationError:
            break
        if w.feasible:
            out.append(
                f"a lower speed: {cruise * f:.1f} m/s lands with {w.battery_left_low_pct:.0f} % "
                f"at {k:g} sigma"
            )
            break
    else:
        faster = _at_speed(r, min(cruise * 1.3, veh.limits.max_speed_h_mps))
        w = _fly([faster], [veh], [s], reserve, k, {0} if leash else set())[0]
        if w.feasible:
            out.append(
                f"a higher speed: {faster.speed_mps:.1f} m/s (less time hovering) lands with "
                f"{w.battery_left_low_pct:.0f} %"
            )
        else:
            out.append("no speed between 0.6x and 1.3x of the cruise speed makes it feasible")
    return out


# --- plan documents -------------------------------------------------------------------------------


def routes_from_document(doc, default_type: str | None = None) -> list[UAVRoute]:
    """Routes from a plan JSON: couav's energy plan (``uavs: [{id, waypoints, ...}]``) or a
    ``couav plan`` document (``routes`` of [t, x, y] per UAV, ``speed``; flown at ``altitude_m``,
    default 10 m)."""
    if not isinstance(doc, Mapping):
        raise ValidationError("a plan must be a JSON object")
    vt = doc.get("vehicle_type", default_type)
    alt = float(doc.get("altitude_m", 10.0))
    out: list[UAVRoute] = []
    problems: list[Problem] = []
    if "uavs" in doc:
        for i, u in enumerate(doc["uavs"]):
            if not isinstance(u, Mapping) or "waypoints" not in u:
                problems.append(Problem(f"uavs[{i}]", "needs waypoints: [[east, north, up], ...]"))
                continue
            t = u.get("vehicle_type", vt)
            if t is None:
                problems.append(
                    Problem(f"uavs[{i}].vehicle_type", "no vehicle type (here or for the plan)")
                )
                continue
            out.append(
                UAVRoute(
                    str(u.get("id", f"uav{i + 1}")),
                    t,
                    [list(map(float, w)) for w in u["waypoints"]],
                    u.get("speed_mps", doc.get("speed_mps")),
                    u.get("hold_s"),
                    float(u.get("payload_kg", 0.0)),
                    u.get("start"),
                )
            )
    elif "routes" in doc:
        if vt is None:
            problems.append(
                Problem(
                    "vehicle_type",
                    "a couav plan document does not say the vehicle type: "
                    "pass one (--vehicle-type)",
                )
            )
        else:
            depot = list(doc.get("depot", [0.0, 0.0]))[:2]
            for i, route in enumerate(doc["routes"]):
                pts = [[float(p[1]), float(p[2]), alt] for p in route]
                pts = [p for j, p in enumerate(pts) if j == 0 or p != pts[j - 1]]
                out.append(
                    UAVRoute(f"uav{i + 1}", vt, pts, doc.get("speed"), None, 0.0, depot + [0.0])
                )
    else:
        problems.append(
            Problem("", "a plan needs 'uavs' (couav energy plan) or 'routes' (couav plan document)")
        )
    if problems:
        raise ValidationError(problems)
    return out


def read_plan(path: str | Path, default_type: str | None = None) -> list[UAVRoute]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValidationError(f"no such plan file: {p}") from None
    if p.suffix in (".yaml", ".yml"):
        import yaml

        doc = yaml.safe_load(text)
    else:
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValidationError(f"{p} is not valid JSON: {e}") from None
    return routes_from_document(doc, default_type)


def routes_from_task(task, vehicle_type: str) -> list[UAVRoute]:
    """Routes from a validated swarm task (``couav.swarm.task.Task``; read by attribute, not
    imported: ``energy`` does not depend on ``swarm``). Takeoff sets the height, goto/goby add
    waypoints (local north/east, or lat/lon through the task's origin), hold adds to the last
    waypoint's hold, rtl returns to the start; the route ends with a landing. ``goby`` moves from
    where the UAV is. Every leg keeps its own speed, and the vehicle stops at every waypoint: an
    agent flies each action on its own, so the autopilot brakes at every target. ``sync`` marks
    the waypoints whose action ends a step (the take-off is the first waypoint, above the start):
    the prediction then flies the fleet's barriers too."""
    from couav.geo import GeoPoint, LocalFrame

    frame = (
        LocalFrame(GeoPoint(task.origin.lat, task.origin.lon, task.origin.alt))
        if task.origin
        else None
    )
    out: list[UAVRoute] = []
    problems: list[Problem] = []
    for uav in task.uavs:
        start = list(task.start.get(uav, (0.0, 0.0))) + [0.0]
        alt, wps, holds, speeds, sync, ground = 10.0, [], [], [], [], 0.0
        timelines: dict[int, list[list[float]]] = {}
        for a in task.actions_of(uav):
            if a.kind == "trajectory":  # flown along its timeline, ending at its last point
                shift = [0.0, 0.0]
                if a.origin_lat is not None and frame is not None:
                    e0, n0, _ = frame.to_enu(a.origin_lat, a.origin_lon, frame.origin.alt)
                    shift = [float(e0), float(n0)]
                alt = float(a.alt)
                pts = [[t, e + shift[0], n + shift[1], alt] for t, e, n in a.points]
                timelines[len(wps)] = pts
                wps.append(pts[-1][1:])
                holds.append(0.0)
                speeds.append(None)
                sync.append(bool(a.sync))
                continue
            if a.kind == "hold" and holds:
                holds[-1] += float(a.hold_s or 0.0)
                sync[-1] = sync[-1] or bool(a.sync)
                continue
            if a.kind == "hold":  # before the take-off: the agent waits on the ground
                ground += float(a.hold_s or 0.0)
                continue
            if a.kind in ("takeoff", "goto", "goby", "rtl"):
                sync.append(bool(a.sync))
            if a.kind == "takeoff":
                alt = float(a.alt)
                wps.append([start[0], start[1], alt])
                holds.append(float(a.hold_s or 0.0))
                speeds.append(None)
            elif a.kind in ("goto", "goby"):
                if a.alt is not None:
                    alt = float(a.alt)
                here = wps[-1] if wps else start
                if a.kind == "goby":  # relative to where the UAV is when the action starts
                    e, n = here[0] + float(a.east or 0.0), here[1] + float(a.north or 0.0)
                elif a.has_local_target:
                    e, n = float(a.east), float(a.north)
                elif a.has_geodetic_target and frame is not None:
                    e, n, _ = frame.to_enu(a.lat, a.lon, frame.origin.alt)
                    e, n = float(e), float(n)
                else:
                    problems.append(
                        Problem(a.path, f"{uav}: a lat/lon target needs the task's origin")
                    )
                    sync.pop()
                    continue
                wps.append([e, n, alt])
                holds.append(float(a.hold_s or 0.0))
                speeds.append(float(a.speed) if a.speed else None)
            elif a.kind == "rtl":
                wps.append([start[0], start[1], alt])
                holds.append(0.0)
                speeds.append(float(a.speed) if a.speed else None)
        if not wps:
            problems.append(Problem("actions", f"{uav}: no waypoint to fly"))
            continue
        given = [v for v in speeds if v is not None]
        out.append(
            UAVRoute(
                uav,
                vehicle_type,
                wps,
                max(given) if given else None,
                holds,
                0.0,
                start,
                speeds=speeds,
                stop_at_waypoints=True,
                sync=sync if any(sync) else None,
                timelines=timelines or None,
                ground_s=ground,
            )
        )
    if problems:
        raise ValidationError(problems)
    return out
