"""Flights with one hidden effect, flown by the independent rotorcraft, written as flight records.

Every trial draws its effect's size, its flights (waypoints, speeds, holds, payloads) and the
airframe's spread from its seed, at field size. The diagnosis gets only the files: the records
(``NAME.csv`` + ``NAME.json``, flight-record v1 exactly) and the vehicle-type JSON of the spec
sheet; the truth stays here.

Effects: the diagnosis' vocabulary (power: ``wind``, ``payload``, ``climb``, ``battery_sag``,
``gps_noise``; motion: ``cruise_speed``, ``horizontal_accel``, ``vertical_speed``, ``landing``,
``dwell``, ``waypoint_stops``), ``none``, and ``motor_wear`` (outside the vocabulary: the motors'
efficiency falls over each flight, which no cause describes). ``corner_speed`` is hidden on a
survey of the quad (its path only as dense points along the flown track, flown through): the
corners turned at 0.8-1.0 of the acceleration limit sideways, not couav's 0.5. ``commercial`` is the
issue's new user: a 6S quadrotor at 4-12 m/s commanded, payload 0-0.5 kg in each record's metadata,
its commanded path only as dense points along the flown track, and a vehicle type written from a
spec sheet.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .rotorcraft import DT, Airframe, Motion, discharge, fly_path, power_along

VOCABULARY = (
    "wind",
    "payload",
    "climb",
    "battery_sag",
    "gps_noise",
    "cruise_speed",
    "horizontal_accel",
    "vertical_speed",
    "landing",
    "dwell",
    "waypoint_stops",
)
EFFECTS = ("none",) + VOCABULARY + ("motor_wear",)
# effects hidden on a survey (a dense flown-track path flown through, no holds), kept out of
# EFFECTS so the seeds the bench draws for the others stay as they were
SURVEY_EFFECTS = ("corner_speed",)
OUT_OF_VOCABULARY = ("motor_wear",)
FIX_DT = 0.2  # s: GPS and battery rows at 5 Hz

# the spec sheet of the shipped quad-3s, as the truth's airframe and motion are built from it
QUAD_SPEC = {
    "mass_kg": 1.45,
    "cells": 3,
    "capacity_mah": 5200.0,
    "resistance_ohm": 0.08,
    "accel_h": 1.0,
    "accel_z": 1.0,
    "speed_up": 2.5,
    "speed_down": 1.5,
    "land_speed": 0.5,  # below land_alt_low
    "land_speed_high": 1.5,  # above it: a two-stage landing, as ArduCopter and PX4 land
    "land_alt_low": 10.0,
}


@dataclass
class Truth:
    effect: str
    params: dict  # the hidden parameters, in the units the diagnosis reports
    vehicle_type: str | Path  # what the diagnosis is told the vehicle is
    flights: list[dict] = field(default_factory=list)


# the vehicle type a user writes from the commercial quad's spec sheet (documented in
# docs/energy.md): the diagnosis is handed this file
COMMERCIAL_SPEC = (
    Path(__file__).resolve().parents[3] / "examples" / "vehicles" / "commercial-6s.json"
)


def _hidden(effect: str, rng: np.random.Generator) -> tuple[dict, dict]:
    """(changes to the truth, parameters as the diagnosis reports them)."""
    if effect == "wind":
        speed, toward = rng.uniform(2.5, 5.0), rng.uniform(0.0, 360.0)
        return {"wind": (speed, toward)}, {"speed_mps": speed, "toward_deg": toward}
    if effect == "payload":
        return {"payload": True}, {}
    if effect == "climb":  # hills, climbed by a rotor that climbs at 1.6-2.2 x W Vz
        k = rng.uniform(1.6, 2.2)
        return {"climbs": True, "climb_cost": k}, {"power_per_mps_climb_w": k * 1.45 * 9.81 / 0.74}
    if effect == "battery_sag":
        r = QUAD_SPEC["resistance_ohm"] * rng.uniform(2.0, 3.0)
        return {"resistance_ohm": r}, {"resistance_ohm": r}
    if effect == "gps_noise":
        s = rng.uniform(0.4, 1.0)
        return {"gps_sigma_m": s}, {"sigma_m": s}
    if effect == "cruise_speed":
        f = rng.uniform(0.75, 0.88)
        return {"motion": {"cruise_factor": f}}, {"cruise_speed_factor": f}
    if effect == "horizontal_accel":
        a = rng.uniform(2.0, 3.5)
        return {"motion": {"accel_h": a}}, {"accel_h_mps2": a}
    if effect == "vertical_speed":  # a slow climber: take-offs and climbs
        up = rng.uniform(1.0, 1.6)
        return {"motion": {"speed_up": up, "takeoff_speed": up}}, {"speed_up_mps": up}
    if effect == "landing":  # a fast lander: one stage, all the way down
        v = rng.uniform(1.2, 1.8)
        return (
            {"motion": {"land_speed_high": v, "land_speed_low": v, "land_alt_low": 0.0}},
            {"land_speed_high_mps": v},
        )
    if effect == "dwell":
        d = rng.uniform(2.0, 5.0)
        return {"motion": {"dwell_s": d}}, {"dwell_s": d}
    if effect == "waypoint_stops":
        return {"motion": {"pass_through": False}}, {"pass_through": False}
    if effect == "corner_speed":  # turns at 0.8-1.0 of the acceleration limit sideways
        f = rng.uniform(0.8, 1.0)
        return {"motion": {"corner_factor": f}}, {"corner_accel_factor": f}
    if effect == "motor_wear":
        w = rng.uniform(0.12, 0.18)
        return {"wear_per_600s": w}, {}
    return {}, {}


def _mission(rng: np.random.Generator, climbs: bool, n=(3, 8), legs=(30.0, 110.0)):
    k = int(rng.integers(n[0], n[1]))
    heading = rng.uniform(0, 2 * np.pi)
    p = np.zeros(2)
    alt = float(rng.uniform(10, 25))
    pts, holds = [], []
    for j in range(k):
        heading += rng.choice([-1, 1]) * rng.uniform(0.5, 2.6)
        p = p + rng.uniform(*legs) * np.array([np.sin(heading), np.cos(heading)])
        if climbs:  # over hills: tens of metres up, then down, leg after leg
            alt = float(np.clip(alt + (1 if j % 2 == 0 else -1) * rng.uniform(20, 50), 8, 120))
        pts.append([float(p[0]), float(p[1]), alt])
        holds.append(float(rng.uniform(0.5, 3.0)) if rng.random() < 0.4 else 0.0)
    return np.array(pts), np.array(holds)


def _gusts(rng, t, mean):
    ph = rng.uniform(0, 2 * np.pi, 2)
    g = 0.5 * np.column_stack(
        [np.sin(0.21 * t + ph[0]), np.sin(0.13 * t + ph[1]), np.zeros(len(t))]
    )
    return mean[None, :] + g


def _dense_track(pos: np.ndarray, airborne: np.ndarray, spacing=2.0) -> list[list[float]]:
    """Points every ``spacing`` m along the flown (true) track while airborne."""
    p = pos[airborne]
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(step)])
    at = np.arange(0.0, s[-1], spacing)
    out = np.column_stack([np.interp(at, s, p[:, j]) for j in range(3)])
    out = np.vstack([out, p[-1]])
    return [[round(float(v), 3) for v in q] for q in out]


def write_record(path: Path, cols: dict, meta: dict) -> Path:
    """``path``.csv and ``path``.json per the flight-record spec (written here, not by couav)."""
    names = list(cols)
    n = len(cols["t"])
    with open(path.with_suffix(".csv"), "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(names)
        for i in range(n):
            w.writerow([f"{float(cols[c][i]):.4f}" for c in names])
    path.with_suffix(".json").write_text(json.dumps(meta, indent=1), encoding="utf-8")
    return path.with_suffix(".csv")


def generate(
    effect: str,
    seed: int,
    out_dir: Path,
    flights: int = 6,
    minutes: float | None = None,
) -> tuple[list[Path], Truth]:
    """Write ``flights`` records with ``effect`` hidden into ``out_dir``; returns their CSV paths
    and the truth. ``minutes``: make each flight about that long (more waypoints)."""
    known = EFFECTS + SURVEY_EFFECTS + ("commercial",)
    if effect not in known:
        raise ValueError(f"unknown effect {effect!r}; one of {known}")
    rng = np.random.default_rng(seed)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    commercial = effect == "commercial"
    survey = commercial or effect in SURVEY_EFFECTS
    changes, params = _hidden(effect, rng)
    if commercial:
        vtype: str | Path = COMMERCIAL_SPEC
        af = Airframe(
            mass_kg=3.6,
            rotor_radius_m=0.19,
            tip_speed_mps=125.0,
            cells=6,
            capacity_mah=10000.0,
            resistance_ohm=0.05,
            efficiency=rng.uniform(0.70, 0.78),
            fuselage_drag_ratio=1.6,
            avionics_w=8.0,
            idle_w=15.0,
        )
        # how the maker's autopilot flies, unlike the spec sheet's and couav's defaults
        motion = Motion(
            cruise_factor=rng.uniform(0.9, 0.97),
            accel_h=rng.uniform(2.5, 3.5),
            accel_z=1.5,
            speed_up=3.0,
            takeoff_speed=rng.uniform(2.0, 3.0),
            speed_down=2.0,
            land_speed_high=rng.uniform(1.5, 2.2),
            land_speed_low=0.6,
            land_alt_low=5.0,
            dwell_s=rng.uniform(0.5, 1.5),
            corner_factor=0.8,
        )
        params = {
            "cruise_speed_factor": motion.cruise_factor,
            "accel_h_mps2": motion.accel_h,
            "dwell_s": motion.dwell_s,
        }
    else:
        vtype = "quad-3s"
        s = QUAD_SPEC
        af = Airframe(
            mass_kg=s["mass_kg"],
            cells=s["cells"],
            capacity_mah=s["capacity_mah"],
            resistance_ohm=changes.get("resistance_ohm", s["resistance_ohm"]),
            efficiency=0.74 * rng.uniform(0.95, 1.05),  # the type's nominal is off, as in life
            wear_per_600s=changes.get("wear_per_600s", 0.0),
            climb_cost=changes.get("climb_cost", 1.0),
        )
        motion = Motion(
            accel_h=s["accel_h"],
            accel_z=s["accel_z"],
            speed_up=s["speed_up"],
            takeoff_speed=s["speed_up"],
            speed_down=s["speed_down"],
            land_speed_high=s["land_speed_high"],
            land_speed_low=s["land_speed"],
            land_alt_low=s["land_alt_low"],
        )
        motion = replace(motion, **changes.get("motion", {}))
    truth = Truth(effect, params, vtype)
    wind_mean = np.zeros(3)
    if "wind" in changes:
        sp, tw = changes["wind"]
        wind_mean = np.array([sp * np.sin(np.radians(tw)), sp * np.cos(np.radians(tw)), 0.0])
    gps_sigma = changes.get("gps_sigma_m", 0.03)
    paths = []
    for k in range(flights):
        if minutes:
            n_wp = max(3, int(minutes * 60 / 25))
            wps, holds = _mission(rng, False, n=(n_wp, n_wp + 1), legs=(40.0, 120.0))
        elif survey:  # a survey mission: flown through, no holds
            wps, _ = _mission(rng, False, n=(4, 9), legs=(60.0, 200.0) if commercial else (40, 110))
            holds = np.zeros(len(wps))
        else:
            # climbs on some flights only: a hover calibration cannot absorb what differs
            climbs = bool(changes.get("climbs")) and k % 2 == 0
            wps, holds = _mission(rng, climbs)
        speed = float(rng.uniform(4.0, 12.0) if commercial else rng.uniform(3.5, 8.0))
        payload = float(rng.uniform(0.0, 0.5)) if (commercial or changes.get("payload")) else 0.0
        fl = fly_path(wps, holds, speed, motion)
        n = len(fl.t)
        wind = _gusts(rng, fl.t, wind_mean) if "wind" in changes else np.zeros((n, 3))
        eff_scale = rng.normal(1.0, 0.004)  # packs and props differ by a fraction of a percent
        p_true = power_along(af, fl, af.mass_kg + payload, wind, efficiency_scale=eff_scale)
        start_used = float(rng.uniform(0.0, 0.12))  # not every pack is full
        v_true, i_true = discharge(af, p_true, start_used)
        # sensors, at 5 Hz
        every = int(round(FIX_DT / DT))
        idx = np.arange(0, n, every)
        t = fl.t[idx]
        pos = fl.pos[idx].copy()
        pos[:, :2] += rng.normal(0.0, gps_sigma, (len(idx), 2))
        pos[:, 2] += rng.normal(0.0, 0.08, len(idx))
        vel = fl.vel[idx] + rng.normal(0.0, 0.05, (len(idx), 3))
        gain = rng.normal(1.0, 0.01)
        curr = i_true[idx] * gain * (1 + rng.normal(0.0, 0.02, len(idx)))
        volt = v_true[idx] + rng.normal(0.0, 0.02, len(idx))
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
        }
        if survey:
            waypoints = _dense_track(fl.pos, fl.airborne)
            hold_s = None
        else:
            waypoints = [[0.0, 0.0, 0.0]] + [[float(v) for v in w] for w in wps]
            hold_s = [0.0] + [float(h) for h in holds]
        cmd = {"speed_mps": speed, "waypoints": waypoints}
        if hold_s is not None:
            cmd["hold_s"] = hold_s
        meta = {
            "version": 1,
            "uav_id": f"uav{k + 1}",
            "uav_type": "commercial-6s" if commercial else "quad-3s",
            "source": "sim",
            "mass_kg": af.mass_kg,
            "payload_kg": payload,
            "battery": {"cells": af.cells, "capacity_mah": af.capacity_mah},
            "origin": {"lat": 31.887, "lon": 117.25, "alt": 30.0},
            "commanded": cmd,
            "notes": f"independent rotorcraft, seed {seed}, hidden effect not said",
        }
        name = f"s{seed}-{effect}-f{k + 1}"
        paths.append(write_record(out_dir / name, cols, meta))
        air = fl.airborne
        truth.flights.append(
            {
                "name": name,
                "energy_j": float(np.sum(p_true[air]) * DT),
                "time_s": float(np.sum(air) * DT),
                "payload_kg": payload,
                "speed_mps": speed,
            }
        )
    return paths, truth


# --- scoring a diagnosis against the truth --------------------------------------------------------

# the tolerance each reported parameter is held to (relative, or degrees for directions)
TOLERANCE = {
    "speed_mps": 0.25,
    "toward_deg": 25.0,
    "resistance_ohm": 0.25,
    "sigma_m": 0.30,
    "cruise_speed_factor": 0.06,
    "accel_h_mps2": 0.30,
    "speed_up_mps": 0.20,
    "speed_down_mps": 0.20,
    "land_speed_high_mps": 0.25,
    # the diagnosis measures a dwell as the flying time missed per stop: it also takes the rest
    # of what its re-simulation misses (take-off and landing transitions), a few stops per flight
    "dwell_s": 0.50,
    "power_per_mps_climb_w": 0.30,
    "corner_accel_factor": 0.30,
}


def score(diagnosis: dict, truth: Truth) -> dict:
    """Named correctly (the hidden effect first, parameters within TOLERANCE), false causes, the
    extended model's held-out energy error. ``diagnosis``: the ``--json`` document."""
    names = [c["name"] for c in diagnosis["causes"]]
    hidden = truth.effect
    if hidden in ("none",) + OUT_OF_VOCABULARY:
        named_ok = not names
        false = list(names)
        params_ok = named_ok
    elif hidden == "commercial":
        named_ok = True
        false = []
        params_ok = True
    else:
        named_ok = hidden in names
        false = [n for n in names if n != hidden]
        got = next((c["params"] for c in diagnosis["causes"] if c["name"] == hidden), {})
        params_ok = named_ok and all(_close(k, got.get(k), v) for k, v in truth.params.items())
    return {
        "effect": hidden,
        "named": names,
        "named_correctly": bool(named_ok and params_ok),
        "false_causes": false,
        "extended_energy_pct": diagnosis["extended"]["energy_error_pct"],
        "baseline_energy_pct": diagnosis["baseline"]["energy_error_pct"],
        "truth": truth.params,
        "estimated": {c["name"]: c["params"] for c in diagnosis["causes"]},
    }


def _close(key: str, got, want) -> bool:
    if isinstance(want, bool):
        return got == want
    if got is None:
        return False
    tol = TOLERANCE.get(key, 0.25)
    if key.endswith("_deg"):
        return abs((float(got) - want + 180) % 360 - 180) <= tol
    return math.isfinite(float(got)) and abs(float(got) - want) <= tol * abs(want)


def records(effect: str, seed: int, out_dir: Path, flights: int = 6):
    """:func:`generate`, read back with couav's reader: (records, truth)."""
    from couav.records import read_record

    paths, truth = generate(effect, seed, out_dir, flights=flights)
    return [read_record(p) for p in paths], truth
