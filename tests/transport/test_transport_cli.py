"""`couav router`: bad arguments give one line and exit 2; a bad deployment file exits 1 naming the
key."""

from __future__ import annotations

import subprocess
import sys


def couav(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "couav.cli.main", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_bad_listen_endpoint_is_one_line_exit_2():
    r = couav("router", "--listen", "bogus")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "--listen" in r.stderr and "bogus" in r.stderr


def test_bad_deployment_file_is_one_line_exit_1(tmp_path):
    f = tmp_path / "deploy.toml"
    f.write_text('[bus]\nlease_ms = "long"\n')
    r = couav("router", "--config", str(f))
    assert r.returncode == 1
    assert (
        r.stderr.strip().count("\n") == 0
        and "bus.lease_ms" in r.stderr
        and "Traceback" not in r.stderr
    )


def test_router_help_lists_its_options():
    r = couav("router", "--help")
    assert r.returncode == 0
    for opt in ("--listen", "--auth", "--tls-cert", "--tls-key", "--tls-root-ca", "--config"):
        assert opt in r.stdout
