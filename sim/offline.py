"""Fast offline mode: fly many vehicles' missions with no MAVLink and return flight records.

The fleet is stepped together by couav's flight model (``couav.energy.model.fly``, the same step
as a MAVLink vehicle's); this module adds the world: seeded gusts and a GPS. Each flight comes back
as two flight records sampled at the GPS fixes:

- ``measured``: ``x, y, z, vx, vy, vz`` are the raw GPS fixes (GPS_RAW_INT, what a field log
  holds), with the battery, mode, commanded target and speed; metadata ``extra.position = "gps"``.
- ``truth``: the same rows with the true position and velocity, plus ``airspeed`` and the true
  wind (``wind_x, wind_y``); metadata ``extra.position = "true"``.

:meth:`SimFlight.write` puts them in ``DIR/NAME.csv`` and ``DIR/NAME.truth.csv`` (each with its
JSON). Every random element comes from the flight's seed: the same seed gives the same flight,
whatever other flights are flown beside it.

The vehicles fly their navigation estimate (``sim.sensors.NavEstimator``), as the MAVLink mode's
do: the estimate's error does not depend on the flight, so its whole series is drawn first and the
flight model's controllers fly ``true + error`` to their targets. ``SimFlight.estimate`` holds it
at each row (what GLOBAL_POSITION_INT would have reported).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from couav.energy.feasibility import UAVRoute, route_missions, route_navigator
from couav.energy.model import NavEvent, VehicleType, WaypointMission, load_vehicle_type
from couav.energy.model.fly import PHASE_NAMES, FleetTrajectory, fly
from couav.energy.model.steps import AgentRule
from couav.errors import Problem, ValidationError
from couav.geo import GeoPoint
from couav.records import Battery, Commanded, FlightRecord, RecordMeta, write_record
from sim.sensors import EstimateSpec, Gps, GpsSpec, NavEstimator
from sim.wind import WindField, WindSpec
from sim.world import DEFAULT_HOME


@dataclass
class FlightSpec:
    """One vehicle's flight: its mission and every condition it flies in."""

    mission: WaypointMission
    vehicle: str | VehicleType = "quad-3s"
    uav_id: str | None = None  # default: uav<index+1>
    payload_kg: float = 0.0
    air_density: float = 1.225
    soc: float = 1.0
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    wind: WindSpec = field(default_factory=WindSpec)
    gps: GpsSpec = field(default_factory=GpsSpec)
    estimate: EstimateSpec = field(default_factory=EstimateSpec)
    overrides: dict = field(
        default_factory=dict
    )  # dotted vehicle-type fields: {"rotor.drag_area_m2": 0.06}
    seed: int | None = None  # default: from simulate()'s seed and the flight's index


