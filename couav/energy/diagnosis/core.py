"""What the simulation gets wrong about measured flights, why, and how much a fix gains.

1. The baseline: the flight model with the vehicle type as written (its motion, acceleration and
   climb physics, pack resistance) in still air, no payload, its hover efficiency calibrated.
   Each flight's commanded path is re-simulated by a model fitted without it, and every energy
   error is split in two: the power part (the model's
   power along the *measured* motion against the measured energy) and the time part (the
   re-simulation against that: where and how fast the vehicle flew).
2. Candidate causes, power (``wind``, ``payload``, ``acceleration``, ``climb``, ``speed``,
   ``air_density``), battery (``battery_sag``), measurement (``gps_noise``) and motion
   (``cruise_speed``, ``horizontal_accel``, ``vertical_speed``, ``landing``, ``dwell``,
   ``waypoint_stops``, ``corner_speed``, measured on the flights: ``motion.py``). A cause is
   named only when it shows in its evidence (power, voltage or the motion statistics, held
   out) *and* lowers the held-out error of its channel: energy (its power part for power
   causes, its time part for motion causes), charge (``battery_sag``) or distance (``gps_noise``).
3. Selection is nested in the cross-validation: the causes that predict a flight were chosen and
   fitted on the other flights only (inner folds inside each outer fold), so the extended model's
   errors are as held out as the baseline's. The causes reported are those chosen on all flights.
4. What is left is reported as unexplained, with its size, not pinned on the nearest candidate.

Folds: leave one flight out up to 8 flights, 5 interleaved folds beyond (every flight is still
predicted by a model that never saw it). Re-simulations of many flights are flown as one fleet.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from couav.energy.calibration.effects import (
    CAUSES as POWER_VOCABULARY,
)
from couav.energy.calibration.effects import (
    RHO0,
    Effects,
    Sampled,
    coarsen,
    estimate_gps_sigma,
    measured_distance_inflation,
    model_power,
    model_voltage,
    sample,
    with_hover_masses,
)
from couav.energy.calibration.fitting import (
    CAUSE_PARAMS,
    bounds,
    fit_power,
    fit_resistance,
    power_mse,
    voltage_mse,
)
from couav.energy.calibration.resim import (
    TrackWarning,
    commanded_of,
    mission_of,
    resimulate_many,
)
from couav.energy.diagnosis.motion import (
    CORNER_FACTOR_BOUNDS,
    MOTION_CAUSES,
    MotionStats,
    fit_motion,
    measure,
)
from couav.energy.estimators.physics import navigation_of
from couav.energy.metrics import airborne_interval, summarize_airborne
from couav.energy.model import G, VehicleType, hover_power_w, load_vehicle_type, power_terms
from couav.energy.serial import plain
from couav.errors import ValidationError
from couav.records import FlightRecord

POWER_CAUSES = ("wind", "payload", "acceleration", "climb", "speed", "air_density")
CAUSES = POWER_CAUSES + ("battery_sag", "gps_noise") + MOTION_CAUSES
assert set(POWER_CAUSES) | {"battery_sag", "gps_noise"} == set(POWER_VOCABULARY)
CHANNEL = {
    **{c: "energy (power part)" for c in POWER_CAUSES},
    **{c: "energy (time part)" for c in MOTION_CAUSES},
    "battery_sag": "charge",
    "gps_noise": "distance",
}
# a cause must lower its channel's held-out mean absolute error by this share and this much
GATE_REL = 0.20
GATE_ABS_PCT = 0.25
LATER_GATE_REL = 0.35  # ... and a cause tested after others were named, these
LATER_GATE_ABS_PCT = 0.5
# ... and its evidence: the held-out power MSE cut by at least this share. A hidden effect of field
# size explains most of the misfit (0.75-0.97 on the independent truth's wind, payload and climb);
# a candidate that fits part of a power curve of another shape than couav's (drag area for a
# flatter curve, on flights with nothing hidden) explains 0.3-0.6 of it
EVIDENCE_POWER = 2 / 3
# ... except a payload the records state (each record's payload_kg): the baseline ignores a known
# mass, and the cause only fits what it costs; its evidence bar is the noise floor (the commercial
# quad's payload explains 0.64 of a misfit that its other differences share)
EVIDENCE_KNOWN = 0.10
EVIDENCE_VOLTAGE = 0.30  # battery_sag: held-out voltage MSE
RESISTANCE_OFF = 0.30  # battery_sag: and a resistance this far from the vehicle type's
MIN_GPS_INFLATION = 0.02  # gps_noise must explain at least this much extra measured distance
MIN_GPS_SIGMA_M = 0.15  # and be noisier than a good receiver (a few cm per fix is normal)
MAX_POWER_CAUSES = 3
LOO_UP_TO = 8  # flights: leave one out; more: K_FOLDS interleaved folds
# a selection judges a cause on at least this many held-out flights, as a diagnosis needs: an
# inner fold of fewer training flights (each predicted from one other) names nothing
MIN_SELECT_FLIGHTS = 3
K_FOLDS = 5
UNEXPLAINED_PCT = 1.0  # a held-out error part above this is reported as unexplained
FIT_BIN_S = 2.0  # s: the fits see each flight in bins this long
GATE_DT = 0.2  # s: the step of the re-simulations that test a motion cause
THRESHOLD = GATE_REL
TEST = (
    "nested cross-validation (leave one flight out up to 8 flights, 5 folds beyond; causes are "
    f"chosen and fitted inside each fold): a cause is named when it lowers the held-out error of "
    f"its channel by at least {GATE_REL:.0%} and {GATE_ABS_PCT} points ({LATER_GATE_REL:.0%} and "
    f"{LATER_GATE_ABS_PCT} given causes named before it) on more than half of the flights (a power "
    "cause: its power MSE lower on more than half, its energy error on at least half), and its "
    "own evidence shows held out (power or voltage MSE, or the motion measured); motion causes "
    "that fail alone are tried together, then each dropped whose removal costs the held-out "
    "error less than the later gate"
)


@dataclass
class Errors:
    """Held-out errors of one model over the flights (mean absolute %, RMS W).

    ``energy_power_part_pct``: the model's power along the measured motion against the measured
    energy; ``energy_time_part_pct``: the re-simulation's energy against that (the motion)."""

    energy_error_pct: float
    time_error_pct: float
    distance_error_pct: float
    power_rmse_w: float
    charge_error_pct: float = float("nan")
    energy_power_part_pct: float = float("nan")
    energy_time_part_pct: float = float("nan")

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
    unexplained: dict = field(default_factory=dict)
    per_flight: list[dict] = field(default_factory=list)
    folds: list[dict] = field(default_factory=list)
    vehicle: VehicleType | None = None
    navigation: tuple = ("direct", {})  # how the flights' autopilot navigated (model files)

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
                "unexplained": self.unexplained,
                "per_flight": self.per_flight,
                "folds": self.folds,
                "test": self.test,
                "tested": self.tested,
                "warnings": self.warnings,
            }
        )

    def summary(self) -> str:
        """What the diagnosis found, in a few lines for a terminal."""
        b, x = self.baseline, self.extended
        held_out = "held out (nested cross-validation)"
        lines = [f"{len(self.flights)} flights of {self.vehicle_type}; {held_out}:"]
        for label, e in (("baseline", b), ("extended", x)):
            lines.append(
                f"  {label}: energy {e.energy_error_pct:.2f} % (power part "
                f"{e.energy_power_part_pct:.2f} %, time part {e.energy_time_part_pct:.2f} %), time "
                f"{e.time_error_pct:.2f} %, distance {e.distance_error_pct:.2f} %, power RMSE "
                f"{e.power_rmse_w:.1f} W"
            )
        lines.append(f"  gain (baseline / extended energy error): {self.gain:.2f}")
        if not self.causes:
            lines.append("causes: none (no candidate lowered its held-out error enough)")
        for c in self.causes:
            p = ", ".join(
                f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                for k, v in c.params.items()
                if not isinstance(v, dict)
            )
            ev = c.evidence
            lines.append(
                f"cause: {c.name} ({p}); held-out {ev['channel']} error "
                f"{ev['heldout_error_pct_without']:.2f} % -> {ev['heldout_error_pct_with']:.2f} %"
            )
        for said in self.unexplained.get("said", []):
            lines.append(f"unexplained: {said}")
        return "\n".join(lines)

    def model(self):
        """The physics model these flights calibrate: the vehicle type with every named cause
        fitted on all flights (power, battery and motion), its held-out error as the
        uncertainty; save it and ``couav energy predict --model`` flies plans with it."""
        from couav.energy.estimators.physics import PhysicsModel

        rel = [r["extended"]["energy_error_pct"] / 100 for r in self.per_flight]
        return PhysicsModel(
            self.vehicle,
            self.extended_effects,
            ("figure_of_merit",)
            + tuple(p for c in self.causes for p in CAUSE_PARAMS.get(c.name, ())),
            [c.name for c in self.causes],
            float(np.sqrt(np.mean(np.square(rel)))) if rel else 0.1,
            {"cv": "nested", "energy_error_pct": self.extended.energy_error_pct},
            list(self.flights),
            self.navigation[0],
            dict(self.navigation[1]),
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
        f"known types: {known}): pass one (--vehicle-type NAME or FILE.json)"
    )


