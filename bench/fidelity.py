"""Fidelity study: couav's simulation against the paper's field logs and the paper's own series.

Writes plots to docs/fidelity/ and prints the figures docs/fidelity.md quotes; last line one JSON.

    .venv/bin/python -m bench.fidelity [--shared ../shared] [--ardupilot-only]

``--ardupilot-only``: only the field logs re-flown by the simulator's ArduPilot personality
(``bench/ardupilot_reflight.py``), its table and its JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from bench.paper_study import (
    load_single_task,
    multi_task_gap,
    segment_power,
    single_task_study,
    speed_sweep_fit,
)
from couav.energy.calibration.effects import (
    Effects,
    estimate_gps_sigma,
    measured_distance_inflation,
    sample,
)
from couav.energy.diagnosis import diagnose
from couav.energy.diagnosis.report import write_report
from couav.energy.logs import read_flight
from couav.energy.metrics import airborne_interval, summarize_airborne
from couav.energy.model import WaypointMission, load_vehicle_type
from couav.energy.model.fly import fly

ROOT = Path(__file__).resolve().parent.parent
FIELD = ["d2p5-single_CID1_SPD4.log", "d2p5-single_CID2_SPD4.log", "d2p5_CID1_SPD4.log"]
LAT = 31.887  # the field


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def field_study(shared: Path, out: Path) -> dict:
    paths = [shared / "data" / "couav-field" / f for f in FIELD]
    d = diagnose(paths, keep_comparisons=True)
    write_report(d, out / "field")
    flights = []
    for c in d.comparisons:
        flights.append(
            {k: c.rows[m][k] for m in ("baseline", "extended") for k in c.rows[m]}
            | {
                "baseline_energy_err_pct": 100
                * (c.rows["baseline"]["energy_sim_j"] / c.rows["baseline"]["energy_meas_j"] - 1),
                "extended_energy_err_pct": 100
                * (c.rows["extended"]["energy_sim_j"] / c.rows["extended"]["energy_meas_j"] - 1),
                "extended_time_err_pct": 100
                * (c.rows["extended"]["time_sim_s"] / c.rows["extended"]["time_meas_s"] - 1),
                "extended_distance_err_pct": 100
                * (
                    c.rows["extended"]["distance_sim_m"] / c.rows["extended"]["distance_meas_m"] - 1
                ),
                "name": c.name,
            }
        )
    # power through each flight: cruise segments, linear trend, with the voltage
    trends = []
    for p in paths:
        r = read_flight(p)
        s = sample(r)
        v = np.hypot(s.vel[:, 0], s.vel[:, 1])
        m = (
            s.airborne
            & (np.abs(s.vel[:, 2]) < 0.3)
            & (v > 3)
            & (np.linalg.norm(s.acc, axis=1) < 0.3)
        )
        slope = np.polyfit(s.t[m], s.power[m], 1)[0]
        trends.append(
            {
                "flight": r.name,
                "cruise_power_slope_w_per_s": float(slope),
                "cruise_power_first_third_w": float(np.mean(s.power[m][: m.sum() // 3])),
                "cruise_power_last_third_w": float(np.mean(s.power[m][-(m.sum() // 3) :])),
                "voltage_start_v": float(np.nanmax(r["voltage"][:50])),
                "voltage_end_v": float(np.nanmin(r["voltage"][-50:])),
                "current_first_third_a": float(np.nanmean(s.current[m][: m.sum() // 3])),
                "current_last_third_a": float(np.nanmean(s.current[m][-(m.sum() // 3) :])),
                "gps_speed_p90_mps": float(np.percentile(v[s.airborne], 90)),
                "commanded_speed_mps": r.meta.commanded.speed_mps,
            }
        )
    # today's diagnosis on the same logs, in the same run (its flown-speed calibration, fitted on
    # the other flights of each fold, offset part of the power error by time)
    from bench.diagnose import diagnose_json

    today, _, err = diagnose_json(paths, "quad-3s", today=True)
    phases = []
    for c in d.comparisons:
        m, b = phase_times(c.measured), phase_times(c.baseline)
        phases.append({"flight": c.name} | {f"{k}_meas": round(v, 1) for k, v in m.items()})
        phases[-1] |= {f"{k}_sim": round(v, 1) for k, v in b.items()}
        phases[-1] |= {"legs_meas_s": leg_times(c.measured), "legs_sim_s": leg_times(c.baseline)}
        phases[-1] |= {"distance_err_own_gps_pct": round(distance_err_own_gps_pct(c), 2)}
    return {
        "phases": phases,
        "diagnosis": d.as_dict(),
        "summary": d.summary(),
        "flights": flights,
        "power_trends": trends,
        "calibration": d.warnings,
        "today": {
            m: {k: today[m][k] for k in ("energy_error_pct", "time_error_pct")}
            for m in ("baseline", "extended")
        }
        if today
        else {"error": err},
    }


def _ground_speed(record) -> tuple[float, float, np.ndarray, np.ndarray]:
    """The airborne interval, a 0.1 s grid over it and the horizontal speed on the grid
    (smoothed over 0.5 s): what the phases and legs are cut from."""
    t0, t1 = airborne_interval(record)
    p = record.local_position()
    ok = np.all(np.isfinite(p), axis=1)
    tg = np.arange(t0, t1, 0.1)
    xy = np.column_stack([np.interp(tg, record.t[ok], p[ok, k]) for k in range(2)])
    v = np.gradient(xy, 0.1, axis=0)
    return t0, t1, tg, np.convolve(np.hypot(v[:, 0], v[:, 1]), np.ones(5) / 5, "same")


def distance_err_own_gps_pct(c) -> float:
    """The baseline re-simulation's distance error when its path is measured as the flight's own
    receiver measures (the white noise per axis of the log's fixes, from their second differences):
    what of the distance error is the GPS, not the motion. A check, not part of the diagnosis."""
    sigma = estimate_gps_sigma(c.measured)
    p = c.baseline.local_position()[:, :2]
    a, b = airborne_interval(c.baseline)
    keep = (c.baseline.t >= a) & (c.baseline.t <= b)
    infl = measured_distance_inflation(np.linalg.norm(np.diff(p[keep], axis=0), axis=1), sigma)
    row = c.rows["baseline"]
    return 100 * (row["distance_sim_m"] * infl / row["distance_meas_m"] - 1)


def phase_times(record) -> dict:
    """Seconds of take-off (airborne to the first horizontal movement above 0.7 m/s), mission
    (to the last one) and landing (to touch-down): where a re-simulation's time goes missing."""
    t0, t1, tg, vh = _ground_speed(record)
    moving = np.flatnonzero(vh > 0.7)
    if len(moving) < 2:
        return {}
    a, b = tg[moving[0]], tg[moving[-1]]
    return {"takeoff_s": a - t0, "mission_s": b - a, "landing_s": t1 - b}


def leg_times(record) -> list[float]:
    """Seconds of each movement above 0.7 m/s between take-off and touch-down (a leg between two
    stops; pauses under 0.5 s do not split one): where in the mission a re-simulation's time goes
    missing."""
    moving = _ground_speed(record)[3] > 0.7
    edges = np.flatnonzero(np.diff(np.concatenate([[0], moving.astype(int), [0]])))
    legs: list[list[int]] = []
    for a, b in zip(edges[::2], edges[1::2]):
        if legs and a - legs[-1][1] < 5:
            legs[-1][1] = b  # a pause under 0.5 s
        else:
            legs.append([a, b])
    return [round(float(b - a) * 0.1, 1) for a, b in legs if b - a >= 5]


def power_shape_study(shared: Path) -> list[dict]:
    """Held-out power part of each field flight (its model power along its measured motion, hover
    efficiency fitted on the two others) under other shapes of the power curve: whether any
    shape explains the flights' differences."""
    from couav.energy.calibration.effects import coarsen, model_power, with_hover_masses
    from couav.energy.calibration.fitting import fit_power

    quad = load_vehicle_type("quad-3s")
    # each flight's weight from its hover thrust demand, as the diagnosis takes it
    recs = with_hover_masses(
        [read_flight(shared / "data" / "couav-field" / f) for f in FIELD], quad
    )
    fine = [sample(r) for r in recs]
    bins = [coarsen(s, 2.0) for s in fine]
    shapes = {"as written": {}}
    shapes |= {f"forward_flight {v}": {"rotor.forward_flight": v} for v in (0.6, 0.0)}
    shapes |= {f"drag_area {v} m^2": {"rotor.drag_area_m2": v} for v in (0.02, 0.08)}
    shapes |= {f"accel_factor {v}": {"rotor.accel_factor": v} for v in (0.0, 2.0)}
    out = []
    for name, over in shapes.items():
        base = quad.with_overrides(over) if over else quad
        errs = []
        for i, (r, s) in enumerate(zip(recs, fine)):
            train = [b for j, b in enumerate(bins) if j != i]
            e = fit_power(train, base, Effects(), ("figure_of_merit",))
            t0, t1 = airborne_interval(r)
            m = (s.t >= t0) & (s.t <= t1)
            model = np.trapezoid(model_power(s, base, e)[m], s.t[m])
            errs.append(100 * (model / np.trapezoid(np.nan_to_num(s.power[m]), s.t[m]) - 1))
        out.append(
            {
                "shape": name,
                "power_part_pct": [round(x, 2) for x in errs],
                "mean_abs_pct": round(float(np.mean(np.abs(errs))), 2),
            }
        )
    return out


def _legs(record) -> int:
    s = sample(record)
    moving = np.hypot(s.vel[:, 0], s.vel[:, 1]) > 1.0
    return int(np.sum(moving[1:] & ~moving[:-1]))


def overshoot_m(record) -> list[float]:
    """How far past each stop (after the first two: home and the top of the take-off) the vehicle
    went along its arrival direction, m: the target's stops from its NTUN track, the vehicle's from
    GPS."""
    from couav.energy.logs.common import _target_stops

    tp = np.column_stack([record["tx"], record["ty"], record["tz"]])
    ok = np.all(np.isfinite(tp), axis=1)
    tg, P, stops = _target_stops(record.t[ok], tp[ok], 1.0, 0.05, 0.5)
    xy = record.local_position()[:, :2]
    okp = np.all(np.isfinite(xy), axis=1)
    X = np.column_stack([np.interp(tg, record.t[okp], xy[okp, c]) for c in range(2)])
    out = []
    for a, b in stops[2:]:
        d = P[a, :2] - P[max(a - 30, 0), :2]
        if np.linalg.norm(d) < 0.5:
            continue  # the target did not arrive along the ground (the landing)
        out.append(float(np.max((X[a : b + 1] - P[a, :2]) @ (d / np.linalg.norm(d)))))
    return out


def navigation_study(shared: Path, out: Path) -> dict:
    """What the re-simulation gets wrong about flying the commanded path: the direct navigator (the
    waypoint is the controller's target) against ArduCopter's sliding target, on the baseline
    fit."""
    import copy

    from couav.energy.calibration.fitting import fit_power
    from couav.energy.calibration.resim import resimulate

    recs = [read_flight(shared / "data" / "couav-field" / f) for f in FIELD]
    base = load_vehicle_type("quad-3s")
    e = fit_power([sample(r) for r in recs], base, Effects(), ("figure_of_merit",))
    rows, plotted = [], None
    for r in recs:
        direct = copy.deepcopy(r)
        direct.meta.extra.pop("autopilot", None)  # no autopilot known: the direct navigator
        sims = {"direct": resimulate(direct, base, e), "leash": resimulate(r, base, e)}
        m = summarize_airborne(r)
        row = {
            "flight": r.name,
            "legs_measured": _legs(r),
            "time_measured_s": m.time_s,
            "stops_commanded": int(sum(1 for h in r.meta.commanded.hold_s[1:-1] if h > 0)),
            "overshoot_measured_m": float(np.median(overshoot_m(r))),
        }
        for k, sim in sims.items():
            ss = summarize_airborne(sim)
            row |= {
                f"legs_{k}": _legs(sim),
                f"time_err_{k}_pct": 100 * (ss.time_s / m.time_s - 1),
                f"overshoot_{k}_m": float(np.median(overshoot_m(sim))),
                f"energy_err_{k}_pct": 100 * (ss.energy_j / m.energy_j - 1),
            }
        rows.append(row)
        if plotted is None:
            plotted = (r, sims)
    r, sims = plotted
    plt = _plt()
    fig, ax = plt.subplots(figsize=(11, 4))
    from couav.energy.metrics import airborne_interval

    def tspeed(rec):
        ok = np.isfinite(rec["tx"]) & np.isfinite(rec["ty"])
        tg = np.arange(rec.t[ok][0], rec.t[ok][-1], 0.1)
        p = np.column_stack([np.interp(tg, rec.t[ok], rec[c][ok]) for c in ("tx", "ty")])
        return tg, np.linalg.norm(np.gradient(p, 0.1, axis=0), axis=1)

    t0 = airborne_interval(r)[0]
    tg, ts = tspeed(r)
    ax.plot(tg - t0, ts, color="0.6", lw=0.8, label="log: controller target (NTUN)")
    ax.plot(r.t - t0, np.hypot(r["vx"], r["vy"]), "k", lw=1.2, label="log: vehicle (GPS)")
    for k, style in (("direct", "--"), ("leash", "-")):
        sim = sims[k]
        ts0 = airborne_interval(sim)[0]
        ax.plot(
            sim.t - ts0,
            np.hypot(sim["vx"], sim["vy"]),
            style,
            lw=1.2,
            label="re-simulated, "
            f"{'waypoint as target' if k == 'direct' else 'sliding target (AC_WPNav)'}",
        )
    ax.set_xlim(0, 80)
    ax.set_xlabel("time from take-off (s)")
    ax.set_ylabel("horizontal speed (m/s)")
    ax.set_title(f"{r.name}: WPNAV_SPEED 5 m/s, WPNAV_ACCEL 1 m/s²")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "field-navigation.png", dpi=110)
    plt.close(fig)
    return {"flights": rows, "figure_of_merit": e.figure_of_merit}


