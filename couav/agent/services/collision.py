"""Collision avoidance: keep ``min_sep`` from every other UAV, by the reciprocal traffic rule.

Each agent runs :func:`~couav.agent.services.orca.pair_line` against every airborne neighbour
that closes in on it within the look-ahead, and :func:`~couav.agent.services.orca.solve` for the
velocity nearest to what its intent asks. When that velocity is what the intent asks anyway,
the UAV flies its command untouched (:data:`~couav.agent.services.base.GO`); otherwise it flies a
*sidestep*: a point ahead along the chosen velocity, at that speed, re-chosen at every status
tick until its own command is clear again; a chosen velocity near zero is a *hold*. A neighbour
whose agent does not avoid (its status says ``avoids: false``: a take-off, a landing, a return,
a mission the autopilot flies, the service switched off) is an obstacle the UAV clears alone.

Who yields and which way is decided by :mod:`.orca`'s rule (each keeps the other on its left),
the same in every agent from the same statuses: a head-on pair both sidestep right, a crossing
pair bends right behind and ahead of each other, an overtaker passes on the right of the one it
overtakes, which moves left, four UAVs meeting at one point go round it counter-clockwise, a UAV
hovering on another's path steps aside to its right and comes back.

The radius every pair is kept apart by is ``min_sep`` plus what the agent cannot see, each term
measured, not tuned:

- ``position_uncertainty_m``: how far two reported positions may disagree (GPS);
- the pair's closing speed times the agent's reaction time: its status period and the latency
  of a command to its autopilot, in vehicle seconds as observed (at a simulator speed-up of 10
  a loaded machine's 0.1 s is a vehicle second);
- half the acceleration times the square of the neighbour's status age: what extrapolating its
  position along its velocity may miss.

Vertically, a pair conflicts only while the altitudes the two will fly at (from where each is
to its commanded altitude) come closer than ``vertical_sep_m`` + ``altitude_uncertainty_m``:
routes that cross on altitude layers clear of that band are no conflict, a climb or a landing
through a layer is.

A sidestep point is far enough ahead (the distance to brake from the chosen speed at
``accel_mps2``, plus a reaction time's travel) for the autopilot's position controller to fly the
chosen velocity rather than slow down to arrive.
"""

from __future__ import annotations

import math

import numpy as np

from couav.agent.services import orca
from couav.agent.services.base import GO, Decision, Intent, Own, Peers
from couav.agent.services.config import CollisionConfig

CLOSING_MIN_MPS = 0.3
"""Closing slower than this (m/s) is a hover's noise, not an approach."""
ESCAPE_S = 2.0  # closer than the radius already: apart within this many seconds
LOOK_MIN_S = 5.0  # vehicle s: the look-ahead a slow approach still gets
STEER_SLACK_MPS = 0.3  # once steering, the intent must clear every half-plane by this to go on
HOLD_BELOW_MPS = 0.2  # a chosen speed below this is a hold
DODGE_SPEED_MPS = 3.0  # how fast a hovering UAV may step aside