def _usable(records: list[FlightRecord], notes: list[str]) -> list[FlightRecord]:
    keep = []
    for r in records:
        if np.isfinite(r.power()).sum() < 10:
            notes.append(
                f"{r.name}: no battery data, left out (energy and power cannot be compared)"
            )
            continue
        try:
            with warnings.catch_warnings(record=True) as seen:
                warnings.simplefilter("always")
                commanded_of(r)
        except ValidationError:
            notes.append(f"{r.name}: no commanded path, left out (nothing to re-simulate)")
            continue
        notes.extend(str(w.message) for w in seen if issubclass(w.category, TrackWarning))
        keep.append(r)
    return keep


# --- one flight's figures ----------------------------------------------------------------------


@dataclass
class _Flight:
    record: FlightRecord
    fine: Sampled  # the measured motion on the 0.2 s grid
    coarse: Sampled  # in 1 s bins, for the fits
    interval: tuple[float, float]
    energy_j: float  # measured, take-off to touch-down
    charge_mah: float
    mission: object
    motion: MotionStats
    gps_sigma: float
    # from the baseline's held-out re-simulation: its distance and steps (for the GPS test) and
    # the time part of its energy error (what a motion cause must lower)
    sim_distance: tuple = ()
    time_part_pct: float = float("nan")


def _prepare(r: FlightRecord) -> _Flight:
    s = sample(r)
    t0, t1 = airborne_interval(r)
    meas = summarize_airborne(r)
    mission = mission_of(r)
    return _Flight(
        r,
        s,
        coarsen(s, FIT_BIN_S),
        (t0, t1),
        meas.energy_j,
        _charge(r),
        mission,
        measure(r, mission),
        estimate_gps_sigma(r),
    )


def _along(f: _Flight, base: VehicleType, e: Effects) -> tuple[float, np.ndarray]:
    """The model's energy along the measured motion from take-off to touch-down, and its power."""
    p = model_power(f.fine, base, e)
    m = (f.fine.t >= f.interval[0]) & (f.fine.t <= f.interval[1])
    return float(np.trapezoid(p[m], f.fine.t[m])) if m.sum() > 1 else float("nan"), p


def _charge_along(f: _Flight, base: VehicleType, e: Effects) -> float:
    """Charge the modelled pack would give for the measured power, mAh (take-off to
    touch-down)."""
    s = f.fine
    v = model_voltage(s, base, e)
    m = (s.t >= f.interval[0]) & (s.t <= f.interval[1]) & np.isfinite(s.power) & (v > 1)
    if m.sum() < 2:
        return float("nan")
    return float(np.trapezoid(s.power[m] / v[m], s.t[m]) / 3.6)


def _charge(r: FlightRecord) -> float:
    if "current" not in r:
        return float("nan")
    t0, t1 = airborne_interval(r)
    m = (r.t >= t0) & (r.t <= t1) & np.isfinite(r["current"])
    if m.sum() < 2:
        return float("nan")
    return float(np.trapezoid(r["current"][m], r.t[m]) / 3.6)


