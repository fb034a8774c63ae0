import numpy as np

from couav.plan import PlanningProblem, random_points
from couav.plan.best import ChainSolver, chain_links
from couav.plan.routes import TimedRoutes
from couav.plan.stations import solve_stations
from couav.plan.tour import visiting_order
from couav.plan.verifier import verify


def test_station_program_meets_its_constraints():
    pr = PlanningProblem(random_points(15, 200.0, 6), 3, 10.0)
    order = visiting_order(pr.points, pr.depot_xy, True)
    owner = np.arange(15) % 3
    st = solve_stations(
        pr.starts, pr.points[order], owner, chain_links(3), 10.0 * (1 - 1e-6), 0.45, pr.depot_xy
    ).stations
    assert st.shape == (17, 3, 2)
    assert np.allclose(st[0], 0) and np.allclose(st[-1], 0)
    assert (
        np.linalg.norm(st[1:-1][np.arange(15), owner] - pr.points[order], axis=1) <= 0.45 + 1e-6
    ).all()
    assert (np.linalg.norm(np.diff(st, axis=1), axis=2) <= 10.0).all()
    assert verify(pr, TimedRoutes.from_stations(st, 1.0)).ok


def test_window_reoptimisation_never_lengthens_the_plan():
    pr = PlanningProblem(random_points(20, 300.0, 2), 4, 10.0)
    tg = pr.points[visiting_order(pr.points, pr.depot_xy, True)]
    cs = ChainSolver(pr, list(range(4)), pr.starts, chain_links(4), 0.05)
    st = cs.plan(tg, 1, 0)
    owner = np.argmin(np.linalg.norm(st[1:-1] - tg[:, None, :], axis=2), axis=1)
    a, b = 5, 13
    steps = np.linalg.norm(np.diff(st, axis=0), axis=2)
    outside = steps.sum(axis=0) - steps[a:b].sum(axis=0)
    ks = np.arange(a, b - 1)
    win = solve_stations(
        st[a],
        tg[ks],
        owner[ks],
        chain_links(4),
        10.0 * (1 - 1e-6),
        0.45,
        st[b],
        time_weight=0.0,
        route_offsets=outside,
    ).stations
    new = st.copy()
    new[a : b + 1] = win
    assert cs.length(new) <= cs.length(st) + 1e-4
    assert verify(pr, TimedRoutes.from_stations(new, 1.0)).ok
