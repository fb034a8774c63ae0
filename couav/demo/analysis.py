"""What a flown search achieved, measured from the agents' flight records.

Everything here is measured on the flights, not taken from the plan: which
targets a UAV really passed, whether the fleet's link graph stayed connected
at every sample, and the energy each battery delivered.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from couav.energy.metrics import cumulative_energy
from couav.geo import LocalFrame
from couav.plan.verifier import link_margins
from couav.records import FlightRecord


@dataclass(frozen=True)
class FlownTrack:
    """One UAV's flown positions in the search frame, on the fleet's shared vehicle clock."""

    uav_id: str
    t: np.ndarray  # s, shared clock
    xyz: np.ndarray  # (n, 3) ENU m in the search frame
    energy_j: float  # battery energy delivered over the flight: from arming to disarming


Clock = Callable[[np.ndarray], np.ndarray]


def agent_events(rec_dir: Path, uav: str = "*") -> list[dict]:
    """The events the agents recorded beside their flight records (``NAME.events.jsonl``); a
    line that is not a JSON object is skipped (a record cut short by a kill)."""
    out = []
    for f in sorted(rec_dir.glob(f"{uav}-*.events.jsonl")):
        for line in f.read_text().splitlines():
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            if isinstance(ev, dict):
                out.append(ev)
    return out


def track_from_record(
    record: FlightRecord, frame: LocalFrame, clock: Clock | None = None
) -> FlownTrack:
    """Re-express a record in ``frame`` and put its time on the shared vehicle clock (its own
    autopilot clock, or ``clock`` of it where the vehicles' clocks are not one)."""
    if all(c in record.columns for c in ("lat", "lon", "alt")) and np.isfinite(record["lat"]).any():
        e, n, u = frame.to_enu(record["lat"], record["lon"], record["alt"])
        xyz = np.column_stack([e, n, u])
    else:
        xyz = record.local_position()
    t0 = float(record.meta.extra.get("vehicle_time_t0_s", 0.0))
    energy = cumulative_energy(record)
    ok = np.all(np.isfinite(xyz), axis=1)
    t = record.t[ok] + t0
    return FlownTrack(
        record.meta.uav_id or record.name,
        clock(t) if clock else t,
        xyz[ok],
        flight_energy_j(record, energy),
    )


def shared_clocks(rec_dir: Path, ids: list[str], speedup: float) -> dict[str, Clock]:
    """Each UAV's vehicle time on one clock for the fleet, for vehicles simulated apart.

    A simulator per companion computer gives every vehicle a clock of its own, started and (on a
    loaded machine) slipping apart from the others. Every event an agent records carries both
    its wall time and its vehicle time, so each UAV's vehicle time maps to the wall clock through
    its events (beyond the first and last at ``speedup``); the shared clock is that wall time, in
    vehicle seconds from the fleet's first event. UAVs with fewer than two events are left out.
    """
    pairs: dict[str, np.ndarray] = {}
    for u in ids:
        pts = [
            (float(ev["vt"]), float(ev["t"]))
            for ev in agent_events(rec_dir, u)
            if isinstance(ev.get("vt"), (int, float)) and isinstance(ev.get("t"), (int, float))
        ]
        if len(pts) >= 2:
            pairs[u] = np.array(sorted(pts))
    if not pairs:
        return {}
    origin = min(p[0, 1] for p in pairs.values())

    def clock(p: np.ndarray) -> Clock:
        vt, wall = p[:, 0], p[:, 1]

        def to_shared(x: np.ndarray) -> np.ndarray:
            w = np.interp(x, vt, wall)
            w = np.where(x < vt[0], wall[0] + (x - vt[0]) / speedup, w)
            w = np.where(x > vt[-1], wall[-1] + (x - vt[-1]) / speedup, w)
            return (w - origin) * speedup

        return to_shared

    return {u: clock(p) for u, p in pairs.items()}


def flight_energy_j(record: FlightRecord, energy: np.ndarray | None = None) -> float:
    """Energy the battery delivered from the first arming to the last disarming: the flight the
    pre-flight prediction is for (a record also holds the minutes before, on the ground disarmed,
    while the fleet plans)."""
    energy = cumulative_energy(record) if energy is None else energy
    fine = np.isfinite(energy)
    if not fine.any():
        return float("nan")
    armed = (
        np.flatnonzero(np.asarray(record["armed"], float) > 0.5)
        if "armed" in record.columns
        else []
    )
    if len(armed) == 0:
        return float(energy[fine][-1])
    a, b = int(armed[0]), min(int(armed[-1]) + 1, len(energy) - 1)  # to the row that saw it disarm
    return float(energy[b] - energy[a])


def visited_targets(tracks: list[FlownTrack], points: np.ndarray, radius_m: float) -> np.ndarray:
    """Boolean per target: did any UAV's flown track pass within ``radius_m`` (horizontally)?

    The track is taken as straight segments between samples, so a fast pass
    between two samples still counts.
    """
    pts = np.asarray(points, float).reshape(-1, 2)
    hit = np.zeros(len(pts), bool)
    if not len(pts):
        return hit
    tree = cKDTree(pts)
    for tr in tracks:
        a, b = tr.xyz[:-1, :2], tr.xyz[1:, :2]
        if len(a) == 0:
            continue
        ab = b - a
        L2 = np.maximum((ab**2).sum(1), 1e-12)
        # a target within radius_m of a segment is within radius_m + half its length of its middle
        near = tree.query_ball_point((a + b) / 2, radius_m + np.sqrt(L2) / 2 + 1e-6)
        sizes = np.fromiter(map(len, near), int, len(near))
        if not sizes.sum():
            continue
        seg = np.repeat(np.arange(len(a)), sizes)
        tgt = np.concatenate(near).astype(int)
        p = pts[tgt]
        s = np.clip(((p - a[seg]) * ab[seg]).sum(1) / L2[seg], 0.0, 1.0)
        d = np.linalg.norm(a[seg] + s[:, None] * ab[seg] - p, axis=1)
        hit[tgt[d <= radius_m]] = True
    return hit


def link_margin(
    tracks: list[FlownTrack], comm_range: float, dt: float = 0.2
) -> tuple[np.ndarray, np.ndarray]:
    """The fleet's link margin over the time all UAVs were recorded (3-D, every ``dt`` s): the
    verifier's :func:`~couav.plan.verifier.link_margins`, positive exactly when the links
    shorter than the range connect the fleet."""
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
    return ts, link_margins(pos, comm_range)


def closest_pass(
    tracks: list[FlownTrack], vertical_m: float, above_m: float = 2.0, dt: float = 0.1
) -> float:
    """The smallest horizontal distance (m) between two airborne UAVs (higher than ``above_m``)
    while their altitudes were less than ``vertical_m`` apart: the separation the collision
    service keeps (UAVs on altitude layers farther apart than that cross freely). inf when no
    two were ever that close in altitude."""
    best = math.inf
    if len(tracks) < 2:
        return best
    t0, t1 = max(tr.t[0] for tr in tracks), min(tr.t[-1] for tr in tracks)
    if t1 <= t0:
        return best
    ts = np.arange(t0, t1, dt)
    pos = np.stack(
        [np.column_stack([np.interp(ts, tr.t, tr.xyz[:, k]) for k in range(3)]) for tr in tracks],
        axis=1,
    )  # (T, n, 3)
    for i in range(len(tracks)):
        for j in range(i + 1, len(tracks)):
            a, b = pos[:, i], pos[:, j]
            near = (
                (a[:, 2] > above_m) & (b[:, 2] > above_m) & (np.abs(a[:, 2] - b[:, 2]) < vertical_m)
            )
            if near.any():
                h = np.hypot(a[near, 0] - b[near, 0], a[near, 1] - b[near, 1])
                best = min(best, float(h.min()))
    return best


def hover_s(track: FlownTrack, speed_mps: float = 0.3, above_m: float = 1.0) -> float:
    """Seconds a UAV spent in the air standing still (slower than ``speed_mps`` horizontally and
    vertically): waiting at barriers, for the others, for a start."""
    t, p = track.t, track.xyz
    if len(t) < 2:
        return 0.0
    dt = np.diff(t)
    v = np.diff(p, axis=0) / np.maximum(dt, 1e-9)[:, None]
    still = (
        (np.hypot(v[:, 0], v[:, 1]) < speed_mps)
        & (np.abs(v[:, 2]) < speed_mps)
        & (p[:-1, 2] > above_m)
        & (p[1:, 2] > above_m)
    )
    return float(dt[still].sum())


def climb_and_descent_s(
    track: FlownTrack, alt_m: float, within_m: float = 0.5, land_from_m: float | None = None
) -> float:
    """Seconds from lift-off to the take-off altitude ``alt_m`` and from leaving the cruise
    altitude (``land_from_m``, default ``alt_m``) to touch-down."""
    z, t = track.xyz[:, 2], track.t
    air = np.flatnonzero(z > 0.3)
    up = np.flatnonzero(z >= alt_m - within_m)
    down = np.flatnonzero(z >= (alt_m if land_from_m is None else land_from_m) - within_m)
    if len(air) == 0 or len(up) == 0 or len(down) == 0:
        return 0.0
    return float((t[up[0]] - t[air[0]]) + (t[air[-1]] - t[down[-1]]))


def timeline_error_s(rec_dir: Path, uav: str) -> float:
    """The farthest ``uav`` was off its trajectory's timeline (s), from its ``trajectory_flown``
    events (0 when it flew none)."""
    values = [
        ev.get("data", {}).get("timeline_error_s_max", 0.0)
        for ev in agent_events(rec_dir, uav)
        if ev.get("kind") == "trajectory_flown"
    ]
    return float(max(values, default=0.0))


def true_tracks(sim_dir: Path, ids: list[str]) -> list[FlownTrack]:
    """The vehicles' true positions from the simulator's truth records (``NAME.truth.csv``, local
    ENU from the fleet's home on the simulator's one clock), each with the energy its battery
    really delivered from arming to disarming (the simulated pack's power at every step); empty
    when there are none."""
    from couav.records import read_record

    out = []
    for u in ids:
        f = sim_dir / f"{u}.truth.csv"
        if not f.exists():
            return []
        r = read_record(f)
        out.append(FlownTrack(u, r.t, r.local_position(), flight_energy_j(r)))
    return out
