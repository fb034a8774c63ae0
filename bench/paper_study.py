"""The paper's own series (``shared/data/couav-paper``) run through the paper's model and read
for what they say about the paper's simulator: distance short, power climbing, time bending."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from couav.energy.estimators.paper import PaperModel


@dataclass
class Series:
    t: np.ndarray
    distance_m: np.ndarray
    energy_j: np.ndarray


def load_single_task(path: str | Path) -> tuple[Series, Series]:
    """(field, simulator) series of ``single_task_timeseries.csv``."""
    rows = list(csv.DictReader(open(path, encoding="utf-8")))

    def get(src, name):
        a = np.array(
            [
                (float(r["t_s"]), float(r["value"]))
                for r in rows
                if r["source"] == src and r["series"] == name
            ]
        )
        return a[np.argsort(a[:, 0])]

    out = []
    for src in ("field", "simulator"):
        d, e = get(src, "distance_m"), get(src, "energy_kJ")
        out.append(Series(d[:, 0], d[:, 1], np.interp(d[:, 0], e[:, 0], e[:, 1]) * 1000.0))
    return out[0], out[1]


def segment_power(s: Series) -> tuple[np.ndarray, np.ndarray]:
    """Mean power of each interval between samples (W) at the interval's middle time."""
    dt = np.diff(s.t)
    ok = dt > 1.0
    return (0.5 * (s.t[1:] + s.t[:-1]))[ok], (np.diff(s.energy_j) / np.where(ok, dt, 1))[ok]


def single_task_study(path: str | Path, kernel: str = "rbf", blocks: int = 5) -> dict:
    """The two-step model on the paper's single-task series, every error held out.

    The series is one flight, so its samples (cumulative time, distance, energy at each 20 s) are
    not independent flights; the held-out error uses contiguous blocks of the flight (blocked
    k-fold), which is as close to "flights not used to fit" as one flight allows.
    """
    field, sim = load_single_task(path)
    f = slice(1, None)  # (0, 0, 0) is not a flight
    groups = np.arange(len(field.t[f])) * blocks // len(field.t[f])
    m = PaperModel(kernel=kernel).fit_energy(
        field.t[f], field.distance_m[f], field.energy_j[f], groups=groups
    )
    heldout_rel = np.abs(m.heldout_pred_j - field.energy_j[f]) / field.energy_j[f]
    # step 1 alone on the simulator's (time, distance), then with step 2: the simulator's time and
    # distance mapped to the field's at the same share of the flight flown
    e_sim_step1 = m.predict_real(sim.t[-1], sim.distance_m[-1])[0]
    share = sim.t[f] / sim.t[-1]
    real_t = np.interp(share, field.t / field.t[-1], field.t)
    real_d = np.interp(share, field.t / field.t[-1], field.distance_m)
    m.fit_sim_to_real(sim.t[f], sim.distance_m[f], real_t, real_d)
    e_two = m.predict_from_sim(sim.t[-1], sim.distance_m[-1])[0]
    tf, pf = segment_power(field)
    ts, ps = segment_power(sim)
    slope_f = np.polyfit(tf[1:], pf[1:], 1)[0]  # the first interval holds the take-off
    slope_s = np.polyfit(ts[1:], ps[1:], 1)[0]
    e_field = field.energy_j[-1]
    # what would make the simulator's power climb like that: energy quadratic in time
    quad = np.polyfit(sim.t, sim.energy_j, 2)
    quad_rms = float(np.sqrt(np.mean((np.polyval(quad, sim.t) - sim.energy_j) ** 2)))
    return {
        "kernel": kernel,
        "step1_heldout_energy_error_pct": 100 * float(np.mean(heldout_rel)),
        "step1_heldout_cv": f"blocked {blocks}-fold over the flight",
        "field_energy_kj": e_field / 1000,
        "field_time_s": float(field.t[-1]),
        "field_distance_m": float(field.distance_m[-1]),
        "sim_time_s": float(sim.t[-1]),
        "sim_distance_m": float(sim.distance_m[-1]),
        "sim_distance_short_pct": 100 * float(1 - sim.distance_m[-1] / field.distance_m[-1]),
        "sim_time_long_pct": 100 * float(sim.t[-1] / field.t[-1] - 1),
        "paper_sim_energy_kj": float(sim.energy_j[-1]) / 1000,
        "paper_sim_energy_error_pct": 100 * float(sim.energy_j[-1] / e_field - 1),
        "step1_on_sim_energy_kj": e_sim_step1.value / 1000,
        "step1_on_sim_error_pct": 100 * (e_sim_step1.value / e_field - 1),
        "two_step_energy_kj": e_two.value / 1000,
        "two_step_sigma_kj": e_two.sigma / 1000,
        "two_step_error_pct": 100 * (e_two.value / e_field - 1),
        "map_coefficients": m.sim_to_real.coef_.tolist(),
        "map_intercept": m.sim_to_real.intercept_.tolist(),
        "field_power_w_first_last": [float(pf[1]), float(pf[-1])],
        "field_power_slope_w_per_s": float(slope_f),
        "sim_power_w_first_last": [float(ps[0]), float(ps[-1])],
        "sim_power_slope_w_per_s": float(slope_s),
        "sim_power_rise_pct": 100 * float(ps[-1] / ps[0] - 1),
        "sim_energy_quadratic_rms_j": quad_rms,
        "sim_energy_quadratic_coef": quad.tolist(),
    }


