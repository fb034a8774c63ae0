"""Fixtures for the reliability tests: a secured deployment (certificates by scripts/make-certs.sh)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from couav.transport.config import free_port
from couav.transport.testing import Child

ROOT = Path(__file__).resolve().parents[2]
PEER = str(Path(__file__).with_name("secure_peer.py"))
NAMES = ("router", "gs", "mission", "uav1", "uav2", "uav3")


def example_deployment() -> str:
    """The worked example's TOML, taken from docs/deployment.md (so the doc is what is tested)."""
    text = (ROOT / "docs" / "deployment.md").read_text()
    blocks = re.findall(r"```toml\n(.*?)```", text, re.S)
    return next(b for b in blocks if "[deployment]" in b)


def make_deployment(folder: Path, port: int | None = None) -> Path:
    """Certificates into ``folder/certs`` and the doc's deployment file with the router on ``port``."""
    subprocess.run(["sh", str(ROOT / "scripts" / "make-certs.sh"), str(folder / "certs"), *NAMES], check=True,
                   capture_output=True, timeout=60)
    text = example_deployment().replace("tls/127.0.0.1:7450", f"tls/127.0.0.1:{port or free_port()}")
    path = folder / "deployment.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def deployment(tmp_path_factory) -> Path:
    return make_deployment(tmp_path_factory.mktemp("deploy"))


@pytest.fixture(scope="module")
def secured_router(deployment):
    """``couav router --deployment`` in its own process for the module's tests."""
    child = Child([sys.executable, "-m", "couav.cli.main", "router", "--deployment", str(deployment)])
    try:
        child.expect("couav router", timeout=30)
        yield child
    finally:
        child.stop()


@pytest.fixture
def peers():
    """``peers(config_dict, role, *keys)`` starts secure_peer.py, stopped at teardown."""
    import json

    started: list[Child] = []

    def start(conf: dict, role: str, *keys: str) -> Child:
        child = Child.python(PEER, json.dumps(conf), role, *keys)
        started.append(child)
        return child

    try:
        yield start
    finally:
        for c in started:
            c.stop()
