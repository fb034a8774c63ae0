"""Altitude layers a fleet can fly: a UAV's layer differs only from those of the UAVs it comes near.

Routes that cross in plan view never meet in the air when the two UAVs fly on layers farther apart
than the agents' vertical collision band. Stacking every UAV on its own layer does that for any
plan, but a hundred UAVs then span 300 m of altitude, and the plan's links, verified horizontally,
are much longer in 3-D than planned. Two UAVs need different layers only if they can come within
the horizontal collision band of each other: the pairs that do are a conflict graph over the
plan's timed routes, and a greedy colouring of it gives the layers (a sweep's formation flies
side by side and needs few).

"Can come within": the two positions are compared within ``slack_s`` of each other in time, not
only at the same instant, because a UAV may run a little behind its timeline and the agents'
collision avoidance looks ahead along the velocity. Positions are sampled every ``dt_s`` and the
band is widened by what a UAV flies between two samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree

from couav.errors import Problem, ValidationError, number_or_problem
from couav.plan.routes import TimedRoutes

BAND_M = 12.0
"""Horizontal distance inside which two UAVs on one layer may conflict: the agents' minimum
separation (5 m) plus what two positions may disagree by (3.5 m), plus the closing speed's travel
within a reaction time (3.5 m) (``couav.agent.services.config.CollisionConfig``)."""
SLACK_S = 5.0
"""How far apart in time two passes still count as meeting (the collision service's shortest
look-ahead, ``LOOK_MIN_S``; a UAV late on its timeline by as much)."""


def conflicts(
    routes: TimedRoutes, band_m: float = BAND_M, slack_s: float = SLACK_S, dt_s: float = 0.5
) -> np.ndarray:
    """(m, m) bool: the pairs of UAVs that come within ``band_m`` horizontally of each other's
    positions within ``slack_s`` of the same moment (a UAV never conflicts with itself)."""
    problems: list[Problem] = []
    number_or_problem(band_m, "band_m", problems, lo=0, lo_open=True, hi=1e4)
    number_or_problem(slack_s, "slack_s", problems, lo=0, hi=3600)
    number_or_problem(dt_s, "dt_s", problems, lo=0.01, hi=60)
    if problems:
        raise ValidationError(problems)
    m = len(routes)
    out = np.zeros((m, m), bool)
    if m < 2:
        return out
    t0 = min(float(r.waypoints[0, 0]) for r in routes)
    ts = np.arange(t0, routes.duration_s + dt_s, dt_s)
    pos = routes.positions(ts)  # (K, m, 2); a route holds its ends before and after
    step = np.linalg.norm(np.diff(pos, axis=0), axis=2).max() if len(ts) > 1 else 0.0
    reach = band_m + 0.5 * float(step)  # a pass between two samples is at most half a step off
    w = max(int(math.ceil(slack_s / dt_s)), 0)
    uav = np.broadcast_to(np.arange(m), pos.shape[:2])
    # every sample of every UAV, with its time scaled so that a window of slack_s is narrower in
    # time than reach: a KD-tree's pairs within reach (Chebyshev) are then candidates, checked
    scale = reach / max(w * dt_s, dt_s)
    pts = np.column_stack([pos.reshape(-1, 2), (ts[:, None] * np.ones(m)).reshape(-1) * scale])
    who = uav.reshape(-1)
    pairs = cKDTree(pts).query_pairs(reach * (1 + 1e-9), p=np.inf, output_type="ndarray")
    if len(pairs):
        a, b = pairs[:, 0], pairs[:, 1]
        near = (who[a] != who[b]) & (np.linalg.norm(pts[a, :2] - pts[b, :2], axis=1) < reach)
        near &= np.abs(pts[a, 2] - pts[b, 2]) <= w * dt_s * scale * (1 + 1e-9)
        i, j = who[a[near]], who[b[near]]
        hit = coo_matrix((np.ones(len(i), bool), (i, j)), shape=(m, m)).toarray()
        out = hit | hit.T
    np.fill_diagonal(out, False)
    return out


def colour_in_order(conflict: np.ndarray, order) -> np.ndarray:
    """Greedy in the given order: each UAV on the lowest layer free of its neighbours'."""
    c = np.asarray(conflict, bool)
    layer = np.full(len(c), -1)
    for i in order:
        taken = set(layer[c[i]].tolist())
        layer[i] = next(k for k in range(len(c)) if k not in taken)
    return layer


def colour(conflict: np.ndarray) -> np.ndarray:
    """A layer index per UAV, different across every conflicting pair: greedy, the UAVs with the
    most conflicts first (Welsh-Powell)."""
    c = np.asarray(conflict, bool)
    return colour_in_order(c, sorted(range(len(c)), key=lambda k: (-int(c[k].sum()), k)))


