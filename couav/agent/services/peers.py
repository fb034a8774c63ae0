"""The latest status of every UAV on the bus, kept in preallocated arrays: one table per process.

Statuses arrive on Zenoh's threads (10-20 Hz from each UAV); :meth:`PeerTable.update` writes
one row under a lock and wakes nothing, so a fleet of N costs a process N row writes per status
period, not N event-loop wake-ups. Agents hosted in one process (:mod:`couav.agent.host`) share
one table and one subscription: each status is decoded once for all of them, and each sees what
a separate process would receive, no later. :meth:`PeerTable.snapshot` turns the rows into
:class:`~couav.agent.services.base.Peers` in the agent's frame once per decision: one vectorised
geodetic -> ENU conversion for all peers, positions carried forward along each peer's velocity
by the age of its status.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from couav.agent.services.base import Peers
from couav.geo import LocalFrame
from couav.transport import keys
from couav.transport.bus import Bus, Handle
from couav.transport.schemas import Status

# per-peer float columns
_LAT, _LON, _ALT, _VX, _VY, _VZ, _T, _RECV, _TLAT, _TLON, _TALT, _TSPEED = range(12)
_NCOL = 12


class PeerTable:
    """Every UAV's latest status (thread-safe; rows are reused, never reallocated per status).
    Each reader leaves its own UAV out of its :meth:`snapshot`."""

    def __init__(self, capacity: int = 32) -> None:
        self._lock = threading.Lock()
        self._slot: dict[str, int] = {}
        self._f = np.full((capacity, _NCOL), np.nan)
        self._flags = np.zeros((capacity, 3), bool)  # in_air, avoids, held
        self._task: list[str | None] = [None] * capacity
        self._step: list[int | None] = [None] * capacity
        self._ids: list[str | None] = [None] * capacity
        self.updates = 0

    def __len__(self) -> int:
        return len(self._slot)

    def _grow(self) -> None:
        n = len(self._f)
        self._f = np.vstack([self._f, np.full((n, _NCOL), np.nan)])
        self._flags = np.vstack([self._flags, np.zeros((n, 3), bool)])
        self._task += [None] * n
        self._step += [None] * n
        self._ids += [None] * n

    def update(self, key: str, st: Status) -> None:
        """Take one status (a bus callback; any thread)."""
        with self._lock:
            i = self._slot.get(st.id)
            if i is None:
                free = [k for k, u in enumerate(self._ids) if u is None]
                if not free:
                    self._grow()
                    free = [k for k, u in enumerate(self._ids) if u is None]
                i = free[0]
                self._slot[st.id] = i
                self._ids[i] = st.id
            row = self._f[i]
            row[_LAT], row[_LON], row[_ALT] = st.lat, st.lon, st.alt
            row[_VX], row[_VY], row[_VZ] = st.vx, st.vy, st.vz
            row[_T], row[_RECV] = st.t, time.monotonic()
            has_target = st.target_lat is not None and st.target_lon is not None
            row[_TLAT] = st.target_lat if has_target else math.nan
            row[_TLON] = st.target_lon if has_target else math.nan
            row[_TALT] = st.target_alt if has_target and st.target_alt is not None else math.nan
            # a paced peer flies on to its target at its pace; only a held one stays where it is
            speed = st.pace if st.pace is not None else st.target_speed
            row[_TSPEED] = speed if speed is not None else math.nan
            fl = self._flags[i]
            held = (st.held is not None and st.pace is None) or st.paused
            fl[0], fl[1], fl[2] = st.in_air, st.avoids, held
            self._task[i], self._step[i] = st.task, st.step
            self.updates += 1

    def forget(self, uav_id: str) -> None:
        """``uav_id``'s agent went away (its liveliness token disappeared)."""
        with self._lock:
            i = self._slot.pop(uav_id, None)
            if i is not None:
                self._ids[i] = None
                self._f[i] = np.nan

    def snapshot(self, own_id: str, frame: LocalFrame, rate: float, stale_s: float) -> Peers:
        """``own_id``'s peers heard within ``stale_s`` wall seconds, in ``frame``; ``rate``:
        vehicle seconds per wall second (ages are in vehicle seconds).

        Every agent's status tick asks, at 10 Hz (twenty hosted agents: 200 a second): the
        rows are picked with one comparison over the table (a free row's NaN never passes) and
        the positions and targets converted in one call."""
        now_wall, now_mono = time.time(), time.monotonic()
        with self._lock:
            live = np.flatnonzero(now_mono - self._f[:, _RECV] <= stale_s)  # heard lately
            own = self._slot.get(own_id)
            if own is not None:
                live = live[live != own]
            if not live.size:
                return Peers.none()
            f = self._f[live]  # copies
            flags = self._flags[live]
            rows = live.tolist()
            ids = tuple(self._ids[i] for i in rows)
            task = tuple(self._task[i] for i in rows)
            step = tuple(self._step[i] for i in rows)
        k = len(rows)
        has = np.isfinite(f[:, _TLAT])
        e, n, u = frame.to_enu(
            np.concatenate([f[:, _LAT], f[has, _TLAT]]),
            np.concatenate([f[:, _LON], f[has, _TLON]]),
            np.concatenate([f[:, _ALT], f[has, _TALT]]),
        )
        enu = np.column_stack([e, n, u])
        vel = f[:, _VX : _VZ + 1]
        # the sender's wall clock against ours: NTP-close in the field, one clock in simulation;
        # never negative (a clock a little ahead), and at least the time since we received it
        age_wall = np.maximum(now_wall - f[:, _T], now_mono - f[:, _RECV])
        age = np.clip(age_wall, 0.0, stale_s) * rate
        pos = enu[:k] + vel * age[:, None]
        target = np.full((k, 3), np.nan)
        target[has] = enu[k:]
        return Peers(
            ids=ids,
            pos=pos,
            vel=vel,
            target=target,
            speed=f[:, _TSPEED],
            age_s=age,
            in_air=flags[:, 0],
            avoids=flags[:, 1],
            held=flags[:, 2],
            task=task,
            step=step,
        )


def subscribe_peers(bus: Bus, table: PeerTable) -> Handle:
    """Feed ``table`` with every status on ``bus`` (on Zenoh's thread); undeclare to stop."""
    return bus.subscribe(keys.all_status(), Status, table.update)
