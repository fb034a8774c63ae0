"""Check a timed plan against the problem: speed, coverage, connectivity at every moment.

Connectivity is checked exactly, not by sampling. Between consecutive
breakpoints of all routes every UAV moves on a straight line at constant
speed, so the relative position of two UAVs is affine in time and their
distance is a convex function of time on that sub-interval. Hence:

* a link that holds (distance <= range) at both ends of a sub-interval holds
  throughout it; if the links holding at both ends already connect the fleet
  (or give every UAV a partner, in pairwise mode), the sub-interval is fine;
* otherwise each pair's set of times within range is one interval (a sublevel
  set of a convex function), whose ends are roots of a quadratic. The link
  graph is constant between consecutive such roots, so checking the graph at
  every root and at the midpoint between consecutive roots decides the whole
  sub-interval exactly.

The only slack is numerical: a distance counts as within range if it is at
most ``range * (1 + 1e-9) + 1e-9`` m; coverage and speed use the same
relative and absolute slack.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from couav.plan.problem import PlanningProblem
from couav.plan.routes import TimedRoutes

REL_SLACK = 1e-9
ABS_SLACK = 1e-9


@dataclass(frozen=True)
class Violation:
    """One broken constraint: what, when (s on the plan clock) and which UAV(s)."""

    kind: str  # "speed" | "coverage" | "connectivity" | "start" | "end" | "clock" | "fleet"
    time: float | None
    uavs: tuple[int, ...]
    detail: str
    target: int | None = None
    until: float | None = None

    def __str__(self) -> str:
        when = (
            ""
            if self.time is None
            else f" at t={self.time:.3f}s" + ("" if self.until is None else f"..{self.until:.3f}s")
        )
        who = f" uav {','.join(map(str, self.uavs))}" if self.uavs else ""
        return f"{self.kind}{when}{who}: {self.detail}"


@dataclass(frozen=True)
class Verification:
    ok: bool
    violations: tuple[Violation, ...] = field(default_factory=tuple)

    def of_kind(self, kind: str) -> list[Violation]:
        return [v for v in self.violations if v.kind == kind]

    def summary(self) -> str:
        if self.ok:
            return "verified: speed, coverage and connectivity hold at every moment"
        kinds: dict[str, int] = {}
        for v in self.violations:
            kinds[v.kind] = kinds.get(v.kind, 0) + 1
        return (
            "NOT verified: "
            + ", ".join(f"{n} {k}" for k, n in kinds.items())
            + f"; first: {self.violations[0]}"
        )


def within(d: np.ndarray | float, limit: float) -> np.ndarray:
    return np.asarray(d) <= limit * (1 + REL_SLACK) + ABS_SLACK


def verify(problem: PlanningProblem, routes: TimedRoutes) -> Verification:
    """Every violation of ``problem`` by ``routes``, each with its time and UAV(s)."""
    out: list[Violation] = []
    if len(routes) != problem.n_uavs:
        out.append(Violation("fleet", None, (), f"{len(routes)} routes for {problem.n_uavs} UAVs"))
        return Verification(False, tuple(out))
    out += _check_clock_and_ends(problem, routes)
    out += _check_speed(problem, routes)
    out += _check_coverage(problem, routes)
    if problem.n_uavs > 1 and not any(v.kind == "clock" for v in out):
        out += check_connectivity(routes, problem.comm_range, problem.connectivity)
    return Verification(not out, tuple(out))


def _check_clock_and_ends(problem: PlanningProblem, routes: TimedRoutes) -> list[Violation]:
    out = []
    for j, r in enumerate(routes):
        if abs(r.times[0]) > ABS_SLACK:
            out.append(
                Violation(
                    "clock", float(r.times[0]), (j,), "route must start at t=0 on the shared clock"
                )
            )
        back = np.flatnonzero(np.diff(r.times) < 0)
        if len(back):
            out.append(
                Violation("clock", float(r.times[back[0]]), (j,), "waypoint times go backwards")
            )
        if not problem.free_start and np.linalg.norm(r.xy[0] - problem.starts[j]) > 1e-6:
            out.append(
                Violation(
                    "start",
                    0.0,
                    (j,),
                    f"starts at {r.xy[0].tolist()}, not at {problem.starts[j].tolist()}",
                )
            )
        if problem.return_to_depot and np.linalg.norm(r.xy[-1] - problem.depot_xy) > 1e-6:
            out.append(
                Violation(
                    "end",
                    r.end_time,
                    (j,),
                    f"ends at {r.xy[-1].tolist()}, not at the depot {list(problem.depot)}",
                )
            )
    return out


def _check_speed(problem: PlanningProblem, routes: TimedRoutes) -> list[Violation]:
    out = []
    v = problem.speed
    for j, r in enumerate(routes):
        ds = np.linalg.norm(np.diff(r.xy, axis=0), axis=1)
        dt = np.diff(r.times)
        bad = np.flatnonzero(ds > v * np.maximum(dt, 0) * (1 + REL_SLACK) + ABS_SLACK)
        for k in bad:
            speed = "instantaneous" if dt[k] <= 0 else f"{ds[k] / dt[k]:.3f} m/s"
            out.append(
                Violation(
                    "speed",
                    float(r.times[k]),
                    (j,),
                    f"segment {k} needs {speed} > {v:g} m/s",
                    until=float(r.times[k + 1]),
                )
            )
    return out


def _check_coverage(problem: PlanningProblem, routes: TimedRoutes) -> list[Violation]:
    pts = shapely.points(problem.points)
    limit = problem.tolerance * (1 + REL_SLACK) + ABS_SLACK
    # every route's segments in one spatial index: a target is covered when one of them passes
    # within the tolerance (100 routes x 2,000 targets: a query, not 200,000 exact distances)
    geoms = []
    for r in routes:
        xy = np.asarray(r.xy, float)
        if len(xy) == 1:
            geoms.append(shapely.points(xy))
        else:
            geoms.append(shapely.linestrings(np.stack([xy[:-1], xy[1:]], axis=1)))
    tree = shapely.STRtree(np.concatenate(geoms))
    covered = np.zeros(problem.n_points, bool)
    covered[tree.query(pts, predicate="dwithin", distance=limit)[0]] = True
    out = []
    for i in np.flatnonzero(~covered):
        best = min(
            shapely.distance(
                pts[i], shapely.Point(r.xy[0]) if len(r.xy) == 1 else shapely.LineString(r.xy)
            )
            for r in routes
        )
        out.append(
            Violation(
                "coverage",
                None,
                (),
                f"target {i} {problem.points[i].tolist()} passed at best {best:.3f} m away "
                f"(tolerance {problem.tolerance:g} m)",
                target=int(i),
            )
        )
    return out


def _graphs_ok(n: int, row: np.ndarray, links: np.ndarray, m: int, mode: str) -> np.ndarray:
    """For ``n`` link graphs given as one edge list (``links[i]`` belongs to graph ``row[i]``):
    is each connected / everyone partnered.

    All graphs are one block-diagonal graph of ``n * m`` nodes, searched by scipy at once: a
    plan's check asks this of thousands of moments, and one search each (or a label propagation
    in Python) took minutes at 100 UAVs.
    """
    a, b = links[:, 0] + row * m, links[:, 1] + row * m
    if mode == "pairwise":
        deg = np.bincount(np.concatenate([a, b]), minlength=n * m).reshape(n, m)
        return (deg > 0).all(axis=1)
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n * m, n * m))
    labels = connected_components(graph, directed=False)[1].reshape(n, m)
    return (labels == labels[:, :1]).all(axis=1)


MARGIN_BLOCK = 2_000_000  # distances held at once by link_margins (16 MB)


def link_margins(positions, comm_range: float, mode: str = "fleet") -> np.ndarray:
    """Per moment of ``positions`` (K, m, d: 2-D or 3-D), the link margin: ``comm_range``
    minus the shortest reach at which that moment's link graph holds (fleet: the longest edge
    of the minimum spanning tree, its bottleneck; pairwise: the farthest nearest neighbour).
    Positive exactly when the UAVs are linked at that moment; +inf for fewer than two UAVs.

    The one measure of how much range a formation has to spare: the layers' planned margin in
    3-D and the demo's flown one both ask it.
    """
    pos = np.asarray(positions, float)
    if pos.ndim != 3:
        raise ValueError(f"positions must be (moments, uavs, dims), not {pos.shape}")
    k, m = pos.shape[:2]
    if m < 2:
        return np.full(k, np.inf)
    reach = np.empty(k)
    step = max(1, MARGIN_BLOCK // (m * m))
    for k0 in range(0, k, step):
        p = pos[k0 : k0 + step]
        d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=3)  # (B, m, m)
        reach[k0 : k0 + step] = _bottleneck(d) if mode != "pairwise" else _farthest_partner(d)
    return comm_range - reach


def _bottleneck(d: np.ndarray) -> np.ndarray:
    """(B,) the longest edge of each moment's minimum spanning tree over distances ``d``
    (B, m, m)."""
    return _prim(d, ends=False)[2].max(axis=0)


def spanning_tree_edges(d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every moment's minimum spanning tree over distances ``d`` (B, m, m): its edges as
    ``(a, b, length)``, each (m - 1, B), the edge added at each step of each moment."""
    return _prim(d, ends=True)


