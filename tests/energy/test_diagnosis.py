"""The diagnosis against an independent truth (a fast subset of bench/diagnose.py) and bad input.

Each trial: 6 flight records written by the independent rotorcraft of ``truth/`` (Zeng et al.'s
power model, its own trapezoidal navigation, Tremblay's battery curve, its own sensors) with one
field-sized effect hidden, drawn from the trial's seed; only the files and the vehicle type reach
the diagnosis. The hidden effect must be named with its parameters within the truth's stated
tolerance and no other cause; flights with nothing hidden, and a motor that wears (outside the
vocabulary), must give no cause, with what is left reported as unexplained. Against today's
diagnosis (bench.baseline.BEFORE) these fail: it names climb, acceleration and battery_sag on
flights with nothing hidden, misses every motion effect, and leaves 13-17 % energy error on the
acceleration and landing flights (docs/benchmarks.md).
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from couav.energy.diagnosis import diagnose
from couav.energy.diagnosis.motion import STATISTIC
from couav.errors import ValidationError
from couav.records import FlightRecord

from .truth import EFFECTS, OUT_OF_VOCABULARY, SURVEY_EFFECTS, generate, records, score

SEEDS = {e: 11 + i for i, e in enumerate(EFFECTS)}
# the corner speed on a survey: the first seed after those whose hidden factor (0.8-1.0) is above
# 0.9, what a corner's time tells from the model's own spread on six flights (docs/energy.md,
# "The corner speed"); seed 24's 0.87 is not named (no false cause either)
SEEDS["corner_speed"] = 27
EXTENDED_ENERGY_PCT = 3.0  # the target, one seed per effect (the bench: over seeds)
MISSED: dict[str, float] = {}  # effect -> a looser bound its test seed needs (none now)


def _diagnose(paths, vehicle_type):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return diagnose([str(p) for p in paths], vehicle=str(vehicle_type))


@pytest.fixture(scope="module")
def diagnosed(tmp_path_factory):
    """Each effect's trial (its test seed), generated and diagnosed once for every test that
    reads it: (diagnosis, truth)."""
    done: dict = {}

    def get(effect: str):
        if effect not in done:
            paths, truth = generate(effect, SEEDS[effect], tmp_path_factory.mktemp(effect))
            done[effect] = (_diagnose(paths, truth.vehicle_type), truth)
        return done[effect]

    return get


@pytest.mark.parametrize("effect", EFFECTS + SURVEY_EFFECTS)
def test_hidden_effect_is_named_and_nothing_else(effect, diagnosed):
    d, truth = diagnosed(effect)
    j = json.loads(json.dumps(d.as_dict()))
    s = score(j, truth)
    assert s["false_causes"] == [], s
    assert s["named_correctly"], s
    assert j["extended"]["energy_error_pct"] <= MISSED.get(effect, EXTENDED_ENERGY_PCT), j[
        "extended"
    ]
    for part in ("baseline", "extended"):
        e = j[part]
        # every energy error with its two halves: the power along the measured motion, and the
        # re-simulated motion
        assert e["energy_power_part_pct"] >= 0 and e["energy_time_part_pct"] >= 0
        assert (
            e["energy_error_pct"] <= e["energy_power_part_pct"] + e["energy_time_part_pct"] + 1e-6
        )
    u = j["unexplained"]
    assert {"energy_power_part_pct", "energy_time_part_pct", "power_drift_w_per_10min"} <= set(u)
    for row in j["tested"]:
        # a motion cause not tried says how far the flights were from the model on its statistic
        if row["cause"] in STATISTIC and row.get("note", "").startswith("within the measuring"):
            assert STATISTIC[row["cause"]] + "_measured_over_model" in row, row
    if effect in OUT_OF_VOCABULARY:  # the wearing motor: power that rises within every flight
        assert u["power_drift_w_per_10min"] > 0, u


def test_a_corner_speed_below_what_a_corners_time_tells_is_not_pinned_on_another_cause(
    tmp_path,
):
    """Seed 24 hides a corner factor of 0.87 against the type's 0.5: under the detection limit
    (docs/energy.md, "The corner speed"), so it may go unnamed, but no other cause may take its
    time, and the model must stay within the issue's energy bound."""
    paths, truth = generate("corner_speed", 24, tmp_path)
    assert truth.params["corner_accel_factor"] < 0.9  # the case this test is about
    s = score(json.loads(json.dumps(_diagnose(paths, truth.vehicle_type).as_dict())), truth)
    assert [n for n in s["named"] if n != "corner_speed"] == [], s
    assert s["extended_energy_pct"] <= EXTENDED_ENERGY_PCT, s


