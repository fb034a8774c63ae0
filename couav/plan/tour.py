"""Visiting orders from a real TSP solver (LKH-3, through elkai)."""

from __future__ import annotations

import itertools

import elkai
import numpy as np


def _cycle(D: np.ndarray, runs: int) -> list[int]:
    """An (optimal or LKH-good) Hamiltonian cycle over all nodes, starting at node 0."""
    k = len(D)
    if k <= 3:
        return list(range(k))
    if k <= 8:
        best, best_len = None, np.inf
        for perm in itertools.permutations(range(1, k)):
            seq = (0,) + perm
            length = sum(D[seq[i], seq[(i + 1) % k]] for i in range(k))
            if length < best_len - 1e-12:
                best, best_len = list(seq), length
        return best
    # LKH works on integers: centimetres are plenty for planning
    tour = elkai.DistanceMatrix(np.rint(D * 100).astype(np.int64).tolist()).solve_tsp(runs=runs)[
        :-1
    ]
    i = tour.index(0)
    return tour[i:] + tour[:i]


def visiting_order(
    points: np.ndarray, origin: np.ndarray | None, closed: bool, runs: int = 4
) -> np.ndarray:
    """Indices of ``points`` in tour order.

    ``origin`` given: the path starts there; ``closed``: it returns there.
    ``origin`` None: an open path that may start and end anywhere.
    """
    n = len(points)
    if n == 1:
        return np.zeros(1, int)
    nodes = points if origin is None else np.vstack([origin, points])
    D = np.linalg.norm(nodes[:, None, :] - nodes[None, :, :], axis=2)
    if origin is None or not closed:
        # a dummy node at distance 0 from everyone turns the cycle into an open path
        D = np.pad(D, ((0, 1), (0, 1)))
        if origin is not None:
            # the dummy must sit next to the origin: every other dummy edge costs M
            M = (n + 1) * float(D.max()) + 1.0
            D[-1, 1:-1] = D[1:-1, -1] = M
    cyc = _cycle(D, runs)
    if origin is None:
        j = cyc.index(len(D) - 1)
        cyc = cyc[j + 1 :] + cyc[:j]
        return np.array(cyc, int)
    if not closed:
        j = cyc.index(len(D) - 1)
        # cycle 0 ... dummy ...: orient so that the path leaves the origin away from the dummy
        cyc = cyc[::-1] if j == 1 else cyc
        cyc = [c for c in cyc if c != len(D) - 1]
    return np.array([c - 1 for c in cyc if c != 0], int)
