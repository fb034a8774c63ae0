"""``couav agent`` refuses bad arguments with one line, before touching the network."""

import subprocess
import sys

import pytest


def run(*args, timeout=30):
    return subprocess.run(
        [sys.executable, "-m", "couav.cli.main", "agent", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={"COUAV_RENDEZVOUS": "1", "PATH": "/usr/bin:/bin"},
    )


@pytest.mark.parametrize(
    "args, code, words",
    [
        (["--autopilot", "udpin://127.0.0.1:1"], 2, "the following arguments are required: --id"),
        (["--id", "UAV 1", "--autopilot", "udpin://127.0.0.1:1"], 1, "is not a valid UAV id"),
        (
            ["--id", "u1", "--autopilot", "udpin://127.0.0.1:1", "--status-rate", "0"],
            1,
            "--status-rate: must be >= 0.1 and <= 100, got 0",
        ),
        (
            ["--id", "u1", "--autopilot", "udpin://127.0.0.1:1", "--params", "/nonexistent.yaml"],
            1,
            "cannot read parameter file",
        ),
    ],
)
def test_bad_arguments(args, code, words):
    p = run(*args)
    assert p.returncode == code, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], p.stderr


def test_bad_params_file_names_the_problem(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("battery_warn_pct: 10\nbattery_crit_pct: 20\n")
    p = run("--id", "u1", "--autopilot", "udpin://127.0.0.1:1", "--params", str(f))
    assert (
        p.returncode == 1
        and "battery_crit_pct" in p.stderr
        and "below battery_warn_pct" in p.stderr
    )
    assert "Traceback" not in p.stderr


def test_the_deployment_file_is_config_and_the_old_name_still_works_with_a_warning():
    for flag in ("--config", "--zenoh"):
        p = run("--id", "u1", "--autopilot", "udpin://127.0.0.1:1", flag, "/nonexistent.toml")
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 1 and "deployment file /nonexistent.toml does not exist" in lines[-1]
        old = [line for line in lines if "deprecated" in line]
        assert old == (
            []
            if flag == "--config"
            else ["couav agent: --zenoh is deprecated and goes in the next release: use --config"]
        )
