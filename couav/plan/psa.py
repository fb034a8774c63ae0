"""PSA, the paper's Polygon-guided Scanning Algorithm, with its ambiguities resolved.

Resolved as follows (docs/planning.md repeats this):

* Rounds: round k takes the convex hull V_k of the unvisited targets; its ring
  R_k holds the targets within w_max = (m-1)w of the hull boundary. Each ring
  target belongs to the hull edge it is nearest to (its scanning line is the
  perpendicular to that edge through it).
* Formation: a line perpendicular to the current edge, the outer UAV 0 on the
  edge and UAV k at depth k*w inside.
* A slide (PSTA's "fly towards the inner boundary and back"): for a target at
  depth d, UAV k = floor(d/w) (at most m-1) covers it when the whole line
  slides inward by d - k*w; the line returns to the edge. Targets on one
  scanning line share one slide to the deepest of them. Cost 2(d - k*w).
* Corners: the paper's inner boundary is parallel to the outer one, so read
  literally each UAV turns at the corner of its own offset polygon, i.e. the
  formation stands on the angle bisector with spacing w*sqrt(2/(1+cos phi)) > w
  (``corner="offset"``): the links break at every corner, badly at sharp ones,
  and the verifier reports it. The default ``corner="pivot"`` keeps the paper's
  idea but rotates the line about the outer UAV at each corner, which keeps
  every link (the chord between two unit normals is shorter than 1) at the
  price of the inner UAVs flying the chords.
* Transfer: the shortest segment from the innermost hull V_K to the boundary
  of V_1 meets each hull boundary at c_k; round k starts and ends at c_k and
  the fleet moves along the segment to c_{k+1}. Rounds go counter-clockwise.
* Depot (the paper has none): the fleet flies from its start to its formation
  at c_1 and, if it must return, from c_K back to the depot.

The paper's own cost (outer UAV: hull perimeters + slides + transfer, no
depot legs) is reported as ``notes()["paper_cost_m"]``.
"""

from __future__ import annotations

import numpy as np
import shapely
import shapely.ops
from scipy.spatial import ConvexHull, QhullError

from couav.plan.base import Planner
from couav.plan.problem import PlanningProblem
from couav.plan.routes import TimedRoutes


def hull_ccw(pts: np.ndarray) -> np.ndarray:
    """Hull vertices counter-clockwise; a segment's two ends, or the single point, when
    degenerate."""
    if len(pts) >= 3:
        try:
            return pts[ConvexHull(pts).vertices]
        except QhullError:
            pass
    if len(pts) == 1:
        return pts[:1]
    # collinear: the two extreme points
    d = pts[-1] - pts[0] if np.linalg.norm(pts[-1] - pts[0]) > 0 else np.array([1.0, 0.0])
    d = d / np.linalg.norm(d)
    s = pts @ d
    return np.array([pts[np.argmin(s)], pts[np.argmax(s)]])


class _Round:
    """One round: hull, edges, and the ring targets by edge, as (s, depth) pairs."""

    def __init__(self, pts: np.ndarray, idx: np.ndarray, width: float, w: float, m: int):
        self.V = hull_ccw(pts[idx])
        h = len(self.V)
        self.single = h == 1
        if self.single:
            self.edges = []
            self.taken = idx[np.linalg.norm(pts[idx] - self.V[0], axis=1) <= 1e-9]
            self.events = {}
            return
        A = self.V
        B = np.roll(self.V, -1, axis=0)
        D = B - A
        self.lengths = np.linalg.norm(D, axis=1)
        self.tangents = D / self.lengths[:, None]
        self.normals = np.column_stack([-self.tangents[:, 1], self.tangents[:, 0]])  # inward (CCW)
        self.edges = list(range(h))
        rel = pts[idx][:, None, :] - A[None]  # (n, h, 2)
        depth_all = (rel * self.normals[None]).sum(axis=2)
        s_all = (rel * self.tangents[None]).sum(axis=2)
        inside_edge = (s_all >= -1e-9) & (s_all <= self.lengths[None] + 1e-9)
        depth_masked = np.where(inside_edge, depth_all, np.inf)
        e = np.argmin(depth_masked, axis=1)
        depth = np.maximum(depth_masked[np.arange(len(idx)), e], 0.0)
        ring = depth <= width + 1e-9
        self.taken = idx[ring]
        self.events: dict[int, list[tuple[float, float]]] = {}
        for k in np.flatnonzero(ring):
            ek = int(e[k])
            s = float(np.clip(s_all[k, ek], 0, self.lengths[ek]))
            self.events.setdefault(ek, []).append((s, float(depth[k])))
        self.w, self.m = w, m

    @property
    def perimeter(self) -> float:
        return 0.0 if self.single else float(self.lengths.sum())

    def geometry(self):
        if self.single:
            return shapely.Point(self.V[0])
        if len(self.V) == 2:
            return shapely.LineString(self.V)
        return shapely.LinearRing(self.V)

    def locate(self, p: np.ndarray) -> tuple[int, float]:
        """Edge and arc parameter of a boundary point."""
        if self.single:
            return 0, 0.0
        rel = p[None] - self.V
        s = (rel * self.tangents).sum(axis=1)
        dist = (
            np.abs((rel * self.normals).sum(axis=1))
            + np.maximum(-s, 0)
            + np.maximum(s - self.lengths, 0)
        )
        e = int(np.argmin(dist))
        return e, float(np.clip(s[e], 0, self.lengths[e]))


