"""Area sweep for dense targets: the chain sweeps lanes, each UAV owns a strip.

The fleet flies boustrophedon lanes m*s wide (s a hair under the range w);
UAV j owns strip j of the lane. Every station has all UAVs at the same
along-track coordinate, so a link's length is the lateral gap alone. At each
target (taken in along-track order) its owner steps sideways onto it and its
neighbours are pulled along just enough to keep every gap <= s; the gaps stay
<= s along each synchronised step (they interpolate linearly), so the plan
is connected at every moment by construction. No solver, O(n*m): this is the
planner that keeps n = 1000 fast.
"""

from __future__ import annotations

import itertools

import numpy as np

from couav.plan.problem import PlanningProblem

SPACING_MARGIN = 1e-6


def _pull(y: np.ndarray, j: int, s: float) -> None:
    """Keep |y[i+1] - y[i]| <= s after y[j] moved, changing the others as little as possible."""
    for i in range(j + 1, len(y)):
        y[i] = min(max(y[i], y[i - 1] - s), y[i - 1] + s)
    for i in range(j - 1, -1, -1):
        y[i] = min(max(y[i], y[i + 1] - s), y[i + 1] + s)


def sweep_stations(
    problem: PlanningProblem,
    axis: int,
    reverse_lanes: bool,
    reverse_first: bool,
    narrow: bool = False,
) -> np.ndarray:
    """Stations (S, m, 2) of a sweep with lanes along ``axis`` (0: x, 1: y).

    ``narrow``: strips of width w/2, so that each UAV flies straight from one of
    its targets to the next and no neighbour ever needs pulling (twice the
    lanes). Otherwise strips of width w, a UAV holds its last position and
    neighbours are pulled when a gap would exceed the range.
    """
    m, w = problem.n_uavs, problem.comm_range
    s = w * (1 - SPACING_MARGIN)
    lane_width = m * s / 2 if narrow else m * s
    pts = problem.points[:, [axis, 1 - axis]]  # (along, across)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = hi[1] - lo[1]
    lanes = max(1, int(np.ceil(span / lane_width - 1e-12)))
    strip = span / (lanes * m) if span > 0 else 0.0
    lane_of = (
        np.minimum(((pts[:, 1] - lo[1]) / max(strip * m, 1e-12)).astype(int), lanes - 1)
        if span > 0
        else np.zeros(len(pts), int)
    )
    lane_ids = range(lanes - 1, -1, -1) if reverse_lanes else range(lanes)
    stations: list[np.ndarray] = []
    forward = not reverse_first
    for k in lane_ids:
        base = lo[1] + k * strip * m
        centres = base + (np.arange(m) + 0.5) * strip
        y = centres.copy()
        idx = np.flatnonzero(lane_of == k)
        start, end = (lo[0], hi[0]) if forward else (hi[0], lo[0])
        owner = (
            np.minimum(((pts[idx, 1] - base) / strip).astype(int), m - 1)
            if strip > 0
            else np.full(len(idx), (m - 1) // 2)
        )
        # each UAV would like to fly straight from one of its targets to the next
        wanted = []
        for j in range(m):
            mine = idx[owner == j]
            mine = mine[np.argsort(pts[mine, 0])]
            wanted.append(
                (pts[mine, 0], pts[mine, 1])
                if len(mine)
                else (np.array([lo[0]]), np.array([centres[j]]))
            )

        order = np.argsort(pts[idx, 0] * (1 if forward else -1), kind="stable")
        xs_all = np.concatenate([[start], pts[idx[order], 0], [end]])
        if narrow:  # straight from one own target to the next: one interpolation per UAV
            want = np.column_stack([np.interp(xs_all, xs, ys) for xs, ys in wanted])
        y = want[0].copy() if narrow else centres.copy()
        _pull(y, 0, s)
        stations.append(np.column_stack([np.full(m, start), y]))
        for k, (i, j) in enumerate(zip(idx[order], owner[order]), start=1):
            a, c = pts[i]
            if narrow:
                y = want[k].copy()
            y[j] = c
            _pull(y, int(j), s)
            stations.append(np.column_stack([np.full(m, a), y.copy()]))
        stations.append(np.column_stack([np.full(m, end), y.copy()]))
        forward = not forward
    st = (
        np.array(stations)[:, :, [axis, 1 - axis]]
        if axis == 0
        else np.array(stations)[:, :, [1, 0]]
    )
    if not problem.free_start:
        st = np.concatenate([problem.starts[None], st])
    if problem.return_to_depot:
        st = np.concatenate([st, np.repeat(problem.depot_xy[None, None], m, axis=1)])
    return st


def best_sweep(problem: PlanningProblem) -> np.ndarray:
    """The variant (axis, lane order, first direction, strip width) with the shortest longest
    route."""
    best, best_len = None, np.inf
    for axis, rl, rf, narrow in itertools.product(
        (0, 1), (False, True), (False, True), (False, True)
    ):
        st = sweep_stations(problem, axis, rl, rf, narrow)
        length = np.linalg.norm(np.diff(st, axis=0), axis=2).sum(axis=0).max()
        if length < best_len:
            best, best_len = st, length
    return best
