import numpy as np
import pytest

from couav.errors import ValidationError
from couav.plan import PlanningProblem, plan, random_points, verify
from couav.plan.handoff import flight_steps
from couav.plan.replan import replan, visited_by


def test_flight_steps_keep_connectivity_with_fewer_barriers():
    pr = PlanningProblem(random_points(25, 300.0, 4), 4, 10.0)
    p = plan(pr)
    fs = flight_steps(pr, p.routes)
    K = len(fs.waypoints[0])
    assert all(len(w) == K for w in fs.waypoints)
    assert fs.sync_points[0] == 0 and fs.sync_points[-1] == K - 1
    assert list(fs.sync_points) == sorted(set(fs.sync_points))
    assert len(fs.sync_points) < K  # some barriers dropped
    assert verify(pr, fs.routes).ok
    assert fs.duration_s <= fs.synchronised_duration_s + 1e-6


def test_replan_from_mid_flight_covers_the_rest():
    pr = PlanningProblem(random_points(20, 300.0, 8), 3, 10.0)
    first = plan(pr)
    t = first.duration_s / 2
    seen = visited_by(pr, first.routes, t)
    assert 0 < seen.sum() < pr.n_points
    here = first.routes.positions(np.array([t]))[0]
    new, sub, left = replan(pr, here, seen)
    assert new.verified and np.array_equal(left, np.flatnonzero(~seen))
    assert np.allclose([r.xy[0] for r in new.routes], here)
    covered = visited_by(sub, new.routes, new.duration_s)
    assert covered.all()


def test_replan_rejects_bad_input():
    pr = PlanningProblem(random_points(5, 100.0, 1), 2, 10.0)
    with pytest.raises(ValidationError, match="nothing to replan"):
        replan(pr, np.zeros((2, 2)), np.ones(5, bool))
    with pytest.raises(ValidationError, match="visited"):
        replan(pr, np.zeros((2, 2)), np.ones(3, bool))
    with pytest.raises(Exception, match="not connected"):
        replan(pr, np.array([[0.0, 0.0], [50.0, 0.0]]), np.zeros(5, bool))
