"""Tile sources: a folder, an MBTiles file (rows from the south), an online template; bad ones
named. The HTTP path and the page drawing them: test_monitor_display.py."""

from __future__ import annotations

import sqlite3

import pytest

from couav.errors import ValidationError
from couav.monitor.tiles import LOCAL_URL, Tiles, content_type
from tests.monitor.conftest import solid_png


def test_a_folder_and_an_mbtiles_file_give_the_same_tiles(tmp_path):
    red, blue = solid_png((255, 0, 0), 8), solid_png((0, 0, 255), 8)
    (tmp_path / "t" / "3" / "2").mkdir(parents=True)
    (tmp_path / "t" / "3" / "2" / "1.png").write_bytes(red)
    (tmp_path / "t" / "3" / "2" / "6.jpg").write_bytes(blue)
    folder = Tiles.from_arg(str(tmp_path / "t"))
    assert folder.url == LOCAL_URL
    assert folder.get(3, 2, 1) == red and folder.get(3, 2, 6) == blue
    assert folder.get(3, 2, 2) is None and folder.get(3, 9, 1) is None  # x beyond 2**3
    db = tmp_path / "t.mbtiles"
    with sqlite3.connect(db) as c:
        c.execute("CREATE TABLE tiles (zoom_level, tile_column, tile_row, tile_data BLOB)")
        # MBTiles numbers rows from the south: XYZ row 1 at zoom 3 is row 8 - 1 - 1 = 6
        c.execute("INSERT INTO tiles VALUES (3, 2, 6, ?)", (red,))
    mb = Tiles.from_arg(str(db))
    assert mb.get(3, 2, 1) == red and mb.get(3, 2, 6) is None
    assert content_type(red) == "image/png"


def test_an_online_source_and_bad_sources():
    online = Tiles.from_arg("https://tiles.example/{z}/{x}/{y}.png")
    assert online.url == "https://tiles.example/{z}/{x}/{y}.png" and online.store is None
    assert Tiles.from_arg(None).url is None
    for bad in ("https://tiles.example/no-placeholders.png", "javascript:alert(1)", "/nowhere"):
        with pytest.raises(ValidationError):
            Tiles.from_arg(bad)


def test_a_file_that_is_not_mbtiles_is_named(tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("not a database")
    with pytest.raises(ValidationError, match="not an MBTiles file"):
        Tiles.from_arg(str(f))