@dataclass
class SimFlight:
    measured: FlightRecord
    truth: FlightRecord
    events: list[NavEvent]
    energy_j: float  # drawn from the battery, whole record
    flight_time_s: float  # take-off to touch-down (or to the end of the record)
    seed: int
    estimate: np.ndarray | None = None  # (T, 3) the navigation estimate at each row, ENU m

    @property
    def name(self) -> str:
        return self.measured.name

    def write(self, directory: str | Path, estimate: bool = False) -> tuple[Path, ...]:
        """``NAME.csv`` (GPS-measured), ``NAME.truth.csv`` and with ``estimate`` also
        ``NAME.estimate.csv``: the navigation estimate, what an agent records from its autopilot's
        GLOBAL_POSITION_INT."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        out = (
            write_record(d / f"{self.name}.csv", self.measured),
            write_record(d / f"{self.name}.truth.csv", self.truth),
        )
        if estimate and self.estimate is not None:
            out += (write_record(d / f"{self.name}.estimate.csv", self.estimate_record()),)
        return out

    def estimate_record(self) -> FlightRecord:
        """The measured record with the navigation estimate as its position."""
        cols = dict(self.measured.columns)
        cols["x"], cols["y"], cols["z"] = (self.estimate[:, k].copy() for k in range(3))
        meta = replace(
            self.measured.meta,
            notes="couav offline simulation: the navigation estimate (what the autopilot reports)",
            extra={**self.measured.meta.extra, "position": "estimate"},
        )
        return FlightRecord(cols, meta, f"{self.name}.estimate")


def _columns(
    traj: FleetTrajectory, i: int, pos: np.ndarray, vel: np.ndarray
) -> dict[str, np.ndarray]:
    target = traj.target[:, i]
    return {
        "t": traj.t.copy(),
        "x": pos[:, 0],
        "y": pos[:, 1],
        "z": pos[:, 2],
        "vx": vel[:, 0],
        "vy": vel[:, 1],
        "vz": vel[:, 2],
        "voltage": traj.voltage[:, i],
        "current": traj.current[:, i],
        "power": traj.power_w[:, i],
        "payload_kg": np.full(len(traj.t), traj.payload_kg[i]),
        "mode": np.array([PHASE_NAMES[int(p)] for p in traj.phase[:, i]], dtype=object),
        "armed": traj.armed[:, i].astype(float),
        "tx": target[:, 0],
        "ty": target[:, 1],
        "tz": np.maximum(target[:, 2], 0.0),  # a landing aims below 0
        "cmd_speed": traj.cmd_speed[:, i],
    }


def _flight_time(traj: FleetTrajectory, i: int) -> float:
    airborne = traj.position[:, i, 2] > 0.05
    if not airborne.any():
        return 0.0
    k = np.flatnonzero(airborne)
    return float(traj.t[min(k[-1] + 1, len(traj.t) - 1)] - traj.t[max(k[0] - 1, 0)])


def _check(flights: list, dt: float, max_time_s: float) -> None:
    problems = []
    for k, f in enumerate(flights):
        if not isinstance(f, FlightSpec):
            problems.append(
                Problem(f"flights[{k}]", f"must be a FlightSpec, got {type(f).__name__}")
            )
            continue
        for name, cls in (
            ("mission", WaypointMission),
            ("wind", WindSpec),
            ("gps", GpsSpec),
            ("estimate", EstimateSpec),
        ):
            if not isinstance(getattr(f, name), cls):
                problems.append(
                    Problem(
                        f"flights[{k}].{name}",
                        f"must be a {cls.__name__}, got {type(getattr(f, name)).__name__}",
                    )
                )
        if not isinstance(f.overrides, dict):
            problems.append(
                Problem(f"flights[{k}].overrides", "must be a dict of dotted vehicle fields")
            )
    if not (isinstance(max_time_s, (int, float)) and 0 < max_time_s <= 86400):
        problems.append(Problem("max_time_s", f"must be in (0, 86400] s, got {max_time_s!r}"))
    if not (isinstance(dt, (int, float)) and 0.001 <= dt <= 0.5):
        problems.append(Problem("dt", f"must be in [0.001, 0.5] s, got {dt!r}"))
    if problems:
        raise ValidationError(problems)


def simulate(
    flights: Sequence[FlightSpec],
    seed: int = 0,
    dt: float = 0.1,
    max_time_s: float = 3600.0,
    home: GeoPoint = DEFAULT_HOME,
    navigator=None,
) -> list[SimFlight]:
    """Fly every flight together; records are sampled at each flight's GPS rate (must be the same
    for all). ``navigator``: the flight model's mission sequencer (default: each mission on its
    own; :func:`fly_routes` gives a task's, barriers included)."""
    flights = list(flights)
    if not flights:
        return []
    _check(flights, dt, max_time_s)
    n = len(flights)
    rates = {f.gps.rate_hz for f in flights}
    if len(rates) != 1:
        raise ValidationError(
            f"all flights of one run need the same GPS rate, got {sorted(rates)}", "gps.rate_hz"
        )
    rate = rates.pop()
    every = round(1.0 / (rate * dt))
    if every < 1 or abs(every * dt * rate - 1.0) > 1e-6:
        raise ValidationError(f"dt {dt} s must divide the GPS period {1.0 / rate} s", "dt")
    root = np.random.SeedSequence(seed)
    seeds = [
        f.seed if f.seed is not None else int(s.generate_state(1)[0])
        for f, s in zip(flights, root.spawn(n))
    ]
    types = []
    for f in flights:
        vt = load_vehicle_type(f.vehicle)
        types.append(vt.with_overrides(f.overrides) if f.overrides else vt)
    steps = int(np.ceil(max_time_s / dt))
    worlds = [
        np.random.SeedSequence(s).spawn(3) for s in seeds
    ]  # wind, GPS, estimate: as SimulatedUAV's
    calm = all(f.wind.gust_std_mps == 0 for f in flights)
    if calm:
        wind = np.stack([f.wind.steady_enu for f in flights])
    else:
        wind = np.concatenate(
            [WindField(f.wind, 1, w[0]).series(dt, steps) for f, w in zip(flights, worlds)], axis=1
        )
    # The GPS and the estimate at every fix the flight can have (fix j at j * every steps), drawn
    # first: their errors do not depend on where the vehicles fly. Step k flies the estimate of fix
    # (k - 1) // every.
    fix_t = np.arange(steps // every + 1) * (every * dt)
    gps_err, vel_err, est_err = [], [], []
    for f, w in zip(flights, worlds):
        ge, ve = Gps(f.gps, 1, w[1]).error_series(fix_t)
        gps_err.append(ge)
        vel_err.append(ve)
        est_err.append(NavEstimator(f.estimate, 1, w[2]).series(fix_t, ge))
    gps_err, vel_err, est_err = (np.concatenate(a, axis=1) for a in (gps_err, vel_err, est_err))
    traj = fly(
        types,
        [f.mission for f in flights],
        dt=dt,
        payload_kg=[f.payload_kg for f in flights],
        air_density=[f.air_density for f in flights],
        soc=[f.soc for f in flights],
        start=[f.start for f in flights],
        wind=wind,
        max_time_s=max_time_s,
        record_every=every,
        estimate_error=np.repeat(est_err, every, axis=0)[:steps],
        **({"navigator": navigator} if navigator is not None else {}),
    )
    # Rows are at the fixes, and the last one may be where the flight ended between two fixes: there
    # the GPS still shows its last fix (the row before), while the estimate moves on with the
    # vehicle.
    phase = traj.t / (every * dt)
    fix_of_row = np.minimum(np.floor(phase + 1e-6).astype(int), len(fix_t) - 1)
    mpos_all = traj.position + gps_err[fix_of_row]
    mvel_all = traj.velocity + vel_err[fix_of_row]
    est_all = traj.position + est_err[fix_of_row]
    stale = np.flatnonzero(np.abs(phase - np.round(phase)) > 1e-6)
    stale = stale[stale > 0]
    mpos_all[stale], mvel_all[stale] = mpos_all[stale - 1], mvel_all[stale - 1]
    out = []
    for i, (f, vt, s, _w) in enumerate(zip(flights, types, seeds, worlds)):
        name = f.uav_id or f"uav{i + 1}"
        m = f.mission
        meta = dict(
            uav_id=name,
            uav_type=vt.name,
            source="sim",
            mass_kg=vt.mass_kg,
            payload_kg=f.payload_kg,
            battery=Battery(vt.battery.cells, vt.battery.capacity_mah),
            origin=home.as_dict(),
            commanded=Commanded(
                m.speed_mps if m.speed_mps is not None else vt.limits.speed_h_mps,
                [list(map(float, p)) for p in m.waypoints],
                m.hold_s,
            ),
        )
        common = {
            "seed": s,
            "air_density": f.air_density,
            "wind": asdict(f.wind),
            "gps": asdict(f.gps),
            "estimate": asdict(f.estimate),
            "overrides": dict(f.overrides),
            "dt": dt,
            "pair": name,
        }
        measured = FlightRecord(
            _columns(traj, i, mpos_all[:, i], mvel_all[:, i]),
            RecordMeta(
                **meta,
                notes="couav offline simulation: GPS-measured position",
                extra={**common, "position": "gps"},
            ),
            name,
        )
        tcols = _columns(traj, i, traj.position[:, i], traj.velocity[:, i])
        tcols.update(
            airspeed=traj.airspeed()[:, i], wind_x=traj.wind[:, i, 0], wind_y=traj.wind[:, i, 1]
        )
        truth = FlightRecord(
            tcols,
            RecordMeta(
                **meta,
                notes="couav offline simulation: true position",
                extra={**common, "position": "true"},
            ),
            f"{name}.truth",
        )
        out.append(
            SimFlight(
                measured,
                truth,
                traj.events[i],
                float(traj.energy_j[i]),
                _flight_time(traj, i),
                s,
                est_all[:, i].copy(),
            )
        )
    return out


def fly_routes(
    routes: Sequence[UAVRoute],
    seed: int = 0,
    dt: float = 0.1,
    rule: AgentRule | None = None,
    home: GeoPoint = DEFAULT_HOME,
    wind: WindSpec | None = None,
) -> list[SimFlight]:
    """A plan's or a task's routes (``couav.energy.feasibility``) flown in the simulated world as
    couav's agents fly them, step barriers included: what flying the task through ``couav sim``
    and the agents would record, without MAVLink, in a fraction of the time. The flight ends when
    every UAV has landed (at most 3x the routes' flying time, plus 10 minutes)."""
    missions = route_missions(routes)
    specs = [
        FlightSpec(
            mission=m,
            vehicle=r.vehicle_type,
            uav_id=r.uav_id,
            payload_kg=r.payload_kg,
            start=tuple(r.start) if r.start is not None else (0.0, 0.0, 0.0),
            wind=wind or WindSpec(),
        )
        for r, m in zip(routes, missions)
    ]
    speed = max(0.5, min((r.speed_mps or 1.0) for r in routes))
    longest = max(_route_length(r) for r in routes) / speed
    return simulate(
        specs,
        seed=seed,
        dt=dt,
        max_time_s=min(3.0 * longest + 600.0, 36_000.0),
        home=home,
        navigator=route_navigator(routes, rule),
    )


def _route_length(r: UAVRoute) -> float:
    pts = np.asarray([r.start or [0.0, 0.0, 0.0], *r.waypoints], float)
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) + sum(r.hold_s or [])


__all__ = ["FlightSpec", "SimFlight", "fly_routes", "simulate"]