def _prim(d: np.ndarray, ends: bool):
    """Prim's algorithm for all moments at once (UAV 0 first): per step and moment the edge's
    ends (``None`` unless ``ends``: keeping them costs the margins' hot loop a quarter more at
    twenty UAVs) and its length."""
    b, m = d.shape[:2]
    rows = np.arange(b)
    key = d[:, 0].copy()  # each UAV's distance to the tree
    parent = np.zeros((b, m), int) if ends else None  # ... and the tree's UAV it is that far from
    free = np.ones((b, m), bool)
    free[:, 0] = False
    ends_a = np.empty((m - 1, b), int) if ends else None
    ends_b = np.empty((m - 1, b), int) if ends else None
    length = np.empty((m - 1, b))
    for s in range(m - 1):
        v = np.where(free, key, np.inf).argmin(axis=1)
        length[s] = key[rows, v]
        free[rows, v] = False
        if ends:
            ends_a[s], ends_b[s] = parent[rows, v], v
            parent = np.where(d[rows, v] < key, v[:, None], parent)
        key = np.minimum(key, d[rows, v])
    return ends_a, ends_b, length


def _farthest_partner(d: np.ndarray) -> np.ndarray:
    """(B,) the largest distance of a UAV to its nearest other UAV, per moment."""
    d = d.copy()
    idx = np.arange(d.shape[1])
    d[:, idx, idx] = np.inf
    return d.min(axis=2).max(axis=1)