def test_a_power_cause_has_its_majority_on_the_power_it_explains():
    # a wind costs upwind and gives back downwind: the held-out energy error falls on half the
    # flights only, while the power along every flight is explained
    from couav.energy.diagnosis.core import _gate_row

    err0 = np.array([1.2, 1.0, 1.4, 1.1, 1.3, 1.2])
    err1 = np.array([0.5, 1.05, 0.6, 1.15, 0.4, 1.25])
    mse0, mse1 = np.full(6, 30.0), np.full(6, 8.0)
    assert not _gate_row("wind", err0, err1)["passes"]  # the energy alone: 3 of 6
    assert _gate_row("wind", err0, err1, paired=(mse0, mse1))["passes"]
    # the power explained on half the flights only, or the energy worse on most: not named
    half = np.array([8.0, 31.0, 8.0, 31.0, 8.0, 31.0])
    assert not _gate_row("wind", err0, err1, paired=(mse0, half))["passes"]
    worse = np.array([0.2, 1.05, 0.2, 1.15, 1.4, 1.25])
    assert not _gate_row("wind", err0, worse, paired=(mse0, mse1))["passes"]


def test_battery_sag_is_tested_against_the_vehicle_types_own_resistance(diagnosed):
    """The truth's pack has the spec sheet's resistance: a model with R = 0 would 'find' it."""
    d, truth = diagnosed("none")
    row = next(t for t in d.tested if t["cause"] == "battery_sag")
    assert not row["named"]
    assert row["vehicle_type_resistance_ohm"] == pytest.approx(0.08)
    assert row["resistance_ohm"] == pytest.approx(0.08, rel=0.25)
    said = d.summary().splitlines()  # what `couav energy diagnose` prints without --json
    assert said[0].startswith(f"{len(d.flights)} flights of {truth.vehicle_type}")
    assert "causes: none (no candidate lowered its held-out error enough)" in said
    assert f"  gain (baseline / extended energy error): {d.gain:.2f}" in said


def test_a_fit_stays_inside_physics(tmp_path):
    """A vehicle far more efficient than its type: the hover efficiency it wants is beyond what
    the type's induced factor allows; the fit stops at the bound instead of crashing (the
    README's command on couav's demo records did)."""
    from couav.energy.calibration.effects import Effects, sample
    from couav.energy.calibration.fitting import bounds, fit_power
    from couav.energy.model import load_vehicle_type

    recs, _ = records("none", 9, tmp_path, flights=3)
    quad = load_vehicle_type("quad-3s")
    for r in recs:  # a third of the power: no figure of merit below 1 / induced factor gives it
        r.columns["current"] = r["current"] / 3.0
    e = fit_power([sample(r) for r in recs], quad, Effects(), ("figure_of_merit",))
    assert e.figure_of_merit == pytest.approx(bounds("figure_of_merit", quad)[1], rel=1e-3)
    e.vehicle(quad)  # a valid vehicle type
    d = diagnose(recs, vehicle=quad)
    assert np.isfinite(d.baseline.energy_error_pct)


def test_too_few_flights_is_a_clear_error(tmp_path):
    recs, _ = records("none", 3, tmp_path, flights=2)
    with pytest.raises(ValidationError, match="at least 3 flights"):
        diagnose(recs)


