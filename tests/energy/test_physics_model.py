"""Physics model: fitted to flights of a type, held-out errors, files with a version."""

from __future__ import annotations

import json

import numpy as np
import pytest

from couav.energy.calibration.effects import model_power, sample
from couav.energy.estimators.physics import ModelWarning, PhysicsModel
from couav.energy.metrics import summarize_airborne
from couav.errors import ValidationError
from couav.records import FlightRecord

from .truth import records


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    return records("none", 7, tmp_path_factory.mktemp("flights"), flights=4)


def test_fit_calibrates_hover_efficiency_and_holds_out(flights):
    recs, truth = flights
    m = PhysicsModel.fit(recs, "quad-3s")
    # the independent truth's hover power is the figure couav's model must reach by its own
    # hover efficiency (a different power formula: no parameter to compare directly)
    from couav.energy.model import hover_power_w

    from .truth.rotorcraft import Airframe
    from .truth.rotorcraft import hover_power_w as truth_hover

    model_hover = float(hover_power_w(m.effects.rotor(m.vehicle), 1.45))
    assert model_hover == pytest.approx(truth_hover(Airframe(), 1.45), rel=0.08)
    h = m.heldout
    assert h["cv"] == "leave-one-flight-out" and len(h["flights"]) == 4
    assert h["energy_error_pct"] < 3.0  # an independent truth: the bench holds the mean to 3 %
    assert 0 < m.energy_rel_sigma < 0.04
    p = m.predict_energy(recs[0])
    assert p.sigma == pytest.approx(abs(p.value) * m.energy_rel_sigma)
    measured = summarize_airborne(recs[0]).energy_j
    assert abs(p.value - measured) < 3 * p.sigma + 0.01 * p.value


def test_save_load_round_trip(flights, tmp_path):
    recs, _ = flights
    m = PhysicsModel.fit(recs[:3], "quad-3s")
    path = m.save(tmp_path / "quad.json")
    back = PhysicsModel.load(path)
    assert back.effects == m.effects and back.energy_rel_sigma == m.energy_rel_sigma
    assert back.vehicle == m.vehicle
    s = sample(recs[3])
    assert np.allclose(
        model_power(s, back.vehicle, back.effects), model_power(s, m.vehicle, m.effects)
    )


def test_model_file_of_another_version_is_refused(flights, tmp_path):
    recs, _ = flights
    path = PhysicsModel.fit(recs[:2], "quad-3s", validate=False).save(tmp_path / "m.json")
    d = json.loads(path.read_text())
    d["version"] = 99
    path.write_text(json.dumps(d))
    with pytest.raises(ValidationError, match="version 99 is not supported"):
        PhysicsModel.load(path)
    path.write_text('{"hello": 1}')
    with pytest.raises(ValidationError, match="not a couav energy model file"):
        PhysicsModel.load(path)
    path.write_text("not json")
    with pytest.raises(ValidationError, match="not JSON"):
        PhysicsModel.load(path)


def test_one_flight_warns_that_uncertainty_is_a_prior(flights):
    recs, _ = flights
    with pytest.warns(ModelWarning, match="prior"):
        m = PhysicsModel.fit(recs[:1], "quad-3s")
    assert m.energy_rel_sigma == pytest.approx(0.10)


def test_flights_without_battery_data(flights):
    recs, _ = flights
    bare = FlightRecord(
        {k: v for k, v in recs[0].columns.items() if k not in ("voltage", "current")},
        recs[0].meta,
        "bare",
    )
    with pytest.warns(ModelWarning, match="no battery data: bare"):
        PhysicsModel.fit([bare] + recs[1:3], "quad-3s", validate=False)
    with pytest.raises(ValidationError, match="none of the flights has battery data"):
        PhysicsModel.fit([bare], "quad-3s")


def test_unknown_vehicle_type(flights):
    with pytest.raises(ValidationError):
        PhysicsModel.fit(flights[0], "octo-12s-nonexistent")


def test_model_of_arducopter_flights_flies_plans_as_arducopter(shared_dir, tmp_path):
    """Fitted on the field logs (ArduCopter 3.3), a model remembers the sliding-target navigation
    and the logged WPNAV parameters; a plan is then flown that way (longer than with the direct
    navigator)."""
    import warnings

    from couav.energy.feasibility import UAVRoute, predict_plan
    from couav.energy.logs import read_flight

    field = shared_dir / "data" / "couav-field"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        recs = [
            read_flight(field / f)
            for f in ("d2p5-single_CID1_SPD4.log", "d2p5-single_CID2_SPD4.log")
        ]
    m = PhysicsModel.fit(recs, "quad-3s", validate=False)
    assert m.navigation == "leash" and m.nav_overrides["limits.accel_h_mps2"] == pytest.approx(1.0)
    m2 = PhysicsModel.load(m.save(tmp_path / "m.json"))
    assert m2.navigation == "leash" and m2.nav_overrides == m.nav_overrides
    route = [[60.0, 0.0, 5.0], [60.0, 60.0, 5.0], [0.0, 60.0, 5.0], [0.0, 0.0, 5.0]]
    direct = PhysicsModel(m.vehicle, m.effects, m.fitted, flights=m.flights)
    leash = predict_plan([UAVRoute("a", "quad-3s", route, 5.0, stop_at_waypoints=True)], m2).uavs[0]
    plain = predict_plan(
        [UAVRoute("a", "quad-3s", route, 5.0, stop_at_waypoints=True)], direct
    ).uavs[0]
    assert leash.flight_time_s > plain.flight_time_s + 4.0  # about 1.6 s more a leg
    assert leash.energy_j > plain.energy_j
    bad = m.to_json() | {"navigation": "teleport"}
    with pytest.raises(ValidationError, match="navigation 'teleport'"):
        PhysicsModel.from_json(bad)