def _links_ok(held: np.ndarray, pairs: np.ndarray, m: int, mode: str) -> np.ndarray:
    """For each row of ``held`` (K, n_pairs): is the link graph connected / everyone partnered."""
    row, p = np.nonzero(held)
    return _graphs_ok(len(held), row, pairs[p], m, mode)


def _cut_off(pos: np.ndarray, w: float, mode: str) -> tuple[int, ...]:
    """The UAVs to blame at one moment: isolated ones, or those outside the largest component."""
    m = len(pos)
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
    adj = within(d, w) & ~np.eye(m, dtype=bool)
    if mode == "pairwise":
        return tuple(int(i) for i in np.flatnonzero(~adj.any(axis=1)))
    seen = np.zeros(m, bool)
    comps = []
    for s in range(m):
        if seen[s]:
            continue
        stack, comp = [s], []
        seen[s] = True
        while stack:
            u = stack.pop()
            comp.append(u)
            for v in np.flatnonzero(adj[u] & ~seen):
                seen[v] = True
                stack.append(v)
        comps.append(comp)
    comps.sort(key=len, reverse=True)
    return tuple(sorted(int(i) for c in comps[1:] for i in c))


CHUNK = 16  # breakpoints per bounding box: small enough that a box holds only its neighbours
BLOCK = 64 * CHUNK  # segments checked at once: bounds the memory at 100 UAVs


def _near_pairs(P: np.ndarray, pairs: np.ndarray, w: float) -> np.ndarray:
    """The pairs that can come within range while the fleet flies through ``P`` (..., k, m, 2):
    a mask over ``pairs`` (per leading index).

    Between breakpoints every UAV flies straight, so its track stays in the bounding box of its
    positions; two UAVs whose boxes are farther apart than the range are never linked there.
    """
    lo, hi = P.min(axis=-3), P.max(axis=-3)
    ia, ib = pairs[:, 0], pairs[:, 1]
    gap = np.maximum(
        0.0, np.maximum(lo[..., ia, :] - hi[..., ib, :], lo[..., ib, :] - hi[..., ia, :])
    )
    return within(np.hypot(gap[..., 0], gap[..., 1]), w)