def test_flight_without_battery_is_left_out_with_a_warning(tmp_path):
    recs, _ = records("none", 4, tmp_path, flights=4)
    bare = FlightRecord(
        {k: v for k, v in recs[0].columns.items() if k not in ("voltage", "current")},
        recs[0].meta,
        "bare",
    )
    with pytest.warns(UserWarning, match="bare: no battery data, left out"):
        d = diagnose([bare] + recs[1:])
    assert "bare" not in d.flights and len(d.flights) == 3


def test_record_without_position_is_refused(tmp_path):
    p = tmp_path / "nopos.csv"
    p.write_text("t,voltage,current\n0,12,10\n1,12,10\n")
    with pytest.raises(ValidationError, match="needs a position"):
        diagnose([p, p, p])
    recs, _ = records("none", 5, tmp_path, flights=3)
    empty = FlightRecord(
        {**recs[0].columns, "x": np.full(len(recs[0]), np.nan)}, recs[0].meta, "empty"
    )
    with pytest.raises(ValidationError, match="position"):
        diagnose([empty] + recs[1:])


def test_unknown_vehicle_type_is_a_clear_error(tmp_path):
    recs, _ = records("none", 6, tmp_path, flights=3)
    for r in recs:
        r.meta.uav_type = "blimp"
    with pytest.raises(ValidationError, match="cannot tell the vehicle type"):
        diagnose(recs)


def test_unknown_candidate_is_a_clear_error(tmp_path):
    recs, _ = records("none", 6, tmp_path, flights=3)
    with pytest.raises(ValidationError, match="unknown candidate cause.*'gremlins'"):
        diagnose(recs, candidates=["wind", "gremlins"])


def test_a_motion_statistic_a_flight_did_not_show_is_left_out():
    """couav's demo records (flights that hover at step barriers) gave a descent 'speed' below
    zero, and the log of its ratio crashed the diagnosis."""
    from couav.energy.diagnosis.motion import MotionStats, ratio

    meas = [MotionStats(descent_mps=-0.1), MotionStats(descent_mps=1.0)]
    sims = [MotionStats(descent_mps=0.5), MotionStats(descent_mps=0.5)]
    assert ratio(meas, sims, "descent_mps") == pytest.approx(2.0)
    assert np.isnan(ratio(meas[:1], sims[:1], "descent_mps"))


def test_three_flights_choose_no_cause_on_two(tmp_path):
    """Three flights: each fold trains on two, and a cause judged on two flights each fitted on
    the other is no held-out evidence; the extended model is the baseline (the field logs'
    extended model was worse than its baseline when a fold named 'speed' that way)."""
    paths, truth = generate("payload", 8, tmp_path, flights=3)
    d = _diagnose(paths, truth.vehicle_type)
    assert all(not f["causes"] for f in d.folds)
    assert d.extended.energy_error_pct == pytest.approx(d.baseline.energy_error_pct)
    assert any("fewer than 3 training flights" in n for n in d.warnings)


def test_a_calibrated_types_own_cruise_factor_is_re_flown(tmp_path):
    # a vehicle type that carries a cruise factor (a model file, a type the diagnosis calibrated)
    # is re-simulated at it: the effects' default used to reset it to 1.0
    from couav.energy.calibration.effects import Effects
    from couav.energy.calibration.resim import resimulate
    from couav.energy.metrics import summarize_airborne
    from couav.energy.model import load_vehicle_type

    (rec,), _ = records("none", 5, tmp_path, flights=1)
    base = load_vehicle_type("quad-3s")
    slow = base.with_overrides({"motion.cruise_speed_factor": 0.8})
    t = [summarize_airborne(resimulate(rec, v, Effects(), dt=0.2)).time_s for v in (base, slow)]
    assert t[1] > 1.03 * t[0], t  # 79.4 s against 76.0 s (equal before)
    # an explicit factor of the effects still wins (the cruise_speed cause's fit)
    fast = Effects(speed_factor=1.0)
    assert summarize_airborne(resimulate(rec, slow, fast, dt=0.2)).time_s == pytest.approx(t[0])
