"""Joint optimisation of the fleet's stations: one second-order cone program.

The fleet flies synchronised steps. At station s one UAV, ``owner[s]``, must
be within ``reach`` of target s; every link of the formation (a chain, or
pairs) must be within range at every station. Because relative motion within
a step is linear, distance is convex in time there, so links that hold at the
stations hold all along (see verifier). What remains is convex: minimise

    longest route + weight * (sum over steps of the longest move)

(the second term is the mission time of the synchronised plan). Solved with
Clarabel, an interior-point conic solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp

from couav.errors import CouavError


class PlanningFailed(CouavError):
    """A planner could not produce a plan that passes the verifier."""


@dataclass(frozen=True)
class StationResult:
    stations: np.ndarray  # (S, m, 2), including the start and (if any) the end station
    objective: float
    status: str


def solve_stations(
    starts: np.ndarray | None,
    targets: np.ndarray,
    owner: np.ndarray,
    links: list[tuple[int, int]],
    comm_range: float,
    reach: float,
    end: np.ndarray | None,
    time_weight: float = 0.1,
    max_iter: int = 200,
    n_uavs: int | None = None,
) -> StationResult:
    """Optimal stations for a fixed visiting order and fixed owners (see module docstring).

    ``starts`` (m, 2) fixes the first station, or ``None`` with ``n_uavs`` given
    lets the optimiser choose it; ``end`` fixes a common last station (the depot).
    """
    if starts is not None:
        starts = np.asarray(starts, float)
        m = len(starts)
    else:
        m = n_uavs
    n = len(targets)
    lead = 1 if starts is not None else 0
    S = n + lead + (end is not None)  # stations: start, one per target, end
    nx = S * m * 2

    def xi(s: int, j: int, c: int) -> int:
        return (s * m + j) * 2 + c

    n_steps = S - 1
    li0 = nx  # step lengths l[s, j]
    ti0 = li0 + n_steps * m  # step times tau[s]
    L_idx = ti0 + n_steps  # longest route
    nvar = L_idx + 1

    rows, cols, vals, b = [], [], [], []
    cones = []
    r = 0

    def add(row, col, val):
        rows.append(row); cols.append(col); vals.append(val)

    # equalities: start (and end) stations
    fixed = [(0, starts)] if starts is not None else []
    if end is not None:
        fixed.append((S - 1, np.repeat(np.asarray(end, float)[None, :], m, axis=0)))
    n_eq = 0
    for s, pos in fixed:
        for j in range(m):
            for c in range(2):
                add(r, xi(s, j, c), 1.0); b.append(pos[j, c]); r += 1; n_eq += 1
    if n_eq:
        cones.append(clarabel.ZeroConeT(n_eq))
    # non-negative: sum_s l[s,j] <= L ; l[s,j] <= tau[s]
    n_nn = 0
    for j in range(m):
        for s in range(n_steps):
            add(r, li0 + s * m + j, 1.0)
        add(r, L_idx, -1.0); b.append(0.0); r += 1; n_nn += 1
    if time_weight > 0:
        for s in range(n_steps):
            for j in range(m):
                add(r, li0 + s * m + j, 1.0); add(r, ti0 + s, -1.0); b.append(0.0); r += 1; n_nn += 1
    cones.append(clarabel.NonnegativeConeT(n_nn))
    # second-order cones, all of dimension 3
    n_soc = 0
    for s in range(n_steps):  # (l, x_{s+1} - x_s) in SOC
        for j in range(m):
            add(r, li0 + s * m + j, -1.0); b.append(0.0)
            for c in range(2):
                add(r + 1 + c, xi(s + 1, j, c), -1.0); add(r + 1 + c, xi(s, j, c), 1.0); b.append(0.0)
            r += 3; n_soc += 1
    for s in range(S):  # links at every station
        for a, bb in links:
            b.append(comm_range)
            for c in range(2):
                add(r + 1 + c, xi(s, a, c), -1.0); add(r + 1 + c, xi(s, bb, c), 1.0); b.append(0.0)
            r += 3; n_soc += 1
    for k in range(n):  # coverage
        s = k + lead
        b.append(reach)
        for c in range(2):
            add(r + 1 + c, xi(s, int(owner[k]), c), -1.0); b.append(-float(targets[k, c]))
        r += 3; n_soc += 1
    cones += [clarabel.SecondOrderConeT(3)] * n_soc

    A = sp.csc_matrix((vals, (rows, cols)), shape=(r, nvar))
    q = np.zeros(nvar)
    q[L_idx] = 1.0
    if time_weight > 0:
        q[ti0:ti0 + n_steps] = time_weight
    P = sp.csc_matrix((nvar, nvar))
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.max_iter = max_iter
    solver = clarabel.DefaultSolver(P, q, A, np.asarray(b, float), cones, settings)
    sol = solver.solve()
    status = str(sol.status)
    if "Solved" not in status:
        raise PlanningFailed(f"station optimisation did not converge: {status}")
    x = np.asarray(sol.x)
    stations = x[:nx].reshape(S, m, 2)
    # pin exactly what must be exact
    if starts is not None:
        stations[0] = starts
    if end is not None:
        stations[-1] = end
    return StationResult(stations, float(sol.obj_val), status)
