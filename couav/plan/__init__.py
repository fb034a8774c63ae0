"""Fleet path planning under connectivity and coverage: pure computation, no I/O.

``plan(PlanningProblem(points, n_uavs, comm_range), algo="best")`` returns a verified
:class:`Plan` with the proved lower bound beside it.
"""

from couav.plan.planners import algorithms, plan
from couav.plan.problem import PlanningProblem, random_points
from couav.plan.routes import Plan, Route, TimedRoutes
from couav.plan.stations import PlanningFailed
from couav.plan.verifier import Verification, Violation, verify

__all__ = [
    "Plan",
    "PlanningFailed",
    "PlanningProblem",
    "Route",
    "TimedRoutes",
    "Verification",
    "Violation",
    "algorithms",
    "plan",
    "random_points",
    "verify",
]
