"""`couav demo --headless` with a small fleet: every target visited, connected throughout, a report."""

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_headless_demo_small_fleet(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "couav.cli.main", "demo", "--headless", "--uavs", "3", "--points", "8",
                           "--area", "50", "--speedup", "10", "--out", str(out), "--no-progress"],
                          capture_output=True, text=True, timeout=240, start_new_session=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["uavs"] == 3 and result["points"] == 8
    assert result["visited"] == 8
    assert result["connected_throughout"] is True and result["min_link_margin_m"] > 0
    assert len(result["energy_predicted_kj"]) == 3 and all(e > 0 for e in result["energy_flown_kj"])
    report = (out / "report.md").read_text()
    assert "trajectories.png" in report and (out / "trajectories.png").stat().st_size > 10_000
    assert (out / "link_margin.png").exists() and (out / "energy.png").exists()
