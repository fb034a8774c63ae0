"""What the mesh tests share: whether namespaces can be made here, and what a run left behind."""

from __future__ import annotations

import os
import secrets
import time

import pytest

from couav.mesh import Mesh, MeshError, Topology
from couav.mesh import net as mesh_net


def can_make_namespaces() -> str | None:
    """None when a mesh can be made here, else why not (the skip reason)."""
    if not mesh_net.has_capabilities():
        return "network namespaces need root (CAP_SYS_ADMIN and CAP_NET_ADMIN)"
    try:
        with Mesh.up(Topology.build("line", 1), run=f"probe{os.getpid() % 10**6}"):
            pass
    except MeshError as e:
        return f"network namespaces cannot be made here: {e}"
    return None


_WHY_NOT = can_make_namespaces()
needs_namespaces = pytest.mark.skipif(_WHY_NOT is not None, reason=_WHY_NOT or "")


def new_run(tag: str) -> str:
    return f"{tag}{secrets.token_hex(2)}"


def left_behind(run: str) -> list[str]:
    """Every namespace of ``run`` that still exists (a veth or bridge cannot outlive its
    namespace: deleting a namespace deletes its interfaces and the peers of its veths)."""
    return [ns for ns in mesh_net.namespaces() if ns.startswith(f"couav-{run}-")]


def until(predicate, timeout: float, step: float = 0.1):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = predicate()
        if got:
            return got
        time.sleep(step)
    return predicate()
