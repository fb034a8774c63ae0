"""One planner interface, one registry, one entry point: ``plan(problem, algo)``.

Every planner only proposes timed routes; ``plan`` verifies them and attaches
the proved lower bound, so that no caller ever gets an unchecked plan by
accident.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable

from couav.errors import ValidationError
from couav.plan.lower_bound import lower_bound
from couav.plan.problem import Problem
from couav.plan.routes import Plan, TimedRoutes
from couav.plan.stations import PlanningFailed
from couav.plan.verifier import verify


class Planner(ABC):
    """A fleet planner: from a validated problem to timed routes on one clock."""

    name: str = ""
    #: planners that implement the paper literally may return plans the verifier rejects
    may_violate: bool = False
    #: (routes, verification) when the planner already verified the routes it returned
    verified = None

    @abstractmethod
    def routes(self, problem: Problem) -> TimedRoutes:
        """Timed routes for ``problem``; ``plan`` verifies them."""

    def notes(self) -> dict:
        """Anything the planner wants to report beside the routes (after ``routes``)."""
        return {}


REGISTRY: dict[str, Callable[[], Planner]] = {}


def register(name: str):
    def deco(cls):
        cls.name = name
        REGISTRY[name] = cls
        return cls

    return deco


def algorithms() -> list[str]:
    _load()
    return sorted(REGISTRY)


def _load() -> None:
    # importing the modules registers their planners
    from couav.plan import best, greedy, psa  # noqa: F401


def plan(problem: Problem, algo: str = "best", *, require_verified: bool = True) -> Plan:
    """Plan, verify and bound. Raises PlanningFailed if the routes fail the verifier
    (unless ``require_verified`` is False, for showing what a literal PSA does)."""
    _load()
    if algo not in REGISTRY:
        raise ValidationError(
            f"unknown algorithm {algo!r}; choose from {', '.join(sorted(REGISTRY))}", "algo"
        )
    planner = REGISTRY[algo]()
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
