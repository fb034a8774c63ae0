"""``couav plan``: plan a fleet search, verify it, print or write it."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from couav.errors import ValidationError, check_number

DEFAULT_ORIGIN = (
    "47.397742,8.545594,488"  # PX4 SITL's default home (Zurich), used when no --origin is given
)
DEFAULT_SPEED = 4.0  # m/s: the field logs' and the demo's cruise speed


def _pair(text: str, what: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be two numbers A,B, got {text!r}") from None
    return a, b


def _origin(text: str) -> tuple[float, float, float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) not in (2, 3):
        raise argparse.ArgumentTypeError(
            f"--origin must be LAT,LON or LAT,LON,ALT (ALT: the ground's altitude above mean sea "
            f"level, m), got {text!r}"
        )
    return (vals[0], vals[1], vals[2] if len(vals) == 3 else 0.0)


def read_points_csv(path: str) -> list[list[float]]:
    """Rows ``x,y`` (metres, local ENU); a header row is allowed."""
    p = Path(path)
    if not p.is_file():
        raise ValidationError(f"no such file: {path}", "points")
    rows = []
    with p.open(newline="") as f:
        for line_no, row in enumerate(csv.reader(f), start=1):
            cells = [c.strip() for c in row if c.strip()]
            if not cells:
                continue
            try:
                x, y = (float(c) for c in cells[:2]) if len(cells) >= 2 else (None, None)
            except ValueError:
                if line_no == 1 and not rows:
                    continue  # header
                raise ValidationError(
                    f"{path}:{line_no}: expected two numbers x,y, got {','.join(cells)!r}", "points"
                ) from None
            if x is None:
                raise ValidationError(
                    f"{path}:{line_no}: expected two numbers x,y, got {','.join(cells)!r}", "points"
                )
            rows.append([x, y])
    if not rows:
        raise ValidationError(f"{path}: no target points in the file", "points")
    return rows


def register(sub) -> None:
    p = sub.add_parser(
        "plan",
        help="plan a connected fleet search over target points, verified, with a proved lower "
        "bound",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--points", metavar="FILE.csv", help="targets as rows x,y in metres (local ENU)"
    )
    src.add_argument(
        "--random",
        metavar="N",
        type=int,
        help="N targets uniform in [0, SIDE]^2 from numpy default_rng(SEED)",
    )
    p.add_argument(
        "--area",
        metavar="SIDE",
        type=float,
        default=400.0,
        help="side of the square for --random (m, default 400)",
    )
    p.add_argument("--seed", metavar="S", type=int, default=0, help="seed for --random (default 0)")
    p.add_argument("--uavs", metavar="M", type=int, required=True, help="number of UAVs")
    p.add_argument(
        "--range",
        metavar="W",
        type=float,
        required=True,
        dest="comm_range",
        help="communication range (m)",
    )
    p.add_argument(
        "--depot",
        metavar="X,Y",
        type=lambda t: _pair(t, "--depot"),
        default=(0.0, 0.0),
        help="start and return point (m, default 0,0)",
    )
    p.add_argument("--no-return", action="store_true", help="do not return to the depot")
    p.add_argument(
        "--connectivity",
        choices=("fleet", "pairwise"),
        default="fleet",
        help="fleet: one connected network (default); pairwise: each UAV within range of another",
    )
    p.add_argument(
        "--tolerance", type=float, default=0.5, help="coverage tolerance (m, default 0.5)"
    )
    p.add_argument(
        "--algo",
        default="best",
        choices=("best", "psa", "greedy", "psa-paper"),
        help="planner (default best)",
    )
    p.add_argument(
        "--speed",
        metavar="M/S",
        type=float,
        default=DEFAULT_SPEED,
        help=f"cruise speed the routes are timed at (m/s, default {DEFAULT_SPEED:g})",
    )
    p.add_argument(
        "--out",
        metavar="PREFIX",
        help="write PREFIX.json, PREFIX.geojson and PREFIX.uavN.plan (QGroundControl)",
    )
    p.add_argument(
        "--qgc",
        metavar="PREFIX",
        help="write PREFIX.uavN.plan only: one QGroundControl mission per UAV",
    )
    p.add_argument(
        "--alt",
        metavar="M",
        type=float,
        default=20.0,
        help="flight altitude of UAV 0 in the .plan files (m above home, default 20)",
    )
    p.add_argument(
        "--layer",
        metavar="M",
        type=float,
        default=None,
        help="altitude step between UAVs in the .plan files (m, default the library's layer "
        "spacing, couav.swarm.plan_task.LAYER_M: 3)",
    )
    p.add_argument(
        "--origin",
        metavar="LAT,LON[,ALT]",
        type=_origin,
        default=_origin(DEFAULT_ORIGIN),
        help="WGS-84 of the local origin for --out/--qgc, ALT the ground's altitude there (m "
        f"AMSL, the missions' home altitude; default {DEFAULT_ORIGIN}, PX4 SITL's home)",
    )
    p.add_argument("--json", action="store_true", help="print the plan as one JSON object")
    p.set_defaults(func=run)


FLAGS = {
    "n_uavs": "--uavs",
    "comm_range": "--range",
    "tolerance": "--tolerance",
    "depot": "--depot",
    "n_points": "--random",
    "area": "--area",
    "speed": "--speed",
    "altitude_m": "--alt",
    "altitude_step_m": "--layer",
}
"""PlanningProblem and random_points fields by the flags that set them (errors name the flag:
couav.cli.main)."""


def run(args) -> int:
    from couav.geo import GeoPoint, LocalFrame
    from couav.plan import PlanningProblem, plan, random_points
    from couav.plan.export import geojson, plan_document, qgc_plan
    from couav.swarm.plan_task import LAYER_M  # here: every couav process builds this parser

    if args.layer is None:
        args.layer = LAYER_M

    points = (
        read_points_csv(args.points)
        if args.points
        else random_points(args.random, args.area, args.seed)
    )
    problem = PlanningProblem(
        points,
        args.uavs,
        args.comm_range,
        depot=args.depot,
        return_to_depot=not args.no_return,
        connectivity=args.connectivity,
        tolerance=args.tolerance,
        speed=args.speed,
    )
    for name in ("alt", "layer"):
        check_number(
            getattr(args, name), "altitude_m" if name == "alt" else "altitude_step_m", lo=0
        )
    result = plan(problem, args.algo, require_verified=False)
    doc = plan_document(result, problem)
    frame = LocalFrame(GeoPoint(*args.origin))
    for prefix, everything in ((args.out, True), (args.qgc, False)):
        if not prefix:
            continue
        prefix = Path(prefix)
        prefix.parent.mkdir(parents=True, exist_ok=True)
        if everything:
            Path(f"{prefix}.json").write_text(json.dumps(doc))
            Path(f"{prefix}.geojson").write_text(json.dumps(geojson(result, problem, frame)))
        for j in range(problem.n_uavs):
            mission = qgc_plan(result, problem, j, frame, args.alt, args.layer)
            Path(f"{prefix}.uav{j}.plan").write_text(json.dumps(mission, indent=1))
    if args.json:
        print(json.dumps(doc))
    else:
        lb = result.lower_bound_m
        print(
            f"{result.algo}: {problem.n_points} targets, {problem.n_uavs} UAVs, range "
            f"{problem.comm_range:g} m"
        )
        print(
            f"  longest route {result.longest_route_m:.1f} m, mission {result.duration_s:.1f} s "
            f"at {problem.speed:g} m/s"
        )
        print(
            f"  proved lower bound {lb:.1f} m (ratio {result.longest_route_m / lb:.3f})"
            if lb > 0
            else "  lower bound 0"
        )
        print(f"  {result.verification.summary()}")
        if args.out:
            print(
                f"  wrote {args.out}.json, {args.out}.geojson, "
                f"{args.out}.uav0..{problem.n_uavs - 1}.plan"
            )
        if args.qgc:
            print(f"  wrote {args.qgc}.uav0..{problem.n_uavs - 1}.plan")
    if not result.verified:
        print(
            f"couav plan: error: plan not verified: {result.verification.summary()}",
            file=sys.stderr,
        )
        return 1
    return 0
