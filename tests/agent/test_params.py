"""Parameter settings: validated as a whole, nothing applied when any part is wrong."""

import pytest

from couav.agent.params import (
    AgentParams,
    apply_param_set,
    load_params_file,
    param_set_from_mapping,
)
from couav.errors import ValidationError
from couav.transport.schemas import Geofence, ParamSet

HOME = (47.397742, 8.545594)


def circle(r=100.0, ceiling=60.0):
    return Geofence(shape="circle", lat=HOME[0], lon=HOME[1], radius_m=r, ceiling_m=ceiling)


def test_apply_changes_only_what_is_given():
    p = apply_param_set(AgentParams(), ParamSet(default_speed=8.0, geofence=circle()))
    assert p.default_speed == 8.0
    assert p.geofence is not None and p.geofence.ceiling_m == 60.0
    assert p.battery_warn_pct == AgentParams().battery_warn_pct


def test_inconsistent_with_values_in_force_is_refused_whole():
    cur = AgentParams(battery_warn_pct=30.0, battery_crit_pct=15.0)
    with pytest.raises(ValidationError) as e:
        apply_param_set(cur, ParamSet(battery_crit_pct=40.0, default_speed=3.0))
    assert e.value.path == "battery_crit_pct"
    assert "below battery_warn_pct 30" in str(e.value)
    assert cur.default_speed == 5.0  # the current parameters are untouched (frozen, not mutated)


def test_speed_above_agent_maximum_refused():
    with pytest.raises(ValidationError, match="default_speed"):
        apply_param_set(AgentParams(max_speed=10.0), ParamSet(default_speed=12.0))


def test_ceiling_below_takeoff_altitude_refused():
    with pytest.raises(ValidationError, match="ceiling"):
        apply_param_set(AgentParams(takeoff_alt_m=10.0), ParamSet(geofence=circle(ceiling=5.0)))


def test_degenerate_polygon_refused_nothing_applied():
    tiny = Geofence(
        shape="polygon",
        ceiling_m=50.0,
        polygon=((47.0, 8.0), (47.000001, 8.0), (47.000001, 8.000001)),
    )  # ~0.01 m^2
    cur = AgentParams()
    with pytest.raises(ValidationError, match="geofence.polygon"):
        apply_param_set(cur, ParamSet(geofence=tiny, default_speed=9.0))
    assert cur.geofence is None and cur.default_speed == 5.0


def test_file_yaml_and_unknown_key(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(
        f"default_speed: 7\ngeofence:\n  shape: circle\n  lat: {HOME[0]}\n  lon: {HOME[1]}\n"
        "  radius_m: 50\n  ceiling_m: 40\n"
    )
    p = load_params_file(f)
    assert p.default_speed == 7.0 and p.geofence.spec.radius_m == 50.0
    f.write_text("default_sped: 7\n")
    with pytest.raises(ValidationError, match="default_sped.*unknown parameter"):
        load_params_file(f)
    with pytest.raises(ValidationError, match="cannot read"):
        load_params_file(tmp_path / "missing.yaml")


def test_mapping_wrong_type():
    with pytest.raises(ValidationError, match="status_rate_hz"):
        param_set_from_mapping({"status_rate_hz": "fast"})
