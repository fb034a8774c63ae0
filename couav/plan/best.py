"""couav's planner: a chain of UAVs whose stations follow a TSP tour, optimised jointly.

1. Order: an LKH tour of the targets from the depot (tour.py).
2. Owners: a first cut of the fleet centre's path is the shortest path that
   passes within (m-1)w/2 of the targets in that order (a small SOCP); each
   target goes to the UAV whose slot across that path is nearest to it.
3. Stations: with order and owners fixed, the stations of all UAVs are one
   convex program (stations.py): the owner is at its target, every chain link
   is within range at every station, minimise the longest route (plus a little
   of the mission time). Links that hold at both ends of a synchronised step
   hold along it, so the plan is connected at every moment.
4. Repeat 2-3 with the centre taken from the solution, keep the best.
5. Polish (n <= 60): up to four passes of local search handing each target to
   another UAV (nearest first), each trial re-optimising a window of 9
   stations, kept when the longest route shrinks; at most ``polish_trials``
   window solves per plan (work, not wall clock: the same problem gets the same plan on any
   machine, at any load).

Pairwise mode may also split the fleet into pairs (a triple if m is odd),
each pair taking the targets of one sector around the depot.
Candidates are verified shortest first and the first that passes is offered;
the greedy (n <= 300; above, only as a fallback) and PSA plans are candidates
too, so ``best`` is never worse than the baselines it computed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from couav.plan.base import Planner
from couav.plan.problem import PlanningProblem
from couav.plan.routes import Route, TimedRoutes
from couav.plan.stations import PlanningFailed, solve_stations
from couav.plan.sweep import best_sweep
from couav.plan.tour import visiting_order
from couav.plan.verifier import verify

SMALL = 300  # above this, greedy is computed only as a fallback
TOUR_MAX_POINTS = 200  # LKH on a dense matrix takes ~25 s at n = 1000; sweeps win there anyway
POLISH_MAX_POINTS = 60  # owner local search costs one SOCP per target and pass
POLISH_TRIALS = 1200  # its window solves per plan (BestPlanner's polish_trials)
RANGE_MARGIN = 1e-6  # relative: stations plan links this much inside the range
REACH_FACTOR = 0.9  # owners are planned within 0.9 * tolerance of their target


def chain_links(m: int) -> list[tuple[int, int]]:
    return [(j, j + 1) for j in range(m - 1)]


def tree_links(pos: np.ndarray, w: float) -> list[tuple[int, int]] | None:
    """A spanning tree of in-range links among current positions (Prim), or None."""
    m = len(pos)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    inside, links = {0}, []
    while len(inside) < m:
        best = None
        for a in inside:
            for b in range(m):
                if b not in inside and d[a, b] <= w and (best is None or d[a, b] < best[0]):
                    best = (d[a, b], a, b)
        if best is None:
            return None
        links.append((best[1], best[2]))
        inside.add(best[2])
    return links


def _slot_owners(path: np.ndarray, lead: int, targets: np.ndarray, m: int, w: float) -> np.ndarray:
    """Owner of each target: the UAV whose slot across the centre path is nearest."""
    path = np.asarray(path, float)
    if len(path) == 1:
        return np.full(len(targets), (m - 1) // 2)
    dirs = np.zeros_like(path)
    dirs[1:-1] = path[2:] - path[:-2]
    dirs[0], dirs[-1] = path[1] - path[0], path[-1] - path[-2]
    dirs, centre = dirs[lead : lead + len(targets)], path[lead : lead + len(targets)]
    normal = np.column_stack([-dirs[:, 1], dirs[:, 0]])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    off = ((targets - centre) * normal).sum(axis=1)
    return np.clip(np.round(off / w + (m - 1) / 2), 0, m - 1).astype(int)


class ChainSolver:
    """Stations of one connected group flying one ordered tour."""

    def __init__(
        self,
        problem: PlanningProblem,
        uavs: list[int],
        starts: np.ndarray | None,
        links,
        time_weight: float,
    ):
        self.p, self.uavs, self.starts, self.links = problem, uavs, starts, links
        self.m = len(uavs)
        self.time_weight = time_weight
        self.end = problem.depot_xy if problem.return_to_depot else None

    def solve(self, targets: np.ndarray, owner: np.ndarray) -> np.ndarray:
        p = self.p
        return solve_stations(
            self.starts,
            targets,
            owner,
            self.links,
            p.comm_range * (1 - RANGE_MARGIN),
            p.tolerance * REACH_FACTOR,
            self.end,
            time_weight=self.time_weight,
            n_uavs=self.m,
        ).stations

    def centre_path(self, targets: np.ndarray, radius: float) -> np.ndarray:
        st = None if self.starts is None else self.starts.mean(axis=0)[None]
        c = solve_stations(
            st,
            targets,
            np.zeros(len(targets), int),
            [],
            1.0,
            max(radius, 1e-9),
            self.end,
            time_weight=0.0,
            n_uavs=1,
        ).stations[:, 0, :]
        return c

    def length(self, st: np.ndarray) -> float:
        return float(np.linalg.norm(np.diff(st, axis=0), axis=2).sum(axis=0).max())

    def polish(
        self,
        targets: np.ndarray,
        st: np.ndarray,
        passes: int,
        half_window: int = 4,
        budget: TrialBudget | None = None,
    ) -> np.ndarray:
        """Local search on owners: hand a target to another UAV, keep it if the longest route
        shrinks.

        For each target every other UAV is tried, nearest first, until one trial
        improves. Each trial re-optimises only a window of stations around the
        target (the rest of the plan fixed, its lengths carried as offsets), so a
        trial is a tiny SOCP; the accepted plan is always a feasible, fully known
        plan. The search stops after ``passes`` passes, a pass without change, or
        when ``budget`` (shared by every polish of a plan) is spent. A final full
        solve with the new owners keeps the better of the two.
        """
        lead = 0 if self.starts is None else 1
        if self.m == 1 or passes <= 0:
            return st
        p = self.p
        S = len(st)
        at = st[lead : lead + len(targets)]
        owner = np.argmin(np.linalg.norm(at - targets[:, None, :], axis=2), axis=1)
        best = self.length(st)
        for _ in range(passes):
            improved = False
            for k in range(len(targets)):
                if budget is not None and budget.spent:
                    break
                sk = lead + k
                a, b = max(0, sk - half_window), min(S - 1, sk + half_window)
                if a == sk or b == sk:  # a free end station: nothing fixed to anchor the window
                    continue
                d = np.linalg.norm(st[sk] - targets[k], axis=1)
                steps = np.linalg.norm(np.diff(st, axis=0), axis=2)  # (S-1, m)
                outside = steps.sum(axis=0) - steps[a:b].sum(axis=0)
                ks = np.arange(a + 1 - lead, b - lead)  # targets strictly inside the window
                for alt in np.argsort(d):
                    if alt == owner[k]:
                        continue
                    trial = owner.copy()
                    trial[k] = int(alt)
                    if budget is not None and not budget.take():
                        break
                    try:
                        win = solve_stations(
                            st[a],
                            targets[ks],
                            trial[ks],
                            self.links,
                            p.comm_range * (1 - RANGE_MARGIN),
                            p.tolerance * REACH_FACTOR,
                            st[b],
                            time_weight=self.time_weight,
                            route_offsets=outside,
                        ).stations
                    except PlanningFailed:
                        continue
                    cand = st.copy()
                    cand[a : b + 1] = win
                    length = self.length(cand)
                    if length < best - 1e-6:
                        best, owner, st, improved = length, trial, cand, True
                        break
            if not improved:
                break
        try:
            full = self.solve(targets, owner)
            if self.length(full) < best:
                st = full
        except PlanningFailed:
            pass
        return st

    def plan(
        self,
        targets: np.ndarray,
        iterations: int = 3,
        polish_passes: int = 0,
        budget: TrialBudget | None = None,
    ) -> np.ndarray:
        m, w = self.m, self.p.comm_range
        lead = 0 if self.starts is None else 1
        if m == 1:
            return self.solve(targets, np.zeros(len(targets), int))
        centre = self.centre_path(targets, (m - 1) * w / 2)
        best, best_len = None, np.inf
        seen: set[bytes] = set()
        for _ in range(iterations):
            owner = _slot_owners(centre, lead, targets, m, w)
            key = owner.tobytes()
            if key in seen:
                break
            seen.add(key)
            st = self.solve(targets, owner)
            length = np.linalg.norm(np.diff(st, axis=0), axis=2).sum(axis=0).max()
            if length < best_len:
                best, best_len = st, length
            centre = st.mean(axis=1)
        return self.polish(targets, best, polish_passes, budget=budget)


def _sectors(points: np.ndarray, depot: np.ndarray, groups: int) -> list[np.ndarray]:
    """Split targets into angular sectors around the depot with equal counts."""
    ang = np.arctan2(points[:, 1] - depot[1], points[:, 0] - depot[0])
    order = np.argsort(ang)
    return [order[k] for k in np.array_split(np.arange(len(points)), groups) if len(k)]


@dataclass
class TrialBudget:
    """The window solves the owner search may still make in one plan: a bound in work, so that
    a plan does not depend on the machine's speed or load (every agent that re-plans a lost
    member's targets must compute the same plan as the others)."""

    left: int

    @property
    def spent(self) -> bool:
        return self.left <= 0

    def take(self) -> bool:
        if self.spent:
            return False
        self.left -= 1
        return True


