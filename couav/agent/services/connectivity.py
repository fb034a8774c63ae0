"""Connectivity maintenance: keep the fleet's link graph in one piece.

A link joins two UAVs within the communication range. Every agent looks ahead along every UAV's
commanded leg (its own intent; each peer's reported target and speed, or where it is when it
reports none or is held) and, when the graph would come apart within the horizon, computes the
same greedy set of UAVs to restrain (:func:`runaways`: first the one whose hold alone keeps the
graph together longest, then the one running away from the others fastest, ties by id) from the
same statuses; an agent in that set restrains its own UAV, and goes on at its speed once the
look-ahead with it moving at that speed stays connected. Restraining a go-to is **pacing** where it
can be: the UAV flies on to its target at the fastest of a few fractions of its speed that keeps
the look-ahead connected (its status says ``pace``, and its peers project it at that pace, not
standing), and a hold only where no pace does. A UAV sent farther than the others it must keep in
range thus moves with them: held, it would wait for them while they, projecting it standing,
waited for it (a deadlock; measured on three UAVs in ``tests/swarm/test_cooperation_sim.py``).
A new command whose target would leave the fleet disconnected where everyone is headed is refused
before it is accepted (:meth:`admit`). A fleet already apart is reported, not frozen: holding would
not join it.

The graph functions take plain arrays: positions ``(n, 2)``, targets ``(n, 2)`` (NaN: none),
speeds ``(n,)``, a held mask; index 0 is this UAV.
"""

from __future__ import annotations

import math

import numpy as np

from couav.agent.services.base import GO, Decision, Intent, Own, Peers
from couav.agent.services.config import ConnectivityConfig

DT_S = 0.5  # look-ahead step, vehicle s
PACES = (0.8, 0.6, 0.45, 0.3, 0.2, 0.12)  # fractions of its speed a restrained go-to may fly at
MIN_PACE_MPS = 0.3  # slower than this is a hold
PACE_HORIZON_MAX_S = 120.0  # how far a pace's look-ahead runs at most (vehicle s)


def adjacency(pos: np.ndarray, comm_range: float) -> np.ndarray:
    """(n, n) bool: within range (horizontally)."""
    d = np.linalg.norm(pos[:, None, :2] - pos[None, :, :2], axis=-1)
    return d <= comm_range


def components(adj: np.ndarray) -> list[list[int]]:
    n = len(adj)
    seen = np.zeros(n, bool)
    out = []
    for s in range(n):
        if seen[s]:
            continue
        comp, todo = [], [s]
        seen[s] = True
        while todo:
            u = todo.pop()
            comp.append(u)
            nxt = np.flatnonzero(adj[u] & ~seen)
            seen[nxt] = True
            todo.extend(nxt.tolist())
        out.append(sorted(comp))
    return out


def connected_over(pos: np.ndarray, comm_range: float) -> np.ndarray:
    """(T,) bool: whether the graph of each of ``pos`` (T, n, 2) is connected. The set reached
    from UAV 0 grows by one hop per round on every time step at once (a batched matrix
    product), at most n rounds: no Python loop over time steps or nodes."""
    if pos.shape[1] < 2:
        return np.ones(len(pos), bool)
    d = pos[:, :, None, :2] - pos[:, None, :, :2]
    adj = ((d * d).sum(axis=-1) <= comm_range * comm_range).astype(np.float32)
    reach = adj[:, :1, :]  # (T, 1, n): UAV 0 and its neighbours
    for _ in range(pos.shape[1]):
        grown = (reach @ adj > 0).astype(np.float32)
        if np.array_equal(grown, reach):
            break
        reach = grown
    return reach[:, 0, :].all(axis=1)


def connected(pos: np.ndarray, comm_range: float) -> bool:
    return bool(connected_over(np.asarray(pos, float)[None], comm_range)[0])


