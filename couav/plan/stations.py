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
    route_offsets: np.ndarray | None = None,
) -> StationResult:
    """Optimal stations for a fixed visiting order and fixed owners (see module docstring).

    ``starts`` (m, 2) fixes the first station, or ``None`` with ``n_uavs`` given
    lets the optimiser choose it; ``end`` fixes the last station, (2,) for a common
    point (the depot) or (m, 2). ``route_offsets`` (m,) are lengths already flown
    outside this stretch (for re-optimising a window of a longer plan).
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

    n_steps = S - 1
    li0 = nx  # step lengths l[s, j]
    ti0 = li0 + n_steps * m  # step times tau[s]
    L_idx = ti0 + n_steps  # longest route
    nvar = L_idx + 1
    X = np.arange(nx).reshape(S, m, 2)
    Lv = (li0 + np.arange(n_steps * m)).reshape(n_steps, m)
    blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (rows, cols, vals), rows local
    bvec: list[np.ndarray] = []
    cones = []
    r0 = 0

    def block(rows, cols, vals, b, n_rows):
        nonlocal r0
        blocks.append((np.asarray(rows) + r0, np.asarray(cols), np.asarray(vals, float)))
        bvec.append(np.asarray(b, float))
        r0 += n_rows

    # equalities: start (and end) stations
    fixed = [(0, starts)] if starts is not None else []
    if end is not None:
        end = np.asarray(end, float)
        end = np.repeat(end[None, :], m, axis=0) if end.ndim == 1 else end
        fixed.append((S - 1, end))
    if fixed:
        cols = np.concatenate([X[s].ravel() for s, _ in fixed])
        vals = np.concatenate([pos.ravel() for _, pos in fixed])
        block(np.arange(len(cols)), cols, np.ones(len(cols)), vals, len(cols))
        cones.append(clarabel.ZeroConeT(len(cols)))
    # non-negative: sum_s l[s,j] - L <= 0 ; l[s,j] - tau[s] <= 0
    rows = np.concatenate([np.tile(np.arange(m), n_steps), np.arange(m)])
    cols = np.concatenate([Lv.ravel(), np.full(m, L_idx)])
    vals = np.concatenate([np.ones(n_steps * m), -np.ones(m)])
    n_nn = m
    offsets = np.zeros(m) if route_offsets is None else -np.asarray(route_offsets, float)
    block(rows, cols, vals, offsets, m)
    if time_weight > 0:
        k = np.arange(n_steps * m)
        block(
            np.concatenate([k, k]),
            np.concatenate([Lv.ravel(), ti0 + k // m]),
            np.concatenate([np.ones(len(k)), -np.ones(len(k))]),
            np.zeros(len(k)),
            len(k),
        )
        n_nn += len(k)
    cones.append(clarabel.NonnegativeConeT(n_nn))

    def soc3(head_cols, head_vals, head_b, diff_plus, diff_minus, tail_b):
        """Cones (t, u, v): row 0 = head, rows 1-2 = x[diff_plus] - x[diff_minus] (as s = b - A
        x)."""
        q = len(tail_b)
        base = 3 * np.arange(q)
        rows = [base[head_vals != 0]] if head_cols is not None else []
        cols = [head_cols[head_vals != 0]] if head_cols is not None else []
        vals = [-head_vals[head_vals != 0]] if head_cols is not None else []
        for c in range(2):
            rows += [base + 1 + c]
            cols += [diff_plus[:, c]]
            vals += [-np.ones(q)]
            if diff_minus is not None:
                rows += [base + 1 + c]
                cols += [diff_minus[:, c]]
                vals += [np.ones(q)]
        b = np.zeros(3 * q)
        b[base] = head_b
        b[base + 1] = tail_b[:, 0]
        b[base + 2] = tail_b[:, 1]
        block(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), b, 3 * q)
        cones.extend([clarabel.SecondOrderConeT(3)] * q)

    # steps: (l, x_{s+1} - x_s) in SOC
    q = n_steps * m
    soc3(
        Lv.ravel(),
        np.ones(q),
        np.zeros(q),
        X[1:].reshape(-1, 2),
        X[:-1].reshape(-1, 2),
        np.zeros((q, 2)),
    )
    # links at every station: (w, x_a - x_b) in SOC
    if links:
        la = np.array([a for a, _ in links])
        lb = np.array([bb for _, bb in links])
        q = S * len(links)
        soc3(
            None,
            None,
            np.full(q, comm_range),
            X[:, la].reshape(-1, 2),
            X[:, lb].reshape(-1, 2),
            np.zeros((q, 2)),
        )
    # coverage: (reach, x_owner - p) in SOC
    if n:
        own = X[lead + np.arange(n), np.asarray(owner, int)]
        soc3(None, None, np.full(n, reach), own, None, -np.asarray(targets, float))
    rows = np.concatenate([blk[0] for blk in blocks])
    cols = np.concatenate([blk[1] for blk in blocks])
    vals = np.concatenate([blk[2] for blk in blocks])
    b = np.concatenate(bvec)
    r = r0
    A = sp.csc_matrix((vals, (rows, cols)), shape=(r, nvar))
    qv = np.zeros(nvar)
    qv[L_idx] = 1.0
    if time_weight > 0:
        qv[ti0 : ti0 + n_steps] = time_weight
    P = sp.csc_matrix((nvar, nvar))
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.max_iter = max_iter
    solver = clarabel.DefaultSolver(P, qv, A, b, cones, settings)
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
