"""The energy gate: no task takes off that a member's battery cannot finish.

Before a task's assignments go out (``Fleet.run``, ``couav task run``, ``couav demo``), every
member's route is flown with the energy model (:func:`couav.energy.feasibility.predict_plan`: the
same steps, barriers and trajectories the agents will fly) from its battery's state of charge now
(its status's ``battery_pct``; a full battery when it reports none). A task on which some member
would land below the reserve at the predictor's confidence is refused with
:class:`EnergyRefused`, naming each such member, why, and the predictor's advice (a bigger or full
battery, more UAVs, another speed); nothing is sent. ``force=True`` (``--force``) flies it anyway.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Mapping

from couav.energy.estimators.physics import ModelWarning
from couav.energy.feasibility import RESERVE, Feasibility, predict_plan, routes_from_task
from couav.energy.model.steps import AgentRule
from couav.errors import CouavError, ValidationError

log = logging.getLogger(__name__)

DEFAULT_VEHICLE_TYPE = "quad-3s"
"""The vehicle type predicted when none is given (what ``couav sim`` flies by default)."""


class EnergyRefused(CouavError):
    """A task some member's battery cannot finish: refused before take-off."""

    def __init__(self, feasibility: Feasibility) -> None:
        self.feasibility = feasibility
        bad = [v for v in feasibility.uavs if not v.feasible]
        advice = feasibility.suggestions or []
        super().__init__(
            "energy check: the task is not flown: "
            + "; ".join(f"{v.uav_id}: {v.reason}" for v in bad)
            + (f". What would make it: {'; '.join(advice)}" if advice else "")
            + " (force it with --force / force=True)"
        )


def energy_gate(
    task,
    soc: Mapping[str, float | None] | None = None,
    vehicle_type: str | None = None,
    *,
    reserve: float = RESERVE,
    agent_rule: AgentRule | None = None,
    force: bool = False,
) -> Feasibility | None:
    """Predict ``task`` for every member from its state of charge ``soc`` (0-1, by UAV id); raise
    :class:`EnergyRefused` when a member cannot finish it (unless ``force``). None when the model
    cannot fly the task (said in a warning: the battery is not judged, the task is not refused
    for the model's gap)."""
    vt = vehicle_type or DEFAULT_VEHICLE_TYPE
    try:
        routes = routes_from_task(task, vt)
    except ValidationError as e:
        log.warning("energy not predicted for task %s: %s", task.name, e)
        return None
    for r in routes:
        s = (soc or {}).get(r.uav_id)
        r.soc = min(max(float(s), 0.0), 1.0) if s is not None else 1.0
    with warnings.catch_warnings():  # the nominal model's caveat is in the result's notes
        warnings.simplefilter("ignore", ModelWarning)
        feasibility = predict_plan(routes, reserve=reserve, agent_rule=agent_rule)
    if not feasibility.feasible:
        if not force:
            raise EnergyRefused(feasibility)
        log.warning("energy check failed, flown anyway (forced): %s", EnergyRefused(feasibility))
    return feasibility
