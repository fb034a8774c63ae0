"""The paper's two-step model, reproduced on the paper's own series; every error held out."""

from __future__ import annotations

import numpy as np
import pytest

from bench.paper_study import multi_task_gap, single_task_study, speed_sweep_fit
from couav.energy.estimators.paper import PaperModel
from couav.errors import ValidationError


@pytest.fixture(scope="module")
def paper(shared_dir):
    return shared_dir / "data" / "couav-paper"


@pytest.fixture(scope="module")
def linear(paper):
    return single_task_study(paper / "single_task_timeseries.csv", kernel="linear")


def test_two_step_model_on_single_task_series(linear):
    s = linear
    # the series as the paper gives it: sim ~10 % short of the field's distance, 5 % longer in time
    assert 9.0 < s["sim_distance_short_pct"] < 11.0
    assert 4.0 < s["sim_time_long_pct"] < 6.0
    # step 1 alone, held out by blocks of the flight, is within a few percent ...
    assert s["step1_heldout_energy_error_pct"] < 6.0
    # ... and both steps on the simulator's totals land within the held-out uncertainty of the field
    # energy
    assert abs(s["two_step_energy_kj"] - s["field_energy_kj"]) < 2 * s["two_step_sigma_kj"] + 1.0
    assert s["two_step_sigma_kj"] > 0


def test_rbf_kernel_cannot_extrapolate_in_time(paper, linear):
    # the paper's "non-linear kernel ridge": an RBF kernel falls to zero away from its training
    # points, so blocks of the flight it did not see are predicted badly
    rbf = single_task_study(paper / "single_task_timeseries.csv", kernel="rbf")
    lin = linear
    assert rbf["step1_heldout_energy_error_pct"] > 3 * lin["step1_heldout_energy_error_pct"]


def test_paper_simulator_power_climbs_measured_is_flat(linear):
    s = linear
    assert s["sim_power_rise_pct"] > 50  # 326 W -> 525 W
    assert abs(s["field_power_slope_w_per_s"]) < 0.05  # ~ -9 W over 580 s
    # the simulator's energy is a quadratic in time to 0.2 %: a linear power ramp, not physics
    assert s["sim_energy_quadratic_rms_j"] < 0.002 * s["paper_sim_energy_kj"] * 1000


def test_multi_task_gap_and_speed_bend(paper):
    g = multi_task_gap(paper / "multi_task_field_vs_sim.csv")
    assert 5.0 < g["energy_gap_pct_mean_abs_over_field"] < 7.0  # the paper says 5.74 %
    assert 8.0 < g["distance_short_pct_2uav"] < 10.5
    sw = speed_sweep_fit(paper / "speed_sweep_flying_time.csv")
    sim = sw["sim_time_s"]
    # the time-per-speed term (braking into and accelerating out of each waypoint) explains the bend
    assert sim["rms_s"] < 0.2 * sim["rms_without_kv_s"] and sim["k_s2_per_m"] > 0
    assert sw["field_time_s"]["k_s2_per_m"] > 0


def test_paper_model_bad_input():
    m = PaperModel()
    with pytest.raises(ValidationError, match="at least 3 flights"):
        m.fit_energy([1, 2], [1, 2], [1, 2])
    with pytest.raises(ValidationError, match="not fitted"):
        m.predict_real(10, 10)


def test_paper_model_uncertainty_is_held_out():
    rng = np.random.default_rng(0)
    t = rng.uniform(100, 600, 12)
    d = t * rng.uniform(1.5, 2.5, 12)
    e = 400 * t + rng.normal(0, 2000, 12)
    m = PaperModel(kernel="linear").fit_energy(t, d, e)
    p = m.predict_real(300, 600)[0]
    assert 1000 < p.sigma < 5000 and abs(p.value - 120000) < 6000
