"""Measured flights from any log couav reads, as flight records.

``read_flights(path)`` returns one :class:`~couav.records.FlightRecord` per arming cycle
that flew; ``read_flight(path)`` the main one. Formats are recognised by content, not
by file name: flight records (``.csv`` + ``.json``), ArduPilot DataFlash text and binary,
MAVLink telemetry logs and PX4 ULog. Gaps, extra arming cycles and missing message types
give a :class:`LogWarning`, not an error; a file that is no flight log is refused.
"""

from __future__ import annotations

from pathlib import Path

from couav.errors import ValidationError
from couav.records import FlightRecord, read_record

from .common import LogWarning, assemble, warn

__all__ = ["LogWarning", "read_flight", "read_flights", "log_format"]

ULOG_MAGIC = b"ULog\x01\x12\x35"
MIN_FLIGHT_S = 2.0


def log_format(path: str | Path) -> str:
    """``record``, ``dataflash-text``, ``dataflash-bin``, ``tlog`` or ``ulog``; ValidationError
    otherwise."""
    from .dataflash import is_dataflash_binary, is_dataflash_text
    from .tlog import is_tlog

    p = Path(path)
    if not p.exists():
        raise ValidationError(f"no such file: {p}")
    if p.is_dir():
        raise ValidationError(f"{p} is a directory, not a flight log")
    with open(p, "rb") as f:
        head = f.read(4096)
    if not head:
        raise ValidationError(f"{p} is empty: not a flight log")
    if head.startswith(ULOG_MAGIC):
        return "ulog"
    if is_dataflash_binary(head):
        return "dataflash-bin"
    if is_dataflash_text(head):
        return "dataflash-text"
    if is_tlog(head):
        return "tlog"
    first = head.split(b"\n", 1)[0].decode("utf-8", "replace")
    if p.suffix == ".csv" or ("t," in first and ("x" in first or "lat" in first)):
        return "record"
    raise ValidationError(
        f"{p} is not a flight log couav reads (flight record CSV, ArduPilot DataFlash "
        ".log/.bin, MAVLink .tlog or PX4 .ulg): its content matches none of them"
    )


def read_flights(path: str | Path) -> list[FlightRecord]:
    """Every arming cycle of a log that flew, each as a record (a record file gives itself)."""
    kind = log_format(path)
    p = Path(path)
    if kind == "record":
        return [read_record(p)]
    try:
        return _read_log(p, kind)
    except (KeyError, AttributeError, IndexError, TypeError) as e:
        # a format definition (FMT, ULog format) damaged or missing a field the reader needs
        raise ValidationError(
            f"{p.name}: damaged {kind} log: a message lacks a field the reader needs "
            f"({type(e).__name__}: {e})"
        ) from None


def _read_log(p: Path, kind: str) -> list[FlightRecord]:
    if kind.startswith("dataflash"):
        from .dataflash import localise, read_dataflash

        parts, cycles = read_dataflash(p)
        return _per_cycle(parts, cycles, localise)
    if kind == "tlog":
        from .tlog import read_tlog

        parts, cycles = read_tlog(p)
        return _per_cycle(parts, cycles, None)
    from .ulog import read_ulog

    parts, cycles = read_ulog(p)
    return _per_cycle(parts, cycles, None)


def read_flight(path: str | Path) -> FlightRecord:
    """The longest flight in a log; other arming cycles are named in a warning."""
    flights = read_flights(path)
    if len(flights) > 1:
        longest = max(flights, key=lambda r: r.t[-1])
        others = [f"{r.name} ({r.t[-1]:.0f} s)" for r in flights if r is not longest]
        warn(
            f"{Path(path).name}: {len(flights)} flights in the log; taking {longest.name} "
            f"({longest.t[-1]:.0f} s), leaving out {', '.join(others)} (read_flights returns all)"
        )
        return longest
    return flights[0]


def _per_cycle(parts, cycles, localise) -> list[FlightRecord]:
    name = parts.source_name
    records = []
    skipped = []
    for i, (t0, t1) in enumerate(cycles):
        if t1 - t0 < MIN_FLIGHT_S:
            skipped.append(f"t={t0:.1f} s ({t1 - t0:.2f} s)")
            continue
        if localise is not None:
            localise(parts, t0)
        pos = parts.position_geo.window(t0, t1) if parts.position_geo else parts.position_geo
        if len(pos.t) < 2:
            skipped.append(f"t={t0:.1f} s (no position fixes)")
            continue
        import copy

        p = copy.copy(parts)
        p.meta = copy.deepcopy(parts.meta)
        p.source_name = f"{Path(name).stem}" + (f"#{i + 1}" if len(cycles) > 1 else "")
        rec = assemble(p, t0, t1)
        rec.meta.extra.setdefault("log", {}).update(
            {
                "file": name,
                "cycle": i + 1,
                "cycles": len(cycles),
                "t_armed_s": t0,
                "t_disarmed_s": t1,
            }
        )
        records.append(rec)
    if skipped:
        warn(
            f"{name}: {len(skipped)} arming cycle(s) too short to be a flight, left out: "
            f"{', '.join(skipped)}"
        )
    if not records:
        raise ValidationError(
            f"{name}: no arming cycle in the log has a flight (positions over more than "
            f"{MIN_FLIGHT_S:.0f} s)"
        )
    return records