def controller_evidence(shared: Path) -> dict:
    """The sliding target in the logs: the autopilot's lag behind its own target against its speed
    (NTUN; AC_PosControl's square-root law with WPNAV_ACCEL 1 m/s^2 and POS_XY_P 1 gives
    v^2 / 2 + 0.5 m), and how far GPS speed lags the EKF velocity (cross-correlation)."""
    from pymavlink import DFReader

    rows = []
    for f in FIELD:
        reader = DFReader.DFReader_text(
            str(shared / "data" / "couav-field" / f), zero_time_base=True
        )
        nt, gp = [], []
        while (m := reader.recv_match(type=["NTUN", "GPS"])) is not None:
            if m.get_type() == "NTUN":
                nt.append((m.TimeUS * 1e-6, m.DPosX, m.DPosY, m.PosX, m.PosY, m.VelX, m.VelY))
            else:
                gp.append((m.TimeUS * 1e-6, m.Spd))
        nt, gp = np.array(nt), np.array(gp)
        lag = np.hypot(nt[:, 1] - nt[:, 3], nt[:, 2] - nt[:, 4]) / 100.0
        v = np.hypot(nt[:, 5], nt[:, 6]) / 100.0
        by_speed = {
            f"{v0:.1f}": [float(np.median(lag[np.abs(v - v0) < 0.1])), v0 * v0 / 2 + 0.5]
            for v0 in (3.0, 3.5, 4.0, 4.5)
            if np.sum(np.abs(v - v0) < 0.1) > 5
        }
        grid = np.arange(max(nt[0, 0], gp[0, 0]) + 5, min(nt[-1, 0], gp[-1, 0]) - 5, 0.02)
        a = np.interp(grid, nt[:, 0], v)
        lags = np.arange(-0.6, 1.0, 0.02)
        mse = [np.mean((a - np.interp(grid + L, gp[:, 0], gp[:, 1])) ** 2) for L in lags]
        rows.append(
            {
                "flight": f,
                "lag_m_and_sqrt_law_m_by_speed": by_speed,
                "gps_speed_lag_s": float(lags[int(np.argmin(mse))]),
            }
        )
    return {"flights": rows}