# --- the nested folds ----------------------------------------------------------------------------


def fold_groups(n: int) -> list[int]:
    """Fold of each flight: its own up to LOO_UP_TO flights, else K_FOLDS interleaved."""
    return list(range(n)) if n <= LOO_UP_TO else [i % K_FOLDS for i in range(n)]


class _Fits:
    """Power fits cached by (training set, causes): the nested folds share most of them."""

    def __init__(self, flights: list[_Flight], base: VehicleType) -> None:
        self.flights, self.base = flights, base
        self._cache: dict = {}

    def power(self, train: frozenset, causes: tuple[str, ...]) -> Effects:
        key = (train, tuple(sorted(causes)))
        if key not in self._cache:
            everyone = frozenset(range(len(self.flights)))
            # every fold starts from the fit on all flights: a few steps from its own optimum
            start = Effects() if train == everyone else self.power(everyone, causes)
            samples = [self.flights[i].coarse for i in sorted(train)]
            free = ("figure_of_merit",) + tuple(
                p for c in sorted(causes) for p in CAUSE_PARAMS.get(c, ())
            )
            self._cache[key] = fit_power(samples, self.base, start, free)
        return self._cache[key]

    def resistance(self, train: frozenset) -> float:
        key = (train, "R")
        if key not in self._cache:
            samples = [self.flights[i].coarse for i in sorted(train)]
            self._cache[key] = fit_resistance(samples, self.base, Effects()).resistance_ohm
        return self._cache[key]


def _schemes(groups: list[int]) -> tuple[list[tuple[int, frozenset]], dict]:
    """The outer scheme (each flight with the flights it may be fitted on) and, per outer fold,
    the inner scheme (each training flight with the flights of neither its fold nor the outer
    one)."""
    n = len(groups)
    folds = sorted(set(groups))
    outer = [(i, frozenset(j for j in range(n) if groups[j] != groups[i])) for i in range(n)]
    inner = {}
    for g in folds:
        inner[g] = [
            (i, frozenset(j for j in range(n) if groups[j] not in (g, groups[i])))
            for i in range(n)
            if groups[i] != g
        ]
    return outer, inner


# --- the diagnosis -------------------------------------------------------------------------------


def diagnose(
    measured,
    vehicle: VehicleType | str | None = None,
    model=None,
    candidates=CAUSES,
    keep_comparisons: bool = False,
) -> Diagnosis:
    """Diagnose measured flights (records or log paths) of one vehicle type; see the module doc."""
    with warnings.catch_warnings():
        # said once per record, in the diagnosis' warnings, not at every re-simulation
        warnings.simplefilter("ignore", TrackWarning)
        return _diagnose(measured, vehicle, model, candidates, keep_comparisons)


def _diagnose(measured, vehicle, model, candidates, keep_comparisons) -> Diagnosis:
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
        warnings.warn(n, stacklevel=3)
    unknown = [c for c in candidates if c not in CAUSES]
    if unknown:
        raise ValidationError(
            f"unknown candidate cause(s) {unknown}; known: {list(CAUSES)}", "candidates"
        )
    # each flight's weight from its hover thrust demand, when the logs measured it
    records = with_hover_masses(records, base)
    flights = [_prepare(r) for r in records]
    n = len(flights)
    groups = fold_groups(n)
    outer, inner = _schemes(groups)
    fits = _Fits(flights, base)
    tested: list[dict] = []

    # the baseline, re-simulated held out: the motion statistics of its re-simulations are what
    # each motion statistic measured on a flight is compared with
    base_eff = [fits.power(train, ()) for _, train in outer]
    base_sims = resimulate_many(records, [base] * n, base_eff)
    sim_motion = [measure(s, f.mission) for s, f in zip(base_sims, flights)]
    braked = _braking_to_rest(base, [f.motion for f in flights], sim_motion)
    if braked is not None:
        base, note = braked
        notes.append(note)
        fits = _Fits(flights, base)
        base_eff = [fits.power(train, ()) for _, train in outer]
        base_sims = resimulate_many(records, [base] * n, base_eff)
        sim_motion = [measure(s, f.mission) for s, f in zip(base_sims, flights)]
    corner_exp = _corner_exponent(records, flights, base, base_eff, sim_motion, candidates)
    rows_b = [_compare(f, s, base, e, 0.0) for f, s, e in zip(flights, base_sims, base_eff)]
    for f, s, r in zip(flights, base_sims, rows_b):
        f.sim_distance = (summarize_airborne(s).distance_m, _steps(s))
        # an inner fold compares a motion cause with this (the outer fold's baseline): the
        # baseline's motion is the vehicle type's in every fold, and its hover efficiency,
        # the only thing fitted, scales the re-simulated and the along-motion energy alike
        f.time_part_pct = 100 * abs(r["energy_sim_j"] - r["energy_along_j"]) / r["energy_meas_j"]
    ctx = _Context(flights, base, fits, sim_motion, groups, candidates, corner_exp)

    # causes chosen on each outer fold's training flights only (nested), and on all flights
    chosen = {g: ctx.select(inner[g], None) for g in inner}
    small = sorted(g for g in inner if len(inner[g]) < MIN_SELECT_FLIGHTS)
    if small:
        notes.append(
            f"{len(small)} of {len(inner)} folds have fewer than {MIN_SELECT_FLIGHTS} training "
            "flights to choose causes on held out: their extended model is the baseline"
        )
    reported = ctx.select(outer, tested)

    # the extended model of each outer fold, re-simulated on its held-out flight
    ext_eff = [ctx.model(train, chosen[groups[i]]) for i, train in outer]
    ext_sims = resimulate_many(records, [base] * n, ext_eff)
    rows_x, per_flight, comps = [], [], []
    for i, f in enumerate(flights):
        b = rows_b[i]
        gps = 0.0
        if "gps_noise" in chosen[groups[i]]:
            gps = float(np.median([flights[j].gps_sigma for j in outer[i][1]]))
        x = _compare(f, ext_sims[i], base, ext_eff[i], gps)
        rows_x.append(x)
        per_flight.append(
            {
                "flight": f.record.name,
                "fold": groups[i],
                "causes": sorted(chosen[groups[i]]),
                "baseline": _row_pct(b),
                "extended": _row_pct(x),
            }
        )
        if keep_comparisons:
            comps.append(
                FlightComparison(
                    f.record.name,
                    f.record,
                    base_sims[i],
                    ext_sims[i],
                    model_power(f.fine, base, base_eff[i]),
                    model_power(f.fine, base, ext_eff[i]),
                    f.fine,
                    {"baseline": b, "extended": x},
                )
            )
    baseline, extended = _errors(rows_b), _errors(rows_x)
    everyone = frozenset(range(n))
    full = ctx.model(everyone, reported)
    full_base = fits.power(everyone, ())
    causes = [
        Cause(name, ctx.report_params(name, full, reported), reported[name]["evidence"])
        for name in _ordered(reported)
    ]
    ratio = lambda a, b: a / b if b > 0 else float("inf")  # noqa: E731
    gain = ratio(baseline.energy_error_pct, extended.energy_error_pct)
    by_channel = {
        "energy": gain,
        "charge": ratio(baseline.charge_error_pct, extended.charge_error_pct),
        "distance": ratio(baseline.distance_error_pct, extended.distance_error_pct),
        "power": ratio(baseline.power_rmse_w, extended.power_rmse_w),
    }
    fold_rows = [
        {"fold": g, "flights": [flights[i].record.name for i in range(n) if groups[i] == g]}
        | {"causes": sorted(chosen[g])}
        for g in sorted(chosen)
    ]
    disagree = [r for r in fold_rows if set(r["causes"]) != set(reported)]
    if disagree:
        notes.append(
            f"{len(disagree)} of {len(fold_rows)} folds chose other causes than all flights "
            "together: " + "; ".join(f"fold {r['fold']}: {r['causes'] or 'none'}" for r in disagree)
        )
    return Diagnosis(
        [f.record.name for f in flights],
        base.name,
        baseline,
        extended,
        causes,
        gain,
        by_channel,
        TEST,
        notes,
        tested,
        full_base,
        full,
        comps,
        _unexplained(flights, base, ext_eff, extended, rows_x),
        per_flight,
        fold_rows,
        base,
        navigation_of(records),
    )


