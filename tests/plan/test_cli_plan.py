import json

import numpy as np
import pytest

from couav.cli.main import main
from tests.plan.qgc_format import check_plan


def run(capsys, *argv):
    rc = main(["plan", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_json_output_has_the_documented_fields(capsys):
    rc, out, _ = run(
        capsys,
        "--random",
        "12",
        "--area",
        "200",
        "--seed",
        "3",
        "--uavs",
        "3",
        "--range",
        "10",
        "--json",
    )
    assert rc == 0
    doc = json.loads(out)
    for key in (
        "algo",
        "n_points",
        "n_uavs",
        "comm_range",
        "depot",
        "points",
        "longest_route_m",
        "lower_bound_m",
        "verified",
        "routes",
    ):
        assert key in doc
    assert doc["verified"] is True and doc["n_points"] == 12 and len(doc["routes"]) == 3
    assert np.allclose(doc["points"], np.random.default_rng(3).uniform(0, 200, (12, 2)))
    lengths = [
        np.linalg.norm(np.diff(np.array(r)[:, 1:], axis=0), axis=1).sum() for r in doc["routes"]
    ]
    assert max(lengths) == pytest.approx(doc["longest_route_m"])
    assert doc["lower_bound_m"] <= doc["longest_route_m"]
    # one clock at the plan's speed (default 4 m/s): the last time is the synchronised mission
    # time, never shorter than the longest route takes
    assert doc["speed"] == 4.0
    assert max(r[-1][0] for r in doc["routes"]) >= doc["longest_route_m"] / 4.0 - 1e-6


def test_out_writes_json_geojson_and_qgc_plans(capsys, tmp_path):
    csv = tmp_path / "pts.csv"
    csv.write_text("x,y\n30,40\n80,10\n60,90\n")
    prefix = tmp_path / "out" / "search"
    rc, out, _ = run(
        capsys,
        "--points",
        str(csv),
        "--uavs",
        "2",
        "--range",
        "10",
        "--out",
        str(prefix),
        "--origin",
        "47.0,8.0,420",
        "--speed",
        "3",
    )
    assert rc == 0 and "verified" in out
    gj = json.loads((tmp_path / "out" / "search.geojson").read_text())
    kinds = [f["properties"]["kind"] for f in gj["features"]]
    assert kinds.count("route") == 2 and kinds.count("target") == 3
    lon, lat = gj["features"][-1]["geometry"]["coordinates"]  # the depot is the origin
    assert lat == pytest.approx(47.0) and lon == pytest.approx(8.0)
    for j in range(2):
        qgc = json.loads((tmp_path / "out" / f"search.uav{j}.plan").read_text())
        assert check_plan(qgc) == []
        assert qgc["mission"]["cruiseSpeed"] == 3.0
        assert qgc["mission"]["plannedHomePosition"][2] == pytest.approx(420.0)
        cmds = [it["command"] for it in qgc["mission"]["items"]]
        assert cmds[0] == 22 and cmds[-1] == 20 and 16 in cmds
        for it in qgc["mission"]["items"]:
            if it["command"] == 16:
                assert abs(it["params"][4] - 47.0) < 0.01 and abs(it["params"][5] - 8.0) < 0.01
    assert json.loads((tmp_path / "out" / "search.json").read_text())["verified"] is True


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--random", "5", "--uavs", "0", "--range", "10"], "--uavs: must be >= 1, got 0"),
        (["--random", "5", "--uavs", "2", "--range", "0"], "--range: must be > 0, got 0"),
        (["--random", "5", "--uavs", "2", "--range", "-3"], "--range: must be > 0, got -3"),
        (["--random", "0", "--uavs", "2", "--range", "10"], "--random: must be >= 1, got 0"),
        (["--random", "5", "--uavs", "2", "--range", "10", "--speed", "0"], "--speed: must be > 0"),
        (["--random", "5", "--uavs", "2", "--range", "10", "--alt", "-1"], "--alt: must be >= 0"),
    ],
)
def test_bad_numbers_give_one_line_and_no_plan(capsys, argv, needle):
    rc, out, err = run(capsys, *argv)
    assert rc == 1 and out == "" and needle in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "content, needle",
    [
        ("", "no target points"),
        ("x,y\n", "no target points"),
        ("1,2\nnan,3\n", "points[1]"),
        ("1,2\n3,4\n1,2\n", "duplicates"),
        ("1,2\nfoo,3\n", ":2:"),
    ],
)
def test_bad_point_files(capsys, tmp_path, content, needle):
    f = tmp_path / "p.csv"
    f.write_text(content)
    rc, out, err = run(capsys, "--points", str(f), "--uavs", "2", "--range", "10")
    assert rc == 1 and out == "" and needle in err


def test_literal_psa_is_printed_but_flagged(capsys):
    rc, out, err = run(
        capsys,
        "--random",
        "15",
        "--seed",
        "5",
        "--uavs",
        "4",
        "--range",
        "10",
        "--algo",
        "psa-paper",
        "--json",
    )
    assert rc == 1 and json.loads(out)["verified"] is False and "connectivity" in err


def test_qgc_writes_only_the_missions(capsys, tmp_path):
    prefix = tmp_path / "m" / "search"
    rc, out, _ = run(
        capsys,
        "--random",
        "8",
        "--area",
        "80",
        "--uavs",
        "2",
        "--range",
        "15",
        "--no-return",
        "--qgc",
        str(prefix),
    )
    assert rc == 0 and sorted(p.name for p in prefix.parent.iterdir()) == [
        "search.uav0.plan",
        "search.uav1.plan",
    ]
    for j in range(2):
        doc = json.loads((prefix.parent / f"search.uav{j}.plan").read_text())
        assert check_plan(doc) == [] and doc["mission"]["items"][-1]["command"] == 21
    with pytest.raises(SystemExit) as bad:
        main(["plan", "--random", "5", "--uavs", "2", "--range", "9", "--origin", "47"])
    assert bad.value.code == 2
    assert "--origin must be LAT,LON or LAT,LON,ALT" in capsys.readouterr().err