def power_offset_evidence(shared: Path) -> dict:
    """Why d2p5_CID1_SPD4 draws more power: per flight, the power residual of the wind-fitted model
    (mean, and its slope against the pack voltage within the flight, 10 s bins), and a thrust proxy
    from the log (CTUN throttle x voltage^2: ArduCopter 3.3 with MOT_THST_BAT_MAX 0 does not scale
    throttle with voltage, so rotor speed goes as throttle x voltage and thrust as its square)."""
    from pymavlink import DFReader

    from couav.energy.calibration.effects import model_power
    from couav.energy.calibration.fitting import fit_power

    recs = [read_flight(shared / "data" / "couav-field" / f) for f in FIELD]
    base = load_vehicle_type("quad-3s")
    S = [sample(r) for r in recs]
    e = fit_power(S, base, Effects(), ("figure_of_merit", "wind_e", "wind_n"))
    rows = []
    for f, s in zip(FIELD, S):
        use = s.airborne & np.isfinite(s.power) & np.isfinite(s.voltage)
        res = s.power - model_power(s, base, e)
        b = np.floor((s.t - s.t[0]) / 10).astype(int)
        rv = np.array(
            [
                (res[use & (b == k)].mean(), s.voltage[use & (b == k)].mean())
                for k in np.unique(b[use])
                if (use & (b == k)).sum() > 30
            ]
        )
        slope = float(np.polyfit(rv[:, 1], rv[:, 0], 1)[0])
        reader = DFReader.DFReader_text(
            str(shared / "data" / "couav-field" / f), zero_time_base=True
        )
        ct, cu, nt = [], [], []
        while (m := reader.recv_match(type=["CTUN", "CURR", "NTUN"])) is not None:
            k = m.get_type()
            if k == "CTUN":
                ct.append((m.TimeUS * 1e-6, m.ThrOut / 1000.0, m.Alt))
            elif k == "CURR":
                cu.append((m.TimeUS * 1e-6, m.Volt / 100.0, m.Curr / 100.0, m.CurrTot))
            else:
                nt.append((m.TimeUS * 1e-6, np.hypot(m.VelX, m.VelY) / 100.0))
        ct, cu, nt = np.array(ct), np.array(cu), np.array(nt)
        # the same integration on both sides? the log's own charge counter against trapezoids of its
        # current
        log = recs[FIELD.index(f)].meta.extra.get("log", {})
        arm = (cu[:, 0] >= log.get("t_armed_s", -np.inf)) & (
            cu[:, 0] <= log.get("t_disarmed_s", np.inf)
        )
        charge_trapz = float(np.trapezoid(cu[arm, 2], cu[arm, 0]) / 3.6)
        charge_log = float(cu[arm, 3][-1] - cu[arm, 3][0])
        v = np.interp(ct[:, 0], cu[:, 0], cu[:, 1])
        spd = np.interp(ct[:, 0], nt[:, 0], nt[:, 1])
        up = ct[:, 2] > np.percentile(ct[:, 2], 3) + 1.5
        proxy = {}
        for lab, m in (("hover", up & (spd < 0.4)), ("cruise", up & (spd > 3.7))):
            proxy[lab] = float(np.mean(ct[m, 1] * v[m] ** 2))
        rows.append(
            {
                "flight": s.name,
                "mean_voltage_v": float(np.mean(s.voltage[use])),
                "mean_power_w": float(np.mean(s.power[use])),
                "residual_mean_w": float(np.mean(res[use])),
                "residual_slope_w_per_v": slope,
                "thrust_proxy_hover": proxy["hover"],
                "thrust_proxy_cruise": proxy["cruise"],
                "charge_armed_trapz_mah": charge_trapz,
                "charge_armed_currtot_mah": charge_log,
            }
        )
    return {
        "flights": rows,
        "wind_e": e.wind_e,
        "wind_n": e.wind_n,
        "figure_of_merit": e.figure_of_merit,
    }