def _braking_to_rest(base: VehicleType, meas: list[MotionStats], sims: list[MotionStats]):
    """The vehicle type braking to rest at its stops (``motion.jerk_limited_braking``) when the
    flights' stops show it: the measured stops overshoot less than the re-simulated ones by more
    than the estimator's spread on most flights. How a vehicle stops is how its autopilot flies,
    whatever else is hidden, so it is part of the baseline (as the hover efficiency is), not a
    cause; (vehicle type, note) or None."""
    from couav.energy.diagnosis.motion import OVERSHOOT_M, agreement, difference

    if base.motion.jerk_limited_braking:
        return None
    d = difference(meas, sims, "overshoot_m")
    shown = sum(
        np.isfinite(a.overshoot_m) and np.isfinite(b.overshoot_m) for a, b in zip(meas, sims)
    )
    if not np.isfinite(d) or d >= -OVERSHOOT_M or shown < len(meas) / 2:
        return None
    if agreement(meas, sims, "overshoot_m") < 2 / 3:
        return None
    note = (
        f"the flights' stops come to rest at the point (median {-d:.2f} m less past them than "
        "the vehicle type's braking flies): the baseline brakes to rest "
        "(motion.jerk_limited_braking)"
    )
    return base.with_overrides({"motion.jerk_limited_braking": True}), note


def _corner_exponent(records, flights, base, base_eff, sim_motion, candidates) -> float:
    """How the model's corner statistic moves with its corner factor on these flights (the
    corner_speed cause's fit, ``motion.corner_exponent``): the baseline re-flown once at twice
    its factor, when the flights pass corners."""
    from couav.energy.diagnosis.motion import CORNER_EXPONENT_BOUNDS, corner_exponent

    f0 = base.motion.corner_accel_factor
    f1 = min(2.0 * f0, CORNER_FACTOR_BOUNDS[1])
    shown = [np.isfinite(f.motion.corner_s) for f in flights]
    if "corner_speed" not in candidates or sum(shown) <= len(flights) / 2 or f1 <= f0:
        return CORNER_EXPONENT_BOUNDS[0]
    probe = base.with_overrides({"motion.corner_accel_factor": f1})
    sims = resimulate_many(records, [probe] * len(records), base_eff)
    return corner_exponent(
        sim_motion, [measure(s, f.mission) for s, f in zip(sims, flights)], f0, f1
    )


def _ordered(reported: dict) -> list[str]:
    return sorted(reported, key=lambda c: -reported[c]["evidence"].get("error_cut_points", 0.0))


