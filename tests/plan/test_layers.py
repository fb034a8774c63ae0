"""Altitude layers: apart only for UAVs that come near each other, and what they leave in 3-D."""

import math

import numpy as np
import pytest

from couav.errors import ValidationError
from couav.geo import GeoPoint
from couav.plan.layers import BAND_M, SLACK_S, conflicts, layers, link_margin_3d
from couav.plan.routes import Route, TimedRoutes
from couav.swarm.plan_task import task_from_trajectories


def _routes(*rows) -> TimedRoutes:
    return TimedRoutes(tuple(Route(np.array(r, float)) for r in rows))


def test_crossing_routes_are_apart_and_a_far_one_shares_a_layer():
    cross_a = [[0, -50, 0], [20, 50, 0]]  # both through the origin at t = 10
    cross_b = [[0, 0, -50], [20, 0, 50]]
    far = [[0, -50, 200], [20, 50, 200]]  # parallel, 200 m off
    c = conflicts(_routes(cross_a, cross_b, far))
    assert c[0, 1] and c[1, 0] and not c[0, 2] and not c[1, 2] and not c.diagonal().any()
    got = layers(_routes(cross_a, cross_b, far), comm_range=300.0, layer_m=3.0)
    assert got.index[0] != got.index[1] and got.count == 2 and got.conflicts == 1


def test_a_pass_counts_within_the_slack_in_time_not_later():
    a = [[0, -50, 0], [20, 50, 0]]  # at the origin at t = 10
    soon = [[0, 0, -50 - 4 * 5], [24, 0, 50 - 4 * 5 + 20]]  # there ~4 s later
    late = [[0, 0, -150], [40, 0, 50]]  # there 20 s later, far when a is
    assert conflicts(_routes(a, soon))[0, 1]
    assert not conflicts(_routes(a, late))[0, 1]
    assert conflicts(_routes(a, late), slack_s=30.0)[0, 1]


def test_conflicts_hold_every_pair_a_dense_sampling_finds():
    """Against another model: every pair's positions every 0.05 s, each against the other's
    within the slack; the check may add pairs only within the half step it widens the band by."""
    rng = np.random.default_rng(11)
    rows = []
    for _ in range(12):
        t = np.concatenate([[0.0], np.sort(rng.uniform(1, 60, 5)), [60.0]])
        rows.append(np.column_stack([t, rng.uniform(0, 120, (7, 2))]))
    routes = _routes(*rows)
    got = conflicts(routes, dt_s=0.5)
    ts = np.arange(0, 60.0001, 0.05)
    pos = routes.positions(ts)
    w = int(round(SLACK_S / 0.05))
    m = len(rows)
    closest2 = np.full((m, m), np.inf)  # squared: the root once, at the end
    for s in range(-w, w + 1):
        a = pos[max(0, s) : len(ts) + min(0, s)]
        b = pos[max(0, -s) : len(ts) - max(0, s)]
        d2 = np.einsum("tijk,tijk->tij", *(2 * [a[:, :, None] - b[:, None, :]])).min(axis=0)
        closest2 = np.minimum(closest2, d2)
    closest = np.sqrt(np.minimum(closest2, closest2.T))
    np.fill_diagonal(closest, np.inf)
    assert (closest < BAND_M).sum() > 4  # the case has conflicts to find
    assert got[closest < BAND_M].all()
    step = np.linalg.norm(np.diff(routes.positions(np.arange(0, 60.5, 0.5)), axis=0), axis=2).max()
    assert not got[closest >= BAND_M + step / 2 + 0.1].any()


def test_a_sweep_abreast_flies_one_layer_and_keeps_its_margin_in_3d():
    rows = [[[0, 25.0 * j, 0], [100, 25.0 * j, 400]] for j in range(10)]
    got = layers(_routes(*rows), comm_range=30.0, layer_m=3.0)
    assert got.count == 1 and got.conflicts == 0
    assert got.margin_3d_m == pytest.approx(5.0, abs=0.01) == got.margin_m