class BestPlanner(Planner):
    name = "best"
    time_weight = 0.05
    iterations = 3
    polish_passes = 4

    def __init__(self, *, polish_trials: int = POLISH_TRIALS) -> None:
        """``polish_trials``: window solves of the owner search per plan (the rest of a plan is
        bounded work too)."""
        self._notes: dict = {}
        self._budget: TrialBudget | None = None
        self.polish_trials = polish_trials

    def notes(self) -> dict:
        return self._notes

    def routes(self, problem: PlanningProblem) -> TimedRoutes:
        self._budget = TrialBudget(self.polish_trials)
        proposals: list[tuple[str, TimedRoutes]] = []
        why: list[str] = []
        for name, make in self._candidates(problem):
            try:
                proposals.append((name, make()))
            except PlanningFailed as e:
                why.append(f"{name}: {e}")
        # verify the shortest first; the first that passes wins
        proposals.sort(key=lambda c: (c[1].longest_m, c[1].duration_s))
        for name, r in self._with_fallback(problem, proposals):
            v = verify(problem, r)
            if v.ok:
                self.verified = (r, v)
                self._notes = {
                    "chosen": name,
                    "candidates": {n: round(c.longest_m, 3) for n, c in proposals},
                }
                return r
            why.append(f"{name}: {v.summary()}")
        raise PlanningFailed("best: no candidate plan passed the verifier (" + "; ".join(why) + ")")

    def _with_fallback(self, problem: PlanningProblem, proposals):
        yield from proposals
        if not any(n == "greedy" for n, _ in proposals):
            from couav.plan.greedy import GreedyPlanner  # only if all else failed: slow for large n

            yield "greedy", GreedyPlanner().routes(problem)

    def _candidates(self, problem: PlanningProblem):
        if problem.n_points <= TOUR_MAX_POINTS:
            yield "chain-tour", lambda: self._chain_tour(problem)
        if problem.n_uavs > 1 and (
            problem.starts_at_depot or problem.free_start or problem.n_points > TOUR_MAX_POINTS
        ):  # from other starts too when no tour is tried: the verifier judges the first leg
            yield "sweep", lambda: TimedRoutes.from_stations(best_sweep(problem), problem.speed)
        if problem.connectivity == "pairwise" and problem.n_uavs >= 4 and problem.starts_at_depot:
            yield "pairs-sectors", lambda: self._pairs(problem)
        from couav.plan.greedy import GreedyPlanner
        from couav.plan.psa import PSAPlanner

        if problem.n_points <= SMALL:
            yield "greedy", lambda: GreedyPlanner().routes(problem)
        yield "psa", lambda: PSAPlanner().routes(problem)

    def _group_stations(
        self, problem: PlanningProblem, uavs: list[int], points: np.ndarray, pairwise: bool
    ) -> np.ndarray:
        m = len(uavs)
        starts = None if problem.free_start else problem.starts[uavs]
        if starts is not None and not np.allclose(starts, starts[0]):
            links = tree_links(starts, problem.comm_range * (1 - RANGE_MARGIN))
            if links is None:
                raise PlanningFailed("the UAVs' start positions are not connected")
        elif pairwise and m > 3:
            links = [(j, j + 1) for j in range(0, m - 1, 2)]
            if m % 2:
                links.append((m - 2, m - 1))
        else:
            links = chain_links(m)
        origin = None if problem.free_start else (problem.starts[uavs].mean(axis=0))
        closed = problem.return_to_depot and problem.starts_at_depot
        order = visiting_order(points, origin, closed)
        solver = ChainSolver(problem, uavs, starts, links, self.time_weight)
        passes = self.polish_passes if len(points) <= POLISH_MAX_POINTS else 0
        iterations = self.iterations if len(points) <= 100 else 1
        return solver.plan(points[order], iterations, passes, budget=self._budget)

    def _chain_tour(self, problem: PlanningProblem) -> TimedRoutes:
        st = self._group_stations(problem, list(range(problem.n_uavs)), problem.points, False)
        return TimedRoutes.from_stations(st, problem.speed)

    def _pairs(self, problem: PlanningProblem) -> TimedRoutes:
        """Pairwise mode: ⌊m/2⌋ groups (pairs, one triple if m is odd), one sector each."""
        m = problem.n_uavs
        groups = [list(range(k, k + 2)) for k in range(0, m - m % 2 - 2, 2)]
        groups.append(list(range(groups[-1][-1] + 1 if groups else 0, m)))
        parts = _sectors(problem.points, problem.depot_xy, len(groups))
        routes: list[Route | None] = [None] * m
        for uavs, idx in zip(groups, parts):
            st = self._group_stations(problem, uavs, problem.points[idx], False)
            tr = TimedRoutes.from_stations(st, problem.speed)
            for j, r in zip(uavs, tr):
                routes[j] = r
        for j in range(
            m
        ):  # a group left without targets (fewer targets than groups) waits at the depot
            if routes[j] is None:
                routes[j] = Route(np.array([[0.0, *problem.starts[j]]]))
        return TimedRoutes(tuple(routes))