class _Context:
    """Everything a selection needs, shared by the outer and the inner schemes."""

    def __init__(self, flights, base, fits, sim_motion, groups, candidates, corner_exp) -> None:
        self.flights, self.base, self.fits = flights, base, fits
        self.corner_exp = corner_exp
        self.sim_motion, self.groups = sim_motion, groups
        self.candidates = [c for c in candidates]
        self._motion_cache: dict = {}

    # -- models --------------------------------------------------------------------------------
    def model(self, train: frozenset, chosen: dict) -> Effects:
        """Effects of the causes ``chosen`` (name -> what the selection found) fitted on
        ``train``: the power causes together, then each motion cause in the order it was
        chosen, against the re-simulations that had the ones before it."""
        power = tuple(c for c in chosen if c in POWER_CAUSES)
        e = self.fits.power(train, power)
        if "battery_sag" in chosen:
            e = e.replace(resistance_ohm=self.fits.resistance(train))
        over, _ = self.motion_chain(train, _motion_steps(chosen, self.sim_motion), {})
        return self._with_motion(e, over)

    def motion_chain(self, train: frozenset, steps: list, over: dict) -> tuple[dict, dict]:
        """The motion overrides of ``steps`` ((cause, the statistics it is fitted on), in the
        order chosen) on top of ``over``, and each cause's parameters as reported. Causes
        chosen together share their statistics: each is fitted against the motion those were
        flown with, then they are merged; a corner speed goes as sqrt(factor x accel_h), so a
        horizontal acceleration fitted beside it leaves the lateral acceleration it fitted."""
        over, params = dict(over), {}
        k = 0
        while k < len(steps):
            stats = steps[k][1]
            group = [c for c, st in steps[k:] if st is stats]
            snap, merged = dict(over), {}
            for c in group:
                fitted = self.motion_fit(train, c, stats, snap)
                if fitted is not None:
                    merged.update(fitted[0])
                    params[c] = dict(fitted[2])
            over.update(merged)
            if "motion.corner_accel_factor" in merged:
                key, a = "limits.accel_h_mps2", self.base.limits.accel_h_mps2
                f = merged["motion.corner_accel_factor"] * snap.get(key, a) / over.get(key, a)
                f = float(np.clip(f, *CORNER_FACTOR_BOUNDS))
                over["motion.corner_accel_factor"] = f
                params["corner_speed"]["corner_accel_factor"] = f
            k += len(group)
        return over, params

    @staticmethod
    def _with_motion(e: Effects, over: dict) -> Effects:
        if not over:
            return e
        over = dict(over)
        speed = over.pop("motion.cruise_speed_factor", e.speed_factor)
        return e.replace(speed_factor=speed, motion=over)

    def motion_fit(self, train: frozenset, cause: str, sims, current: dict):
        idx = sorted(train)
        cur = dict(current)
        speed = cur.get("motion.cruise_speed_factor", self.base.motion.cruise_speed_factor)
        return fit_motion(
            cause,
            [self.flights[i].motion for i in idx],
            [sims[i] for i in idx],
            self.base,
            cur,
            speed,
            self.corner_exp,
        )

    # -- selection -----------------------------------------------------------------------------
    def select(self, scheme: list[tuple[int, frozenset]], tested: list | None) -> dict:
        """The causes this scheme's held-out figures name: name -> {evidence, ...}."""
        chosen: dict = {}
        if len(scheme) < MIN_SELECT_FLIGHTS:
            return chosen
        self._select_power(scheme, chosen, tested)
        if "battery_sag" in self.candidates:
            self._battery(scheme, chosen, tested)
        if "gps_noise" in self.candidates:
            self._gps(scheme, chosen, tested)
        self._motion(scheme, chosen, tested)
        return chosen

    def _power_figures(self, scheme, causes):
        """Per held-out flight: |power part of the energy error| %, power MSE."""
        err, mse = [], []
        for i, train in scheme:
            f = self.flights[i]
            e = self.fits.power(train, causes)
            along, _ = _along(f, self.base, e)
            err.append(100 * abs(along / f.energy_j - 1))
            mse.append(power_mse(f.coarse, self.base, e))
        return np.array(err), np.array(mse)

    def _select_power(self, scheme, chosen, tested) -> None:
        cands = [c for c in POWER_CAUSES if c in self.candidates]
        train_all = set().union(*(t for _, t in scheme)) | {i for i, _ in scheme}
        payloads = {round(float(np.mean(self.flights[i].fine.payload_kg)), 3) for i in train_all}
        densities = {round(float(np.mean(self.flights[i].fine.air_density)), 4) for i in train_all}
        if "payload" in cands and payloads == {0.0}:
            cands.remove("payload")
            _note(tested, "payload", "no flight carried a payload: not testable")
        if "air_density" in cands and len(densities) < 2:
            cands.remove("air_density")
            _note(tested, "air_density", "every flight at one air density: not testable")
        named: list[str] = []
        err0, mse0 = self._power_figures(scheme, ())
        while len(named) < MAX_POWER_CAUSES:
            rows = []
            for c in cands:
                if c in named:
                    continue
                err1, mse1 = self._power_figures(scheme, tuple(named + [c]))
                cut = 1.0 - np.nansum(mse1) / max(np.nansum(mse0), 1e-12)
                row = _gate_row(c, err0, err1, given=named, paired=(mse0, mse1))
                row["heldout_power_mse_reduction"] = float(cut)
                at = self._at_bound(train_all, tuple(named + [c]), c)
                if at:
                    row["fit_at_bound"] = at
                bar = EVIDENCE_KNOWN if c == "payload" else EVIDENCE_POWER
                row["named"] = bool(row["passes"] and cut >= bar and not at)
                rows.append((c, err1, mse1, row))
            best = None
            for c, err1, mse1, row in rows:
                if tested is not None:
                    tested.append(row)
                if row["named"] and (best is None or row["error_cut_points"] > best[1]):
                    best = (c, row["error_cut_points"], err1, mse1, row)
            if best is None:
                break
            named.append(best[0])
            chosen[best[0]] = {"evidence": _evidence(best[4])}
            err0, mse0 = best[2], best[3]

    def _at_bound(self, train: frozenset | set, causes: tuple, cause: str) -> str:
        """The parameter of ``cause`` that its fit on ``train`` left at a physical bound, or "":
        a cause that must be pushed to the edge of physics to help has another shape than the
        residual (the battery's sag 'explained' by climbs costing nothing)."""
        e = self.fits.power(frozenset(train), causes)
        for name in CAUSE_PARAMS.get(cause, ())[:1]:
            lo, hi = bounds(name, self.base)
            v = float(getattr(e, name))
            if min(v - lo, hi - v) <= 1e-3 * (hi - lo):
                return f"{name} {v:.3g} (bounds {lo:g}..{hi:g})"
        return ""

    def _battery(self, scheme, chosen, tested) -> None:
        b_err, x_err, b_v, x_v, rs = [], [], [], [], []
        for i, train in scheme:
            f = self.flights[i]
            e0 = self.fits.power(train, ())
            r = self.fits.resistance(train)
            e1 = e0.replace(resistance_ohm=r)
            rs.append(r)
            if not np.isfinite(f.charge_mah):
                continue
            b_err.append(100 * abs(_charge_along(f, self.base, e0) / f.charge_mah - 1))
            x_err.append(100 * abs(_charge_along(f, self.base, e1) / f.charge_mah - 1))
            b_v.append(voltage_mse(f.coarse, self.base, e0))
            x_v.append(voltage_mse(f.coarse, self.base, e1))
        if not b_err:
            _note(tested, "battery_sag", "no voltage and current measured: not testable")
            return
        row = _gate_row("battery_sag", np.array(b_err), np.array(x_err))
        cut = 1.0 - np.nansum(x_v) / max(np.nansum(b_v), 1e-12)
        row["heldout_voltage_mse_reduction"] = float(cut)
        row["resistance_ohm"] = float(np.median(rs))
        row["vehicle_type_resistance_ohm"] = self.base.battery.internal_resistance_ohm
        # a pack's resistance is known to a third from its spec sheet: closer is not a cause
        off = abs(row["resistance_ohm"] / max(row["vehicle_type_resistance_ohm"], 1e-6) - 1)
        row["named"] = bool(row["passes"] and cut >= EVIDENCE_VOLTAGE and off > RESISTANCE_OFF)
        if tested is not None:
            tested.append(row)
        if row["named"]:
            chosen["battery_sag"] = {"evidence": _evidence(row)}

    def _gps(self, scheme, chosen, tested) -> None:
        b, x, infl, sig = [], [], [], {}
        for i, train in scheme:
            f = self.flights[i]
            s = float(np.median([self.flights[j].gps_sigma for j in train]))
            sig[i] = s
            d_meas = summarize_airborne(f.record).distance_m
            sim = f.sim_distance
            k = measured_distance_inflation(sim[1], s)
            infl.append(k)
            b.append(100 * abs(sim[0] / d_meas - 1))
            x.append(100 * abs(sim[0] * k / d_meas - 1))
        row = _gate_row("gps_noise", np.array(b), np.array(x))
        row["sigma_m"] = float(np.median(list(sig.values())))
        row["distance_inflation_pct"] = 100 * (float(np.median(infl)) - 1)
        row["named"] = bool(
            row["passes"]
            and np.median(infl) - 1 >= MIN_GPS_INFLATION
            and row["sigma_m"] >= MIN_GPS_SIGMA_M
        )
        if tested is not None:
            tested.append(row)
        if row["named"]:
            chosen["gps_noise"] = {"evidence": _evidence(row), "sigma": sig}

    def _motion(self, scheme, chosen, tested) -> None:
        """Forward selection of the motion causes: each round fits every remaining cause against
        the re-simulations with the causes chosen so far, names the one that lowers the time part
        of the energy error most (when it passes), and re-simulates with it."""
        from couav.energy.diagnosis.motion import RELEVANT, STATISTIC, ratio

        cands = [c for c in MOTION_CAUSES if c in self.candidates]
        stats = dict(enumerate(self.sim_motion))
        err0 = np.array([self.flights[i].time_part_pct for i, _ in scheme])
        over = {i: {} for i, _ in scheme}  # the motion chosen so far, per held-out flight
        named: list[str] = []
        while cands:
            trials = {}
            for c in cands:
                fitted = [(i, self.motion_fit(train, c, stats, over[i])) for i, train in scheme]
                shown = [x for x in fitted if x[1] is not None]
                if len(shown) <= len(fitted) / 2:
                    if not named:
                        _note(
                            tested,
                            c,
                            "within the measuring spread of the model's own motion "
                            f"({RELEVANT[c]:g}) or not shown by the flights",
                        )
                        if tested is not None and c in STATISTIC:
                            # its size: the flights' statistic over the baseline's (NaN: not
                            # shown), so what is left unexplained shows what it measured
                            meas = [f.motion for f in self.flights]
                            sims = [stats[i] for i in range(len(self.flights))]
                            tested[-1][STATISTIC[c] + "_measured_over_model"] = ratio(
                                meas, sims, STATISTIC[c]
                            )
                    continue
                agree = float(np.median([x[1][1] for x in shown]))
                trials[c] = (agree, {i: over[i] | (fx[0] if fx else {}) for i, fx in fitted})
            if not trials:
                break
            # every candidate of the round in one fleet
            results = self.motion_errors(scheme, [t[1] for t in trials.values()])
            best = None
            for (c, (agree, trial)), (err1, sims1) in zip(trials.items(), results):
                row = _gate_row(c, err0, err1, given=named)
                row["flights_agreeing"] = agree
                row["named"] = bool(row["passes"] and agree >= 2 / 3)
                if tested is not None:
                    tested.append(row)
                if row["named"] and (best is None or row["error_cut_points"] > best[1]):
                    best = (c, row["error_cut_points"], err1, sims1, trial, row)
            if best is None:
                self._motion_together(scheme, chosen, tested, trials, stats, over, err0, named)
                break
            c, _, err0, sims1, trial, row = best
            chosen[c] = {"evidence": _evidence(row), "stats_before": dict(stats)}
            named.append(c)
            cands.remove(c)
            over = trial
            for (i, _), sim in zip(scheme, sims1):
                stats[i] = measure(sim, self.flights[i].mission)

    def _motion_together(self, scheme, chosen, tested, trials, stats, over, err0, named) -> None:
        """The motion causes left that every flight shows alike (agreeing on >= 2/3), tried
        together: the time part is a net over a flight, so two errors of the model's motion that
        cancel (a cruise too fast, a landing too slow) each fail alone, the one fixed showing the
        other. Named together when they pass the gate as one, then each dropped again whose
        removal leaves the held-out error as low (backward elimination): none stays that the
        held-out flights do not need."""
        group = [c for c, (agree, _) in trials.items() if agree >= 2 / 3]
        if len(group) < 2:
            return

        def trials_of(groups):
            """Each group's overrides per held-out flight, fitted twice: on the statistics the
            baseline leaves, then each again on those the first fit leaves (a cruise speed
            measured beside a wrong acceleration is off by what the acceleration costs the
            legs' top speed: commercial seed 315 fitted 1.04-1.07 for a truth of 0.96 with the
            acceleration at 2.0 instead of 2.8); the errors of the second, and its
            statistics."""
            first = [
                {
                    i: self.motion_chain(train, [(c, stats) for c in g], over[i])[0]
                    for i, train in scheme
                }
                for g in groups
            ]
            second, refits = [], []
            for g, (_, sims) in zip(groups, self.motion_errors(scheme, first)):
                again = dict(stats)
                for (i, _), sim in zip(scheme, sims):
                    again[i] = measure(sim, self.flights[i].mission)
                steps = [(c, stats) for c in g] + [(c, again) for c in g]
                second.append(
                    {i: self.motion_chain(train, steps, over[i])[0] for i, train in scheme}
                )
                refits.append(again)
            return [
                (err, again) for (err, _), again in zip(self.motion_errors(scheme, second), refits)
            ]

        # the whole group first, then backward elimination: a cause whose fit works against the
        # others' (a climb speed on flights too slow elsewhere) goes before the gate is asked
        ((err1, again),) = trials_of([group])
        while len(group) > 1:
            drops = trials_of([[c for c in group if c != d] for d in group])
            # the cause whose removal costs least; kept when removing it costs the later gate
            cost, k = min(
                (float(np.nanmean(e)) - float(np.nanmean(err1)), k)
                for k, (e, _) in enumerate(drops)
            )
            if cost >= LATER_GATE_ABS_PCT:
                break
            err1, again = drops[k]
            del group[k]
        row = _gate_row(group[0], err0, err1, given=named) | {"cause": "+".join(group)}
        if not row["passes"]:
            if tested is not None:  # what the group left, reported as tried
                tested.append(dict(row, together_with=list(group)))
            return
        shared = dict(stats)  # one object: the causes chosen together are fitted together
        for c in group:
            ev = _evidence(row) | {"together_with": [x for x in group if x != c]}
            ev["flights_agreeing"] = trials[c][0]
            chosen[c] = {"evidence": ev, "stats_before": shared, "stats_again": again}
            if tested is not None:
                tested.append(dict(row, cause=c, named=True, together_with=ev["together_with"]))

    def motion_errors(self, scheme, trials: list[dict]) -> list[tuple[np.ndarray, list]]:
        """For each trial (motion overrides per held-out flight): |time part of the energy
        error| % of each held-out flight re-simulated with them, and the re-simulations; all
        trials of the scheme flown as one fleet."""
        recs, effs = [], []
        for over in trials:
            for i, train in scheme:
                recs.append(self.flights[i].record)
                effs.append(self._with_motion(self.fits.power(train, ()), over[i]))
        sims = resimulate_many(recs, [self.base] * len(recs), effs, dt=GATE_DT)
        out = []
        k = 0
        for _ in trials:
            err, mine = [], []
            for i, _train in scheme:
                f, e, sim = self.flights[i], effs[k], sims[k]
                along, _ = _along(f, self.base, e)
                err.append(100 * abs((summarize_airborne(sim).energy_j - along) / f.energy_j))
                mine.append(sim)
                k += 1
            out.append((np.array(err), mine))
        return out

    # -- reporting -----------------------------------------------------------------------------
    def report_params(self, name: str, e: Effects, found_all: dict) -> dict:
        everyone = frozenset(range(len(self.flights)))
        if name in MOTION_CAUSES:
            steps = _motion_steps(found_all, self.sim_motion)
            return self.motion_chain(everyone, steps, {})[1].get(name, {})
        if name == "gps_noise":
            return {"sigma_m": float(np.median([f.gps_sigma for f in self.flights]))}
        samples = [f.fine for f in self.flights]
        return _power_params(name, e, self.base, samples, [f.record for f in self.flights])


