"""Yesterday's implementation, measured beside today's in the same run.

A bench that replaces an implementation compares against the tree of a named commit instead of a
number written down once: :func:`tree` extracts that commit (``git archive``, cached under
``out/baseline/<commit>``) and :func:`env` gives a subprocess environment in which ``import couav``
and ``import sim`` load it, with the same virtual environment's libraries. Run the baseline in its
own process (both trees are called ``couav``) with :func:`run`, or with ``env=baseline.env()`` and a
working directory outside the repository (Python puts the working directory first on the path).

``BEFORE`` is the last commit before this round of work (2026-12-20): the figures an issue calls
"today's".
"""

from __future__ import annotations

import io
import os
import subprocess
import tarfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BEFORE = "25316fcf3a4042768e4bec664fcd5c37de10bb5d"


def tree(commit: str = BEFORE) -> Path:
    """The source tree at ``commit``, extracted once; raises RuntimeError if git cannot give it."""
    dest = REPO / "out" / "baseline" / commit
    done = dest / ".complete"
    if done.exists():
        return dest
    try:
        data = subprocess.run(
            ["git", "-C", str(REPO), "archive", "--format=tar", commit, "couav", "sim"],
            check=True,
            capture_output=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        detail = getattr(e, "stderr", b"") or b""
        raise RuntimeError(
            f"baseline commit {commit[:12]} is not in this clone: {detail.decode().strip() or e}"
        ) from None
    dest.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(dest, filter="data")
    done.touch()
    return dest


def env(commit: str = BEFORE, base: dict[str, str] | None = None) -> dict[str, str]:
    """A process environment whose ``couav`` and ``sim`` are those of ``commit``."""
    out = dict(os.environ if base is None else base)
    root = str(tree(commit))
    out["PYTHONPATH"] = root + (os.pathsep + out["PYTHONPATH"] if out.get("PYTHONPATH") else "")
    return out


def run(argv: list[str], commit: str = BEFORE, **kw) -> subprocess.CompletedProcess:
    """``subprocess.run(argv)`` with ``commit``'s ``couav``: its environment, in its tree."""
    return subprocess.run(argv, env=env(commit, kw.pop("env", None)), cwd=tree(commit), **kw)
