"""Re-simulate a commanded path with the shared flight model (the simulator's offline mode, no
noise).

The diagnosis and the physics model call this to fly what a measured flight was *asked* to fly,
with given effects (steady wind, payload, air density, vehicle parameters), and compare.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from couav.energy.calibration.effects import RHO0, Effects, flight_conditions, measured_wind
from couav.energy.model import VehicleType, WaypointMission
from couav.energy.model.fly import fly
from couav.energy.model.leash import (
    LeashNavigator,
    arducopter_overrides,
    leash_navigator,
    wpnav_overrides,
)
from couav.energy.model.navigator import FleetNavigator
from couav.errors import ValidationError
from couav.records import Commanded, FlightRecord, RecordMeta

LAND_IN_PLACE_M = 2.0
DENSE_SPACING_M = 5.0  # commanded points closer than this (median) are a track, not waypoints
DENSE_MIN_POINTS = 20
DENSE_TOLERANCE_M = 1.5  # Douglas-Peucker tolerance that turns such a track into its corners


def mission_from_commanded(
    cmd: Commanded, start: np.ndarray | None = None
) -> tuple[WaypointMission, np.ndarray]:
    """A mission and a start point from a record's ``commanded``: the first points, when on the
    ground near the start, are where it took off; a last point on the ground is where it landed."""
    if cmd is None or not cmd.waypoints:
        raise ValidationError(
            "the record has no commanded path (metadata 'commanded', tx/ty/tz columns or "
            "autopilot targets): nothing to re-simulate",
            "commanded",
        )
    w = np.array(cmd.waypoints, float)
    if not cmd.hold_s and is_dense(w):
        # a path known only as points along the flown track: its corners are the waypoints
        from couav.energy.logs.common import simplify_3d

        w = simplify_3d(w, DENSE_TOLERANCE_M)
    holds = list(cmd.hold_s) if cmd.hold_s else [0.0] * len(w)
    if start is None:
        start = np.array([w[0, 0], w[0, 1], 0.0])
    while len(w) > 1 and w[0, 2] < 1.0 and np.hypot(*(w[0, :2] - start[:2])) < 5.0:
        w, holds = w[1:], holds[1:]  # on the ground where it took off
    land = True
    if len(w) > 1 and w[-1, 2] < 1.0:
        if np.hypot(*(w[-1, :2] - w[-2, :2])) < LAND_IN_PLACE_M:
            w, holds = (
                w[:-1],
                holds[:-1],
            )  # landed where it last stopped (a land mode drifts a little)
        else:
            w[-1, 2] = w[-2, 2]  # the landing point: fly there at the last height, then land
    w[:, 2] = np.maximum(w[:, 2], 1.0)
    holds = [float(h) if np.isfinite(h) else 0.0 for h in holds]
    return WaypointMission(w.tolist(), speed_mps=cmd.speed_mps, hold_s=holds, land=land), start


def is_dense(waypoints: np.ndarray) -> bool:
    """Points a few metres apart along a track (a path recorded as flown, not a plan's
    waypoints)."""
    if len(waypoints) < DENSE_MIN_POINTS:
        return False
    step = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    return bool(np.median(step) < DENSE_SPACING_M)


def commanded_of(record: FlightRecord) -> Commanded:
    """What ``record`` was asked to fly: its metadata's ``commanded``, else the targets of its
    tx/ty/tz columns; when neither describes the flight (a path that covers less than half of
    the distance flown, targets on a few rows only: a timed trajectory's offboard setpoints are
    not position targets), the flown track itself, with a warning."""
    flown = _track_length_m(record)
    cmd = None
    if record.meta.commanded is not None and record.meta.commanded.waypoints:
        cmd = record.meta.commanded
    elif all(c in record for c in ("tx", "ty", "tz")):
        from couav.energy.logs.common import reconstruct_waypoints

        tp = np.column_stack([record["tx"], record["ty"], record["tz"]])
        if np.all(np.isfinite(tp), axis=1).mean() >= TARGETS_COVER:
            wps, holds = reconstruct_waypoints(record.t, tp, position=record.local_position())
            cmd = Commanded(_commanded_speed(record), wps, holds)
    if cmd is not None and _path_length_m(cmd.waypoints) >= DESCRIBES * flown:
        return cmd
    track = _from_track(record)
    if track is None:
        if cmd is not None:
            return cmd
        raise ValidationError(
            f"{record.name}: no commanded path (metadata 'commanded' or tx/ty/tz columns): "
            "cannot re-simulate it",
            "commanded",
        )
    why = (
        f"its commanded path ({_path_length_m(cmd.waypoints):.0f} m) is not what it flew "
        f"({flown:.0f} m)"
        if cmd is not None
        else "it has no position targets on most rows"
    )
    warnings.warn(
        f"{record.name}: {why}; the re-simulation flies its flown track instead (stops and "
        "corners of the smoothed positions)",
        TrackWarning,
        stacklevel=1,
    )
    return track


class TrackWarning(UserWarning):
    """A record re-simulated along its flown track: what it was commanded is not in it."""


TARGETS_COVER = 0.5  # tx/ty/tz must be given on at least this share of the rows
DESCRIBES = 0.5  # a commanded path this much shorter than the track flown does not describe it
TRACK_SMOOTH_S = 1.0  # s: positions smoothed over this before a track is made a path
TRACK_STILL_MPS = 0.3  # slower than this for TRACK_STILL_S on the track: a stop
TRACK_STILL_S = 1.0


def _commanded_speed(record: FlightRecord) -> float | None:
    if "cmd_speed" in record and np.isfinite(record["cmd_speed"]).any():
        return float(np.nanmedian(record["cmd_speed"]))
    c = record.meta.commanded
    return c.speed_mps if c is not None else None


def _path_length_m(waypoints) -> float:
    w = np.asarray(waypoints, float)
    if len(w) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(w[:, :2], axis=0).T)))


def _smoothed_track(record: FlightRecord) -> tuple[np.ndarray, np.ndarray] | None:
    """The airborne positions on a 0.1 s grid, smoothed over TRACK_SMOOTH_S (GPS noise off)."""
    from couav.energy.metrics import airborne_interval

    p = record.local_position()
    ok = np.all(np.isfinite(p), axis=1)
    if ok.sum() < 10:
        return None
    t0, t1 = airborne_interval(record)
    tg = np.arange(t0, t1 + 1e-9, 0.1)
    if len(tg) < 10:
        return None
    P = np.column_stack([np.interp(tg, record.t[ok], p[ok, k]) for k in range(3)])
    n = int(round(TRACK_SMOOTH_S / 0.1))
    k = np.ones(n) / n
    pad = np.pad(P, ((n // 2, n - 1 - n // 2), (0, 0)), mode="edge")
    return tg, np.column_stack([np.convolve(pad[:, j], k, mode="valid") for j in range(3)])


def _track_length_m(record: FlightRecord) -> float:
    s = _smoothed_track(record)
    if s is None:
        return 0.0
    every = s[1][::20]  # every 2 s: what is left of the noise does not add up
    return _path_length_m(np.vstack([every, s[1][-1:]]))


def _from_track(record: FlightRecord) -> Commanded | None:
    """The flown track as a commanded path: where the vehicle stood still (stops, with the time it
    stood) and the corners of its smoothed track between them."""
    from couav.energy.logs.common import reconstruct_waypoints

    s = _smoothed_track(record)
    if s is None:
        return None
    tg, P = s
    wps, holds = reconstruct_waypoints(
        tg,
        P,
        tol_m=DENSE_TOLERANCE_M,
        still_mps=TRACK_STILL_MPS,
        min_still_s=TRACK_STILL_S,
        position=P,
    )
    if len(wps) < 2:
        return None
    return Commanded(_commanded_speed(record), wps, holds)


def start_of(record: FlightRecord) -> np.ndarray:
    p = record.local_position()
    ok = np.all(np.isfinite(p), axis=1)
    if not ok.any():
        raise ValidationError(f"{record.name}: no position in any row", "position")
    s = p[ok][0].copy()
    s[2] = 0.0
    return s


def resimulate(
    record: FlightRecord, base: VehicleType, effects: Effects, dt: float = 0.1, fix_dt: float = 0.2
) -> FlightRecord:
    """Fly ``record``'s commanded path with the model; the result is a flight record (source
    ``sim``)."""
    return resimulate_many([record], [base], [effects], dt, fix_dt)[0]


def resimulate_many(
    records: list[FlightRecord],
    bases: list[VehicleType],
    effects: list[Effects],
    dt: float = 0.1,
    fix_dt: float = 0.2,
) -> list[FlightRecord]:
    """:func:`resimulate` of many records at once: one fleet of the flight model flies them all
    (each with its own vehicle, effects, payload, air, wind and start charge), which costs about
    what one flight costs in Python overhead."""
    if not (len(records) == len(bases) == len(effects)):
        raise ValidationError("one vehicle type and one set of effects per record")
    setups = [_setup(r, b, e) for r, b, e in zip(records, bases, effects)]
    leashed = [k for k, s in enumerate(setups) if s["navigator"] is LeashNavigator]
    if not leashed:
        navigator = FleetNavigator
    elif len(leashed) == len(setups):
        navigator = LeashNavigator
    else:
        navigator = leash_navigator(leashed)
    longest = max(float(r.t[-1] - r.t[0]) for r in records)
    tr = fly(
        [s["vehicle"] for s in setups],
        [s["mission"] for s in setups],
        dt=dt,
        payload_kg=[s["payload"] for s in setups],
        air_density=[s["rho"] for s in setups],
        soc=[s["soc"] for s in setups],
        start=[s["start"] for s in setups],
        wind=np.array([s["wind"] for s in setups]),
        max_time_s=max(600.0, 4 * longest),
        record_every=max(1, int(round(fix_dt / dt))),
        navigator=navigator,
    )
    return [
        _record(tr, k, r, b, e, setups[k])
        for k, (r, b, e) in enumerate(zip(records, bases, effects))
    ]


def mission_of(record: FlightRecord) -> WaypointMission:
    """The mission a re-simulation of ``record`` flies (its commanded path, as flown)."""
    mission, _ = mission_from_commanded(commanded_of(record), start_of(record))
    return with_height_drift(mission, height_drift_m(record))


def _setup(record: FlightRecord, base: VehicleType, effects: Effects) -> dict:
    start = start_of(record)
    mission = mission_of(record)
    payload, rho_rec = flight_conditions(record)
    navigator, nav_overrides = autopilot_navigation(record)
    veh = effects.vehicle(base.with_overrides(nav_overrides) if nav_overrides else base)
    cap = record.meta.battery.capacity_mah if record.meta.battery else None
    if cap and cap != veh.battery.capacity_mah:
        veh = veh.with_overrides({"battery.capacity_mah": cap})
    if record.meta.mass_kg:
        veh = veh.with_overrides({"mass_kg": record.meta.mass_kg})
    return {
        "vehicle": veh,
        "mission": mission,
        "start": start.tolist(),
        "payload": effects.payload_factor * payload,
        "rho": RHO0 * (rho_rec / RHO0) ** effects.density_exponent,
        "soc": start_soc(record, veh),
        "navigator": navigator,
        # the wind the record measured (its attitude, logs/wind.py), and any the effects add
        "wind": measured_wind(record) + effects.wind_enu,
    }


def _record(tr, k: int, record: FlightRecord, base: VehicleType, effects: Effects, setup: dict):
    power = tr.power_w[:, k]
    if effects.loss_ohm > 0:  # the loss behind the sensor (no hook in the flight model yet)
        from couav.energy.calibration.effects import with_loss

        power = np.where(
            tr.armed[:, k], with_loss(power, tr.voltage[:, k], effects.loss_ohm), power
        )
    cols = {
        "t": tr.t,
        "x": tr.position[:, k, 0],
        "y": tr.position[:, k, 1],
        "z": tr.position[:, k, 2],
        "vx": tr.velocity[:, k, 0],
        "vy": tr.velocity[:, k, 1],
        "vz": tr.velocity[:, k, 2],
        "voltage": tr.voltage[:, k],
        "current": tr.current[:, k],
        "power": power,
        "tx": tr.target[:, k, 0],
        "ty": tr.target[:, k, 1],
        "tz": tr.target[:, k, 2],
        "armed": tr.armed[:, k].astype(float),
    }
    keep = cols["t"] <= tr.end_s[k] + 1e-9
    fix_s = float(np.median(np.diff(tr.t))) if len(tr.t) > 1 else 0.2
    cols = on_the_ground({c: v[keep] for c, v in cols.items()}, setup["vehicle"], fix_s)
    meta = RecordMeta(
        uav_id=record.meta.uav_id,
        uav_type=base.name,
        source="sim",
        mass_kg=setup["vehicle"].mass_kg,
        payload_kg=setup["payload"],
        origin=record.meta.origin,
        commanded=commanded_of(record),
        notes=f"re-simulation of {record.name}",
    )
    return FlightRecord(cols, meta, f"{record.name}.sim")


GROUND_S = 2.0  # armed on the ground before take-off and after touch-down, as a log has it


def on_the_ground(cols: dict, veh: VehicleType, fix_s: float, seconds: float = GROUND_S) -> dict:
    """The re-simulated rows with the vehicle standing armed at its start and at its touch-down
    for ``seconds`` each (idle power), as a log records it between arming and take-off and between
    touch-down and disarming.

    Without them a record that starts at take-off and ends at touch-down has hardly a row on the
    ground, and :func:`~couav.energy.metrics.airborne_interval` finds its ground (the lowest 2 % of
    each third) 0.3-0.5 m up: the landing was cut a second early and the take-off late, against a
    log whose ground it finds right."""
    n = max(1, int(round(seconds / fix_s)))
    idle = veh.rotor.avionics_w + veh.rotor.idle_w
    out = {}
    for c, v in cols.items():
        a, b = np.repeat(v[:1], n), np.repeat(v[-1:], n)
        if c in ("vx", "vy", "vz"):
            a, b = np.zeros(n), np.zeros(n)
        elif c == "power":
            a, b = np.full(n, idle), np.full(n, idle)
        elif c == "current":
            a = np.full(n, idle) / np.maximum(cols["voltage"][:1], 1.0)
            b = np.full(n, idle) / np.maximum(cols["voltage"][-1:], 1.0)
        elif c in ("tx", "ty", "tz"):
            a, b = np.full(n, np.nan), np.full(n, np.nan)
        elif c == "armed":
            a, b = np.ones(n), np.ones(n)
        out[c] = np.concatenate([a, v, b])
    step = np.arange(1, n + 1) * fix_s
    t = cols["t"]
    out["t"] = np.concatenate([t[0] - step[::-1], t, t[-1] + step])
    out["t"] -= out["t"][0]
    return out


def autopilot_navigation(record: FlightRecord) -> tuple[type[FleetNavigator], dict]:
    """How the record's autopilot flew between waypoints: the navigator, and the vehicle-type
    overrides its logged navigation parameters give (acceleration limits, climb and descent speeds,
    radius)."""
    ap = record.meta.extra.get("autopilot") if isinstance(record.meta.extra, dict) else None
    if not isinstance(ap, dict):
        return FleetNavigator, {}
    params = ap.get("params") or {}
    if ap.get("navigation") == "leash":
        return LeashNavigator, arducopter_overrides(params)
    return FleetNavigator, wpnav_overrides(params)


def height_drift_m(record: FlightRecord) -> float:
    """How much lower the ground reads at landing than at take-off, m (a barometer's drift over a
    flight).

    The autopilot holds its commanded heights in its drifting frame, so a flight whose ground reads
    1 m low at the end was flying 1 m higher than commanded by then, and lands from that height."""
    z = record.local_position()[:, 2]
    idx = np.flatnonzero(np.isfinite(z))
    if len(idx) < 6:
        return 0.0
    third = len(idx) // 3
    return float(np.percentile(z[idx[-third:]], 2) - np.percentile(z[idx[:third]], 2))


def with_height_drift(mission: WaypointMission, drift_m: float) -> WaypointMission:
    """The mission flown at the true heights of a frame that drifted by ``drift_m`` over it
    (linearly)."""
    if abs(drift_m) < 0.2 or len(mission.waypoints) < 2:
        return mission
    w = np.array(mission.waypoints, float)
    w[:, 2] = np.maximum(w[:, 2] - drift_m * np.linspace(0.0, 1.0, len(w)), 1.0)
    return replace(mission, waypoints=w.tolist())


def start_soc(record: FlightRecord, veh: VehicleType) -> float:
    """State of charge at take-off from the pack's resting voltage in the first seconds (full when
    unknown)."""
    from couav.energy.model.battery import ocv_of

    if "voltage" not in record:
        return 1.0
    v = record["voltage"]
    first = v[(record.t - record.t[0]) < 3.0]
    first = first[np.isfinite(first)]
    if len(first) == 0:
        return 1.0
    grid = np.linspace(0.0, 1.0, 201)
    return float(
        np.clip(np.interp(float(np.max(first)), ocv_of(veh.battery, grid), grid), 0.02, 1.0)
    )
