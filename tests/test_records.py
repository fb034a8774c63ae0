"""Flight record v1: round trip, the spec's rules, and records cut off by a crash."""

import json
import math

import numpy as np
import pytest

from couav.errors import ValidationError
from couav.records import (
    Commanded,
    FlightRecord,
    RecordMeta,
    RecordWriter,
    read_record,
    write_record,
)


def _record(n=5):
    t = np.arange(n, dtype=float) * 0.1
    cols = {
        "t": t,
        "x": t * 2,
        "y": -t,
        "z": np.full(n, 10.0),
        "voltage": np.full(n, 12.0),
        "current": np.full(n, 10.0),
        "mode": np.array(["HOLD"] * n, dtype=object),
    }
    meta = RecordMeta(
        uav_id="u1",
        uav_type="quad-3s",
        source="sim",
        mass_kg=1.5,
        commanded=Commanded(4.0, [[0, 0, 10], [10, 0, 10]]),
        origin={"lat": 31.9, "lon": 118.8, "alt": 10},
    )
    return FlightRecord(cols, meta, "r")


def test_round_trip(tmp_path):
    rec = _record()
    write_record(tmp_path / "f", rec)
    back = read_record(tmp_path / "f.csv")
    assert np.allclose(back["x"], rec["x"]) and list(back["mode"]) == ["HOLD"] * 5
    assert back.meta.uav_id == "u1" and back.meta.commanded.waypoints[1] == [10.0, 0.0, 10.0]
    assert np.allclose(back.power(), 120.0)


def test_csv_without_json_and_unknown_columns(tmp_path):
    (tmp_path / "a.csv").write_text(
        "t,lat,lon,alt,foo,voltage\n0,31.9,118.8,10,zz,\n1,31.9001,118.8,10,zz,11.9\n"
    )
    rec = read_record(tmp_path / "a.csv")
    assert rec.meta.uav_id is None and "foo" not in rec.columns
    assert math.isnan(rec["voltage"][0]) and rec["voltage"][1] == 11.9
    pos = rec.local_position()
    assert pos[0] == pytest.approx([0, 0, 0], abs=1e-6) and pos[1][1] == pytest.approx(
        11.1, abs=0.1
    )


@pytest.mark.parametrize(
    "text,what",
    [
        ("t,x,y\n0,1,2\n", "position"),
        ("x,y,z\n0,1,2\n", "'t'"),
        ("t,x,y,z\n0,0,0,0\n0,1,1,1\n", "strictly increasing"),
        ("t,x,y,z\n0,a,0,0\n", "not a number"),
        ("", "empty"),
    ],
)
def test_bad_records_are_refused_with_the_reason(tmp_path, text, what):
    (tmp_path / "b.csv").write_text(text)
    with pytest.raises(ValidationError, match=what):
        read_record(tmp_path / "b.csv")


def test_a_bad_cell_is_named_with_its_line(tmp_path):
    # whole numeric columns are parsed at once; a bad cell still names its line and column
    rows = "".join(f"{k},{k},0,0\n" for k in range(50))
    (tmp_path / "b.csv").write_text("t,x,y,z\n" + rows + "50,1,zz,0\n\n51,1,1,1\n")
    with pytest.raises(ValidationError, match=r"b.csv:52: column 'y' is not a number: 'zz'"):
        read_record(tmp_path / "b.csv")
    (tmp_path / "e.csv").write_text("t,x,y,z,mode\n0,1,,0,HOLD\n1,1,2,0,AUTO\n")
    r = read_record(tmp_path / "e.csv")
    assert np.isnan(r["y"][0]) and r["y"][1] == 2.0 and list(r["mode"]) == ["HOLD", "AUTO"]


def test_other_version_is_refused(tmp_path):
    write_record(tmp_path / "v", _record())
    (tmp_path / "v.json").write_text(json.dumps({"version": 2}))
    with pytest.raises(ValidationError, match="version 2"):
        read_record(tmp_path / "v.csv")


@pytest.mark.parametrize(
    "meta, path, words",
    [
        (
            {"battery": {"cells": 3, "capacity_mah": "big"}},
            "battery.capacity_mah",
            "must be a number, got string 'big'",
        ),
        (
            {"battery": {"cells": 3, "capacity_mah": True}},
            "battery.capacity_mah",
            "must be a number, got boolean True",
        ),
        (
            {"commanded": {"waypoints": [[0, 0, 5], [1, math.inf, 5]]}},
            "commanded.waypoints[1][1]",
            "must be a finite number, got inf",
        ),
    ],
)
def test_bad_metadata_numbers_name_the_field(meta, path, words):
    with pytest.raises(ValidationError) as e:
        RecordMeta.from_json(meta)
    assert e.value.path == path and words in str(e.value)


def test_torn_last_line_is_dropped(tmp_path):
    with RecordWriter(tmp_path / "w", ["t", "x", "y", "z"]) as w:
        for i in range(10):
            w.write_row({"t": i, "x": i, "y": 0, "z": 1})
    p = tmp_path / "w.csv"
    p.write_text(p.read_text() + "10,10.5")  # what a kill mid-write leaves
    rec = read_record(p)
    assert len(rec) == 10 and rec.t[-1] == 9


def test_block_of_rows_is_the_text_of_row_by_row(tmp_path):
    # write_record writes a block at a time (compiled); a reader must see the same bytes that
    # write_row writes cell by cell: repr of round(v, 9), the exponent form under 1e-4, -0.0,
    # empty NaN, Python's own spelling at or above 1e6 and at a 9th-decimal tie
    rng = np.random.default_rng(7)
    n = 3000
    odd = [np.nan, np.inf, -0.0, 0.0, 1e-12, -3e-10, 2.5e-9, 1e-4, 9.99999e-5, -1.2345e-6]
    odd += [999999.999999999, 1e6, -1.5e7, 1e16, 1 / 1024, 0.0009765625, 123.4567895]
    cols = {
        "t": np.concatenate([[0.0, 0.0, -1.0], np.arange(n - 3) * 0.2 + 0.1]),  # not increasing
        "x": rng.normal(0, 300, n),
        "y": np.resize(np.array(odd), n),
        "z": rng.normal(0, 1e-5, n),
        "vx": np.round(rng.uniform(-5, 5, n), 9) + 5e-10,
        "voltage": np.arange(n) / 1024.0,
        "mode": np.resize(np.array(["HOLD", "MISSION", None], dtype=object), n),
        "armed": (np.arange(n) % 2).astype(bool),
    }
    names = ["t", "x", "y", "z", "vx", "vy", "voltage", "mode", "armed"]  # vy: no such column
    with RecordWriter(tmp_path / "rows", names) as w:
        for i in range(n):
            w.write_row({c: v[i] for c, v in cols.items()})
    with RecordWriter(tmp_path / "block", names) as w:
        w.write_rows({c: v[: n // 2] for c, v in cols.items()})
        w.write_rows({c: v[n // 2 :] for c, v in cols.items()})
        assert w.rows == n - 2
    rows, block = ((tmp_path / f"{s}.csv").read_text() for s in ("rows", "block"))
    assert block == rows
    for cell in (",-0.0,", ",0.0001,", ",-1.234e-06,", ",1e+16,", ",0.000976562,"):
        assert cell in block  # the odd cells are there, rounded to 9 decimals
