"""From a connected plan to what the fleet flies: synchronised steps, a task, an energy prediction.

The planner's guarantee (the fleet's link graph stays connected) holds for its
timed routes: every UAV moves in straight lines between the *breakpoints* of the
routes, all on one clock. The task keeps that discipline with step
synchronisation: each breakpoint is one synchronised step, and each UAV flies its
leg at the speed that makes it arrive when the longest leg does, so relative
motion within a step is the planned one. No UAV starts step k+1 before all have
finished step k.

Pure functions (no I/O): unit-testable, used by :mod:`couav.demo.run`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from couav.geo import GeoPoint

MIN_LEG_SPEED = 0.5  # m/s: slower legs are flown at this speed (the barrier waits for them anyway)


@dataclass(frozen=True)
class Stations:
    """``pos[s, j]``: UAV j's planned (east, north) at step s; ``t[s]``: the plan's time of step s."""

    t: np.ndarray
    pos: np.ndarray

    @property
    def steps(self) -> int:
        return len(self.t)


def stations_of(routes) -> Stations:
    """The routes sampled at every breakpoint of any route (``couav.plan`` ``TimedRoutes``)."""
    t = routes.breakpoints()
    return Stations(t, routes.positions(t))


def leg_speeds(st: Stations, speed: float) -> np.ndarray:
    """``speeds[s, j]`` for the leg into station s (s >= 1): each UAV arrives with the slowest leg."""
    d = np.linalg.norm(np.diff(st.pos, axis=0), axis=2)  # (S-1, m)
    dur = np.maximum(np.diff(st.t), 1e-9)[:, None]
    v = np.clip(d / dur, MIN_LEG_SPEED, speed)
    return np.vstack([np.full((1, st.pos.shape[1]), speed), v])


def search_task(st: Stations, uav_ids: list[str], starts: np.ndarray, *, origin: GeoPoint, alt: float,
                speed: float, name: str = "search", geofence_half_m: float | None = None) -> dict:
    """The task document: takeoff, one synchronised goto per station, back over the start, land."""
    m = len(uav_ids)
    if st.pos.shape[1] != m or len(starts) != m:
        raise ValueError(f"{st.pos.shape[1]} routes, {len(starts)} starts, {m} UAV ids")
    speeds = leg_speeds(st, speed)
    actions = []
    for j, u in enumerate(uav_ids):
        actions.append({"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": alt})
        for s in range(1, st.steps):
            e, n = st.pos[s, j]
            actions.append({"kind": "goto", "uav": u, "step": s, "sync": True, "east": round(float(e), 3),
                            "north": round(float(n), 3), "alt": alt, "speed": round(float(speeds[s, j]), 3)})
        e, n = starts[j]
        actions.append({"kind": "goto", "uav": u, "step": st.steps, "sync": True, "east": round(float(e), 3),
                        "north": round(float(n), 3), "alt": alt, "speed": speed})
        actions.append({"kind": "land", "uav": u, "step": st.steps + 1, "sync": False})
    doc = {"version": 1, "name": name, "policy": "abort",
           "origin": {"lat": origin.lat, "lon": origin.lon, "alt": origin.alt},
           "start": {u: {"east": float(starts[j][0]), "north": float(starts[j][1])} for j, u in enumerate(uav_ids)},
           "actions": actions}
    if geofence_half_m is not None:
        h = float(geofence_half_m)
        doc["geofence"] = {"polygon": [[-h, -h], [h, -h], [h, h], [-h, h]], "max_alt": alt + 20.0}
    return doc


def flown_waypoints(st: Stations, starts: np.ndarray, alt: float) -> list[np.ndarray]:
    """Per UAV the (east, north, up) points the task flies through after takeoff, start again last."""
    out = []
    for j in range(st.pos.shape[1]):
        pts = [[float(e), float(n), alt] for e, n in st.pos[1:, j]]
        pts.append([float(starts[j][0]), float(starts[j][1]), alt])
        out.append(np.asarray(pts))
    return out


def predict_energy(st: Stations, starts: np.ndarray, *, alt: float, speed: float, vehicle: str) -> dict:
    """Energy per UAV for the whole flight, from couav's flight model (``couav.energy``).

    Returns ``energy_j``, ``soc_end`` (state of charge at landing, 0..1) and ``capacity_j``
    (usable energy of a full pack at the nominal cell voltage).
    """
    from couav.energy.model import Mission, load_vehicle_type
    from couav.energy.model.fly import fly

    vt = load_vehicle_type(vehicle)
    speeds = leg_speeds(st, speed)
    missions = []
    for j, wps in enumerate(flown_waypoints(st, starts, alt)):
        leg = [float(v) for v in speeds[1:, j]] + [speed]
        missions.append(Mission(waypoints=wps.tolist(), speeds=leg, takeoff_alt_m=alt, land=True,
                                stop_at_waypoints=True))
    start = np.column_stack([np.asarray(starts, float), np.zeros(len(starts))])
    traj = fly([vt] * len(missions), missions, dt=0.1, start=start, max_time_s=7200.0, record_every=10)
    b = vt.battery
    capacity_j = b.cells * 3.7 * b.capacity_mah / 1000.0 * 3600.0
    return {"energy_j": [float(e) for e in traj.energy_j], "soc_end": [float(s) for s in traj.soc[-1]],
            "capacity_j": capacity_j, "flight_s": [float(t) for t in traj.end_s]}
