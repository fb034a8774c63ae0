"""The energy gate before take-off (``Fleet.run``, ``couav task run``, ``couav demo``): the energy
model flies every member's route from its battery now; a task a battery cannot finish is refused
with the predictor's advice, unless forced."""

from __future__ import annotations

import pytest

from couav.swarm.energy_gate import EnergyRefused, energy_gate
from couav.swarm.validate import check_task


def out_and_back(north: float, uavs=("a",)):
    acts = []
    for u in uavs:
        acts += [
            {"kind": "takeoff", "uav": u, "step": 0, "sync": False, "alt": 10},
            {"kind": "goto", "uav": u, "step": 1, "sync": False, "north": north, "east": 0.0,
             "alt": 10, "speed": 8},
            {"kind": "goto", "uav": u, "step": 2, "sync": False, "north": 0.0, "east": 0.0,
             "alt": 10, "speed": 8},
            {"kind": "land", "uav": u, "step": 3, "sync": False},
        ]  # fmt: skip
    return check_task({"actions": acts})


def test_a_task_every_battery_can_finish_passes_with_its_prediction():
    f = energy_gate(out_and_back(200.0, ("a", "b")), {"a": 1.0, "b": None})
    assert f.feasible and [v.uav_id for v in f.uavs] == ["a", "b"]
    assert all(70.0 < v.battery_left_low_pct < 100.0 for v in f.uavs), f.uavs


def test_a_route_too_long_for_the_pack_is_refused_with_the_predictors_advice():
    task = out_and_back(6000.0, ("a", "b"))
    with pytest.raises(EnergyRefused) as e:
        energy_gate(task, {"b": 1.0})
    msg = str(e.value)
    assert "a: lands with" in msg and "below the 20 % reserve" in msg, msg
    assert "a bigger battery: at least" in msg and "more UAVs" in msg, msg
    assert "--force" in msg
    assert not e.value.feasibility.feasible
    forced = energy_gate(task, {"b": 1.0}, force=True)  # flown anyway: the same verdict, no raise
    assert not forced.feasible and forced.uavs[0].reason


def test_a_short_task_on_a_nearly_empty_battery_is_refused_and_a_full_one_is_advised():
    task = out_and_back(1500.0)
    assert energy_gate(task, {"a": 1.0}).feasible
    with pytest.raises(EnergyRefused, match=r"a full battery \(now 35 %\)"):
        energy_gate(task, {"a": 0.35})
