import math

import numpy as np
import pytest

from couav.errors import ValidationError
from couav.plan.problem import PlanningProblem, random_points

PTS = [[10.0, 10.0], [50.0, 20.0]]


def paths(exc: ValidationError) -> list[str]:
    return [p.path for p in exc.problems]


@pytest.mark.parametrize("m", [0, -3, 1.5, True])
def test_fewer_than_one_uav_is_rejected(m):
    with pytest.raises(ValidationError) as e:
        PlanningProblem(PTS, m, 10.0)
    assert "n_uavs" in paths(e.value)


@pytest.mark.parametrize("w", [0.0, -1.0, math.nan, math.inf])
def test_non_positive_range_is_rejected(w):
    with pytest.raises(ValidationError) as e:
        PlanningProblem(PTS, 3, w)
    assert "comm_range" in paths(e.value)


def test_nan_point_is_named():
    with pytest.raises(ValidationError) as e:
        PlanningProblem([[1, 2], [math.nan, 3], [4, 5]], 2, 10.0)
    assert paths(e.value) == ["points[1]"]


def test_duplicate_point_is_named():
    with pytest.raises(ValidationError) as e:
        PlanningProblem([[1, 2], [3, 4], [1, 2]], 2, 10.0)
    assert paths(e.value) == ["points[2]"]
    assert "duplicates points[0]" in str(e.value)


def test_no_points_is_rejected():
    with pytest.raises(ValidationError, match="no target points"):
        PlanningProblem(np.zeros((0, 2)), 2, 10.0)


def test_every_problem_reported_at_once():
    with pytest.raises(ValidationError) as e:
        PlanningProblem([[1, 2], [1, 2]], 0, -1.0, tolerance=-1)
    assert set(paths(e.value)) >= {"points[1]", "n_uavs", "comm_range", "tolerance"}


def test_pairwise_needs_two_uavs():
    with pytest.raises(ValidationError, match="pairwise"):
        PlanningProblem(PTS, 1, 10.0, connectivity="pairwise")


def test_valid_problem_defaults():
    p = PlanningProblem(PTS, 3, 10.0)
    assert p.depot == (0.0, 0.0) and p.return_to_depot and p.connectivity == "fleet"
    assert p.starts.shape == (3, 2) and p.starts_at_depot
    assert p.chain_width == 20.0
    with pytest.raises(ValueError):
        p.points[0, 0] = 5.0  # immutable


def test_random_points_match_numpy_default_rng():
    pts = random_points(30, 400.0, 7)
    assert np.array_equal(pts, np.random.default_rng(7).uniform(0, 400.0, (30, 2)))
