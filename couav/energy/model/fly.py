"""Fly missions with the flight model, fast: a whole fleet stepped together at a fixed dt.

This is the simulator's offline mode without the world's noise: ``sim.offline`` adds gusts and
GPS on top; the energy models call it directly to re-simulate a commanded path (with a steady
wind, a payload, an air density or any vehicle parameter overridden).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from couav.energy.model.fleet import FleetModel
from couav.energy.model.navigator import FleetNavigator, NavEvent, Phase, WaypointMission
from couav.energy.model.vehicle import VehicleType, load_vehicle_type
from couav.errors import ValidationError

# wind(t_s, positions (n, 3)) -> (n, 3) m/s the air moves toward (east, north, up)
WindFn = Callable[[float, np.ndarray], np.ndarray]


@dataclass
class FleetTrajectory:
    """Samples of every vehicle's true state: arrays of shape (T,) or (T, n[, 3])."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    target: np.ndarray
    wind: np.ndarray
    power_w: np.ndarray
    voltage: np.ndarray
    current: np.ndarray
    soc: np.ndarray
    phase: np.ndarray
    armed: np.ndarray
    cmd_speed: np.ndarray
    events: list[list[NavEvent]]
    end_s: np.ndarray  # per vehicle: when it landed (or the last sample's time)
    energy_j: np.ndarray  # per vehicle: energy drawn from the battery over the flight
    types: list[VehicleType]
    payload_kg: np.ndarray

    @property
    def n(self) -> int:
        return self.position.shape[1]

    def airspeed(self) -> np.ndarray:
        return np.linalg.norm(self.velocity - self.wind, axis=-1)


def fly(
    types: Sequence[VehicleType | str],
    missions: Sequence[WaypointMission],
    dt: float = 0.1,
    payload_kg=0.0,
    air_density=1.225,
    soc=1.0,
    start=None,
    wind: WindFn | np.ndarray | None = None,
    max_time_s: float = 3600.0,
    record_every: int = 1,
    estimate_error: np.ndarray | None = None,
    navigator: Callable[[FleetModel], FleetNavigator] = FleetNavigator,
) -> FleetTrajectory:
    """Fly ``missions[i]`` with vehicle ``types[i]`` from ``start[i]`` (default home, on the
    ground).

    ``wind`` (m/s, toward) is a steady (3,) or (n, 3) vector, a series (steps, n, 3) whose row k is
    the wind during step k (the last row holds after its end), or a function of time and positions.
    ``estimate_error`` (m, estimate minus truth; default none) is what the vehicles' navigation gets
    wrong, as a steady (3,)/(n, 3) vector or a (steps, n, 3) series like the wind's: the controllers
    fly the estimate, so the true track is off by it (``sim.offline`` passes its GPS/baro estimate).
    ``navigator`` makes the mission sequencer from the fleet: :class:`FleetNavigator` (the waypoint
    is the controller's target) or e.g. ``couav.energy.model.leash.LeashNavigator`` (ArduCopter's
    sliding target; ``leash.leash_navigator(indices)`` for some vehicles only).
    Stops when every vehicle has landed (or finished a mission without landing) or at
    ``max_time_s``.
    """
    types = [load_vehicle_type(t) for t in types]
    n = len(types)
    if len(missions) != n:
        raise ValidationError(f"{len(missions)} missions for {n} vehicles", "missions")
    if not (0.001 <= dt <= 0.5):
        raise ValidationError(f"dt must be in [0.001, 0.5] s, got {dt!r}", "dt")
    fleet = FleetModel(
        types, payload_kg, (0.0, 0.0, 0.0) if start is None else start, air_density, soc
    )
    err_series = None
    if estimate_error is not None:
        e = np.asarray(estimate_error, float)
        if e.ndim == 3:
            if e.shape[1:] != (n, 3) or len(e) == 0:
                raise ValidationError(
                    f"estimate error series must be (steps, {n}, 3), got {e.shape}",
                    "estimate_error",
                )
            err_series = e
            fleet.estimate_error[:] = e[0]
        else:
            try:
                fleet.estimate_error[:] = np.broadcast_to(e, (n, 3))
            except ValueError:
                raise ValidationError(
                    f"estimate error must be (3,), ({n}, 3) or (steps, {n}, 3), got {e.shape}",
                    "estimate_error",
                ) from None
        if not np.all(np.isfinite(e)):
            raise ValidationError("estimate error must be finite", "estimate_error")
    nav = navigator(fleet)
    for i, m in enumerate(missions):
        nav.start(i, m)
    steady = series = None
    if wind is None:
        steady = np.zeros((n, 3))
    elif not callable(wind):
        w = np.asarray(wind, float)
        if w.ndim == 3:
            if w.shape[1:] != (n, 3):
                raise ValidationError(f"wind series must be (steps, {n}, 3), got {w.shape}", "wind")
            series = w
        else:
            steady = np.broadcast_to(w, (n, 3)).copy()
    steps = int(np.ceil(max_time_s / dt))
    cap = steps // record_every + 2
    rec = {
        k: np.empty((cap, n, 3)) for k in ("position", "velocity", "acceleration", "target", "wind")
    }
    rec1 = {k: np.empty((cap, n)) for k in ("power_w", "voltage", "current", "soc", "cmd_speed")}
    phase = np.empty((cap, n), dtype=np.int8)
    armed = np.empty((cap, n), dtype=bool)
    ts = np.empty(cap)
    end_s = np.full(n, np.nan)
    r = 0

    def sample() -> None:
        nonlocal r
        ts[r] = fleet.time_s
        rec["position"][r] = fleet.position
        rec["velocity"][r] = fleet.velocity
        rec["acceleration"][r] = fleet.acceleration
        rec["target"][r] = fleet.target
        rec["wind"][r] = fleet.wind
        rec1["power_w"][r] = fleet.power_w
        rec1["voltage"][r] = fleet.voltage
        rec1["current"][r] = fleet.current
        rec1["soc"][r] = fleet.soc
        rec1["cmd_speed"][r] = fleet.speed_h
        phase[r] = nav.phase
        armed[r] = fleet.armed
        r += 1

    sample()
    for k in range(1, steps + 1):
        if steady is not None:
            w = steady
        elif series is not None:
            w = series[min(k - 1, len(series) - 1)]
        else:
            w = wind(fleet.time_s, fleet.position)
        if err_series is not None:
            fleet.estimate_error[:] = err_series[min(k - 1, len(err_series) - 1)]
        fleet.step(dt, w)
        finished = False
        if nav.step(dt):
            done = nav.done
            newly = done & np.isnan(end_s)
            if newly.any():
                end_s[newly] = fleet.time_s
            finished = bool(done.all())
        if k % record_every == 0 or finished:
            sample()
        if finished:
            break
    end_s[np.isnan(end_s)] = fleet.time_s
    cut = slice(0, r)
    return FleetTrajectory(
        t=ts[cut].copy(),
        **{k: v[cut].copy() for k, v in rec.items()},
        **{k: v[cut].copy() for k, v in rec1.items()},
        phase=phase[cut].copy(),
        armed=armed[cut].copy(),
        events=[nav.events(i) for i in range(n)],
        end_s=end_s,
        energy_j=fleet.energy_j.copy(),
        types=types,
        payload_kg=fleet.payload_kg.copy(),
    )


PHASE_NAMES = {int(p): p.name.lower() for p in Phase}

__all__ = ["fly", "FleetTrajectory", "WindFn", "PHASE_NAMES"]
