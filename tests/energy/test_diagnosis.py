"""The diagnosis against hidden effects (a fast subset of bench/diagnose.py) and bad input.

Each trial: 6 measured-like flights from the flight model with one effect switched on, random
parameters and flight conditions; only the records reach the diagnosis. It must name the effect
first, recover its parameters within 20 % (directions within 20 degrees), and cut the held-out
error at least in half (energy; charge for battery_sag; measured distance for gps_noise).
No hidden effect must give no cause.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from couav.energy.diagnosis import diagnose
from couav.energy.diagnosis.synthetic import EFFECTS, generate, score
from couav.errors import ValidationError
from couav.records import FlightRecord, read_record, write_record

SEEDS = {e: 11 + i for i, e in enumerate(EFFECTS)}


@pytest.mark.parametrize("effect", EFFECTS)
def test_hidden_effect_is_found(effect):
    recs, truth = generate(effect, SEEDS[effect], flights=6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = diagnose(recs)
    s = score(d, truth)
    assert s["named_correctly"], s
    assert not s["false_discovery"], s
    assert s["params_ok"], s
    assert s["gain_ok"], s
    j = json.loads(json.dumps(d.as_dict()))
    for k in ("flights", "baseline", "extended", "causes", "gain"):
        assert k in j
    for part in ("baseline", "extended"):
        assert set(j[part]) >= {
            "energy_error_pct",
            "time_error_pct",
            "distance_error_pct",
            "power_rmse_w",
        }
    if effect == "none":
        assert j["causes"] == []


def test_too_few_flights_is_a_clear_error():
    recs, _ = generate("none", 3, flights=2)
    with pytest.raises(ValidationError, match="at least 3 flights"):
        diagnose(recs)


def test_flight_without_battery_is_left_out_with_a_warning():
    recs, _ = generate("none", 4, flights=4)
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
    recs, _ = generate("none", 5, flights=3)
    empty = FlightRecord(
        {**recs[0].columns, "x": np.full(len(recs[0]), np.nan)}, recs[0].meta, "empty"
    )
    with pytest.raises(ValidationError, match="position"):
        diagnose([empty] + recs[1:])


def test_unknown_vehicle_type_is_a_clear_error():
    recs, _ = generate("none", 6, flights=3)
    for r in recs:
        r.meta.uav_type = "blimp"
    with pytest.raises(ValidationError, match="cannot tell the vehicle type"):
        diagnose(recs)


def test_records_from_files(tmp_path):
    recs, _ = generate("none", 8, flights=3)
    paths = [write_record(tmp_path / r.name, r) for r in recs]
    assert read_record(paths[0]).meta.commanded.speed_mps == recs[0].meta.commanded.speed_mps
    import couav.energy

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = couav.energy.diagnose(paths)  # the entry point, from files
    assert d.flights == [r.name for r in recs]
