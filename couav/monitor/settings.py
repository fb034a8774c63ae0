"""The monitor's own table of the deployment file (a light module: the CLI reads it before
importing the server).

```toml
[monitor]
secret = "..."          # the commanding secret (default: a fresh one per run, printed in the URL)
secret_file = "gs.key"  # or read it from a file (relative to the deployment file)
tiles = "tiles/"        # a tile folder, an .mbtiles file or an http(s) {z}/{x}/{y} template
```
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from couav.errors import Problem, ValidationError

KEYS = ("secret", "secret_file", "tiles")
SECRET_MIN_LEN = 16


def check_secret(secret: object, path: str = "monitor.secret") -> str:
    if not isinstance(secret, str) or len(secret) < SECRET_MIN_LEN or not secret.isprintable():
        raise ValidationError(
            f"must be a printable string of at least {SECRET_MIN_LEN} characters", path=path
        )
    if any(c in secret for c in " &#?/%"):
        raise ValidationError("must not contain spaces or any of & # ? / %", path=path)
    return secret


@dataclass(frozen=True)
class MonitorSettings:
    secret: str | None = None
    tiles: str | None = None


def settings_from_file(path: str | os.PathLike | None) -> MonitorSettings:
    """The ``[monitor]`` table of a deployment file (every problem named), or the defaults."""
    if path is None:
        return MonitorSettings()
    from couav.transport.deployment import load_deployment

    doc = load_deployment(path)
    table = doc.get("monitor", {})
    if not isinstance(table, dict):
        raise ValidationError("must be a table", path="monitor")
    problems = [
        Problem(f"monitor.{k}", f"unknown key (known: {', '.join(KEYS)})")
        for k in table
        if k not in KEYS
    ]
    secret = table.get("secret")
    if "secret_file" in table:
        if secret is not None:
            problems.append(Problem("monitor.secret_file", "give secret or secret_file, not both"))
        f = Path(path).resolve().parent / str(table["secret_file"])
        try:
            secret = f.read_text("utf-8").strip()
        except OSError as e:
            problems.append(Problem("monitor.secret_file", f"cannot read {f}: {e.strerror or e}"))
    if secret is not None:
        try:
            check_secret(secret, "monitor.secret")
        except ValidationError as e:
            problems += e.problems
    tiles = table.get("tiles")
    if tiles is not None and not isinstance(tiles, str):
        problems.append(Problem("monitor.tiles", "must be a folder, a file or a URL"))
    elif isinstance(tiles, str) and not tiles.startswith(("http://", "https://")):
        tiles = str(Path(path).resolve().parent / tiles)
    if problems:
        raise ValidationError(problems)
    return MonitorSettings(secret=secret, tiles=tiles)