def paper_step1_on_field(shared: Path) -> dict:
    """The paper's step 1 on the field logs, leave one flight out: linear E(T, D), and E = mean
    power x T."""
    from sklearn.linear_model import LinearRegression

    S = [summarize_airborne(read_flight(shared / "data" / "couav-field" / f)) for f in FIELD]
    T = np.array([s.time_s for s in S])
    D = np.array([s.distance_m for s in S])
    E = np.array([s.energy_j for s in S])
    lin, pt = [], []
    for i in range(len(S)):
        m = np.arange(len(S)) != i
        lr = LinearRegression().fit(np.column_stack([T[m], D[m]]), E[m])
        lin.append(100 * (lr.predict([[T[i], D[i]]])[0] / E[i] - 1))
        pt.append(100 * (np.sum(E[m]) / np.sum(T[m]) * T[i] / E[i] - 1))
    return {
        "linear_T_D_errors_pct": lin,
        "mean_power_times_measured_T_errors_pct": pt,
        "mean_power_times_measured_T_mean_abs_pct": float(np.mean(np.abs(pt))),
    }


def nearest_neighbour_tour(pts: np.ndarray) -> np.ndarray:
    """The points from the first one, each next the nearest not yet visited (how the paper's tasks
    are ordered, as far as its text says)."""
    order, left = [0], list(range(1, len(pts)))
    while left:
        last = pts[order[-1]]
        j = min(left, key=lambda i: np.hypot(*(pts[i] - last)))
        order.append(j)
        left.remove(j)
    return pts[order]


