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
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import laplacian, reverse_cuthill_mckee
from scipy.spatial import cKDTree

from couav.errors import Problem, ValidationError, number_or_problem
from couav.plan.routes import TimedRoutes
from couav.plan.verifier import link_margins, spanning_tree_edges

BAND_M = 12.0
"""Horizontal distance inside which two UAVs on one layer may conflict: the agents' minimum
separation (5 m) plus what two positions may disagree by (3.5 m), plus the closing speed's travel
within a reaction time (3.5 m) (``couav.agent.services.config.CollisionConfig``)."""
SLACK_S = 5.0
"""How far apart in time two passes still count as meeting (the collision service's shortest
look-ahead, ``LOOK_MIN_S``; a UAV late on its timeline by as much)."""
KEEP_M = 3.0
"""A 3-D link margin the plain colourings leave at least this large is kept as they give it:
the search for layers that follow the links runs where they cost the fleet its links (the
4-UAV demo's stack leaves 3.8-4.0 m of its 5 m and keeps its order, which flown figures are
compared against)."""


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
    keep_m: float = KEEP_M,
) -> Layers:
    """Layers for ``routes`` (see the module docstring): of the colourings that keep every
    conflicting pair apart (greedy by most conflicts, greedy in the UAVs' order, a layer each),
    the one whose links are longest-lived in 3-D (the largest :func:`link_margin_3d`), the fewest
    layers among those within 5 cm of it. Where that margin is below ``keep_m``, the layers
    follow the plan's links as well: colourings in the order of the links the fleet relies on
    (:func:`link_order`), then single swaps and moves of the UAVs at the worst moments' longest
    links while they lift the worst margins (:func:`_improve`). Where nearly every pair conflicts
    (a dense formation of twenty) that is a layer each, ordered; a sweep of a hundred needs a
    handful."""
    c = conflicts(routes, band_m, slack_s)
    m = len(routes)
    score = _Margins(routes, layer_m, comm_range, mode, dt_s=1.0)
    scored: list[tuple[np.ndarray, float]] = []

    def add(idx: np.ndarray) -> None:
        if not any(np.array_equal(idx, other) for other, _ in scored):
            scored.append((idx, float(score.per(idx).min())))

    for idx in (colour(c), colour_in_order(c, range(m)), stacked(m)):
        add(idx)
    if m > 2 and max(s for _, s in scored) < keep_m:
        for order in link_order(score.xy):
            add(colour_in_order(c, order))
        for start, _ in sorted(scored, key=lambda t: -t[1])[:STARTS]:
            add(_improve(start, c, score))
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


class _Margins:
    """The routes' link margins in 3-D at moments ``dt_s`` apart, for any layering."""

    def __init__(self, routes: TimedRoutes, layer_m: float, comm_range: float, mode: str, dt_s):
        self.ts = np.arange(0.0, routes.duration_s + dt_s, dt_s)
        self.xy = routes.positions(self.ts)  # (K, m, 2)
        self.layer_m, self.comm_range, self.mode = layer_m, comm_range, mode

    def positions(self, idx: np.ndarray, at=slice(None)) -> np.ndarray:
        xy = self.xy[at]
        z = np.broadcast_to(np.asarray(idx, float) * self.layer_m, xy.shape[:2])
        return np.concatenate([xy, z[..., None]], axis=2)

    def per(self, idx: np.ndarray, at=slice(None)) -> np.ndarray:
        return link_margins(self.positions(idx, at), self.comm_range, self.mode)

    def many(self, trials: np.ndarray, at) -> np.ndarray:
        """(T, len(at)): the margins of each layering of ``trials`` (T, m) at moments ``at``,
        all in one search."""
        xy = self.xy[at]  # (S, m, 2)
        t, (s, m) = len(trials), xy.shape[:2]
        z = np.broadcast_to(trials[:, None, :] * self.layer_m, (t, s, m)).astype(float)
        pos = np.concatenate([np.broadcast_to(xy, (t, s, m, 2)), z[..., None]], axis=3)
        return link_margins(pos.reshape(t * s, m, 3), self.comm_range, self.mode).reshape(t, s)


