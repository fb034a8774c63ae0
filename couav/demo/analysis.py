"""What a flown search achieved, measured from the agents' flight records.

Everything here is measured on the flights, not taken from the plan: which
targets a UAV really passed, whether the fleet's link graph stayed connected
at every sample, and the energy each battery delivered.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import minimum_spanning_tree

from couav.energy.metrics import cumulative_energy
from couav.geo import LocalFrame
from couav.records import FlightRecord


@dataclass(frozen=True)
class FlownTrack:
    """One UAV's flown positions in the search frame, on the fleet's shared vehicle clock."""

    uav_id: str
    t: np.ndarray  # s, shared clock
    xyz: np.ndarray  # (n, 3) ENU m in the search frame
    energy_j: float  # battery energy delivered over the record


def track_from_record(record: FlightRecord, frame: LocalFrame) -> FlownTrack:
    """Re-express a record in ``frame`` and put its time on the shared vehicle clock."""
    if all(c in record.columns for c in ("lat", "lon", "alt")) and np.isfinite(record["lat"]).any():
        e, n, u = frame.to_enu(record["lat"], record["lon"], record["alt"])
        xyz = np.column_stack([e, n, u])
    else:
        xyz = record.local_position()
    t0 = float(record.meta.extra.get("vehicle_time_t0_s", 0.0))
    energy = cumulative_energy(record)
    ok = np.all(np.isfinite(xyz), axis=1)
    e_total = float(energy[np.isfinite(energy)][-1]) if np.isfinite(energy).any() else float("nan")
    return FlownTrack(record.meta.uav_id or record.name, record.t[ok] + t0, xyz[ok], e_total)


def visited_targets(tracks: list[FlownTrack], points: np.ndarray, radius_m: float) -> np.ndarray:
    """Boolean per target: did any UAV's flown track pass within ``radius_m`` (horizontally)?

    The track is taken as straight segments between samples, so a fast pass
    between two samples still counts.
    """
    pts = np.asarray(points, float)
    hit = np.zeros(len(pts), bool)
    for tr in tracks:
        a, b = tr.xyz[:-1, :2], tr.xyz[1:, :2]
        if len(a) == 0:
            continue
        ab = b - a
        L2 = np.maximum((ab**2).sum(1), 1e-12)
        for i, p in enumerate(pts):
            if hit[i]:
                continue
            s = np.clip(((p - a) * ab).sum(1) / L2, 0.0, 1.0)
            d = np.linalg.norm(a + s[:, None] * ab - p, axis=1)
            hit[i] = bool(d.min() <= radius_m)
    return hit


def link_margin(
    tracks: list[FlownTrack], comm_range: float, dt: float = 0.2
) -> tuple[np.ndarray, np.ndarray]:
    """The fleet's link margin over the time all UAVs were recorded: ``comm_range`` minus the
    longest edge of the minimum spanning tree of distances. The graph of links shorter than the
    range is connected exactly when the margin is positive."""
    if len(tracks) < 2:
        return np.array([]), np.array([])
    t0 = max(tr.t[0] for tr in tracks)
    t1 = min(tr.t[-1] for tr in tracks)
    if t1 <= t0:
        return np.array([]), np.array([])
    ts = np.arange(t0, t1, dt)
    pos = np.stack(
        [np.column_stack([np.interp(ts, tr.t, tr.xyz[:, k]) for k in range(3)]) for tr in tracks],
        axis=1,
    )
    margins = np.empty(len(ts))
    for i, p in enumerate(pos):
        d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
        mst = minimum_spanning_tree(np.maximum(d, 1e-9)).toarray()
        margins[i] = comm_range - mst.max()
    return ts, margins