def distance_hypotheses(shared: Path, rng: np.random.Generator) -> dict:
    """Why the paper's simulator is ~9.5 % short: candidate mechanisms, each quantified."""
    k = 1.0 / np.cos(np.radians(LAT))
    ratios = []
    for _ in range(200):  # 30 random points in 120 m x 120 m, visited in nearest-neighbour order
        p = nearest_neighbour_tour(rng.uniform(0, 120, (30, 2)))
        true = np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))
        q = p.copy()
        q[:, 0] *= k  # east-west metres from degrees of longitude without cos(latitude)
        ratios.append(np.sum(np.linalg.norm(np.diff(q, axis=0), axis=1)) / true)
    field_logs = []
    for f in FIELD:
        r = read_flight(shared / "data" / "couav-field" / f)
        p = r.local_position()[:, :2]
        ok = np.all(np.isfinite(p), axis=1)
        true = np.sum(np.linalg.norm(np.diff(p[ok], axis=0), axis=1))
        q = p[ok].copy()
        q[:, 0] *= k
        field_logs.append(float(np.sum(np.linalg.norm(np.diff(q, axis=0), axis=1)) / true))
    # GPS noise: sigma that inflates a 1061 m, 580 s flight (5 Hz fixes) by 11.4 % (= 10.2 % short)
    steps = np.full(int(580 * 5), 1061.0 / (580 * 5))
    sig = {f"{s:.2f}": measured_distance_inflation(steps, s) for s in (0.05, 0.1, 0.2, 0.3, 0.5)}
    return {
        "no_cos_lat_inflation_random_tours": float(np.mean(ratios)),
        "no_cos_lat_inflation_sd": float(np.std(ratios)),
        "no_cos_lat_inflation_field_logs": field_logs,
        "gps_white_noise_inflation_by_sigma_m": sig,
    }


