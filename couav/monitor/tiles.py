"""Map tiles under the grid: a local folder or MBTiles file served by the monitor, or an online
XYZ source the operator names.

The field has no internet, so the monitor itself serves ``/tiles/{z}/{x}/{y}.png`` from

- a folder of ``{z}/{x}/{y}.png`` (or ``.jpg``, ``.jpeg``, ``.webp``) files, as tile downloaders
  write them, or
- an MBTiles file (SQLite, https://github.com/mapbox/mbtiles-spec: rows numbered from the south,
  TMS), read with the standard library's ``sqlite3``.

An ``http(s)://.../{z}/{x}/{y}...`` template is an online source: the page fetches it directly
(no Referer, so the page's token never leaves). With none, the page draws its metric grid.
"""

from __future__ import annotations

import re
import sqlite3
import threading
from dataclasses import dataclass
from pathlib import Path

from couav.errors import ValidationError

LOCAL_URL = "/tiles/{z}/{x}/{y}.png"
ONLINE = re.compile(r"^https?://[^\s\"'<>]+$")
MAX_ZOOM = 24
_EXTS = (".png", ".jpg", ".jpeg", ".webp")
_TYPES = {b"\x89PNG": "image/png", b"\xff\xd8\xff": "image/jpeg", b"RIFF": "image/webp"}


def content_type(data: bytes) -> str:
    for magic, kind in _TYPES.items():
        if data.startswith(magic):
            return kind
    return "application/octet-stream"


def check_online(url: object, path: str = "tiles") -> str:
    if (
        not isinstance(url, str)
        or len(url) > 500
        or not ONLINE.match(url)
        or not all(k in url for k in ("{z}", "{x}", "{y}"))
    ):
        raise ValidationError("must be an http(s) URL with {z}, {x} and {y}", path=path)
    return url


class TileFolder:
    """``root/{z}/{x}/{y}.png`` (or another image extension)."""

    def __init__(self, root: Path) -> None:
        self.root = root.resolve()

    def get(self, z: int, x: int, y: int) -> bytes | None:
        for ext in _EXTS:
            f = self.root / str(z) / str(x) / f"{y}{ext}"
            if f.is_file():
                return f.read_bytes()
        return None

    def describe(self) -> str:
        return f"tile folder {self.root}"


class MBTiles:
    """An MBTiles file, opened read-only; one connection per thread (sqlite3's rule)."""

    def __init__(self, path: Path) -> None:
        self.path = path.resolve()
        self._local = threading.local()
        try:
            self._db().execute("SELECT zoom_level FROM tiles LIMIT 1").fetchall()
        except sqlite3.Error as e:
            raise ValidationError(f"{path} is not an MBTiles file: {e}", path="tiles") from None

    def _db(self) -> sqlite3.Connection:
        db = getattr(self._local, "db", None)
        if db is None:
            db = self._local.db = sqlite3.connect(
                f"file:{self.path}?mode=ro", uri=True, check_same_thread=False
            )
        return db

    def get(self, z: int, x: int, y: int) -> bytes | None:
        row = (
            self._db()
            .execute(
                "SELECT tile_data FROM tiles WHERE zoom_level=? AND tile_column=? AND tile_row=?",
                (z, x, (1 << z) - 1 - y),
            )
            .fetchone()
        )
        return bytes(row[0]) if row else None

    def describe(self) -> str:
        return f"MBTiles {self.path}"


TileStore = TileFolder | MBTiles


@dataclass(frozen=True)
class Tiles:
    """Where the page's tiles come from: ``store`` (served at :data:`LOCAL_URL`) or ``url``."""

    store: TileStore | None = None
    url: str | None = None

    @classmethod
    def from_arg(cls, value: str | None) -> Tiles:
        """``--tiles``: a folder, an ``.mbtiles`` file or an online ``{z}/{x}/{y}`` template."""
        if not value:
            return cls()
        if value.startswith(("http://", "https://")):
            return cls(url=check_online(value))
        p = Path(value).expanduser()
        if p.is_dir():
            return cls(store=TileFolder(p), url=LOCAL_URL)
        if p.is_file():
            return cls(store=MBTiles(p), url=LOCAL_URL)
        raise ValidationError(
            f"{value}: no such folder or MBTiles file (or give an http(s) {{z}}/{{x}}/{{y}} URL)",
            path="tiles",
        )

    def get(self, z: int, x: int, y: int) -> bytes | None:
        if self.store is None or not (
            0 <= z <= MAX_ZOOM and 0 <= x < (1 << z) and 0 <= y < (1 << z)
        ):
            return None
        return self.store.get(z, x, y)