def _fine_segments(P: np.ndarray, pairs: np.ndarray, w: float, m: int, mode: str) -> np.ndarray:
    """Per segment between breakpoints: connected by the links held at both of its ends.

    The distance of two UAVs flying straight is convex in time, so a link within range at both
    ends of a segment is within range throughout it; a segment not fine needs the exact check.
    Distances are taken only for the pairs whose bounding boxes over a chunk of ``CHUNK``
    segments are within range (of 100 UAVs' 4,950 pairs a UAV has a handful of neighbours).
    """
    fine = np.empty(len(P) - 1, bool)
    for s0 in range(0, len(P) - 1, BLOCK):
        s1 = min(s0 + BLOCK, len(P) - 1)
        fine[s0:s1] = _fine_block(P[s0 : s1 + 1], pairs, w, m, mode)
    return fine


def _fine_block(P: np.ndarray, pairs: np.ndarray, w: float, m: int, mode: str) -> np.ndarray:
    n_seg = len(P) - 1
    first = np.arange(0, n_seg, CHUNK)
    k = np.minimum(first[:, None] + np.arange(CHUNK + 1), n_seg)  # each chunk's breakpoints
    c, p = np.nonzero(_near_pairs(P[k], pairs, w))  # (chunk, pair) that may be linked
    kk = k[c]  # (n, CHUNK + 1)
    D = np.linalg.norm(P[kk, pairs[p, 0, None]] - P[kk, pairs[p, 1, None]], axis=2)
    ok = within(D, w)
    held = ok[:, :-1] & ok[:, 1:]  # per candidate, per segment of its chunk
    seg = kk[:, :-1]
    held &= seg < kk[:, 1:]  # a chunk's padding past the last breakpoint is no segment
    i, s = np.nonzero(held)
    return _graphs_ok(n_seg, seg[i, s], pairs[p[i]], m, mode)


def check_connectivity(
    routes: TimedRoutes, comm_range: float, mode: str = "fleet"
) -> list[Violation]:
    """Exact connectivity check at every moment of the plan (see the module docstring)."""
    m = len(routes)
    T = routes.breakpoints()
    P = routes.positions(T)  # (K, m, 2)
    pairs = np.column_stack(np.triu_indices(m, 1))
    if len(T) == 1:
        if _connected_at(P[0], pairs, comm_range, m, mode):
            return []
        return [
            Violation(
                "connectivity", float(T[0]), _cut_off(P[0], comm_range, mode), "fleet not connected"
            )
        ]
    fine = _fine_segments(P, pairs, comm_range, m, mode)
    raw: list[tuple[float, float, tuple[int, ...]]] = []
    for k in np.flatnonzero(~fine):
        near = pairs[_near_pairs(P[k : k + 2], pairs, comm_range)]
        raw += _exact_interval(T[k], T[k + 1], P[k], P[k + 1], near, comm_range, mode)
    # merge touching pieces with the same culprits into one violation
    out: list[Violation] = []
    for t0, t1, who in raw:
        if out and out[-1].uavs == who and abs(out[-1].until - t0) <= 1e-9:
            out[-1] = Violation("connectivity", out[-1].time, who, out[-1].detail, until=t1)
        else:
            what = (
                "no UAV within range"
                if mode == "pairwise"
                else "cut off from the rest of the fleet"
            )
            out.append(Violation("connectivity", t0, who, what, until=t1))
    return out


def connected_throughout(routes: TimedRoutes, comm_range: float, mode: str = "fleet") -> bool:
    """Whether :func:`check_connectivity` finds nothing, answered at the first cut without
    naming culprits: the handoff's search for sync points asks it thousands of times."""
    m = len(routes)
    T = routes.breakpoints()
    P = routes.positions(T)
    pairs = np.column_stack(np.triu_indices(m, 1))
    if len(T) == 1:
        return _connected_at(P[0], pairs, comm_range, m, mode)
    fine = _fine_segments(P, pairs, comm_range, m, mode)
    return all(
        _segment_connected(
            P[k], P[k + 1], pairs[_near_pairs(P[k : k + 2], pairs, comm_range)], comm_range, m, mode
        )
        for k in np.flatnonzero(~fine)
    )


def _connected_at(P0: np.ndarray, pairs: np.ndarray, w: float, m: int, mode: str) -> bool:
    """The link graph of one moment's positions ``P0`` (m, 2): connected / everyone partnered."""
    d = np.linalg.norm(P0[pairs[:, 0]] - P0[pairs[:, 1]], axis=1)
    return bool(_links_ok(within(d, w)[None, :], pairs, m, mode)[0])