def _motion_steps(chosen: dict, baseline_stats) -> list:
    """The motion causes of ``chosen`` as ``motion_chain`` steps, in the order chosen: each on the
    statistics it was measured against, then a group chosen together once more on those its
    first fit left (``_motion_together``)."""
    steps = [
        (c, chosen[c]["stats_before"] if chosen[c] else baseline_stats)
        for c in chosen
        if c in MOTION_CAUSES
    ]
    steps += [
        (c, chosen[c]["stats_again"])
        for c in chosen
        if c in MOTION_CAUSES and chosen[c] and "stats_again" in chosen[c]
    ]
    return steps


def _note(tested, cause, note) -> None:
    if tested is not None:
        tested.append({"cause": cause, "channel": CHANNEL[cause], "note": note, "named": False})


def _gate_row(cause: str, err0: np.ndarray, err1: np.ndarray, given=(), paired=None) -> dict:
    """The gate of a cause on its channel's held-out errors without (``err0``) and with it
    (``err1``), per flight. ``paired``: (without, with) per flight of the evidence the cause is
    fitted to explain (a power cause: the power MSE along the measured motion); then the majority
    is counted on it, and the channel's error need only not rise on more flights than it falls.
    A flight's energy is a net over its legs: a wind costs upwind and gives back downwind, so the
    energy error of a flight can hardly move while its power along the flight is explained."""
    m0, m1 = float(np.nanmean(err0)), float(np.nanmean(err1))
    better = float(np.mean(err1 < err0)) if len(err0) else 0.0
    # a cause tested given others must clear a higher bar: what is left of a misspecified
    # model's error invites small real-but-spurious fixes
    rel, gap = (GATE_REL, GATE_ABS_PCT) if not given else (LATER_GATE_REL, LATER_GATE_ABS_PCT)
    if paired is None:
        majority = better > 0.5
    else:
        p0, p1 = (np.asarray(x, float) for x in paired)
        explained = float(np.mean(p1 < p0)) if len(p0) else 0.0
        majority = explained > 0.5 and better >= 0.5
    passes = m1 <= (1 - rel) * m0 and m0 - m1 >= gap and majority
    return {
        "cause": cause,
        "channel": CHANNEL[cause],
        "given": list(given),
        "heldout_error_pct_without": m0,
        "heldout_error_pct_with": m1,
        "error_cut_points": m0 - m1,
        "flights_improved": better,
        **({"flights_explained": explained} if paired is not None else {}),
        "passes": bool(passes),
        "named": False,
    }