def test_link_margin_in_3d_counts_the_layers():
    hover = _routes([[0, 0, 0], [10, 0, 0]], [[0, 20, 0], [10, 20, 0]])
    assert link_margin_3d(hover, [0.0, 3.0], 25.0) == pytest.approx(
        25.0 - math.hypot(20, 3), abs=2e-3
    )
    assert link_margin_3d(hover, [0.0, 30.0], 25.0) < 0  # cut in 3-D, linked in plan view


def test_everyone_near_everyone_is_a_layer_each():
    rows = [[[0, 3.0 * j, 0], [50, 3.0 * j, 100]] for j in range(5)]  # 3 m apart abreast
    got = layers(_routes(*rows), comm_range=30.0, layer_m=3.0)
    assert sorted(got.index.tolist()) == [0, 1, 2, 3, 4] and got.conflicts == 10


def test_task_flies_each_uav_at_its_layer_and_refuses_bad_layers():
    tr = _routes([[0, 0, 0], [10, 10, 0]], [[0, 0, 5], [10, 10, 5]], [[0, 0, 90], [10, 9, 90]])
    task = task_from_trajectories(
        tr, ["a", "b", "c"], GeoPoint(47.0, 8.0, 400.0), alt_m=10.0, layer_m=3.0, layers=[1, 0, 0]
    )
    alt = {a.uav: a.alt for a in task.actions if type(a).__name__ == "TaskTrajectory"}
    assert alt == {"a": 13.0, "b": 10.0, "c": 10.0}
    for bad in ([0, 1], [0, -1, 2], [0, 1.5, 2], ["x", 0, 1]):
        with pytest.raises(ValidationError) as e:
            task_from_trajectories(tr, ["a", "b", "c"], GeoPoint(47.0, 8.0, 400.0), layers=bad)
        assert e.value.path == "layers"


def test_link_margins_agree_with_a_spanning_tree_per_moment():
    """Against another model: scipy's minimum spanning tree of each moment's distances (fleet)
    and each UAV's nearest other by brute force (pairwise), 2-D and 3-D."""
    from scipy.sparse.csgraph import minimum_spanning_tree

    from couav.plan.verifier import link_margins

    rng = np.random.default_rng(5)
    for dims in (2, 3):
        pos = rng.uniform(0, 30, (40, 9, dims))
        pos[3, 4] = pos[3, 5]  # two UAVs at one place: a zero-length link
        got = link_margins(pos, 20.0)
        got_pairwise = link_margins(pos, 20.0, "pairwise")
        for k, p in enumerate(pos):
            d = np.linalg.norm(p[:, None] - p[None], axis=2)
            longest = minimum_spanning_tree(np.maximum(d, 1e-12)).toarray().max()
            assert got[k] == pytest.approx(20.0 - longest, abs=1e-9)
            np.fill_diagonal(d, np.inf)
            assert got_pairwise[k] == pytest.approx(20.0 - d.min(axis=1).max(), abs=1e-9)
    assert (got > 0).any() and (got < 0).any()  # the case has both
    assert np.isinf(link_margins(np.zeros((3, 1, 2)), 20.0)).all()


def test_layers_follow_the_links_where_the_stack_would_cut_them():
    """Six UAVs leave one spot (every pair conflicts: a layer each) for a chain 14 m apart held
    for a minute, their ids shuffled along it: on the stack's order chain neighbours are up to
    five layers (15 m) apart and the 20 m links break in 3-D; ordered along the chain they hold."""
    along = [3, 0, 5, 1, 4, 2]  # uav along[k] ends k-th along the chain
    rows = [None] * 6
    for k, j in enumerate(along):
        rows[j] = [[0, 0.5 * j, 0], [20, 14.0 * k, 0], [80, 14.0 * k, 0]]
    routes = _routes(*rows)
    assert link_margin_3d(routes, np.arange(6) * 3.0, 20.0) < 0
    got = layers(routes, comm_range=20.0, layer_m=3.0)
    assert got.conflicts == 15 and sorted(got.index.tolist()) == list(range(6))
    assert got.margin_3d_m > 4.0
    assert got.margin_3d_m == pytest.approx(link_margin_3d(routes, got.index * 3.0, 20.0))