def speed_bend(out: Path) -> dict:
    """couav's flight model flying one 30-point task at 2..6 m/s, with WPNAV_ACCEL 1 m/s^2 and with
    20."""
    rng = np.random.default_rng(3)
    wps = [
        [float(x), float(y), 10.0] for x, y in nearest_neighbour_tour(rng.uniform(0, 120, (30, 2)))
    ]
    base = load_vehicle_type("quad-3s")
    res = {}
    speeds = [2.0, 3.0, 4.0, 5.0, 6.0]
    for label, acc in (("accel_1", 1.0), ("accel_20", 20.0)):
        veh = base.with_overrides(
            {
                "limits.accel_h_mps2": acc,
                "limits.jerk_mps3": 50.0 if acc > 5 else base.limits.jerk_mps3,
            }
        )
        ms = [WaypointMission(wps, speed_mps=v, land=True) for v in speeds]
        tr = fly([veh] * len(speeds), ms, dt=0.1, max_time_s=1500, record_every=10)
        t = tr.end_s
        X = np.column_stack([1 / np.array(speeds), np.ones(5), np.array(speeds)])
        coef, *_ = np.linalg.lstsq(X, t, rcond=None)
        res[label] = {"times_s": t.tolist(), "k_s2_per_m": float(coef[2]), "L_m": float(coef[0])}
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(speeds, res["accel_1"]["times_s"], "o-", label="couav model, WPNAV_ACCEL 1 m/s²")
    ax.plot(
        speeds, res["accel_20"]["times_s"], "s--", label="couav model, 20 m/s² (no acceleration)"
    )
    ax.set_xlabel("preset speed (m/s)")
    ax.set_ylabel("flying time (s)")
    ax.set_title("30-point task: time against speed")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "speed-bend-model.png", dpi=110)
    plt.close(fig)
    return res


