"""The monitor's event log, grouped so that a flood cannot bury what matters.

Twenty agents each reporting the same lost member, or every UAV announcing every step twice,
would push the one critical event out of sight. So events are grouped as they arrive:

- the step barrier's ``step_arrived``/``step_released`` of one task step, from every UAV, are one
  line (``step 3 of search-1: 20 arrived, 20 released``);
- otherwise events of the same kind, severity and text (numbers aside: ``silent for 3.2 s``
  and ``silent for 4.1 s`` are one) within :data:`GROUP_WINDOW_S` of the group's last one are
  one line with a count and the UAVs that reported it.

Warnings and worse are kept apart from information, each with its own bound, so no amount of
information evicts a warning.
"""

from __future__ import annotations

import re
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

SEVERITIES = ("info", "warning", "critical", "emergency")
GROUP_WINDOW_S = 60.0
STEP_KINDS = ("step_arrived", "step_released")
_NUMBER = re.compile(r"(?<![A-Za-z_])[-+]?\d+(?:\.\d+)?")


def natural_key(s: str) -> list:
    """``uav2`` before ``uav10``: digit runs compare as numbers."""
    return [(0, int(p), "") if p.isdigit() else (1, 0, p) for p in re.split(r"(\d+)", s) if p]


@dataclass
class EventGroup:
    id: int
    t: float  # wall time of the latest event
    t0: float  # of the first
    uav: str  # who reported the latest
    severity: str
    kind: str
    text: str  # the latest text
    count: int = 1
    uavs: set[str] = field(default_factory=set)
    step: dict[str, set[str]] | None = None  # for a task step: "arrived"/"released" -> uavs

    def to_json(self) -> dict:
        return {
            "id": self.id,
            "t": self.t,
            "t0": self.t0,
            "uav": self.uav,
            "severity": self.severity,
            "kind": self.kind,
            "text": self.text,
            "count": self.count,
            "uavs": sorted(self.uavs, key=natural_key),
        }


class EventLog:
    """Grouped events, information and warnings bounded apart. Not thread-safe: the state's lock
    guards it."""

    def __init__(self, kept: int = 300) -> None:
        self.kept = kept
        self._info: OrderedDict[int, EventGroup] = OrderedDict()
        self._alerts: OrderedDict[int, EventGroup] = OrderedDict()
        self._open: dict[tuple, EventGroup] = {}
        self._next = 1

    def add(
        self,
        t: float,
        uav: str,
        severity: str,
        kind: str,
        text: str,
        data: dict[str, Any] | None = None,
    ) -> EventGroup:
        severity = severity if severity in SEVERITIES else "info"
        data = data or {}
        key: tuple
        if kind in STEP_KINDS and "step" in data:
            key = ("step", str(data.get("task")), data.get("step"))
        else:
            key = (kind, severity, _NUMBER.sub("#", text))
        g = self._open.get(key)
        if g is not None and t - g.t <= GROUP_WINDOW_S and g.id in self._bucket(g):
            g.count += 1
            g.t, g.uav = t, uav
            g.uavs.add(uav)
            self._bucket(g).move_to_end(g.id)
        else:
            g = EventGroup(self._next, t, t, uav, severity, kind, text, uavs={uav})
            self._next += 1
            self._open[key] = g
            bucket = self._bucket(g)
            bucket[g.id] = g
            while len(bucket) > self.kept:
                old = bucket.popitem(last=False)[1]
                self._open = {k: v for k, v in self._open.items() if v is not old}
        if key[0] == "step":
            g.step = g.step or {"arrived": set(), "released": set()}
            g.step["released" if kind == "step_released" else "arrived"].add(uav)
            g.kind = "step"
            g.text = (
                f"step {data.get('step')} of {data.get('task')}: {len(g.step['arrived'])} "
                f"arrived, {len(g.step['released'])} released"
            )
        else:
            g.text = text
        return g

    def _bucket(self, g: EventGroup) -> OrderedDict[int, EventGroup]:
        return self._info if g.severity == "info" else self._alerts

    def groups(self, limit: int = 200) -> list[EventGroup]:
        """The latest groups, oldest first: warnings and worse all kept, information after."""
        alerts = list(self._alerts.values())[-limit:]
        info = list(self._info.values())[-max(limit - len(alerts), limit // 2) :]
        return sorted(alerts + info, key=lambda g: (g.t, g.id))

    def alerts(self, since: float) -> list[EventGroup]:
        """Warnings and worse whose latest event is after ``since``, the worst first."""
        got = [g for g in self._alerts.values() if g.t >= since]
        return sorted(got, key=lambda g: (-SEVERITIES.index(g.severity), -g.t))

    def __len__(self) -> int:
        return len(self._info) + len(self._alerts)