def _slide(depth: float, w: float, m: int) -> float:
    if w <= 0 or m == 1:
        return depth
    k = min(int(np.floor(depth / w + 1e-12)), m - 1)
    return max(depth - k * w, 0.0)


class PSAPlanner(Planner):
    name = "psa"
    corner = "pivot"

    def __init__(self) -> None:
        self._notes: dict = {}

    def notes(self) -> dict:
        return self._notes

    def routes(self, problem: PlanningProblem) -> TimedRoutes:
        m, w, pts = problem.n_uavs, problem.comm_range, problem.points
        ww = w * (1 - 1e-9)  # spacing a hair inside the range
        width = (m - 1) * w
        remaining = np.arange(len(pts))
        rounds: list[_Round] = []
        while len(remaining):
            r = _Round(pts, remaining, width, w, m)
            if len(r.taken) == 0:  # cannot happen for a hull; guard against an endless loop
                r.taken = remaining
            rounds.append(r)
            remaining = np.setdiff1d(remaining, r.taken)
        # transfer line: innermost hull vertex nearest to the outer boundary
        outer = rounds[0].geometry()
        inner_v = rounds[-1].V
        dists = shapely.distance(shapely.points(inner_v), outer)
        vstar = inner_v[int(np.argmin(dists))]
        c1 = (
            np.array(shapely.ops.nearest_points(outer, shapely.Point(vstar))[0].coords[0])
            if not rounds[0].single
            else rounds[0].V[0]
        )
        line = (
            shapely.LineString([c1, vstar])
            if np.linalg.norm(c1 - vstar) > 0
            else shapely.Point(vstar)
        )
        cs = []
        for r in rounds:
            g = r.geometry()
            hit = g.intersection(line) if not isinstance(line, shapely.Point) else line
            if hit.is_empty:
                cs.append(np.array(shapely.ops.nearest_points(g, line)[0].coords[0]))
            else:
                cand = np.array([c for geom in getattr(hit, "geoms", [hit]) for c in geom.coords])
                cs.append(cand[np.argmin(np.linalg.norm(cand - vstar, axis=1))])
        ks = np.arange(m)[:, None]

        stations: list[np.ndarray] = []
        paper_cost = 0.0
        slides = 0.0
        for r, c in zip(rounds, cs):
            paper_cost += r.perimeter
            if r.single:
                fr = r.V[0] + ks * ww * np.array([0.0, 1.0])
                stations.append(fr)
                continue
            e0, s0 = r.locate(c)
            h = len(r.V)
            segments = [(e0, s0, float(r.lengths[e0]))] + [
                ((e0 + i) % h, 0.0, float(r.lengths[(e0 + i) % h])) for i in range(1, h)
            ]
            segments.append((e0, 0.0, s0))
            for si, (e, lo, hi) in enumerate(segments):
                A, t, n = r.V[e], r.tangents[e], r.normals[e]
                if si == 0:
                    stations.append(A + lo * t + ks * ww * n)
                else:  # at vertex A, coming from the previous edge
                    pn = r.normals[(e - 1) % h]
                    if self.corner == "offset" and 1 + float(pn @ n) > 1e-6:
                        stations.append(A + ks * w * (pn + n) / (1 + float(pn @ n)))
                    else:
                        stations.append(A + ks * ww * pn)
                        stations.append(A + ks * ww * n)
                last = si == len(segments) - 1
                groups: dict[float, float] = {}
                for sv, d in r.events.get(e, []):
                    inside = (
                        (lo - 1e-12 <= sv < hi - 1e-12)
                        if last
                        else (lo - 1e-12 <= sv <= hi + 1e-12)
                    )
                    if e == e0 and not last and si == 0 and sv < s0 - 1e-12:
                        inside = False
                    if inside:
                        key = round(sv, 9)
                        groups[key] = max(groups.get(key, 0.0), _slide(d, w, m))
                for sv in sorted(groups):
                    delta = groups[sv]
                    base = A + sv * t + ks * ww * n
                    stations.append(base)
                    if delta > 0:
                        stations.append(base + delta * n)
                        stations.append(base)
                        slides += 2 * delta
                stations.append(A + hi * t + ks * ww * n)
        paper_cost += float(np.linalg.norm(cs[0] - cs[-1])) + slides
        if not problem.free_start:
            stations.insert(0, problem.starts.copy())
        if problem.return_to_depot:
            stations.append(np.repeat(problem.depot_xy[None], m, axis=0))
        self._notes = {"rounds": len(rounds), "paper_cost_m": paper_cost, "corner": self.corner}
        return TimedRoutes.from_stations(np.array(stations), problem.speed)


class LiteralPSAPlanner(PSAPlanner):
    """PSA with the paper's parallel inner boundaries taken literally (breaks links at corners)."""

    name = "psa-paper"
    corner = "offset"
    may_violate = True
