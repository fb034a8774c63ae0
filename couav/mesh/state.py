"""What a mesh made, written down before it is made, so that nothing outlives a crash.

Each mesh (a *run*) has a state file ``<dir>/<run>.json`` (``/run/couav-mesh`` by default, a
tmpfs that a reboot empties, as it empties namespaces) naming its owner process, its
namespaces, its links and which of them are cut. The file is written *before* the first
namespace is added, so a crash at any point leaves a file that lists everything there may be.
A mesh whose owner is gone (its pid is dead, or reused by another process: the start time
differs) is a leftover; :func:`sweep` removes leftovers, and every ``up`` sweeps first. Every
change is made under one lock (``flock`` on ``<dir>/lock``), so ``couav mesh cut`` in one
terminal and ``couav mesh up`` in another never interleave.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

from couav.mesh import net

STATE_DIR_ENV = "COUAV_MESH_STATE"
DEFAULT_STATE_DIR = Path("/run/couav-mesh")
NS_PREFIX = "couav-"
RUN_PATTERN = re.compile(r"[a-z0-9]{1,12}")
_NS_NAME = re.compile(rf"{NS_PREFIX}({RUN_PATTERN.pattern})-(gs|uav\d+)")


def state_dir(path: str | os.PathLike | None = None) -> Path:
    return Path(path or os.environ.get(STATE_DIR_ENV) or DEFAULT_STATE_DIR)


def namespace(run: str, host: str) -> str:
    return f"{NS_PREFIX}{run}-{host}"


def process_start(pid: int) -> int | None:
    """The process's start time (clock ticks since boot), or None if it does not exist."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


@dataclass
class MeshState:
    """The state file's content: enough to change or remove the mesh from any process."""

    run: str
    kind: str
    hosts: list[str]
    links: list[list[str]]
    rate_bits: int | None = None
    down: list[list[str]] = field(default_factory=list)
    isolated: list[str] = field(default_factory=list)
    owner_pid: int = 0
    owner_start: int | None = None
    made: bool = False  # every namespace and link is in place
    created: float = 0.0

    def owner_alive(self) -> bool:
        return self.owner_pid > 0 and process_start(self.owner_pid) == self.owner_start

    def namespaces(self) -> list[str]:
        return [namespace(self.run, h) for h in self.hosts]


def path_of(run: str, directory: Path) -> Path:
    return directory / f"{run}.json"


def write(st: MeshState, directory: Path) -> None:
    directory.mkdir(mode=0o755, parents=True, exist_ok=True)
    p = path_of(st.run, directory)
    tmp = p.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(asdict(st), indent=1))
    os.replace(tmp, p)


def read(run: str, directory: Path) -> MeshState | None:
    try:
        doc = json.loads(path_of(run, directory).read_text())
        return MeshState(**doc)
    except FileNotFoundError:
        return None
    except (ValueError, TypeError) as e:
        raise net.MeshError(f"{path_of(run, directory)} is not a mesh state file: {e}") from None


def runs(directory: Path) -> list[str]:
    if not directory.is_dir():
        return []
    return sorted(p.stem for p in directory.glob("*.json") if RUN_PATTERN.fullmatch(p.stem))


@contextmanager
def locked(directory: Path) -> Iterator[None]:
    directory.mkdir(mode=0o755, parents=True, exist_ok=True)
    with open(directory / "lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def remove(st: MeshState, directory: Path) -> list[str]:
    """Stop what runs in the mesh's namespaces, delete them (their veths and bridges go with
    them) and the state file; returns the namespaces deleted. Call under :func:`locked`."""
    present = set(net.namespaces())
    gone = [ns for ns in st.namespaces() if ns in present]
    for ns in gone:
        net.stop_processes(ns)
    net.batch(None, (f"netns del {ns}" for ns in gone))
    for p in (path_of(st.run, directory), directory / f"{st.run}.toml"):
        p.unlink(missing_ok=True)
    return gone


def sweep(directory: Path) -> list[str]:
    """Remove every leftover mesh: a state file whose owner is gone, and a namespace named like
    a mesh's (``couav-<run>-<host>``) whose run has no state file. Returns what was removed.
    Call under :func:`locked`."""
    removed: list[str] = []
    live: set[str] = set()
    for run in runs(directory):
        st = read(run, directory)
        if st is None:
            continue
        if st.owner_alive():
            live.add(run)
        else:
            removed += remove(st, directory)
    orphans = [
        ns
        for ns in net.namespaces()
        if (m := _NS_NAME.fullmatch(ns))
        and m.group(1) not in live
        and path_of(m.group(1), directory).exists() is False
    ]
    for ns in orphans:
        net.stop_processes(ns)
    net.batch(None, (f"netns del {ns}" for ns in orphans))
    return removed + orphans