def _evidence(row: dict) -> dict:
    ev = {k: v for k, v in row.items() if k not in ("cause", "named", "passes")}
    ev["test"] = TEST
    return ev


# --- comparing and summing up --------------------------------------------------------------------


def _steps(sim: FlightRecord) -> np.ndarray:
    p = sim.local_position()[:, :2]
    return np.linalg.norm(np.diff(p, axis=0), axis=1)


def _compare(f: _Flight, sim: FlightRecord, base: VehicleType, e: Effects, gps: float) -> dict:
    ss = summarize_airborne(sim)
    meas = summarize_airborne(f.record)
    infl = measured_distance_inflation(_steps(sim), gps) if gps > 0 else 1.0
    along, pm = _along(f, base, e)
    s = f.fine
    use = s.airborne & np.isfinite(s.power)
    return {
        "flight": f.record.name,
        "time_meas_s": meas.time_s,
        "time_sim_s": ss.time_s,
        "distance_meas_m": meas.distance_m,
        "distance_sim_m": ss.distance_m * infl,
        "energy_meas_j": meas.energy_j,
        "energy_sim_j": ss.energy_j,
        "energy_along_j": along,
        "charge_meas_mah": f.charge_mah,
        "charge_sim_mah": _charge(sim),
        "power_rmse_w": float(np.sqrt(np.mean((pm[use] - s.power[use]) ** 2)))
        if use.any()
        else float("nan"),
    }


