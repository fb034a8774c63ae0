"""`couav demo --headless` with a small fleet, on either simulated autopilot: every target
visited, connected throughout, a report."""

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_headless_demo_small_fleet(tmp_path, autopilot):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "couav.cli.main",
            "demo",
            "--headless",
            "--uavs",
            "3",
            "--points",
            "8",
            "--area",
            "50",
            "--speedup",
            "10",
            "--autopilot",
            autopilot,
            "--out",
            str(out),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=240,
        start_new_session=True,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["uavs"] == 3 and result["points"] == 8 and result["autopilot"] == autopilot
    assert result["visited"] == 8
    assert result["connected_throughout"] is True and result["min_link_margin_m"] > 0
    assert len(result["energy_predicted_kj"]) == 3 and all(e > 0 for e in result["energy_flown_kj"])
    report = (out / "report.md").read_text()
    assert "trajectories.png" in report and (out / "trajectories.png").stat().st_size > 10_000
    assert (out / "link_margin.png").exists() and (out / "energy.png").exists()


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--uavs", "0"], "--uavs: must be >= 1 and <= 20, got 0"),
        (["--area", "-5"], "--area: must be > 0, got -5"),
        (["--speedup", "nan"], "--speedup: must be a finite number, got nan"),
        (["--mesh", "ring"], "--mesh: 'ring' is not full, star, line or an edge list"),
        (["--mesh", "gs-uav1,uav1-uav2", "--uavs", "3"], "--uavs: the edge list names 2 UAVs"),
        (["--mesh", "line", "--mesh-rate", "2mbps"], "--mesh-rate: '2mbps' is not a rate"),
        (["--mesh", "line", "--cut-ground", "-1"], "--cut-ground: must be >= 0"),
        (["--mesh-rate", "2mbit"], "--mesh-rate and --cut-ground need --mesh"),
        (
            ["--autopilot", "betaflight"],
            "--autopilot: must be one of px4, ardupilot, got 'betaflight'",
        ),
    ],
)
def test_bad_demo_options_are_one_line_naming_the_flag(argv, words, tmp_path, capsys):
    from couav.cli.main import main

    code = main(["demo", "--headless", "--out", str(tmp_path / "out"), *argv])
    err = capsys.readouterr().err
    assert code == 1 and not (tmp_path / "out").exists(), err  # nothing started or written
    assert words in err and len(err.strip().splitlines()) == 1, err
