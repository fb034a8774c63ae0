"""``couav sim`` refuses bad input with one line naming the problem."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from couav.cli.main import main

from .mavsdk_harness import REPO


def _run(capsys, *argv) -> tuple[int, str]:
    try:
        rc = main(["sim", *argv])
    except SystemExit as e:  # argparse errors
        rc = e.code
    err = capsys.readouterr().err.strip()
    return rc, err


def test_unknown_vehicle_type(capsys):
    rc, err = _run(capsys, "--type", "tricopter-9000", "--base-port", "30000")
    assert rc == 1 and len(err.splitlines()) == 1
    assert "tricopter-9000" in err and "quad-3s" in err  # names it and what is known


def test_malformed_vehicle_file(capsys, tmp_path):
    f = tmp_path / "broken.json"
    f.write_text('{"name": "x", "mass_kg": ', encoding="utf-8")
    rc, err = _run(capsys, "--type", str(f))
    assert rc == 1 and len(err.splitlines()) == 1 and "broken.json" in err and "JSON" in err


def test_impossible_vehicle_parameter(capsys, tmp_path):
    d = json.loads((REPO / "couav/energy/vehicles/quad-3s.json").read_text())
    d["mass_kg"] = -1.5
    d["battery"]["capacity_mah"] = 0
    f = tmp_path / "bad-quad.json"
    f.write_text(json.dumps(d), encoding="utf-8")
    rc, err = _run(capsys, "--type", str(f))
    assert rc == 1 and len(err.splitlines()) == 1
    assert "mass_kg" in err and "capacity_mah" in err


@pytest.mark.parametrize(
    "argv, rc, word",
    [
        (["--uavs", "0"], 1, "--uavs: must be >= 1 and <= 250, got 0"),
        (["--speedup", "0"], 1, "--speedup: must be > 0 and <= 1000, got 0"),
        (["--speedup", "nan"], 1, "--speedup: must be a finite number, got nan"),
        (["--spacing", "-3"], 1, "--spacing: must be >= 0, got -3"),
        (["--base-port", "65530", "--uavs", "10"], 1, "--base-port: base port 65530 + 10 vehicles"),
        (["--wind", "5"], 2, "--wind"),
        (["--wind", "-2,90"], 2, "--wind"),
        (["--home", "91,0,0"], 2, "--home"),
        (["--uavs", "two"], 2, "--uavs"),
        (["--uavs", "2", "--only", "3"], 1, "--only: must be >= 1 and <= 2, got 3"),
        (["--uavs", "3", "--only", "2,2"], 1, "--only: a system id is given twice in [2, 2]"),
        (["--only", "first"], 2, "--only: expected system ids like 2 or 1,3"),
    ],
)
def test_bad_arguments(capsys, argv, rc, word):
    got_rc, err = _run(capsys, *argv)
    assert got_rc == rc and len(err.splitlines()) == 1 and word in err, err


def test_unwritable_record_directory(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    rc, err = _run(capsys, "--record", str(blocker / "records"), "--base-port", "30000")
    assert rc == 1 and len(err.splitlines()) == 1 and "records" in err


def test_error_is_one_line_and_exit_1_from_the_program():
    p = subprocess.run(
        [sys.executable, "-m", "couav.cli.main", "sim", "--type", "nope"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 1
    assert p.stderr.strip().count("\n") == 0 and "nope" in p.stderr and "Traceback" not in p.stderr


def test_unknown_autopilot(capsys):
    rc, err = _run(capsys, "--autopilot", "betaflight", "--base-port", "30000")
    assert rc == 1 and err.endswith(
        "--autopilot: unknown autopilot 'betaflight' (known: px4, ardupilot)"
    )


def test_bad_parameter_files_name_the_line_or_the_names(capsys, tmp_path):
    f = tmp_path / "bad.param"
    f.write_text("WPNAV_SPEED 400\nRTL_ALT\n", encoding="utf-8")
    rc, err = _run(capsys, "--autopilot", "ardupilot", "--params", str(f), "--base-port", "30000")
    assert rc == 1 and len(err.splitlines()) == 1
    assert "--params: bad.param line 2: expected NAME VALUE, got 'RTL_ALT'" in err
    field = REPO.parent / "shared" / "data" / "couav-field" / "d2p5_CID1_SPD4.param"
    rc, err = _run(capsys, "--params", str(field), "--base-port", "30000")  # PX4: not its names
    assert rc == 1 and "not PX4 parameters of this simulator: ACCEL_Z_D" in err
    rc, err = _run(capsys, "--params", str(tmp_path / "none.param"), "--base-port", "30000")
    assert rc == 1 and "--params: cannot read" in err
