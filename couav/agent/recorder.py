"""The agent's flight record (``shared/specs/flight-record.md``), written as it flies.

One row per status the agent publishes: time on the vehicle's clock (seconds since
the record started), position both in the local ENU frame from home and in
WGS-84, velocity, battery, mode, and what the UAV was commanded at that moment
(``tx``, ``ty``, ``tz``, ``cmd_speed``). Rows are gathered and written in a batch
every half second, their positions converted to ENU in one call, and flushed whole
(:class:`couav.records.RecordWriter`), so an agent killed with SIGKILL leaves a valid
record missing at most its last second.

Beside ``NAME.csv`` and ``NAME.json`` the recorder keeps ``NAME.events.jsonl``:
every exception the agent published, one JSON object per line, flushed at once.

The record starts when home is known (the ENU origin); before that there is no
frame to write ``x, y, z`` in.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from couav.agent.autopilot import Telemetry
from couav.geo import GeoPoint, LocalFrame
from couav.records import Commanded, RecordMeta, RecordWriter

COLUMNS = (
    "t",
    "x",
    "y",
    "z",
    "lat",
    "lon",
    "alt",
    "vx",
    "vy",
    "vz",
    "voltage",
    "current",
    "mode",
    "armed",
    "tx",
    "ty",
    "tz",
    "cmd_speed",
)


class FlightRecorder:
    def __init__(
        self,
        directory: str | os.PathLike,
        uav_id: str,
        source: str = "field",
        time_source: str = "autopilot",
        flush_s: float = 0.5,
    ) -> None:
        self.dir = Path(directory)
        self.uav_id = uav_id
        self.source = source
        self.time_source = time_source
        self.flush_s = flush_s
        self.frame: LocalFrame | None = None
        self.writer: RecordWriter | None = None
        self.meta: RecordMeta | None = None
        self._t0: float | None = None
        self._target: tuple[float, float, float] | None = None
        self._speed: float | None = None
        # (since, target, speed) on the clock of the latest telemetry, oldest first, the first in
        # effect: a row's position can be older than the tick that writes it, and its tx, ty, tz,
        # cmd_speed are what was commanded at the row's own time (the clock events carry)
        self._now_vt = -math.inf
        self._commanded: list[tuple[float, tuple[float, float, float] | None, float | None]] = [
            (-math.inf, None, None)
        ]
        self._events = None
        self._pending_target: GeoPoint | None = None
        self._rows: list[dict[str, Any]] = []  # rows of the batch being gathered (no x, y, z yet)
        self._last_batch = time.monotonic()
        stamp = f"{uav_id}-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}"
        self.name, n = stamp, 1
        while (self.dir / f"{self.name}.csv").exists() or (
            self.dir / f"{self.name}.events.jsonl"
        ).exists():
            n += 1  # an agent restarted within the same second: never overwrite a record
            self.name = f"{stamp}-{n}"

    @property
    def path(self) -> Path:
        return self.dir / f"{self.name}.csv"

    def _start(self, home: GeoPoint) -> None:
        self.frame = LocalFrame(home)
        self.meta = RecordMeta(
            uav_id=self.uav_id,
            source=self.source,
            origin=home.as_dict(),
            commanded=Commanded(speed_mps=self._speed, waypoints=[]),
            notes=f"recorded by couav agent; t is the vehicle clock ({self.time_source})",
        )
        self.writer = RecordWriter(self.path, COLUMNS, self.meta, flush_s=self.flush_s)
        self._events = open(self.dir / f"{self.name}.events.jsonl", "a", encoding="utf-8")

    def command(self, target: GeoPoint | None, speed: float | None) -> None:
        """The UAV is now commanded to ``target`` (None: no position target, e.g. hold) at
        ``speed``."""
        if speed is not None:
            self._speed = speed
        if target is None:
            self._target = None
            self._commanded_changed()
            return
        if self.frame is None:
            self._pending_target = target
            return
        e, n, u = self.frame.to_enu(target.lat, target.lon, target.alt)
        self._target = (float(e), float(n), float(u))
        self._commanded_changed()
        if self.meta is not None and self.writer is not None:
            self.meta.commanded.waypoints.append([round(v, 3) for v in self._target])
            if self.meta.commanded.speed_mps is None:
                self.meta.commanded.speed_mps = self._speed
            self.writer.update_meta(self.meta)

    def speed(self, speed: float) -> None:
        """The commanded speed changed (the target did not)."""
        self._speed = speed
        self._commanded_changed()

    def _commanded_changed(self) -> None:
        self._commanded.append((self._now_vt, self._target, self._speed))

    def _commanded_at(self, vt: float) -> tuple[tuple[float, float, float] | None, float | None]:
        """The target and speed in effect at vehicle time ``vt``. Rows come in time order, so a
        change is dropped once the next one is in effect."""
        while len(self._commanded) > 1 and (
            self._commanded[1][0] <= vt or len(self._commanded) > 256  # no rows for long: bounded
        ):
            self._commanded.pop(0)
        return self._commanded[0][1], self._commanded[0][2]

    def write(self, tel: Telemetry) -> None:
        if self.writer is None:
            if tel.home is None or tel.vehicle_time_s is None:
                return
            self._start(tel.home)
            if self._pending_target is not None:
                self.command(self._pending_target, None)
                self._pending_target = None
        if tel.vehicle_time_s is not None:
            self._now_vt = tel.vehicle_time_s  # what is commanded from now on (before: -inf)
        if not tel.has_position or tel.vehicle_time_s is None:
            return
        # a row is the position at its own time: at a status tick that comes before the next
        # position message, the clock's now with the last position would stamp where the UAV was
        # a while ago as where it is (at 10x and 1 position per vehicle second, 10 m off), and the
        # writer drops the row whose time did not advance
        vt = tel.stamp_s if tel.stamp_s is not None else tel.vehicle_time_s
        if self._t0 is None:
            self._t0 = vt
            self.meta.extra["vehicle_time_t0_s"] = (
                self._t0
            )  # t = 0 on the autopilot's clock (Status.vt)
            self.writer.update_meta(self.meta)
        target, speed = self._commanded_at(vt)
        tx, ty, tz = target if target is not None else (None, None, None)
        self._rows.append(
            {
                "t": vt - self._t0,
                "lat": tel.lat,
                "lon": tel.lon,
                "alt": tel.alt,
                "vx": tel.vx,
                "vy": tel.vy,
                "vz": tel.vz,
                "voltage": _or_none(tel.battery_v),
                "current": _or_none(tel.battery_a),
                "mode": tel.mode,
                "armed": tel.armed,
                "tx": tx,
                "ty": ty,
                "tz": tz,
                "cmd_speed": speed,
            }
        )
        if time.monotonic() - self._last_batch >= self.flush_s:
            self._write_batch()

    def _write_batch(self) -> None:
        """The rows since the last batch, their ENU positions in one conversion (pymap3d costs as
        much for one point as for a hundred), then flushed whole."""
        self._last_batch = time.monotonic()
        rows, self._rows = self._rows, []
        if not rows or self.writer is None:
            return
        e, n, u = self.frame.to_enu(
            np.array([r["lat"] for r in rows]),
            np.array([r["lon"] for r in rows]),
            np.array([r["alt"] for r in rows]),
        )
        for r, x, y, z in zip(rows, e.tolist(), n.tolist(), u.tolist()):
            r["x"], r["y"], r["z"] = x, y, z
            self.writer.write_row(r)
        self.writer.flush()

    def event(self, record: dict[str, Any]) -> None:
        if self._events is None:
            self.dir.mkdir(parents=True, exist_ok=True)
            self._events = open(self.dir / f"{self.name}.events.jsonl", "a", encoding="utf-8")
        self._events.write(json.dumps(record, default=str) + "\n")
        self._events.flush()

    def close(self) -> None:
        self._write_batch()
        if self.writer is not None:
            self.writer.close()
        if self._events is not None:
            self._events.close()
            self._events = None


def _or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None
