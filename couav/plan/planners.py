"""The planners by name, and the one entry point: ``plan(problem, algo)``.

``plan`` runs the named planner, verifies its routes and attaches the proved lower bound. The
table is written out (no registration by import side effect), so that the planners depend on
the contract (:mod:`couav.plan.base`) and nothing depends back on them.
"""

from __future__ import annotations

import time

from couav.errors import ValidationError
from couav.plan.base import Planner
from couav.plan.best import BestPlanner
from couav.plan.greedy import GreedyPlanner
from couav.plan.lower_bound import lower_bound
from couav.plan.problem import PlanningProblem
from couav.plan.psa import LiteralPSAPlanner, PSAPlanner
from couav.plan.routes import Plan
from couav.plan.stations import PlanningFailed
from couav.plan.verifier import verify

PLANNERS: dict[str, type[Planner]] = {
    p.name: p for p in (BestPlanner, GreedyPlanner, PSAPlanner, LiteralPSAPlanner)
}


def algorithms() -> list[str]:
    return sorted(PLANNERS)


def plan(problem: PlanningProblem, algo: str = "best", *, require_verified: bool = True) -> Plan:
    """Plan, verify and bound. Raises PlanningFailed if the routes fail the verifier
    (unless ``require_verified`` is False, for showing what a literal PSA does)."""
    if algo not in PLANNERS:
        raise ValidationError(
            f"unknown algorithm {algo!r}; choose from {', '.join(algorithms())}", "algo"
        )
    planner = PLANNERS[algo]()
    t0 = time.perf_counter()
    routes = planner.routes(problem)
    seconds = time.perf_counter() - t0
    done = getattr(planner, "verified", None)  # a planner that verified its own answer
    verification = done[1] if done is not None and done[0] is routes else verify(problem, routes)
    if require_verified and not verification.ok:
        raise PlanningFailed(f"{algo}: {verification.summary()}")
    lb = lower_bound(problem)
    return Plan(
        algo=algo,
        routes=routes,
        verification=verification,
        lower_bound_m=lb.value_m,
        seconds=seconds,
        notes={**planner.notes(), "lower_bound_parts": lb.parts},
    )