def link_order(xy: np.ndarray) -> list[np.ndarray]:
    """Orders of the UAVs that keep the links the plan relies on short in the order: the edges
    of every moment's minimum spanning tree (plan view, ``xy`` (K, m, 2)), counted over the
    moments, ordered by the Fiedler vector of that graph (spectral ordering: it minimises the
    sum over the links of their count times their squared distance in the order), by its
    reverse Cuthill-McKee order, and both with the links weighted by their length as well."""
    m = xy.shape[1]
    out = []
    d = np.linalg.norm(xy[:, :, None] - xy[:, None, :], axis=3)
    a, b, length = (e.ravel() for e in spanning_tree_edges(d))
    for w in (np.ones(len(a)), length):
        W = coo_matrix((w, (a, b)), shape=(m, m)).toarray()
        W = W + W.T
        _, vec = np.linalg.eigh(laplacian(W))
        out.append(np.argsort(vec[:, 1], kind="stable"))
        out.append(reverse_cuthill_mckee(csr_matrix(W > np.median(W[W > 0])), symmetric_mode=True))
    return out


STARTS = 4  # the best layerings so far that each start a hill-climb
IMPROVE_ROUNDS = 60  # swaps or moves accepted at most (each lifts the worst margins)
WORST_M = 3.0  # the moments within this of the worst are the ones a change is judged on first
NEAR_MAX = 24  # ... at most this many of them


def _leximin(v: np.ndarray, n: int = 8) -> tuple:
    return tuple(np.round(np.sort(v)[:n], 3))


def _improve(idx: np.ndarray, conflict: np.ndarray, score: _Margins) -> np.ndarray:
    """Hill-climb the layering on its worst margins (leximin: the worst first, then the next):
    a UAV at one end of a worst moment's longest link swaps layers with another UAV, or moves
    to another layer already flown, wherever no conflicting pair ends on one layer. Each change
    is judged on the moments near the worst, the best few on all moments; the first that lifts
    them is kept."""
    c = np.asarray(conflict, bool)
    idx = np.asarray(idx).copy()
    cur = score.per(idx)
    for _ in range(IMPROVE_ROUNDS):
        near = np.flatnonzero(cur <= cur.min() + WORST_M)
        near = near[np.argsort(cur[near], kind="stable")[:NEAR_MAX]]
        ends = _bottleneck_ends(score.positions(idx, near[:5]))
        count = int(idx.max()) + 1
        trials = []
        for a in ends:
            for b in range(len(idx)):
                if b != a and idx[b] != idx[a]:
                    new = idx.copy()
                    new[a], new[b] = idx[b], idx[a]
                    trials.append(new)
            for layer in range(count):
                if layer != idx[a]:
                    new = idx.copy()
                    new[a] = layer
                    trials.append(new)
        trials = [t for t in trials if not (c & (t[:, None] == t[None, :])).any()]
        if not trials:
            break
        base = _leximin(cur[near])
        on_near = score.many(np.array(trials), near)
        ranked = sorted(((_leximin(v), i) for i, v in enumerate(on_near)), reverse=True)
        for key, i in ranked[:3]:
            if key <= base:
                break
            full = score.per(trials[i])
            if _leximin(full) > _leximin(cur):
                idx, cur = trials[i], full
                break
        else:
            break
    return idx


def _bottleneck_ends(pos: np.ndarray) -> list[int]:
    """The UAVs at the ends of the longest link of each moment's minimum spanning tree."""
    ends: set[int] = set()
    for p in pos:
        d = np.linalg.norm(p[:, None] - p[None, :], axis=2)
        a, b, length = (e[:, 0] for e in spanning_tree_edges(d[None]))
        k = int(np.argmax(length))
        ends.update((int(a[k]), int(b[k])))
    return sorted(ends)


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
    if len(routes) < 2:
        return math.inf
    ts = np.arange(0.0, routes.duration_s + dt_s, dt_s)
    xy = routes.positions(ts)
    z = np.broadcast_to(np.asarray(altitudes, float), xy.shape[:2])
    return float(link_margins(np.concatenate([xy, z[..., None]], axis=2), comm_range, mode).min())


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
    "KEEP_M",
    "layers",
    "link_margin_3d",
    "link_order",
    "stacked",
]
