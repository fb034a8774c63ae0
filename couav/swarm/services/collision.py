"""Collision avoidance: closest point of approach for every pair, and who yields.

Two UAVs at ``p1``, ``p2`` moving at ``v1``, ``v2`` are closest at
``t* = -(dp . dv) / |dv|^2`` (clamped to ``[0, horizon]``), at distance ``|dp + dv t*|``.
A predicted separation below ``min_sep`` is a conflict; the UAV of lower priority
(a fixed rule: a given order, else the larger id; but always the moving one when the other is
at rest) holds until the conflict is gone,
judged with its *planned* velocity so that it does not resume straight into it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from itertools import combinations

import numpy as np

from couav.swarm.services.state import UAVState


def closest_approach(p1, v1, p2, v2, horizon: float) -> tuple[float, float]:
    """``(t, d)``: when within ``[0, horizon]`` s two constant-velocity UAVs are closest, and how
    close (m)."""
    dp = np.asarray(p2, float) - np.asarray(p1, float)
    dv = np.asarray(v2, float) - np.asarray(v1, float)
    vv = float(dv @ dv)
    t = 0.0 if vv < 1e-12 else float(np.clip(-(dp @ dv) / vv, 0.0, horizon))
    return t, float(np.linalg.norm(dp + dv * t))


AT_REST_MPS = 0.5
"""Slower than this (m/s) a UAV is taken at rest: GPS and velocity noise of a hovering vehicle."""


@dataclass(frozen=True)
class Conflict:
    a: str
    b: str
    t_cpa: float  # s from now
    d_cpa: float  # m
    yielder: str  # who holds
    right_of_way: str


def yielder(a: str, b: str, priority: Sequence[str] = ()) -> str:
    """The fixed rule: earlier in ``priority`` goes first; ids not in it come after, in id order."""
    rank = {u: i for i, u in enumerate(priority)}
    key = lambda u: (rank.get(u, len(rank)), u)  # noqa: E731
    return max((a, b), key=key)


def predict_conflicts(
    states: Sequence[UAVState],
    min_sep: float,
    horizon: float,
    priority: Sequence[str] = (),
    margin: float = 0.0,
) -> list[Conflict]:
    """Every pair predicted closer than ``min_sep`` within ``horizon`` s, with who yields.

    ``margin``: a pair predicted closer than ``min_sep + margin`` is a conflict too when its
    approach is still ahead (it will close in by more than the margin): a hold does not stop the
    yielder at once. A pair already about as close as it will get (a crossing that starts near
    the minimum) is not held for the margin alone.

    A held UAV is taken at rest; the others at their commanded (else measured) velocity. A pair
    that is not closing in (closest now), or closing slower than ``AT_REST_MPS`` along the line
    between them (two hovering UAVs whose velocities are noise), is no conflict: holding one of them
    would not part them, and pausing a UAV in a task that its neighbour waits for at a barrier would
    stall both. When one of the pair is at rest (hovering, held, waiting at a barrier) the one that
    moves yields, whatever the priority: holding a UAV that does not move changes nothing.
    """
    out = []
    for s1, s2 in combinations(states, 2):
        v1 = np.zeros(3) if s1.held else s1.moving_velocity
        v2 = np.zeros(3) if s2.held else s2.moving_velocity
        dp, dv = s2.pos - s1.pos, v2 - v1
        n = float(np.linalg.norm(dp))
        if (-(dp @ dv) / n if n > 1e-9 else float(np.linalg.norm(dv))) < AT_REST_MPS:
            continue  # not closing in faster than a hover's noise
        t, d = closest_approach(s1.pos, v1, s2.pos, v2, horizon)
        if t > 0.0 and (
            d < min_sep or (d < min_sep + margin and n - d > margin)
        ):  # closing in: a pair already apart and not closing gains nothing by a hold
            rest1, rest2 = (float(np.linalg.norm(v[:2])) < AT_REST_MPS for v in (v1, v2))
            y = (
                s2.uav_id
                if rest1 and not rest2
                else s1.uav_id
                if rest2 and not rest1
                else yielder(s1.uav_id, s2.uav_id, priority)
            )
            out.append(
                Conflict(s1.uav_id, s2.uav_id, t, d, y, s2.uav_id if y == s1.uav_id else s1.uav_id)
            )
    return out


def separation_along(
    a: UAVState,
    b: UAVState,
    horizon: float,
    a_moving: bool = True,
    b_moving: bool = True,
    dt: float = 0.1,
) -> tuple[float, float]:
    """``(t, d)``: the closest two UAVs come within ``horizon`` s, each flying its leg *and stopping
    at its target* (or straight on at its velocity without a leg; at rest when not moving)."""
    best_t, best_d = 0.0, float(np.linalg.norm(a.pos - b.pos))
    for t in np.arange(dt, horizon + 1e-9, dt):
        d = float(
            np.linalg.norm(a.position_at(float(t), a_moving) - b.position_at(float(t), b_moving))
        )
        if d < best_d:
            best_t, best_d = float(t), d
    return best_t, best_d


def resume_separations(
    held: UAVState, others: Sequence[UAVState], horizon: float
) -> tuple[float, float]:
    """How close ``held``, moving on along its leg, would come within ``horizon`` to the moving
    UAVs, and to the UAVs at rest (held), as ``(d_moving, d_at_rest)``.

    Along the legs, not at constant velocity: a UAV that stops at its target does not fly on
    through a neighbour hovering just beyond it (which would keep a yielder waiting for ever)."""
    d_moving = d_rest = math.inf
    for o in others:
        if o.uav_id == held.uav_id:
            continue
        d = separation_along(held, o, horizon, True, not o.held)[1]
        if not o.held and o.leg is not None:  # still speeding up (or slowed): as it moves now, too
            d = min(d, separation_along(held, replace(o, leg=None), horizon, True, True)[1])
        if o.held:
            d_rest = min(d_rest, d)
        else:
            d_moving = min(d_moving, d)
    return d_moving, d_rest


def min_separation_if_resumed(held: UAVState, others: Sequence[UAVState], horizon: float) -> float:
    """How close ``held``, moving on along its leg, would come to any other UAV within
    ``horizon``."""
    return min(resume_separations(held, others, horizon))


def may_resume(
    held: UAVState, others: Sequence[UAVState], min_sep: float, horizon: float, margin: float = 0.0
) -> bool:
    """Would ``held``, moving on along its leg, stay ``min_sep + margin`` from every moving UAV and
    ``min_sep`` from every held one over ``horizon``?

    The margin covers what the prediction of a *moving* neighbour misses (status latency, its
    acceleration); a held neighbour stays where it is. Without that distinction two yielders held
    closer than ``min_sep + margin`` to each other (a crossing that starts close) would wait for
    each other for ever."""
    return resume_clear(*resume_separations(held, others, horizon), min_sep, margin)


def resume_clear(d_moving: float, d_at_rest: float, min_sep: float, margin: float = 0.0) -> bool:
    """The rule of :func:`may_resume` on separations already computed by
    :func:`resume_separations`."""
    return d_moving >= min_sep + margin and d_at_rest >= min_sep