@dataclass(frozen=True, eq=False)
class Layers:
    """Each UAV's altitude layer (``alt + index * step``) and what it leaves of the links."""

    index: np.ndarray  # (m,) layer of each UAV
    margin_3d_m: float  # the plan's smallest link margin with the UAVs at their layers
    margin_m: float  # the same, horizontally (what the plan verified)
    conflicts: int  # pairs that must fly on different layers

    @property
    def count(self) -> int:
        return int(self.index.max()) + 1 if len(self.index) else 0


def layers(
    routes: TimedRoutes,
    comm_range: float,
    layer_m: float,
    mode: str = "fleet",
    band_m: float = BAND_M,
    slack_s: float = SLACK_S,
) -> Layers:
    """Layers for ``routes`` (see the module docstring): of the colourings that keep every
    conflicting pair apart (greedy by most conflicts, greedy in the UAVs' order, a layer each),
    the one whose links are longest-lived in 3-D (the largest :func:`link_margin_3d`), the fewest
    layers among those within 5 cm of it. Where nearly every pair conflicts (a dense formation
    of twenty) that is the stack; a sweep of a hundred needs a handful."""
    c = conflicts(routes, band_m, slack_s)
    m = len(routes)
    candidates = [colour(c), colour_in_order(c, range(m)), stacked(m)]
    scored = []
    for idx in candidates:
        if any(np.array_equal(idx, other) for other, _ in scored):
            continue
        scored.append((idx, link_margin_3d(routes, idx * layer_m, comm_range, mode, dt_s=1.0)))
    best = max(s for _, s in scored)
    idx = min(
        (idx for idx, s in scored if s >= best - 0.05), key=lambda i: int(i.max()) if m else 0
    )
    return Layers(
        idx,
        margin_3d_m=link_margin_3d(routes, idx * layer_m, comm_range, mode),
        margin_m=link_margin_3d(routes, np.zeros(m), comm_range, mode),
        conflicts=int(c.sum()) // 2,
    )


def link_margin_3d(
    routes: TimedRoutes,
    altitudes,
    comm_range: float,
    mode: str = "fleet",
    dt_s: float = 0.5,
) -> float:
    """The smallest link margin (m) over the routes' time with each UAV at its altitude: the
    range minus the longest link the fleet needs at its worst moment (negative: cut). The
    plan's verification is horizontal; this is what its layers leave of it in 3-D."""
    from couav.plan.verifier import _graphs_ok  # the verifier's one search of all moments

    m = len(routes)
    if m < 2:
        return math.inf
    ts = np.arange(0.0, routes.duration_s + dt_s, dt_s)
    xy = routes.positions(ts)
    z = np.broadcast_to(np.asarray(altitudes, float), xy.shape[:2])
    pos = np.concatenate([xy, z[..., None]], axis=2)
    i, j = np.triu_indices(m, 1)
    pairs = np.column_stack([i, j])

    def links(upto: float):
        """(moment, pair, distance) of every link not longer than ``upto``, a block at a time."""
        rows, ps, ds = [], [], []
        for k0 in range(0, len(ts), 64):
            d = np.linalg.norm(pos[k0 : k0 + 64, i] - pos[k0 : k0 + 64, j], axis=2)
            r, q = np.nonzero(d <= upto)
            rows.append(r + k0)
            ps.append(q)
            ds.append(d[r, q])
        return np.concatenate(rows), np.concatenate(ps), np.concatenate(ds)

    def holds(reach: float, row, p, dist) -> bool:
        keep = dist <= reach
        return bool(_graphs_ok(len(ts), row[keep], pairs[p[keep]], m, mode).all())

    # only links up to twice the range count (a fleet cut farther out: every pair)
    lo, hi = 0.0, 2.0 * comm_range
    row, p, dist = links(hi)
    if not holds(hi, row, p, dist):
        row, p, dist = links(math.inf)
        hi = float(dist.max())
    while hi - lo > 1e-3:  # the shortest reach at which every moment's link graph holds
        mid = 0.5 * (lo + hi)
        if holds(mid, row, p, dist):
            hi = mid
        else:
            lo = mid
    return comm_range - hi


def stacked(m: int) -> np.ndarray:
    """Every UAV on its own layer (0, 1, ..., m - 1): safe for any plan, and tall."""
    return np.arange(m)


__all__ = [
    "BAND_M",
    "SLACK_S",
    "Layers",
    "colour",
    "colour_in_order",
    "conflicts",
    "layers",
    "link_margin_3d",
    "stacked",
]
