"""Measured-like flights with one hidden effect, for testing a diagnosis against a known truth.

The truth flies with the shared flight model at 10 Hz with one effect switched on (random
parameters) on top of the diagnosis baseline; the "measurement" adds what real sensors add: power
and voltage noise, a slow drift of the current sensor, GPS fixes at 5 Hz with a few centimetres of
noise (metres when the hidden effect is ``gps_noise``), random hover efficiency per flight (packs
and props differ by a percent), and gusts. Flight conditions are random: waypoint counts, headings,
leg lengths, climbs, speeds and holds. The diagnosis gets only the records.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from couav.energy.calibration.effects import CAUSES, RHO0, Effects
from couav.energy.model import Mission, VehicleType, load_vehicle_type
from couav.energy.model.fly import fly
from couav.records import Battery, Commanded, FlightRecord, RecordMeta

EFFECTS = CAUSES + ("none",)


@dataclass
class Truth:
    effect: str
    effects: Effects
    params: dict  # the hidden parameters, in the units the diagnosis reports
    flights: list[dict] = field(default_factory=list)


def _truth_effect(effect: str, rng: np.random.Generator, veh: VehicleType) -> tuple[Effects, dict]:
    e = Effects()
    if effect == "wind":
        speed, toward = rng.uniform(4.0, 9.0), rng.uniform(0, 360)
        e = e.replace(
            wind_e=speed * np.sin(np.radians(toward)), wind_n=speed * np.cos(np.radians(toward))
        )
        return e, {"speed_mps": speed, "toward_deg": toward}
    if effect == "payload":
        return e.replace(payload_factor=1.0), {"payload_factor": 1.0}
    if effect == "acceleration":
        k = rng.uniform(3.0, 8.0)
        return e.replace(accel_factor=k), {"accel_factor": k}
    if effect == "climb":
        k = rng.uniform(1.5, 3.0)
        return e.replace(climb_factor=k), {"climb_factor": k}
    if effect == "speed":
        cda = veh.rotor.drag_area_m2 * rng.uniform(4.0, 8.0)
        return e.replace(drag_area_m2=cda), {"drag_area_m2": cda}
    if effect == "air_density":
        return e.replace(density_exponent=1.0), {"density_exponent": 1.0}
    if effect == "battery_sag":
        r = rng.uniform(0.06, 0.2)
        return e.replace(resistance_ohm=r), {"resistance_ohm": r}
    if effect == "gps_noise":
        s = rng.uniform(0.6, 2.0)
        return e.replace(gps_sigma_m=s), {"sigma_m": s}
    return e, {}


def _random_mission(rng: np.random.Generator, effect: str) -> tuple[Mission, list[float]]:
    n = int(rng.integers(3, 9))
    heading = rng.uniform(0, 2 * np.pi)
    pts, p = [], np.zeros(2)
    alt = rng.uniform(5, 20)
    for _ in range(n):
        heading += rng.uniform(-2.2, 2.2)
        leg = rng.uniform(20, 90)
        p = p + leg * np.array([np.sin(heading), np.cos(heading)])
        if effect == "climb" or rng.random() < 0.3:
            alt = float(
                np.clip(
                    alt + rng.uniform(-25, 25) if effect == "climb" else rng.uniform(-10, 10), 4, 50
                )
            )
        pts.append([float(p[0]), float(p[1]), alt])
    speed = float(rng.uniform(3.0, 6.5))
    holds = [float(h) for h in rng.uniform(0, 3, n)]
    return Mission(pts, speed_mps=speed, hold_s=holds, land=True), holds


def _gauss_markov(rng: np.random.Generator, t: np.ndarray, sigma: float, tau: float) -> np.ndarray:
    out = np.empty((len(t), 2))
    x = rng.normal(0, sigma, 2)
    for k in range(len(t)):
        if k:
            a = np.exp(-(t[k] - t[k - 1]) / tau)
            x = a * x + np.sqrt(1 - a * a) * sigma * rng.normal(0, 1, 2)
        out[k] = x
    return out


def generate(
    effect: str, seed: int, flights: int = 6, vehicle: str = "quad-3s", dt: float = 0.1
) -> tuple[list[FlightRecord], Truth]:
    """``flights`` measured-like records with ``effect`` hidden (``none``: nothing hidden)."""
    if effect not in EFFECTS:
        raise ValueError(f"unknown effect {effect!r}; one of {EFFECTS}")
    rng = np.random.default_rng(seed)
    base = load_vehicle_type(vehicle)
    truth_e, params = _truth_effect(effect, rng, base)
    fm0 = base.rotor.figure_of_merit * rng.uniform(
        0.9, 1.1
    )  # the type's nominal is off, as in life
    truth = Truth(effect, truth_e.replace(figure_of_merit=fm0), params)
    records = []
    for k in range(flights):
        mission, holds = _random_mission(rng, effect)
        payload = float(rng.uniform(0.0, 0.6)) if effect == "payload" else 0.0
        rho = float(rng.uniform(0.95, 1.25)) if effect == "air_density" else RHO0
        fm = fm0 * rng.normal(1.0, 0.003)
        e = truth.effects.replace(figure_of_merit=fm)
        veh = e.vehicle(base)
        rho_used = RHO0 * (rho / RHO0) ** e.density_exponent
        gust_amp = 0.5 if effect == "wind" else 0.0

        wind_fn = None
        if gust_amp:
            phase = rng.uniform(0, 2 * np.pi, 2)

            def wind_fn(
                t, pos, _w=e.wind_enu, _ph=phase, _amp=gust_amp
            ):  # steady wind with a slow gust
                g = _amp * np.array([np.sin(0.2 * t + _ph[0]), np.sin(0.13 * t + _ph[1]), 0.0])
                return np.broadcast_to(_w + g, pos.shape).copy()

        tr = fly(
            [veh],
            [mission],
            dt=dt,
            payload_kg=payload,
            air_density=rho_used,
            wind=wind_fn if wind_fn is not None else e.wind_enu,
            record_every=2,
            max_time_s=1800,
        )
        end = tr.end_s[0]
        keep = tr.t <= end + 1e-9
        t = tr.t[keep]
        pos = tr.position[keep, 0].copy()
        vel = tr.velocity[keep, 0].copy()
        if effect == "gps_noise":
            pos[:, :2] += rng.normal(0, e.gps_sigma_m, (len(t), 2))
        else:  # a good GPS: slow wander (Gauss-Markov, 0.3 m, 3000 s) and millimetres of jitter
            pos[:, :2] += _gauss_markov(rng, t, 0.3, 3000.0) + rng.normal(0, 0.002, (len(t), 2))
        pos[:, 2] += rng.normal(0, 0.05, len(t))
        vel += rng.normal(0, 0.05, vel.shape)
        drift = 1.0 + 0.005 * np.sin(2 * np.pi * t / rng.uniform(60, 200) + rng.uniform(0, 6.3))
        v_true = tr.voltage[keep, 0]
        i_true = tr.current[keep, 0]
        volt = v_true + rng.normal(0, 0.02, len(t))
        curr = i_true * drift * (1 + rng.normal(0, 0.02, len(t)))
        cols = {
            "t": t,
            "x": pos[:, 0],
            "y": pos[:, 1],
            "z": pos[:, 2],
            "vx": vel[:, 0],
            "vy": vel[:, 1],
            "vz": vel[:, 2],
            "voltage": volt,
            "current": curr,
            "tx": tr.target[keep, 0, 0],
            "ty": tr.target[keep, 0, 1],
            "tz": tr.target[keep, 0, 2],
        }
        meta = RecordMeta(
            uav_id=f"uav{k}",
            uav_type=vehicle,
            source="sim",
            mass_kg=base.mass_kg,
            payload_kg=payload,
            battery=Battery(base.battery.cells, base.battery.capacity_mah),
            commanded=Commanded(
                mission.speed_mps, [[0.0, 0.0, 0.0]] + mission.waypoints, [0.0] + holds
            ),
            notes=f"synthetic flight, seed {seed}, hidden effect hidden from the diagnosis",
        )
        meta.extra["air_density_kgm3"] = rho
        records.append(FlightRecord(cols, meta, f"s{seed}-f{k}"))
        truth.flights.append(
            {
                "energy_j": float(tr.energy_j[0]),
                "payload_kg": payload,
                "air_density": rho,
                "time_s": float(end),
            }
        )
    return records, truth


# --- scoring a diagnosis against the truth --------------------------------------------------------

REL_TOL = 0.20  # parameters within 20 %
ANGLE_TOL_DEG = 20.0  # directions within 20 degrees
# the channel on which each effect's gain is measured: its energy, except where the effect does not
# change the energy drawn (internal resistance changes the charge; GPS noise only the measured
# distance)
GAIN_CHANNEL = {"battery_sag": "charge", "gps_noise": "distance"}


def score(diagnosis, truth: Truth) -> dict:
    """Did the diagnosis name the hidden effect, recover its parameters and gain at least 2x?"""
    names = [c.name for c in diagnosis.causes]
    hidden = truth.effect
    if hidden == "none":
        named_ok = names == []
        false = bool(names)
        params_ok = named_ok
        gain = diagnosis.gain_by_channel.get("energy", float("nan"))
        gain_ok = True
    else:
        named_ok = bool(names) and names[0] == hidden
        false = any(n != hidden for n in names)
        params_ok = False
        if hidden in names:
            got = next(c for c in diagnosis.causes if c.name == hidden).params
            params_ok = all(_close(k, got.get(k), v) for k, v in truth.params.items())
        gain = diagnosis.gain_by_channel.get(GAIN_CHANNEL.get(hidden, "energy"), float("nan"))
        gain_ok = bool(gain >= 2.0)
    return {
        "effect": hidden,
        "named": names,
        "named_correctly": named_ok,
        "false_discovery": false,
        "params_ok": params_ok,
        "gain": gain,
        "gain_ok": gain_ok,
        "truth": truth.params,
        "estimated": {c.name: c.params for c in diagnosis.causes},
    }


def _close(key: str, got, want: float) -> bool:
    if got is None:
        return False
    if key.endswith("_deg"):
        return abs((float(got) - want + 180) % 360 - 180) <= ANGLE_TOL_DEG
    return abs(float(got) - want) <= REL_TOL * abs(want)
