"""Replay protection: a command is obeyed once, and only while it is fresh.

TLS stops a stranger from forging a command, but a recorded command replayed later (or
held back by a link and delivered late) is authentic and wrong. Every :class:`Command`
carries ``sender``, a per-sender increasing ``seq`` and the send time ``t``; a
:class:`ReplayGuard` accepts a command only if

- ``t`` lies within ``window_s`` of the receiver's clock (either side: a command from the
  future means a skewed or forged clock), and
- ``seq`` is greater than every ``seq`` accepted before from the same ``sender``.

Strictly increasing rather than "not seen before" keeps the state to one integer per
sender (no unbounded set), at the price that reordered commands from one sender are
refused; commands to one UAV go over one ordered link, so reordering is itself a symptom.
A sender that restarts must start above its last ``seq`` (e.g. from a clock: milliseconds
since the epoch) or use a new ``sender`` name.

The guard is pure logic: :meth:`check` decides without changing anything, :meth:`admit`
decides and records; the agent calls :meth:`admit` once per received command and acks
``rejected`` with the returned reason. Senders number their commands with a
:class:`SendSequence` and name themselves with :func:`sender_name`.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

from couav.errors import check_number

MAX_SENDERS = 4096
"""Senders remembered; the least recently accepted is forgotten beyond this (bounded memory)."""


@dataclass
class ReplayGuard:
    """Accept each (sender, seq) once, increasing per sender, and only within ``window_s`` of
    now."""

    window_s: float = 10.0
    clock: Callable[[], float] = time.time
    max_senders: int = MAX_SENDERS
    accepted: int = 0
    rejected: dict[str, int] = field(
        default_factory=lambda: {"stale": 0, "future": 0, "replayed": 0}
    )
    _last: OrderedDict[str, int] = field(default_factory=OrderedDict, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        self.window_s = check_number(self.window_s, "window_s", lo=0, lo_open=True, hi=86_400)  # s
        self.max_senders = check_number(self.max_senders, "max_senders", lo=1, integer=True)

    def check(self, seq: int, t: float, sender: str) -> str | None:
        """Why ``(seq, t, sender)`` would be refused, or None when it would be accepted."""
        now = self.clock()
        age = now - t
        if age > self.window_s:
            return f"stale: sent {age:.0f} s ago, window {self.window_s:g} s"
        if -age > self.window_s:
            return (
                f"from the future: sent {-age:.0f} s ahead of this clock, window "
                f"{self.window_s:g} s"
            )
        last = self._last.get(sender)
        if last is not None and seq <= last:
            if seq == last:
                return f"replayed: seq {seq} already seen from {sender or 'an unnamed sender'}"
            return (
                f"replayed: seq {seq} from {sender or 'an unnamed sender'} is not after "
                f"the last accepted {last}"
            )
        return None

    def admit(self, seq: int, t: float, sender: str) -> str | None:
        """Decide and, when accepted, remember ``seq`` as ``sender``'s latest. Returns the reason
        for a rejection (``"stale: sent 42 s ago, window 10 s"``), None when accepted."""
        with self._lock:
            reason = self.check(seq, t, sender)
            if reason is not None:
                self.rejected[_bucket(reason)] += 1
                return reason
            self._last[sender] = seq
            self._last.move_to_end(sender)
            while len(self._last) > self.max_senders:
                self._last.popitem(last=False)
            self.accepted += 1
            return None

    def admit_command(self, cmd) -> str | None:
        """:meth:`admit` for a :class:`~couav.transport.schemas.Command` (its seq, t and
        sender)."""
        return self.admit(cmd.seq, cmd.t, cmd.sender)

    def last_seq(self, sender: str) -> int | None:
        return self._last.get(sender)


class SendSequence:
    """A sender's ``seq``: increasing by at least one per call, and never below the clock in
    milliseconds since the epoch, so that a restarted sender under the same name starts above
    every ``seq`` it used before (unless it sent over 1000 commands a second for a while)."""

    def __init__(self, clock: Callable[[], float] = time.time) -> None:
        self._clock = clock
        self._last = 0
        self._lock = threading.Lock()

    def next(self) -> int:
        with self._lock:
            self._last = max(self._last + 1, int(self._clock() * 1000))
            return self._last

    __next__ = next

    def __iter__(self) -> SendSequence:
        return self


def sender_name(name: str) -> str:
    """``name`` plus a random suffix: unique per sender instance (two ``couav cmd`` runs, two
    monitors, two Fleets of one application), within the message's 64 characters."""
    return f"{name[:48]}-{secrets.token_hex(4)}"


def _bucket(reason: str) -> str:
    return (
        "stale"
        if reason.startswith("stale")
        else "future"
        if reason.startswith("from the future")
        else "replayed"
    )
