"""The latest status of every UAV on the bus: one subscription per process, read at a tick.

Every agent judges its own UAV from its peers' statuses (the cooperation services). Twenty UAVs
at 10 Hz are 200 statuses a second; twenty agents each subscribing and each woken for each one
would be 4,000 decodes and event-loop wake-ups a second on one machine. Here a status is
decoded once, on Zenoh's thread, and kept as the latest of its UAV; nothing is woken. Readers
take a copy of the table when they need it (at their own status tick). Agents hosted in one
process (:mod:`couav.agent.host`) share one table: they see the same statuses a separate
process would receive, no later.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from couav.transport import keys
from couav.transport.bus import Bus, Handle
from couav.transport.schemas import Status


@dataclass(frozen=True)
class PeerStatus:
    status: Status
    received: float  # time.monotonic() when it arrived

    def age(self, now: float | None = None) -> float:
        return (time.monotonic() if now is None else now) - self.received


class PeerStatuses:
    """``couav/*/status``, the latest per UAV id. ``close`` undeclares the subscription."""

    def __init__(self, bus: Bus) -> None:
        self._lock = threading.Lock()
        self._latest: dict[str, PeerStatus] = {}
        self.received = 0
        self._handle: Handle | None = bus.subscribe(keys.all_status(), Status, self._on_status)

    def _on_status(self, key: str, status: Status) -> None:  # Zenoh's thread
        entry = PeerStatus(status, time.monotonic())
        with self._lock:
            self._latest[status.id] = entry
            self.received += 1

    def latest(self, exclude: str | None = None) -> dict[str, PeerStatus]:
        """A copy of the table, without ``exclude`` (an agent's own id)."""
        with self._lock:
            out = dict(self._latest)
        out.pop(exclude, None)
        return out

    def get(self, uav_id: str) -> PeerStatus | None:
        with self._lock:
            return self._latest.get(uav_id)

    def forget(self, uav_id: str) -> None:
        """Drop a UAV whose agent left (its liveliness token went)."""
        with self._lock:
            self._latest.pop(uav_id, None)

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
