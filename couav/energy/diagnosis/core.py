"""What the simulation gets wrong about measured flights, why, and how much a fix gains.

1. The baseline (the flight model with every effect off, hover efficiency calibrated) is fitted
   and each flight's commanded path re-simulated; time, distance, energy and power are compared.
2. Candidate causes are tested by forward selection on held-out error (leave one flight out):
   a cause is named when adding it cuts the held-out mean squared error of its residual (power,
   voltage or distance) by at least ``THRESHOLD`` (20 %) *and* lowers it on most flights. Fitting
   noise never passes that on flights it did not see, so ``none`` is a normal answer.
3. The model extended with the named causes is re-simulated on held-out flights and the gain
   measured.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from couav.energy.calibration.effects import (
    CAUSES,
    CHANNEL,
    RHO0,
    Effects,
    Sampled,
    estimate_gps_sigma,
    measured_distance_inflation,
    model_power,
    sample,
)
from couav.energy.calibration.fitting import (
    CAUSE_PARAMS,
    fit_power,
    fit_resistance,
    fit_speed_factor,
    power_mse,
    voltage_mse,
)
from couav.energy.calibration.resim import resimulate
from couav.energy.metrics import summarize_airborne
from couav.energy.model import G, VehicleType, hover_power_w, load_vehicle_type, power_terms
from couav.energy.serial import plain
from couav.errors import ValidationError
from couav.records import FlightRecord

THRESHOLD = 0.30  # the first cause must cut held-out MSE by this share
LATER_THRESHOLD = (
    0.40  # each further cause, given the ones named: residuals of a misspecified model invite
)
# small real-but-spurious fixes, so the bar is higher
MAX_CAUSES = 3
SPEED_CALIBRATION_ABOVE = (
    0.02  # mean flying-time error (the 2 % target) above which the flown speed is calibrated
)
MIN_GPS_INFLATION = 0.02  # inside the 2 % distance target: not worth naming
TEST = (
    "leave-one-flight-out cross-validation: a cause is named when it cuts the held-out mean "
    "squared "
    f"error of its residual by at least {THRESHOLD:.0%} ({LATER_THRESHOLD:.0%} for a cause "
    "tested after others "
    "were named) and lowers it on more than half of the flights"
)


@dataclass
class Errors:
    """Held-out errors of one model over the flights (mean absolute %, RMS W)."""

    energy_error_pct: float
    time_error_pct: float
    distance_error_pct: float
    power_rmse_w: float
    charge_error_pct: float = float("nan")

    def as_dict(self) -> dict:
        return plain(self)


@dataclass
class Cause:
    name: str
    params: dict
    evidence: dict

    def as_dict(self) -> dict:
        return plain(self)


@dataclass
class FlightComparison:
    """One flight, measured against its held-out re-simulations (for the report's plots)."""

    name: str
    measured: FlightRecord
    baseline: FlightRecord
    extended: FlightRecord
    baseline_power: np.ndarray  # the model's power along the measured flight (held out)
    extended_power: np.ndarray
    sampled: Sampled
    rows: dict


@dataclass
class Diagnosis:
    flights: list[str]
    vehicle_type: str
    baseline: Errors
    extended: Errors
    causes: list[Cause]
    gain: float
    gain_by_channel: dict = field(default_factory=dict)
    test: str = TEST
    warnings: list[str] = field(default_factory=list)
    tested: list[dict] = field(default_factory=list)
    baseline_effects: Effects | None = None
    extended_effects: Effects | None = None
    comparisons: list[FlightComparison] = field(default_factory=list)

    @property
    def cause_names(self) -> list[str]:
        return [c.name for c in self.causes] or ["none"]

    def as_dict(self) -> dict:
        return plain(
            {
                "flights": self.flights,
                "vehicle_type": self.vehicle_type,
                "baseline": self.baseline,
                "extended": self.extended,
                "causes": self.causes,
                "gain": self.gain,
                "gain_by_channel": self.gain_by_channel,
                "test": self.test,
                "tested": self.tested,
                "warnings": self.warnings,
            }
        )


# --- inputs --------------------------------------------------------------------------------------


def load_measured(measured) -> list[FlightRecord]:
    """Records from records, paths of records or logs (each log may hold several flights)."""
    from couav.energy.logs import read_flights

    out: list[FlightRecord] = []
    for m in measured if isinstance(measured, (list, tuple)) else [measured]:
        if isinstance(m, FlightRecord):
            out.append(m)
        else:
            out.extend(read_flights(Path(m)))
    return out


def vehicle_for(records: list[FlightRecord], vehicle: VehicleType | str | None) -> VehicleType:
    from couav.energy.model import list_vehicle_types

    if vehicle is not None:
        return load_vehicle_type(vehicle)
    names = {r.meta.uav_type for r in records if r.meta.uav_type}
    known = list_vehicle_types()
    picked = set()
    for n in names:
        if n in known:
            picked.add(n)
            continue
        cells = {r.meta.battery.cells for r in records if r.meta.battery and r.meta.uav_type == n}
        match = [k for k in known if k.startswith(n) and any(k.endswith(f"-{c}s") for c in cells)]
        if len(match) == 1:
            picked.add(match[0])
    if len(picked) == 1:
        return load_vehicle_type(picked.pop())
    if len(picked) > 1:
        raise ValidationError(
            f"the flights are of several vehicle types ({sorted(picked)}): diagnose one type at "
            "a time"
        )
    raise ValidationError(
        f"cannot tell the vehicle type of the flights (uav_type {sorted(names) or 'not given'}; "
        f"known types: {known}): pass one"
    )


def _usable(records: list[FlightRecord], notes: list[str]) -> list[FlightRecord]:
    from couav.energy.calibration.resim import commanded_of

    keep = []
    for r in records:
        if np.isfinite(r.power()).sum() < 10:
            notes.append(
                f"{r.name}: no battery data, left out (energy and power cannot be compared)"
            )
            continue
        try:
            commanded_of(r)
        except ValidationError:
            notes.append(f"{r.name}: no commanded path, left out (nothing to re-simulate)")
            continue
        keep.append(r)
    return keep


# --- the diagnosis -------------------------------------------------------------------------------


def diagnose(
    measured,
    vehicle: VehicleType | str | None = None,
    model=None,
    candidates=CAUSES,
    threshold: float = THRESHOLD,
    keep_comparisons: bool = False,
    calibrate_speed: bool | None = None,
) -> Diagnosis:
    """Diagnose measured flights (records or log paths) of one vehicle type; see the module doc.

    ``calibrate_speed``: calibrate the flown cruise speed (True), never (False), or when the
    re-simulated flying times miss by more than the 2 % target on average (None)."""
    notes: list[str] = []
    records = load_measured(measured)
    if model is not None:
        vehicle = model.vehicle
    base = vehicle_for(records, vehicle)
    records = _usable(records, notes)
    if len(records) < 3:
        raise ValidationError(
            f"a diagnosis needs at least 3 flights with battery data and a commanded path to hold "
            f"one out and fit on the others; got {len(records)}"
            + (f" ({'; '.join(notes)})" if notes else "")
        )
    for n in notes:
        warnings.warn(n, stacklevel=2)
    unknown = [c for c in candidates if c not in CAUSES]
    if unknown:
        raise ValidationError(
            f"unknown candidate cause(s) {unknown}; known: {list(CAUSES)}", "candidates"
        )
    samples = [sample(r) for r in records]
    n = len(records)
    start = Effects()

    # --- step 2: forward selection on held-out error ---------------------------------------
    named: list[str] = []
    tested: list[dict] = []
    # battery_sag has a power part too (the I^2 R loss behind the sensor grows as the voltage falls)
    power_cands = [c for c in candidates if c not in CHANNEL or c == "battery_sag"]
    current_pw = _loo_power(samples, base, start, named)
    while len(named) < MAX_CAUSES:
        best = None
        for c in power_cands:
            if c in named:
                continue
            if c == "payload" and all(s.payload_kg == 0 for s in samples):
                tested.append(
                    _row(c, "power", None, None, "no flight carried a payload: not testable")
                )
                power_cands = [x for x in power_cands if x != c]
                continue
            if c == "air_density" and len({round(s.air_density, 4) for s in samples}) < 2:
                tested.append(
                    _row(
                        c,
                        "power",
                        None,
                        None,
                        "every flight at one air density: absorbed by the "
                        "calibrated hover efficiency, not testable",
                    )
                )
                power_cands = [x for x in power_cands if x != c]
                continue
            trial = _loo_power(samples, base, start, named + [c])
            red = 1.0 - np.nansum(trial) / np.nansum(current_pw)
            better = float(np.mean(trial < current_pw))
            row = _row(c, "power", red, better, "", after=named)
            tested.append(row)
            bar = threshold if not named else max(threshold, LATER_THRESHOLD)
            if red >= bar and better > 0.5 and (best is None or red > best[1]):
                best = (c, red, trial, row)
        if best is None:
            break
        named.append(best[0])
        best[3]["named"] = True
        current_pw = best[2]
    if "battery_sag" in candidates:
        red, better, r_fold = _loo_voltage(samples, base)
        row = _row("battery_sag", "voltage", red, better, "")
        tested.append(row)
        if red is not None and red >= threshold and better > 0.5:
            row["named"] = True
            if "battery_sag" not in named:
                named.append("battery_sag")
    base_eff = fit_power(samples, base, start, ("figure_of_merit",))
    sims0 = [
        resimulate(r, base, base_eff) for r in records
    ]  # in-sample: only for the gps test's distances
    if "gps_noise" in candidates:
        red, better, _sigma, infl = _loo_gps(records, sims0)
        row = _row(
            "gps_noise",
            "distance",
            red,
            better,
            f"explains a {100 * (infl - 1):.2f} % longer measured "
            f"distance (named only above {100 * MIN_GPS_INFLATION:.0f} %)",
        )
        tested.append(row)
        if red is not None and red >= threshold and better > 0.5 and infl - 1 >= MIN_GPS_INFLATION:
            named.append("gps_noise")
            row["named"] = True

    # --- step 1 and 3: held-out re-simulations of the baseline and of the extended model --------
    # the cruise speed the autopilot really flew is calibrated too when the commanded speed does not
    # reproduce the flying times (ArduCopter rarely reaches WPNAV_SPEED on short legs)
    t_err = [
        abs(summarize_airborne(s).time_s / summarize_airborne(r).time_s - 1)
        for r, s in zip(records, sims0)
    ]
    if calibrate_speed is None:
        calibrate_speed = bool(np.mean(t_err) > SPEED_CALIBRATION_ABOVE)
    base_rows, ext_rows, comps = [], [], []
    sigmas = [estimate_gps_sigma(r) for r in records]
    for i, r in enumerate(records):
        train = [s for j, s in enumerate(samples) if j != i]
        e0 = fit_power(train, base, start, ("figure_of_merit",))
        e1 = _fit(train, base, start, named)
        if (
            calibrate_speed
        ):  # each model its own: a named wind, say, already explains part of the time
            train_r = [x for j, x in enumerate(records) if j != i]
            e0 = fit_speed_factor(train_r, base, e0)
            e1 = (
                fit_speed_factor(train_r, base, e1)
                if named
                else e1.replace(speed_factor=e0.speed_factor)
            )
        s_i = (
            float(np.median([sg for j, sg in enumerate(sigmas) if j != i]))
            if "gps_noise" in named
            else 0.0
        )
        sim0, sim1 = resimulate(r, base, e0), resimulate(r, base, e1)
        meas = summarize_airborne(r)
        b = _compare(r, sim0, meas, samples[i], base, e0, 0.0)
        x = _compare(r, sim1, meas, samples[i], base, e1, s_i)
        base_rows.append(b)
        ext_rows.append(x)
        if keep_comparisons:
            comps.append(
                FlightComparison(
                    r.name,
                    r,
                    sim0,
                    sim1,
                    model_power(samples[i], base, e0),
                    model_power(samples[i], base, e1),
                    samples[i],
                    {"baseline": b, "extended": x},
                )
            )
    baseline, extended = _errors(base_rows), _errors(ext_rows)
    full = _fit(samples, base, start, named)
    full_base = fit_power(samples, base, start, ("figure_of_merit",))
    if calibrate_speed:
        full_base = fit_speed_factor(records, base, full_base)
        full = (
            fit_speed_factor(records, base, full)
            if named
            else full.replace(speed_factor=full_base.speed_factor)
        )
        notes.append(
            f"flying times did not match at the commanded speed (mean {100 * np.mean(t_err):.1f} "
            "%): "
            f"calibrated the flown cruise speed to {full_base.speed_factor:.3f} x commanded"
        )
    causes = []
    for name in named:
        ev = next(t for t in tested if t["cause"] == name and t.get("named"))
        ev = {k: v for k, v in ev.items() if k not in ("cause", "named")}
        ev["test"] = TEST
        causes.append(
            Cause(
                name,
                _report_params(name, full, base, samples, records, float(np.median(sigmas))),
                ev,
            )
        )
    ratio = lambda a, b: a / b if b > 0 else float("inf")  # noqa: E731
    gain = ratio(baseline.energy_error_pct, extended.energy_error_pct)
    by_channel = {
        "energy": gain,
        "charge": ratio(baseline.charge_error_pct, extended.charge_error_pct),
        "distance": ratio(baseline.distance_error_pct, extended.distance_error_pct),
        "power": ratio(baseline.power_rmse_w, extended.power_rmse_w),
    }
    return Diagnosis(
        [r.name for r in records],
        base.name,
        baseline,
        extended,
        causes,
        gain,
        by_channel,
        TEST.replace(f"least {THRESHOLD:.0%}", f"least {threshold:.0%}"),
        notes,
        tested,
        full_base,
        full,
        comps,
    )


def _row(cause, channel, red, better, note, after=()):
    return {
        "cause": cause,
        "channel": channel,
        "heldout_mse_reduction": red,
        "flights_improved": better,
        "given": list(after),
        "note": note,
        "named": False,
    }


def _fit(train: list[Sampled], base: VehicleType, start: Effects, causes: list[str]) -> Effects:
    free = ("figure_of_merit",) + tuple(p for c in causes for p in CAUSE_PARAMS.get(c, ()))
    e = fit_power(train, base, start, free)
    if "battery_sag" in causes:
        e = fit_resistance(train, base, e)
    return e


def _loo_power(
    samples: list[Sampled], base: VehicleType, start: Effects, causes: list[str]
) -> np.ndarray:
    out = []
    for i, s in enumerate(samples):
        e = _fit([x for j, x in enumerate(samples) if j != i], base, start, causes)
        out.append(power_mse(s, base, e))
    return np.array(out)


def _loo_voltage(samples: list[Sampled], base: VehicleType):
    b, x, rs = [], [], []
    for i, s in enumerate(samples):
        train = [t for j, t in enumerate(samples) if j != i]
        e = fit_resistance(train, base, Effects())
        rs.append(e.resistance_ohm)
        b.append(voltage_mse(s, base, Effects()))
        x.append(voltage_mse(s, base, e))
    b, x = np.array(b), np.array(x)
    if not np.any(np.isfinite(b)):
        return None, None, rs
    return 1.0 - np.nansum(x) / np.nansum(b), float(np.mean(x < b)), rs


def _loo_gps(records: list[FlightRecord], sims: list[FlightRecord]):
    sig = [estimate_gps_sigma(r) for r in records]
    b, x, infls = [], [], []
    for i, (r, s) in enumerate(zip(records, sims)):
        d_meas = summarize_airborne(r).distance_m
        d_sim = summarize_airborne(s).distance_m
        si = float(np.median([v for j, v in enumerate(sig) if j != i]))
        infl = measured_distance_inflation(_steps(s), si)
        infls.append(infl)
        b.append(((d_sim - d_meas) / d_meas) ** 2)
        x.append(((d_sim * infl - d_meas) / d_meas) ** 2)
    b, x = np.array(b), np.array(x)
    return (
        1.0 - x.sum() / max(b.sum(), 1e-18),
        float(np.mean(x < b)),
        float(np.median(sig)),
        float(np.median(infls)),
    )


def _steps(sim: FlightRecord) -> np.ndarray:
    p = sim.local_position()[:, :2]
    return np.linalg.norm(np.diff(p, axis=0), axis=1)


def _compare(
    r: FlightRecord,
    sim: FlightRecord,
    meas,
    s: Sampled,
    base: VehicleType,
    e: Effects,
    gps_sigma: float,
) -> dict:
    ss = summarize_airborne(sim)
    infl = measured_distance_inflation(_steps(sim), gps_sigma) if gps_sigma > 0 else 1.0
    pm = model_power(s, base, e)
    use = s.airborne & np.isfinite(s.power)
    charge_meas = _charge(r)
    charge_sim = _charge(sim)
    return {
        "flight": r.name,
        "time_meas_s": meas.time_s,
        "time_sim_s": ss.time_s,
        "distance_meas_m": meas.distance_m,
        "distance_sim_m": ss.distance_m * infl,
        "energy_meas_j": meas.energy_j,
        "energy_sim_j": ss.energy_j,
        "charge_meas_mah": charge_meas,
        "charge_sim_mah": charge_sim,
        "power_rmse_w": float(np.sqrt(np.mean((pm[use] - s.power[use]) ** 2)))
        if use.any()
        else float("nan"),
    }


def _charge(r: FlightRecord) -> float:
    from couav.energy.metrics import airborne_interval

    if "current" not in r:
        return float("nan")
    t0, t1 = airborne_interval(r)
    m = (r.t >= t0) & (r.t <= t1) & np.isfinite(r["current"])
    if m.sum() < 2:
        return float("nan")
    return float(np.trapezoid(r["current"][m], r.t[m]) / 3.6)


def _errors(rows: list[dict]) -> Errors:
    def pct(a, b):
        v = [
            abs(r[a] - r[b]) / abs(r[b])
            for r in rows
            if np.isfinite(r[a]) and np.isfinite(r[b]) and r[b]
        ]
        return 100 * float(np.mean(v)) if v else float("nan")

    p = [r["power_rmse_w"] for r in rows if np.isfinite(r["power_rmse_w"])]
    return Errors(
        pct("energy_sim_j", "energy_meas_j"),
        pct("time_sim_s", "time_meas_s"),
        pct("distance_sim_m", "distance_meas_m"),
        float(np.sqrt(np.mean(np.square(p)))) if p else float("nan"),
        pct("charge_sim_mah", "charge_meas_mah"),
    )


def _report_params(
    name: str, e: Effects, base: VehicleType, samples: list[Sampled], records, gps_sigma
) -> dict:
    veh = e.vehicle(base)
    eta = veh.rotor.drivetrain_efficiency
    m = veh.mass_kg
    if name == "wind":
        sp = float(np.hypot(e.wind_e, e.wind_n))
        toward = float(np.degrees(np.arctan2(e.wind_e, e.wind_n)) % 360)
        return {
            "speed_mps": sp,
            "toward_deg": toward,
            "from_deg": (toward + 180) % 360,
            "east_mps": e.wind_e,
            "north_mps": e.wind_n,
        }
    if name == "payload":
        pl = [s.payload_kg for s in samples if s.payload_kg > 0]
        p = float(np.mean(pl)) if pl else 0.5
        dp = float(hover_power_w(veh.rotor, m + e.payload_factor * p) - hover_power_w(veh.rotor, m))
        return {"power_per_kg_w": dp / p, "payload_factor": e.payload_factor, "at_payload_kg": p}
    if name == "acceleration":
        v = float(
            np.median(
                [
                    r.meta.commanded.speed_mps or veh.limits.speed_h_mps
                    for r in records
                    if r.meta.commanded
                ]
                or [veh.limits.speed_h_mps]
            )
        )
        return {
            "accel_factor": e.accel_factor,
            "energy_per_speed_up_j": e.accel_factor * 0.5 * m * v * v / eta,
            "at_speed_mps": v,
        }
    if name == "climb":
        return {
            "climb_factor": e.climb_factor,
            "power_per_mps_climb_w": e.climb_factor * m * G / eta,
        }
    if name == "speed":
        z = np.zeros((4, 3))
        z[:, 0] = [2.0, 4.0, 6.0, 8.0]
        pw = power_terms(
            veh.rotor, z, np.zeros((4, 3)), z, np.full(4, m), np.full(4, RHO0)
        ).electrical_w
        return {
            "drag_area_m2": float(veh.rotor.drag_area_m2),
            "power_w_at_mps": {str(int(v)): float(p) for v, p in zip(z[:, 0], pw)},
        }
    if name == "air_density":
        h0 = float(hover_power_w(veh.rotor, m, RHO0))
        h1 = float(hover_power_w(veh.rotor, m, RHO0 * (1.1) ** e.density_exponent))
        return {
            "density_exponent": e.density_exponent,
            "hover_power_change_pct_per_10pct_density": 100 * (h1 / h0 - 1),
        }
    if name == "battery_sag":
        return {"resistance_ohm": e.resistance_ohm, "loss_ohm": e.loss_ohm}
    if name == "gps_noise":
        return {"sigma_m": gps_sigma}
    return {}
