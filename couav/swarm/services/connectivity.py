"""Connectivity maintenance: the link graph, a look-ahead along the planned legs, who to hold.

A link exists between two nodes (UAVs, and the ground station if placed) when they are
within the communication range and, where it was measured, the link is good enough
(ping round trip and loss under their limits). The service looks ahead along every
UAV's commanded leg; if the graph would come apart within the horizon, it holds the
UAVs that run away (greedily: first the one whose hold alone keeps the graph together longest) until
the look-ahead with them moving again stays connected.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from itertools import combinations

import numpy as np

from couav.swarm.services.state import UAVState


@dataclass(frozen=True)
class LinkQuality:
    rtt_s: float | None = None
    loss: float | None = None  # 0..1


@dataclass(frozen=True)
class LinkLimits:
    comm_range: float  # m
    max_rtt_s: float = 0.5
    max_loss: float = 0.2

    def good(self, q: LinkQuality | None) -> bool:
        if q is None:
            return True
        return (q.rtt_s is None or q.rtt_s <= self.max_rtt_s) and (
            q.loss is None or q.loss <= self.max_loss
        )


def _pair(a: str, b: str) -> tuple[str, str]:
    return (a, b) if a <= b else (b, a)


def link_graph(
    positions: Mapping[str, np.ndarray],
    limits: LinkLimits,
    quality: Mapping[tuple[str, str], LinkQuality] | None = None,
) -> dict[str, set[str]]:
    """Adjacency of the nodes: within range, and not degraded where quality was measured."""
    quality = quality or {}
    adj: dict[str, set[str]] = {u: set() for u in positions}
    for a, b in combinations(positions, 2):
        d = float(
            np.linalg.norm(
                np.asarray(positions[a], float)[:2] - np.asarray(positions[b], float)[:2]
            )
        )
        if d <= limits.comm_range and limits.good(quality.get(_pair(a, b))):
            adj[a].add(b)
            adj[b].add(a)
    return adj


def components(adj: Mapping[str, set[str]]) -> list[set[str]]:
    seen: set[str] = set()
    out = []
    for start in sorted(adj):
        if start in seen:
            continue
        comp, todo = set(), [start]
        while todo:
            u = todo.pop()
            if u in comp:
                continue
            comp.add(u)
            todo.extend(adj[u] - comp)
        seen |= comp
        out.append(comp)
    return out


def is_connected(adj: Mapping[str, set[str]]) -> bool:
    return len(components(adj)) <= 1


def degraded_links(
    limits: LinkLimits, quality: Mapping[tuple[str, str], LinkQuality]
) -> list[tuple[str, str]]:
    return sorted(p for p, q in quality.items() if not limits.good(q))


def first_disconnection(
    states: Sequence[UAVState],
    limits: LinkLimits,
    horizon: float,
    dt: float = 0.5,
    fixed: Mapping[str, np.ndarray] | None = None,
    quality: Mapping[tuple[str, str], LinkQuality] | None = None,
) -> float | None:
    """The first time within ``horizon`` s at which the predicted graph is not connected (None:
    never).

    ``fixed``: nodes that do not move (the ground station). Held UAVs stay where they are.
    """
    fixed = dict(fixed or {})
    for t in np.arange(0.0, horizon + 1e-9, dt):
        pos = {s.uav_id: s.position_at(float(t), moving=not s.held) for s in states}
        pos.update(fixed)
        if not is_connected(link_graph(pos, limits, quality)):
            return float(t)
    return None


def runaways(
    states: Sequence[UAVState],
    limits: LinkLimits,
    horizon: float,
    dt: float = 0.5,
    fixed: Mapping[str, np.ndarray] | None = None,
    quality: Mapping[tuple[str, str], LinkQuality] | None = None,
) -> list[str]:
    """The UAVs to hold so that the look-ahead stays connected (empty if it already does, or if
    holding every moving UAV would not make it: a fleet already apart is reported, not frozen).

    Greedy: among the moving UAVs, hold first the one whose hold alone keeps the fleet connected
    longest (for the whole horizon if it can), then, of equals, the one whose planned velocity
    points away from the centroid of the others the most; until connected over the horizon.
    (Judged by the direction from the centroid alone, a UAV that starts south of the others and
    runs north past them looks like one coming back, and the slow followers get held instead.)
    """
    current = list(states)
    held: list[str] = []
    while first_disconnection(current, limits, horizon, dt, fixed, quality) is not None:
        moving = [
            s
            for s in current
            if not s.held and s.leg is not None and np.linalg.norm(s.moving_velocity) > 0
        ]
        if not moving:
            break  # nothing left to hold: disconnected where they are (the caller reports it)

        def away(s: UAVState, current: list[UAVState] = current) -> float:
            others = [o.pos for o in current if o.uav_id != s.uav_id] + list((fixed or {}).values())
            centre = np.mean(others, axis=0) if others else s.pos
            out = s.pos - centre
            n = np.linalg.norm(out[:2])
            return float(s.moving_velocity[:2] @ (out[:2] / n)) if n > 1e-9 else 0.0

        def with_held(u: str, current: list[UAVState] = current) -> list[UAVState]:
            return [replace(s, held=True) if s.uav_id == u else s for s in current]

        def kept(s: UAVState) -> float:
            t = first_disconnection(with_held(s.uav_id), limits, horizon, dt, fixed, quality)
            return math.inf if t is None else t

        worst = max(moving, key=lambda s: (kept(s), away(s), s.uav_id))
        held.append(worst.uav_id)
        current = with_held(worst.uav_id)
    if first_disconnection(current, limits, horizon, dt, fixed, quality) is not None:
        # holding them would not keep the fleet together (disconnected where they are): hold no one
        return []
    return held


def may_release(
    held_id: str,
    states: Sequence[UAVState],
    limits: LinkLimits,
    horizon: float,
    dt: float = 0.5,
    fixed: Mapping[str, np.ndarray] | None = None,
    quality: Mapping[tuple[str, str], LinkQuality] | None = None,
) -> bool:
    """Would the look-ahead stay connected with ``held_id`` moving again?"""
    trial = [replace(s, held=False) if s.uav_id == held_id else s for s in states]
    return first_disconnection(trial, limits, horizon, dt, fixed, quality) is None
