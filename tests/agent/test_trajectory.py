"""The agent's trajectory: its point and velocity, its lag, the fleet's reference clock."""

import numpy as np
import pytest

from couav.agent.trajectory import ReferenceClock, TimedPath
from couav.errors import ValidationError


def test_point_velocity_and_lag_along_the_timeline():
    path = TimedPath([[0, 0, 0], [10, 40, 0], [10, 40, 0], [15, 40, 10]], alt=12)
    p, v = path.at(5.0)
    assert np.allclose(p, [20, 0, 12]) and np.allclose(v, [4, 0, 0])
    assert np.allclose(path.at(12.5)[0], [40, 5, 12]) and np.allclose(path.at(12.5)[1], [0, 2, 0])
    assert np.allclose(path.at(99)[0], [40, 10, 12]) and np.allclose(path.at(99)[1], 0)
    assert path.lag_s(5.0, [12, 1, 12]) == pytest.approx(2.0)  # 8 m behind at 4 m/s
    assert path.lag_s(5.0, [24, 0, 12]) == pytest.approx(-1.0)  # ahead
    assert path.lag_s(20.0, [0, 0, 12]) == 0.0  # at the end the timeline does not move
    with pytest.raises(ValidationError):
        TimedPath([[0, 0, 0]], alt=10)
    with pytest.raises(ValidationError):
        TimedPath([[0, 0, 0], [-1, 1, 1]], alt=10)


def test_the_reference_slows_for_the_worst_lag_and_catches_up():
    clock = ReferenceClock(tolerance_s=2.0)
    assert clock.advance(1.0, [0.5, 1.9]) == pytest.approx(1.0)  # within tolerance
    assert clock.advance(1.0, [3.0, 0.0]) == pytest.approx(1.5)  # 1 s over: half speed
    assert clock.advance(1.0, [4.5]) == pytest.approx(1.5)  # twice the tolerance: it waits
    assert clock.held_s == pytest.approx(1.5)
    # every member computes the same rate from the same lags (no coordinator)
    other = ReferenceClock(tolerance_s=2.0)
    assert other.rate_for([0.0, 3.0]) == clock.rate_for([3.0, 0.0]) == 0.5
