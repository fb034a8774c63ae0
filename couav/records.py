"""Flight record, version 1 (``shared/specs/flight-record.md``).

One format for every flight couav writes or reads: ``NAME.csv`` (a header, a row
per sample) and, beside it, ``NAME.json`` (metadata). The simulator, the agent's
recorder, the energy models and the diagnosis all use this module, so a flight
moves between them without a converter of its own.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from couav.errors import ValidationError, check_number

VERSION = 1
LOCAL_POSITION = ("x", "y", "z")
GEODETIC_POSITION = ("lat", "lon", "alt")
OPTIONAL_COLUMNS = (
    "vx",
    "vy",
    "vz",
    "voltage",
    "current",
    "power",
    "airspeed",
    "wind_x",
    "wind_y",
    "payload_kg",
    "mode",
    "armed",
    "tx",
    "ty",
    "tz",
    "cmd_speed",
)
# Every column this version defines, in the order a writer puts them.
KNOWN_COLUMNS = ("t",) + LOCAL_POSITION + GEODETIC_POSITION + OPTIONAL_COLUMNS
TEXT_COLUMNS = frozenset({"mode"})
SOURCES = ("sim", "field", "converted")


@dataclass
class Battery:
    cells: int
    capacity_mah: float


@dataclass
class Commanded:
    """What the UAV was asked to fly, in the local frame."""

    speed_mps: float | None = None
    waypoints: list[list[float]] = field(default_factory=list)
    hold_s: list[float] | None = None


@dataclass
class RecordMeta:
    uav_id: str | None = None
    uav_type: str | None = None
    source: str | None = None
    mass_kg: float | None = None
    payload_kg: float | None = None
    battery: Battery | None = None
    origin: dict[str, float] | None = None  # {lat, lon, alt}
    commanded: Commanded | None = None
    notes: str = ""
    version: int = VERSION
    extra: dict = field(default_factory=dict)  # fields this version does not define, kept as read

    def to_json(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k != "extra" and v is not None}
        d.update(self.extra)
        return d

    @classmethod
    def from_json(cls, d: Mapping, where: str = "") -> RecordMeta:
        if not isinstance(d, Mapping):
            raise ValidationError("metadata must be a JSON object", where)
        version = d.get("version", VERSION)
        if version != VERSION:
            raise ValidationError(
                f"flight record version {version!r} is not supported (this reader reads {VERSION})",
                f"{where}version",
            )
        known = {f for f in cls.__dataclass_fields__ if f != "extra"}
        kw = {k: d[k] for k in known if k in d}
        if isinstance(kw.get("battery"), Mapping):
            b = kw["battery"]
            try:
                cells, capacity = int(b["cells"]), b["capacity_mah"]
            except (KeyError, TypeError, ValueError, OverflowError):
                raise ValidationError(
                    "battery needs integer cells and numeric capacity_mah", f"{where}battery"
                ) from None
            kw["battery"] = Battery(cells, check_number(capacity, f"{where}battery.capacity_mah"))
        if isinstance(kw.get("commanded"), Mapping):
            c = kw["commanded"]
            try:
                rows = [list(w) for w in c.get("waypoints", [])]
            except TypeError:
                rows = None
            if rows is None or any(len(w) != 3 for w in rows):
                raise ValidationError(
                    "commanded.waypoints must be a list of [x, y, z] numbers",
                    f"{where}commanded.waypoints",
                )
            wps = [
                [check_number(v, f"{where}commanded.waypoints[{i}][{j}]") for j, v in enumerate(w)]
                for i, w in enumerate(rows)
            ]
            kw["commanded"] = Commanded(c.get("speed_mps"), wps, c.get("hold_s"))
        if kw.get("source") is not None and kw["source"] not in SOURCES:
            raise ValidationError(
                f"source must be one of {SOURCES}, got {kw['source']!r}", f"{where}source"
            )
        meta = cls(**kw)
        meta.extra = {k: v for k, v in d.items() if k not in known}
        return meta


@dataclass
class FlightRecord:
    """Columns as float arrays (``mode`` as an object array), NaN where not measured."""

    columns: dict[str, np.ndarray]
    meta: RecordMeta = field(default_factory=RecordMeta)
    name: str = ""

    def __post_init__(self) -> None:
        self.validate()

    # --- access -------------------------------------------------------------
    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __contains__(self, name: str) -> bool:
        return name in self.columns and (
            name in TEXT_COLUMNS or bool(np.any(np.isfinite(self.columns[name])))
        )

    def __len__(self) -> int:
        return len(self.columns["t"])

    @property
    def t(self) -> np.ndarray:
        return self.columns["t"]

    @property
    def frame(self) -> str:
        """``local`` (x, y, z) or ``geodetic`` (lat, lon, alt)."""
        return "local" if all(c in self.columns for c in LOCAL_POSITION) else "geodetic"

    def local_position(self) -> np.ndarray:
        """Positions as an (n, 3) ENU array, converting from lat/lon/alt via the origin if
        needed."""
        if self.frame == "local":
            return np.column_stack([self.columns[c] for c in LOCAL_POSITION])
        from couav.geo import GeoPoint, LocalFrame

        if self.meta.origin is None:
            lat, lon, alt = (self.columns[c] for c in GEODETIC_POSITION)
            ok = np.isfinite(lat)
            origin = GeoPoint(float(lat[ok][0]), float(lon[ok][0]), float(alt[ok][0]))
        else:
            origin = GeoPoint(**self.meta.origin)
        e, n, u = LocalFrame(origin).to_enu(*(self.columns[c] for c in GEODETIC_POSITION))
        return np.column_stack([e, n, u])

    def power(self) -> np.ndarray:
        """Electrical power, W: the ``power`` column, else voltage x current, else all NaN."""
        if "power" in self:
            return self.columns["power"]
        if "voltage" in self and "current" in self:
            return self.columns["voltage"] * self.columns["current"]
        return np.full(len(self), np.nan)

    def slice(self, mask: np.ndarray) -> FlightRecord:
        return FlightRecord({k: v[mask] for k, v in self.columns.items()}, self.meta, self.name)

    # --- rules --------------------------------------------------------------
    def validate(self) -> None:
        where = f"{self.name}: " if self.name else ""
        if "t" not in self.columns:
            raise ValidationError(f"{where}a flight record needs a 't' column", "t")
        if not (
            all(c in self.columns for c in LOCAL_POSITION)
            or all(c in self.columns for c in GEODETIC_POSITION)
        ):
            raise ValidationError(
                f"{where}a flight record needs a position: columns x, y, z or lat, lon, alt",
                "position",
            )
        t = self.columns["t"]
        n = len(t)
        for k, v in self.columns.items():
            if len(v) != n:
                raise ValidationError(f"{where}column {k!r} has {len(v)} rows, 't' has {n}", k)
        if not np.all(np.isfinite(t)):
            raise ValidationError(f"{where}'t' must be a number in every row", "t")
        if n > 1 and not np.all(np.diff(t) > 0):
            i = int(np.argmax(~(np.diff(t) > 0))) + 1
            raise ValidationError(
                f"{where}'t' must be strictly increasing (row {i + 1}: {t[i]} after {t[i - 1]})",
                "t",
            )


# --- reading -----------------------------------------------------------------


def _float_or_nan(s: str) -> float:
    return float(s) if s.strip() != "" else math.nan


def _column_cells(csv_path: Path, name: str, col, lines: list[int]) -> np.ndarray:
    """One numeric column cell by cell (empty cells are NaN), naming the first cell that is not
    a number."""
    out = np.empty(len(col))
    for k, cell in enumerate(col):
        try:
            out[k] = _float_or_nan(cell)
        except ValueError:
            raise ValidationError(
                f"{csv_path}:{lines[k]}: column {name!r} is not a number: {cell!r}", name
            ) from None
    return out


def _numeric_fast(body: str, header: list[str], wanted) -> dict | None:
    """Every wanted column at once by numpy's C parser, when the rows are all whole and every
    wanted cell is a number (a record as couav writes it); None otherwise."""
    if not wanted or not body.strip() or '"' in body:
        return None
    rows = body.count("\n") - body.count("\n\n")
    if body.count(",") != (len(header) - 1) * rows:  # a short, long or quoted row: by rows
        return None
    numeric = [(i, h) for i, h in wanted if h not in TEXT_COLUMNS]
    out = {}
    if numeric:
        try:
            a = np.loadtxt(
                io.StringIO(body),
                delimiter=",",
                comments=None,
                ndmin=2,
                usecols=[i for i, _ in numeric],
                dtype=float,
            )
        except ValueError:
            return None
        if a.shape != (rows, len(numeric)):
            return None
        out = {h: a[:, k].copy() for k, (_, h) in enumerate(numeric)}
    text = [(i, h) for i, h in wanted if h in TEXT_COLUMNS]
    if text:  # unquoted cells (checked above): a line's split is its cells
        cells = [line.split(",") for line in body.splitlines() if line]
        for i, h in text:
            out[h] = np.array([c[i] for c in cells], dtype=object)
    return {h: out[h] for _, h in wanted}


def _columns_by_row(csv_path: Path, body: str, header: list[str], wanted) -> dict:
    reader = csv.reader(io.StringIO(body))
    rows, lines = [], []
    for row in reader:
        if not row:
            continue
        if len(row) < len(header):
            # A writer flushes whole rows only; a short row can only be a torn final line.
            break
        rows.append(row)
        lines.append(reader.line_num + 1)
    cells = list(zip(*rows)) if rows else [()] * len(header)
    columns = {}
    for i, h in wanted:
        col = cells[i]
        if h in TEXT_COLUMNS:
            columns[h] = np.array(col, dtype=object)
            continue
        try:
            columns[h] = np.fromiter(map(float, col), float, len(col))
        except ValueError:
            columns[h] = _column_cells(csv_path, h, col, lines)
    return columns


def read_record(path: str | os.PathLike) -> FlightRecord:
    """Read ``NAME.csv`` and, when present, ``NAME.json``. Unknown columns are ignored."""
    path = Path(path)
    csv_path = path if path.suffix == ".csv" else path.with_suffix(".csv")
    json_path = csv_path.with_suffix(".json")
    try:
        text = csv_path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValidationError(f"no such flight record: {csv_path}") from None
    except UnicodeDecodeError:
        raise ValidationError(f"{csv_path} is not a UTF-8 CSV flight record") from None
    if text and not text.endswith("\n"):
        text = text[
            : text.rfind("\n") + 1
        ]  # a torn final line (writer killed mid-write) is dropped
    head, _, body = text.partition("\n")
    header = [h.strip() for h in next(csv.reader([head]), [])]
    if not header:
        raise ValidationError(f"{csv_path} is empty: a flight record needs a header line")
    wanted = [(i, h) for i, h in enumerate(header) if h in KNOWN_COLUMNS]
    columns = _numeric_fast(body, header, wanted)
    if columns is None:
        columns = _columns_by_row(csv_path, body, header, wanted)
    meta = RecordMeta()
    if json_path.exists():
        try:
            meta = RecordMeta.from_json(json.loads(json_path.read_text(encoding="utf-8")))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValidationError(f"{json_path} is not valid UTF-8 JSON: {e}") from None
    return FlightRecord(columns, meta, csv_path.stem)


# --- writing -----------------------------------------------------------------


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, str):
        return v
    if isinstance(v, bool):
        return "1" if v else "0"
    f = float(v)
    return "" if math.isnan(f) else repr(round(f, 9))


def write_meta(path: str | os.PathLike, meta: RecordMeta) -> None:
    p = Path(path).with_suffix(".json")
    tmp = p.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta.to_json(), indent=2), encoding="utf-8")
    os.replace(tmp, p)


def write_record(path: str | os.PathLike, record: FlightRecord) -> Path:
    """Write a whole record at once (``path`` with or without ``.csv``)."""
    names = [c for c in KNOWN_COLUMNS if c in record.columns]
    csv_path = Path(path).with_suffix(".csv")
    with RecordWriter(csv_path, names, record.meta) as w:
        w.write_rows(record.columns)
    return csv_path


class RecordWriter:
    """Streams rows to ``NAME.csv``; whole rows only, flushed at least every ``flush_s``.

    A process killed at any moment leaves a valid record up to its last flushed row (the
    kernel has it); the rows reach the disk (fsync) every ``sync_s``, so that a power loss
    costs at most that much. An fsync per flush would be most of a recording process's
    system time.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        columns: Iterable[str],
        meta: RecordMeta | None = None,
        flush_s: float = 0.5,
        sync_s: float = 5.0,
    ) -> None:
        self.columns = list(columns)
        unknown = [c for c in self.columns if c not in KNOWN_COLUMNS]
        if unknown:
            raise ValidationError(f"flight record v1 has no column {unknown[0]!r}", unknown[0])
        if "t" not in self.columns or not (
            set(LOCAL_POSITION) <= set(self.columns) or set(GEODETIC_POSITION) <= set(self.columns)
        ):
            raise ValidationError(
                "a flight record needs 't' and a position (x, y, z or lat, lon, alt)"
            )
        self.path = Path(path).with_suffix(".csv")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.meta = meta
        if meta is not None:
            write_meta(self.path, meta)
        self._f = open(self.path, "w", encoding="utf-8", newline="")
        self._f.write(",".join(self.columns) + "\n")
        self._f.flush()
        self._buf: list[str] = []
        self._flush_s = flush_s
        self._sync_s = sync_s
        self._last_flush = self._last_sync = time.monotonic()
        self._last_t = -math.inf
        self.rows = 0

    def write_row(self, row: Mapping[str, object]) -> None:
        t = float(row["t"])
        if not t > self._last_t:
            return  # 't' is strictly increasing: a sample at the same vehicle time adds nothing
        self._last_t = t
        self._buf.append(",".join(_cell(row.get(c)) for c in self.columns) + "\n")
        self.rows += 1
        if time.monotonic() - self._last_flush >= self._flush_s:
            self.flush()

    def write_rows(self, columns: Mapping[str, np.ndarray]) -> None:
        """Many rows at once, column by column (``columns[name]``: one value per row; a column
        missing is empty): the rows :meth:`write_row` would write one by one, in the same text,
        a whole block per flush."""
        t = np.asarray(columns["t"], float)
        if not len(t):
            return
        before = np.fmax.accumulate(np.concatenate([[self._last_t], t[:-1]]))
        keep = t > before  # strictly increasing, as write_row keeps them
        if not keep.any():
            return
        self._last_t = float(np.fmax(self._last_t, np.nanmax(t[keep])))
        from couav.record_text import render  # numba: not for a process that streams rows

        self._buf.append(
            render(
                [np.asarray(columns[c])[keep] if c in columns else None for c in self.columns],
                _cell,
            )
        )
        self.rows += int(keep.sum())
        self.flush()

    def flush(self, sync: bool = False) -> None:
        now = time.monotonic()
        if self._buf and not self._f.closed:
            self._f.write("".join(self._buf))  # whole lines only
            self._buf.clear()
            self._f.flush()
            if sync or now - self._last_sync >= self._sync_s:
                os.fsync(self._f.fileno())
                self._last_sync = now
        self._last_flush = now

    def update_meta(self, meta: RecordMeta) -> None:
        self.meta = meta
        write_meta(self.path, meta)

    def close(self) -> None:
        if not self._f.closed:
            self.flush(sync=True)
            self._f.close()

    def __enter__(self) -> RecordWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