def positions_at(pos, target, speed, held, t) -> np.ndarray:
    """Where each UAV is after ``t`` s (a number, or an array of T times: then (T, n, 2))
    flying straight to its target at its speed and stopping there (held, or without a target:
    where it is)."""
    ts = np.atleast_1d(np.asarray(t, float))
    out = np.repeat(pos[None], len(ts), axis=0)
    moving = ~held & np.isfinite(target[:, 0]) & (speed > 0)
    if moving.any():
        d = target[moving] - pos[moving]
        dist = np.linalg.norm(d, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = np.where(dist[:, None] > 1e-9, d / dist[:, None], 0.0)
        step = np.minimum(dist[None, :], speed[moving][None, :] * ts[:, None])  # (T, m)
        out[:, moving] = pos[moving][None] + unit[None] * step[:, :, None]
    return out if np.ndim(t) else out[0]


def first_disconnection(
    pos, target, speed, held, comm_range: float, horizon: float
) -> float | None:
    """The first time within ``horizon`` at which the look-ahead graph is not connected."""
    ts = np.arange(0.0, horizon + 1e-9, DT_S)
    ok = connected_over(positions_at(pos, target, speed, held, ts), comm_range)
    if ok.all():
        return None
    return float(ts[int(np.argmin(ok))])


def runaways(ids, pos, target, speed, held, comm_range: float, horizon: float) -> list[str]:
    """The UAVs to hold so that the look-ahead stays connected (empty when it does, or when
    holding every moving UAV would not make it)."""
    held = held.copy()
    chosen: list[str] = []
    while first_disconnection(pos, target, speed, held, comm_range, horizon) is not None:
        moving = [
            i
            for i in range(len(ids))
            if not held[i]
            and np.isfinite(target[i, 0])
            and speed[i] > 0
            and np.linalg.norm(target[i] - pos[i]) > 0.5
        ]
        if not moving:
            break

        def key(i: int) -> tuple[float, float, str]:
            trial = held.copy()
            trial[i] = True
            t = first_disconnection(pos, target, speed, trial, comm_range, horizon)
            others = np.delete(pos, i, axis=0)
            out = pos[i] - others.mean(axis=0) if len(others) else np.zeros(2)
            n = float(np.linalg.norm(out))
            d = target[i] - pos[i]
            away = float(d @ out) / (n * max(float(np.linalg.norm(d)), 1e-9)) if n > 1e-9 else 0.0
            return (math.inf if t is None else t, away, ids[i])

        worst = max(moving, key=key)
        held[worst] = True
        chosen.append(ids[worst])
    if first_disconnection(pos, target, speed, held, comm_range, horizon) is not None:
        return []
    return chosen


class ConnectivityMaintenance:
    """The service (see the module docstring). ``comm_range`` (m) is set by the agent: its
    parameter, or the running task's; None switches the service off."""

    name = "connectivity"

    def __init__(self, config: ConnectivityConfig) -> None:
        self.config = config
        self.comm_range: float | None = config.comm_range_m
        self.holding = False

    def _fleet(self, own: Own, peers: Peers, intent: Intent):
        ids = (own.uav_id, *peers.ids)
        pos = np.vstack([own.pos[:2], peers.pos[:, :2]]) if peers.n else own.pos[None, :2].copy()
        target = np.full((len(ids), 2), np.nan)
        speed = np.zeros(len(ids))
        if intent.moving and intent.target is not None:
            target[0] = intent.target[:2]
            speed[0] = intent.speed or float(np.hypot(*own.vel[:2])) or 1.0
        if peers.n:
            target[1:] = peers.target[:, :2]
            s = np.where(np.isfinite(peers.speed), peers.speed, np.hypot(*peers.vel[:, :2].T))
            speed[1:] = np.maximum(s, 0.5)
        held = np.zeros(len(ids), bool)
        held[1:] = peers.held
        return ids, pos, target, speed, held

    def decide(self, own: Own, peers: Peers, intent: Intent, now: float) -> Decision:
        r = self.comm_range
        if r is None or peers.n == 0 or not intent.moving:
            self.holding = False
            return GO
        ids, pos, target, speed, held = self._fleet(own, peers, intent)
        if not connected(pos, r):
            self.holding = False  # already apart: reported by the guard, not frozen
            return GO
        h = self.config.horizon_s
        if self.holding:
            if first_disconnection(pos, target, speed, held, r, h) is None:
                self.holding = False
                return GO
            return self._restrain(intent, pos, target, speed, held, r)
        if own.uav_id in runaways(ids, pos, target, speed, held, r, h):
            self.holding = True
            return self._restrain(intent, pos, target, speed, held, r)
        return GO

    def _restrain(self, intent: Intent, pos, target, speed, held, r: float) -> Decision:
        """The fastest pace of :data:`PACES` at which the whole leg stays connected (the
        look-ahead runs until this UAV arrives at that pace: a pace that only puts the break
        beyond the horizon would creep to it), else a hold."""
        if intent.kind == "goto" and intent.target is not None:
            left = float(np.linalg.norm(target[0] - pos[0]))
            for f in PACES:
                paced = speed.copy()
                paced[0] = speed[0] * f
                if paced[0] < MIN_PACE_MPS:
                    break
                h = min(max(self.config.horizon_s, left / paced[0] + DT_S), PACE_HORIZON_MAX_S)
                if first_disconnection(pos, target, paced, held, r, h) is None:
                    return Decision(
                        "pace",
                        self.name,
                        f"slowed to {paced[0]:.1f} m/s: at {speed[0]:g} m/s its move would "
                        f"disconnect the fleet (range {r:g} m)",
                        point=np.asarray(intent.target, float).copy(),
                        speed=float(paced[0]),
                        data={"comm_range_m": r, "speed_mps": round(float(paced[0]), 2)},
                    )
        return self._hold(pos, r)

    def _hold(self, pos: np.ndarray, r: float) -> Decision:
        return Decision(
            "hold",
            self.name,
            f"its move would disconnect the fleet (range {r:g} m)",
            data={"comm_range_m": r},
        )

    def admit(self, own: Own, peers: Peers, intent: Intent) -> Decision:
        """Refuse a new move whose target leaves this UAV out of range of the fleet where every
        UAV is headed (when the fleet is connected now)."""
        r = self.comm_range
        if r is None or peers.n == 0 or not intent.moving or intent.target is None:
            return GO
        ids, pos, target, speed, held = self._fleet(own, peers, intent)
        if not connected(pos, r):
            return GO
        end = np.where(np.isfinite(target) & ~held[:, None], target, pos)
        if connected(end, r):
            return GO
        d = np.linalg.norm(end[1:] - end[0], axis=1)
        k = int(np.argmin(d))
        return Decision(
            "refuse",
            self.name,
            f"its target would be {d[k]:.0f} m from the nearest other UAV ({ids[k + 1]}), beyond "
            f"the communication range {r:g} m: the fleet would disconnect",
            data={"comm_range_m": r, "nearest": ids[k + 1], "distance_m": round(float(d[k]), 1)},
        )