def paper_plots(shared: Path, out: Path) -> None:
    plt = _plt()
    field, sim = load_single_task(shared / "data" / "couav-paper" / "single_task_timeseries.csv")
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for s, lab in ((field, "field"), (sim, "paper's simulator")):
        t, p = segment_power(s)
        ax[0].plot(t, p, "o-", ms=3, label=lab)
        ax[1].plot(s.t, s.distance_m, label=lab)
    ax[0].set_xlabel("time (s)")
    ax[0].set_ylabel("mean power over 20 s (W)")
    ax[0].set_title("paper's single task: power")
    ax[1].set_xlabel("time (s)")
    ax[1].set_ylabel("distance (m)")
    ax[1].set_title("paper's single task: distance")
    for a in ax:
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "paper-series.png", dpi=110)
    plt.close(fig)
    import csv

    rows = list(
        csv.DictReader(open(shared / "data" / "couav-paper" / "speed_sweep_flying_time.csv"))
    )
    v = [float(r["preset_speed_mps"]) for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(v, [float(r["field_time_s"]) for r in rows], "o-", label="paper field")
    ax.plot(v, [float(r["sim_time_s"]) for r in rows], "s--", label="paper simulator")
    ax.set_xlabel("preset speed (m/s)")
    ax.set_ylabel("flying time (s)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "paper-speed-sweep.png", dpi=110)
    plt.close(fig)


def sag_demo() -> dict:
    """The hexa-6s of the paper's series flying 580 s: electrical power and current through the
    flight."""
    veh = load_vehicle_type("hexa-6s")
    wps = [[60.0 * np.cos(a), 60.0 * np.sin(a), 10.0] for a in np.linspace(0, 14 * np.pi, 60)]
    tr = fly(
        [veh],
        [WaypointMission(wps, speed_mps=4.0, land=True)],
        dt=0.1,
        max_time_s=700,
        record_every=10,
    )
    air = tr.position[:, 0, 2] > 5
    t, p, i, v = tr.t[air], tr.power_w[air, 0], tr.current[air, 0], tr.voltage[air, 0]
    third = len(t) // 3
    return {
        "flight_s": float(tr.end_s[0]),
        "energy_kj": float(tr.energy_j[0] / 1000),
        "power_first_last_third_w": [float(p[:third].mean()), float(p[-third:].mean())],
        "current_first_last_third_a": [float(i[:third].mean()), float(i[-third:].mean())],
        "voltage_first_last_third_v": [float(v[:third].mean()), float(v[-third:].mean())],
    }


def ardupilot_section(shared: Path) -> dict:
    """The field logs' commanded paths re-flown by ``couav sim``'s ArduPilot personality with each
    log's WPNAV_* parameters: time and distance against the real flights."""
    from bench import ardupilot_reflight

    r = ardupilot_reflight.study(shared, FIELD)
    print("ArduPilot personality re-flying the field logs (its WPNAV_* parameters):")
    print(f"  {'log':26s} {'time real':>9s} {'re-flown':>9s} {'err':>7s}   {'dist real':>9s} "
          f"{'re-flown':>9s} {'err':>7s}   {'energy err':>10s}")  # fmt: skip
    for f in r["flights"]:
        print(
            f"  {f['flight']:26s} {f['time_real_s']:8.1f}s {f['time_ardupilot_s']:8.1f}s "
            f"{f['time_err_pct']:+6.2f}%   {f['distance_real_m']:8.1f}m "
            f"{f['distance_ardupilot_m']:8.1f}m {f['distance_err_pct']:+6.2f}%   "
            f"{f['energy_err_pct']:+9.2f}%"
        )
    return r


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared", default=str(ROOT.parent / "shared"))
    ap.add_argument("--out", default=str(ROOT / "docs" / "fidelity"))
    ap.add_argument("--ardupilot-only", action="store_true")
    a = ap.parse_args()
    shared, out = Path(a.shared), Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    warnings.simplefilter("ignore")
    t0 = time.time()
    if a.ardupilot_only:
        ardu = ardupilot_section(shared)
        print(json.dumps(_ardupilot_figures(ardu) | {"seconds": round(time.time() - t0, 1)}))
        return 0
    field = field_study(shared, out)
    nav = navigation_study(shared, out)
    offset = power_offset_evidence(shared)
    ctrl = controller_evidence(shared)
    paper = {
        k: single_task_study(
            shared / "data" / "couav-paper" / "single_task_timeseries.csv", kernel=k
        )
        for k in ("rbf", "poly", "linear")
    }
    multi = multi_task_gap(shared / "data" / "couav-paper" / "multi_task_field_vs_sim.csv")
    sweep = speed_sweep_fit(shared / "data" / "couav-paper" / "speed_sweep_flying_time.csv")
    dist = distance_hypotheses(shared, np.random.default_rng(0))
    step1 = paper_step1_on_field(shared)
    bend = speed_bend(out)
    sag = sag_demo()
    paper_plots(shared, out)
    ardu = ardupilot_section(shared)
    print(field["summary"])
    print("  today's diagnosis on the same logs:", json.dumps(field["today"]))
    split = {r["flight"]: r for r in field["diagnosis"]["per_flight"]}
    for f in field["flights"]:
        b = split.get(f["name"], {}).get("baseline", {})
        print(
            f"  {f['name']:24s} extended: energy {f['extended_energy_err_pct']:+.2f} %, time "
            f"{f['extended_time_err_pct']:+.2f} %, "
            f"distance {f['extended_distance_err_pct']:+.2f} % | baseline energy "
            f"{f['baseline_energy_err_pct']:+.2f} % = power part "
            f"{b.get('energy_power_part_pct', float('nan')):+.2f} % + time part "
            f"{b.get('energy_time_part_pct', float('nan')):+.2f} %"
        )
    for row in power_shape_study(shared):
        print("  power curve shape, held-out power part", json.dumps(row))
    for row in field["phases"]:
        print("  phases (measured / baseline re-simulation)", json.dumps(row))
    for row in nav["flights"]:
        print(
            "  navigation",
            json.dumps({k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items()}),
        )
    for row in ctrl["flights"]:
        print("  controller", json.dumps(row))
    for row in offset["flights"]:
        print(
            "  power offset",
            json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}),
        )
    for tr in field["power_trends"]:
        print("  trend", json.dumps(tr))
    for k, s in paper.items():
        print(
            f"paper series, kernel {k}: step-1 held-out "
            f"{s['step1_heldout_energy_error_pct']:.2f} %, two-step "
            f"{s['two_step_error_pct']:+.2f} % (sigma {s['two_step_sigma_kj']:.1f} kJ)"
        )
    print(
        "paper series:",
        json.dumps(
            {k: v for k, v in paper["linear"].items() if "pct" in k or "slope" in k or "power" in k}
        ),
    )
    print("multi-task:", json.dumps(multi))
    print("speed sweep:", json.dumps(sweep))
    print("distance hypotheses:", json.dumps(dist))
    print("paper step 1 on the field logs (held out):", json.dumps(step1))
    print("speed bend, couav model:", json.dumps(bend))
    print("battery sag, hexa-6s 580 s:", json.dumps(sag))
    d = field["diagnosis"]
    print(
        json.dumps(
            {
                "field_flights": len(d["flights"]),
                "field_baseline_energy_error_pct": d["baseline"]["energy_error_pct"],
                "field_extended_energy_error_pct": d["extended"]["energy_error_pct"],
                "field_extended_distance_error_pct": d["extended"]["distance_error_pct"],
                "field_distance_err_own_gps_pct": [
                    p["distance_err_own_gps_pct"] for p in field["phases"]
                ],
                "field_extended_time_error_pct": d["extended"]["time_error_pct"],
                "field_causes": [c["name"] for c in d["causes"]],
                "field_gain": d["gain"],
                "field_extended_energy_power_part_pct": d["extended"]["energy_power_part_pct"],
                "field_extended_energy_time_part_pct": d["extended"]["energy_time_part_pct"],
                "field_today": field["today"],
                "field_resim_time_err_pct": {
                    k: [round(r[f"time_err_{k}_pct"], 2) for r in nav["flights"]]
                    for k in ("direct", "leash")
                },
                "paper_two_step_error_pct": paper["linear"]["two_step_error_pct"],
                "paper_multi_task_gap_pct": multi["energy_gap_pct_mean_abs_over_field"],
                **_ardupilot_figures(ardu),
                "seconds": round(time.time() - t0, 1),
            }
        )
    )
    return 0


def _ardupilot_figures(r: dict) -> dict:
    return {
        "ardupilot_flights": [f["flight"] for f in r["flights"]],
        "ardupilot_time_err_pct": r["time_err_pct"],
        "ardupilot_distance_err_pct": r["distance_err_pct"],
        "ardupilot_mean_abs_time_err_pct": round(r["mean_abs_time_err_pct"], 2),
        "ardupilot_mean_abs_distance_err_pct": round(r["mean_abs_distance_err_pct"], 2),
    }


if __name__ == "__main__":
    sys.exit(main())
