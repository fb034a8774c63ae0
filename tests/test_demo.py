"""`couav demo --headless` with a small fleet, on either simulated autopilot: every target
visited, connected throughout, a report."""

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
# the ArduPilot demo is make test-extended's: 17 s of make test's 20 min, and the personality
# keeps its own flights in make test (tests/agent, tests/sim)
@pytest.mark.parametrize(
    "autopilot", ["px4", pytest.param("ardupilot", marks=pytest.mark.extended)]
)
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
    # its agents run their collision service (the defaults): within its vertical band, min_sep
    assert result["closest_pass_true_m"] is None or result["closest_pass_true_m"] >= 5.0, result
    assert len(result["energy_predicted_kj"]) == 3 and all(e > 0 for e in result["energy_flown_kj"])
    # the hover no part of the plan asks (waiting for the others, for the autopilot) apart from
    # the plan's own
    for wait, planned, hover in zip(
        result["hover_wait_s"], result["planned_hover_s"], result["hover_s"]
    ):
        assert wait == pytest.approx(max(hover - planned, 0.0), abs=0.11)
    # flown: the simulator's packs; the agents' records integrate BATTERY_STATUS, streamed at the
    # autopilot's 1 vehicle Hz, and agree with them (at a tenth of that they read 1-7 % high)
    assert result["energy_flown_from"] == "simulator"
    for flown, rec in zip(result["energy_flown_kj"], result["energy_recorded_kj"]):
        assert abs(rec / flown - 1) < 0.03, (
            result["energy_flown_kj"],
            result["energy_recorded_kj"],
        )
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


def test_offline_demo_plans_flies_and_reports_without_mavlink(tmp_path):
    """``couav demo --offline``: the same plan, verification and energy check, flown by the
    simulator's offline mode (its own process) and reported from the navigation estimates."""
    out = tmp_path / "demo"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "couav.cli.main",
            "demo",
            "--offline",
            "--flight",
            "steps",
            "--uavs",
            "3",
            "--points",
            "10",
            "--area",
            "50",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        start_new_session=True,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["uavs"] == 3 and result["visited"] == 10 and result["plan_verified"] is True
    assert result["connected_throughout"] is True and result["flight_time_s"] > 0
    assert all(e > 0 for e in result["energy_flown_kj"])
    records = sorted(p.name for p in (out / "records").glob("*.estimate.csv"))
    assert records == ["uav1.estimate.csv", "uav2.estimate.csv", "uav3.estimate.csv"]
    assert (out / "report.md").exists() and (out / "task.json").exists()


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--offline", "--mesh", "line"], "flies no processes: not with --mesh or --keep-open"),
        (["--offline", "--uavs", "251"], "--uavs: must be >= 1 and <= 250, got 251"),
    ],
)
def test_bad_offline_demo_options_name_the_flag(argv, words, tmp_path, capsys):
    from couav.cli.main import main

    code = main(["demo", "--out", str(tmp_path / "out"), *argv])
    err = capsys.readouterr().err
    assert code == 1 and not (tmp_path / "out").exists(), err
    assert words in err and len(err.strip().splitlines()) == 1, err


def test_offline_sim_needs_a_record_directory(tmp_path, capsys):
    from couav.cli.main import main

    task = tmp_path / "task.json"
    task.write_text("{}")
    code = main(["sim", "--offline", str(task)])
    err = capsys.readouterr().err
    assert code == 1 and "--record" in err and len(err.strip().splitlines()) == 1, err


def test_visited_targets_are_those_a_dense_sampling_of_the_tracks_passes():
    """The report's visits (segments against a KD-tree of targets) against another model: each
    track sampled every millimetre, every target's nearest sample."""
    import numpy as np

    from couav.demo.analysis import FlownTrack, visited_targets

    rng = np.random.default_rng(3)
    tracks = []
    for k in range(3):
        xy = np.cumsum(rng.normal(0, 3.0, (60, 2)), axis=0)  # legs of ~3 m, some long ones
        xy[20] += 25.0
        tracks.append(FlownTrack(f"u{k}", np.arange(60.0), np.column_stack([xy, np.ones(60)]), 0))
    lo = np.min([t.xyz[:, :2].min(0) for t in tracks], 0)
    hi = np.max([t.xyz[:, :2].max(0) for t in tracks], 0)
    points = rng.uniform(lo, hi, (400, 2))
    got = visited_targets(tracks, points, 1.5)
    dense = np.concatenate(
        [
            a + np.linspace(0, 1, int(np.linalg.norm(b - a) / 1e-3) + 2)[:, None] * (b - a)
            for t in tracks
            for a, b in zip(t.xyz[:-1, :2], t.xyz[1:, :2])
        ]
    )
    from scipy.spatial import cKDTree

    d, _ = cKDTree(dense).query(points)
    clear = np.abs(d - 1.5) > 2e-3  # the sampling's own error decides nothing
    assert 20 < got.sum() < 380
    assert np.array_equal(got[clear], (d <= 1.5)[clear])
