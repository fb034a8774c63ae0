"""The planner contract: from a validated problem to timed routes on one clock.

Every planner only proposes timed routes; :func:`couav.plan.planners.plan` verifies them and
attaches the proved lower bound, so that no caller ever gets an unchecked plan by accident.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from couav.plan.problem import PlanningProblem
from couav.plan.routes import TimedRoutes


class Planner(ABC):
    """A fleet planner: from a validated problem to timed routes on one clock."""

    name: str = ""
    #: planners that implement the paper literally may return plans the verifier rejects
    may_violate: bool = False
    #: (routes, verification) when the planner already verified the routes it returned
    verified = None

    @abstractmethod
    def routes(self, problem: PlanningProblem) -> TimedRoutes:
        """Timed routes for ``problem``; ``plan`` verifies them."""

    def notes(self) -> dict:
        """Anything the planner wants to report beside the routes (after ``routes``)."""
        return {}