def multi_task_gap(path: str | Path) -> dict:
    rows = list(csv.DictReader(open(path, encoding="utf-8")))
    fe = np.array([float(r["field_energy_kJ"]) for r in rows])
    se = np.array([float(r["sim_energy_kJ"]) for r in rows])
    short2 = np.array(
        [1 - float(r["sim_distance_m_2uav"]) / float(r["field_distance_m_2uav"]) for r in rows]
    )
    short3 = np.array(
        [1 - float(r["sim_distance_m_3uav"]) / float(r["field_distance_m_3uav"]) for r in rows]
    )
    return {
        "energy_gap_pct_mean_abs_over_field": 100 * float(np.mean(np.abs(se - fe) / fe)),
        "energy_gap_pct_mean_abs_over_sim": 100 * float(np.mean(np.abs(se - fe) / se)),
        "distance_short_pct_2uav": 100 * float(np.mean(short2)),
        "distance_short_pct_3uav": 100 * float(np.mean(short3)),
        "n_points": [int(r["n_points"]) for r in rows],
    }


def speed_sweep_fit(path: str | Path) -> dict:
    """Flying time against preset speed: T = L / v + c + k v (the k v term: time lost braking into
    and accelerating out of each waypoint grows with speed, t = v / a per stop). Least squares on
    each series."""
    rows = list(csv.DictReader(open(path, encoding="utf-8")))
    v = np.array([float(r["preset_speed_mps"]) for r in rows])
    out = {"speeds_mps": v.tolist()}
    X = np.column_stack([1 / v, np.ones_like(v), v])
    for name in ("field_time_s", "sim_time_s"):
        t = np.array([float(r[name]) for r in rows])
        coef, *_ = np.linalg.lstsq(X, t, rcond=None)
        pure, *_ = np.linalg.lstsq(np.column_stack([1 / v, np.ones_like(v)]), t, rcond=None)
        out[name] = {
            "times_s": t.tolist(),
            "L_m": float(coef[0]),
            "c_s": float(coef[1]),
            "k_s2_per_m": float(coef[2]),
            "rms_s": float(np.sqrt(np.mean((X @ coef - t) ** 2))),
            "rms_without_kv_s": float(np.sqrt(np.mean((X[:, :2] @ pure - t) ** 2))),
        }
    return out