def _segment_connected(P0, P1, pairs, w, m, mode) -> bool:
    """Connected at every moment of one straight segment, by halving it.

    Each pair is within range during one interval of the segment (its distance is convex in
    time). The links held over all of a piece make a graph that holds throughout that piece: if
    it is connected, so is the fleet there. If not, the piece is split at its middle range
    crossing; a piece with no crossing inside holds one graph between its ends, checked there.
    """
    _, _, lo, hi = _in_range(P0, P1, pairs, w * (1 + REL_SLACK) + ABS_SLACK)  # within()'s limit
    crossings = np.concatenate([lo, hi])
    crossings = np.unique(crossings[(crossings > 0.0) & (crossings < 1.0)])

    def graph_ok(held: np.ndarray) -> bool:
        return bool(_links_ok(held[None, :], pairs, m, mode)[0])

    def ok(s0: float, s1: float) -> bool:
        if graph_ok((lo <= s0) & (hi >= s1)):
            return True
        i0, i1 = np.searchsorted(crossings, [s0, s1], side="right")
        inside = crossings[i0:i1][crossings[i0:i1] < s1]
        if len(inside) == 0:  # one graph on the open piece, and its ends
            mid = 0.5 * (s0 + s1)
            return all(graph_ok((lo <= s) & (hi >= s)) for s in (s0, mid, s1))
        cut = float(inside[len(inside) // 2])
        return ok(s0, cut) and ok(cut, s1)

    return ok(0.0, 1.0)


def _in_range(P0, P1, pairs, limit) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per pair flying one straight segment: its offset at the start and its change, and the
    fractions ``[lo, hi]`` of the segment during which it is within ``limit`` (its distance is
    convex: one interval; never in range: ``lo > hi``; not moving apart: its start decides)."""
    r0 = P0[pairs[:, 0]] - P0[pairs[:, 1]]
    dr = (P1[pairs[:, 0]] - P1[pairs[:, 1]]) - r0
    a = (dr * dr).sum(axis=1)
    b = 2 * (r0 * dr).sum(axis=1)
    c = (r0 * r0).sum(axis=1) - limit * limit
    disc = b * b - 4 * a * c
    moving = a > 1e-15
    sq = np.sqrt(np.where(moving & (disc >= 0), disc, 0.0))
    den = 2 * np.where(moving, a, 1.0)
    lo = np.where(moving, (-b - sq) / den, np.where(c <= 0, -np.inf, np.inf))
    hi = np.where(moving, (-b + sq) / den, np.where(c <= 0, np.inf, -np.inf))
    never = moving & (disc < 0)
    lo[never], hi[never] = np.inf, -np.inf
    return r0, dr, lo, hi


def _interval_samples(P0, P1, pairs, w) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fractions of a straight segment where the link graph can change (every pair's range
    crossings) and one between each two: the graph is constant between crossings, so these
    samples see every graph the segment holds. Also each pair's offset and its change."""
    r0, dr, lo, hi = _in_range(P0, P1, pairs, w)
    roots = np.concatenate([lo, hi])
    ev = np.unique(np.concatenate([[0.0, 1.0], roots[(roots > 0.0) & (roots < 1.0)]]))
    return np.unique(np.concatenate([ev, (ev[:-1] + ev[1:]) / 2])), r0, dr


def _exact_interval(t0, t1, P0, P1, pairs, w, mode) -> list[tuple[float, float, tuple[int, ...]]]:
    samples, r0, dr = _interval_samples(P0, P1, pairs, w)
    # Runs of bad samples; a run reaches out to the neighbouring good samples,
    # which are the roots where the link graph changes (exact boundaries).
    runs: list[list] = []
    previous_bad = False
    ts = t0 + samples * (t1 - t0)
    for idx, s in enumerate(samples):
        pos = P0 + s * (P1 - P0)
        ok = within(np.linalg.norm(r0 + s * dr, axis=1), w)
        if _links_ok(ok[None, :], pairs, len(P0), mode)[0]:
            if previous_bad:
                runs[-1][1] = float(ts[idx])
            previous_bad = False
            continue
        who = _cut_off(pos, w, mode)
        if previous_bad and runs[-1][2] == who:
            runs[-1][1] = float(ts[idx])
        else:
            start = float(ts[idx - 1]) if idx > 0 and not previous_bad else float(ts[idx])
            runs.append([start, float(ts[idx]), who])
        previous_bad = True
    return [tuple(r) for r in runs]