class CollisionAvoidance:
    """The service (see the module docstring)."""

    name = "collision"

    def __init__(self, config: CollisionConfig) -> None:
        self.config = config
        self.steering = False
        self.last: dict = {}  # what the last decision was made of (for events and tests)

    def radius(self, own: Own, closing: np.ndarray, age: np.ndarray) -> np.ndarray:
        """The separation kept from each neighbour (m), from what the agent cannot see."""
        c = self.config
        react = own.period_s + own.command_lag_s
        return (
            c.min_sep_m
            + c.position_uncertainty_m
            + np.maximum(closing, 0.0) * react
            + 0.5 * c.accel_mps2 * age * age
        )

    def vertical_gap(self, own: Own, peers: Peers, intent: Intent) -> np.ndarray:
        """How far apart (m) the altitudes each pair will fly at stay: the band from where
        each UAV is to its commanded altitude (a peer's: its reported target), widened by what
        its vertical speed carries it within a reaction time and a little more (a take-off or a
        landing, which has no target to go by). Two UAVs on altitude layers clear of each other
        never conflict, however their routes cross."""
        lead = own.period_s + own.command_lag_s + 1.0
        z = own.pos[2]
        lo = hi = z
        if intent.target is not None and intent.steerable:
            lo, hi = min(lo, float(intent.target[2])), max(hi, float(intent.target[2]))
        drift = z + own.vel[2] * lead
        lo, hi = min(lo, drift), max(hi, drift)
        pz = peers.pos[:, 2]
        tz = np.where(np.isfinite(peers.target[:, 2]), peers.target[:, 2], pz)
        pd = pz + peers.vel[:, 2] * (lead + peers.age_s)
        p_lo = np.minimum(np.minimum(pz, tz), pd)
        p_hi = np.maximum(np.maximum(pz, tz), pd)
        return np.maximum(np.maximum(p_lo - hi, lo - p_hi), 0.0)

    def decide(self, own: Own, peers: Peers, intent: Intent, now: float) -> Decision:
        c = self.config
        if not own.in_air or not intent.steerable or peers.n == 0:
            self.steering = False
            return GO
        rel = peers.pos - own.pos
        dist = np.hypot(rel[:, 0], rel[:, 1])
        v_own = own.vel[:2]
        rel_vel = v_own[None, :] - peers.vel[:, :2]
        with np.errstate(invalid="ignore", divide="ignore"):
            closing = np.where(dist > 1e-6, (rel_vel * rel[:, :2]).sum(axis=1) / dist, 0.0)
        radius = self.radius(own, closing, peers.age_s)
        # how far ahead a pair is worth judging: the time it needs to turn or stop from its
        # closing speed, twice over, and a little more; two hovering UAVs whose velocities are
        # noise are never a conflict from afar
        horizon = np.minimum(c.horizon_s, 2.0 * closing / c.accel_mps2 + LOOK_MIN_S)
        near = (
            peers.in_air
            & (self.vertical_gap(own, peers, intent) < c.vertical_sep_m + c.altitude_uncertainty_m)
            & (
                (dist < radius)
                | (
                    (closing > CLOSING_MIN_MPS)
                    & ((dist - radius) / np.maximum(closing, 1e-6) < horizon)
                )
            )
        )
        if not near.any():
            self.steering = False
            self.last = {}
            return GO
        share = np.where(peers.avoids, 0.5, 1.0)
        lines, who = [], []
        for k in np.flatnonzero(near):
            line, side = orca.pair_line(
                rel[k, :2],
                rel_vel[k],
                v_own,
                float(radius[k]),
                float(share[k]),
                ESCAPE_S,
                c.min_sep_m,
            )
            lines.append(line)
            who.append((peers.ids[k], side, float(dist[k]), float(radius[k])))
        preferred = intent.preferred_velocity(own.pos, c.accel_mps2)
        slack = STEER_SLACK_MPS if self.steering else 0.0
        if not any(orca.violates(ln, preferred[0], preferred[1], slack) for ln in lines):
            self.steering = False
            self.last = {}
            return GO
        limit = intent.speed or DODGE_SPEED_MPS
        if intent.kind == "hold":
            limit = min(limit, DODGE_SPEED_MPS)
        limit = max(limit, float(np.hypot(*preferred)), 0.5)
        v = orca.solve(lines, preferred, limit)
        self.steering = True
        speed = float(np.hypot(v[0], v[1]))
        others = ", ".join(f"{u} ({s}, {d:.1f} m)" for u, s, d, _ in who)
        self.last = {"velocity": v, "preferred": preferred, "who": who}
        data = {
            "peers": [u for u, *_ in who],
            "sides": [s for _, s, *_ in who],
            "radius_m": round(max(r for *_, r in who), 2),
            "min_sep_m": c.min_sep_m,
        }
        if speed < HOLD_BELOW_MPS and intent.kind == "hold":
            self.steering = False  # it hovers already: that is the hold
            return GO
        if speed < HOLD_BELOW_MPS:
            return Decision(
                "hold",
                self.name,
                f"waiting for {others} to pass (keeping {c.min_sep_m:g} m)",
                point=own.pos.copy(),
                data=data,
            )
        react = own.period_s + own.command_lag_s
        ahead = max(speed * (react + 1.0) + speed * speed / (2.0 * c.accel_mps2), 3.0)
        point = own.pos.copy()
        point[:2] += v / speed * ahead
        if intent.target is not None and intent.kind != "hold":
            point[2] = intent.target[2]
        return Decision(
            "sidestep",
            self.name,
            f"sidestepping {others} (each keeps the other on its left; {c.min_sep_m:g} m apart)",
            point=point,
            speed=speed,
            data=data,
        )


def min_separation(positions: np.ndarray) -> float:
    """The smallest distance between any two of ``positions`` (n, k); inf for fewer than two."""
    p = np.asarray(positions, float)
    if len(p) < 2:
        return math.inf
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
    return float(d[np.triu_indices(len(p), 1)].min())
