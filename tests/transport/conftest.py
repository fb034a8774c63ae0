"""Fixtures for the transport tests: real Zenoh sessions in child processes on free ports."""

from __future__ import annotations

from pathlib import Path

import pytest

from couav.supervise import Child
from couav.transport.testing import config_json

PEER = str(Path(__file__).with_name("transport_peer.py"))


@pytest.fixture
def spawn():
    """``spawn(role, config, *args)`` starts ``transport_peer.py`` in a child process, stopped at
    teardown."""
    children: list[Child] = []

    def start(role: str, config, *args: str, env: dict[str, str] | None = None) -> Child:
        text = config if isinstance(config, str) else config_json(config)
        child = Child.python(PEER, role, "--config", text, *args, env=env)
        children.append(child)
        return child

    try:
        yield start
    finally:
        for c in children:
            c.stop()