def _row_pct(r: dict) -> dict:
    def pct(a, b):
        return 100 * (r[a] / r[b] - 1) if r[b] else float("nan")

    return {
        "energy_error_pct": pct("energy_sim_j", "energy_meas_j"),
        "energy_power_part_pct": pct("energy_along_j", "energy_meas_j"),
        "energy_time_part_pct": 100
        * (r["energy_sim_j"] - r["energy_along_j"])
        / r["energy_meas_j"],
        "time_error_pct": pct("time_sim_s", "time_meas_s"),
        "distance_error_pct": pct("distance_sim_m", "distance_meas_m"),
        "charge_error_pct": pct("charge_sim_mah", "charge_meas_mah"),
    }


def _errors(rows: list[dict]) -> Errors:
    def pct(a, b):
        v = [
            abs(r[a] - r[b]) / abs(r[b])
            for r in rows
            if np.isfinite(r[a]) and np.isfinite(r[b]) and r[b]
        ]
        return 100 * float(np.mean(v)) if v else float("nan")

    p = [r["power_rmse_w"] for r in rows if np.isfinite(r["power_rmse_w"])]
    time_part = [abs(r["energy_sim_j"] - r["energy_along_j"]) / r["energy_meas_j"] for r in rows]
    return Errors(
        pct("energy_sim_j", "energy_meas_j"),
        pct("time_sim_s", "time_meas_s"),
        pct("distance_sim_m", "distance_meas_m"),
        float(np.sqrt(np.mean(np.square(p)))) if p else float("nan"),
        pct("charge_sim_mah", "charge_meas_mah"),
        pct("energy_along_j", "energy_meas_j"),
        100 * float(np.nanmean(time_part)),
    )


def _unexplained(flights, base, effs, extended: Errors, rows) -> dict:
    """What the extended model still gets wrong, held out, and how it looks: a steady offset, a
    drift over each flight, or scatter."""
    trends, offsets = [], []
    for f, e in zip(flights, effs):
        _, p = _along(f, base, e)
        s = f.fine
        # the middle of the flight: take-off and landing would read as a drift
        t0, t1 = f.interval
        pad = 0.15 * (t1 - t0)
        m = s.airborne & np.isfinite(s.power) & (s.t >= t0 + pad) & (s.t <= t1 - pad)
        if m.sum() < 20:
            continue
        r = s.power[m] - p[m]
        tt = s.t[m] - s.t[m][0]
        # the drift with time, apart from what the residual owes to speed and climb (the power
        # curve's shape): a least-squares fit of the residual on time, speed, speed^2, climb
        h = np.hypot(s.vel[m, 0], s.vel[m, 1])
        X = np.column_stack([np.ones(m.sum()), tt, h, h * h, s.vel[m, 2]])
        coef = np.linalg.lstsq(X, r, rcond=None)[0]
        trends.append(float(coef[1]) * 600.0)
        offsets.append(float(np.mean(r)))
    hover = float(hover_power_w(base.rotor, base.mass_kg))
    out = {
        "energy_pct": extended.energy_error_pct,
        "energy_power_part_pct": extended.energy_power_part_pct,
        "energy_time_part_pct": extended.energy_time_part_pct,
        "time_pct": extended.time_error_pct,
        "power_rmse_w": extended.power_rmse_w,
        "power_drift_w_per_10min": float(np.median(trends)) if trends else float("nan"),
        "power_offset_spread_w": float(np.std(offsets)) if offsets else float("nan"),
    }
    said = []
    if extended.energy_power_part_pct > UNEXPLAINED_PCT:
        said.append(
            f"the power along the measured motion is still off by "
            f"{extended.energy_power_part_pct:.1f} % of the energy"
        )
    if extended.energy_time_part_pct > UNEXPLAINED_PCT:
        said.append(
            f"the re-simulated motion costs {extended.energy_time_part_pct:.1f} % of the energy "
            f"off (time {extended.time_error_pct:.1f} %)"
        )
    drift = out["power_drift_w_per_10min"]
    if np.isfinite(drift) and abs(drift) > 0.02 * hover:
        said.append(
            f"the measured power drifts {drift:+.1f} W per 10 min against the model within "
            "flights (no cause in the vocabulary drifts with time)"
        )
    out["said"] = said
    return out


def _power_params(
    name: str, e: Effects, base: VehicleType, samples: list[Sampled], records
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
        pl = [float(np.mean(s.payload_kg)) for s in samples if np.mean(s.payload_kg) > 0]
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
            "accel_factor": veh.rotor.accel_factor,
            "energy_per_speed_up_j": veh.rotor.accel_factor * 0.5 * m * v * v / eta,
            "at_speed_mps": v,
        }
    if name == "climb":
        return {
            "climb_factor": veh.rotor.climb_factor,
            "descent_recovery": veh.rotor.descent_recovery,
            "power_per_mps_climb_w": veh.rotor.climb_factor * m * G / eta,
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
        return {
            "resistance_ohm": veh.battery.internal_resistance_ohm,
            "vehicle_type_resistance_ohm": base.battery.internal_resistance_ohm,
        }
    return {}


__all__ = ["diagnose", "Diagnosis", "Cause", "Errors", "CAUSES", "CHANNEL", "TEST"]
