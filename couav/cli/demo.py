"""``couav demo``: the paper's emergency search, planned, flown and watched (what ``make demo``
runs)."""

from __future__ import annotations

import json
from pathlib import Path

from couav.geo import GeoPoint

FLAGS = {name: f"--{name}" for name in ("uavs", "points", "area", "speed", "speedup")} | {
    "comm_range": "--range",
    "mesh": "--mesh",
    "mesh_rate": "--mesh-rate",
    "cut_ground_s": "--cut-ground",
    "keep_open": "--keep-open",
    "autopilot": "--autopilot",
    "offline": "--offline",
}
"""The demo options' fields by the flags that set them (errors name the flag: couav.cli.main)."""


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="plan, fly and watch an emergency search in the simulator",
        description="Starts the simulator, one agent per UAV and the monitor; plans a search over "
        "random targets, checks the energy, flies it with step synchronisation and "
        "writes a report. Prints one JSON object as its last line.",
    )
    p.add_argument("--uavs", type=int, default=4, help="number of UAVs (default 4)")
    p.add_argument("--points", type=int, default=30, help="number of random targets (default 30)")
    p.add_argument(
        "--area", type=float, default=120.0, help="side of the square search area, m (default 120)"
    )
    p.add_argument("--speed", type=float, default=4.0, help="nominal speed, m/s (default 4)")
    p.add_argument(
        "--speedup", type=float, default=10.0, help="simulated clock speed-up (default 10)"
    )
    p.add_argument(
        "--seed", type=int, default=1, help="seed of the targets and the simulator (default 1)"
    )
    p.add_argument(
        "--range",
        dest="comm_range",
        type=float,
        default=20.0,
        help="communication range, m (default 20)",
    )
    p.add_argument(
        "--flight",
        choices=("trajectory", "steps"),
        default="trajectory",
        help="trajectory: every UAV flies its timed trajectory on the fleet's clock (default); "
        "steps: a go-to per waypoint with a step barrier at each, as the CoUAV platform flew",
    )
    p.add_argument(
        "--autopilot",
        default="px4",
        metavar="{px4,ardupilot}",
        help="the autopilot the simulated UAVs behave as (default px4)",
    )
    p.add_argument("--headless", action="store_true", help="no monitor")
    p.add_argument(
        "--offline",
        action="store_true",
        help="no MAVLink, no agents, no monitor: the simulator's offline mode flies the planned "
        "task as the agents would (up to 250 UAVs and 5000 targets)",
    )
    p.add_argument(
        "--keep-open",
        action="store_true",
        help="after landing, keep the monitor up for review until Ctrl-C",
    )
    p.add_argument(
        "--http",
        default="127.0.0.1:8080",
        help="where the monitor serves its page (default 127.0.0.1:8080)",
    )
    p.add_argument(
        "--base-port",
        type=int,
        default=None,
        help="simulator UDP base port (default: a free block)",
    )
    p.add_argument(
        "--home", type=GeoPoint.parse, default=None, help="LAT,LON,ALT of the home point"
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out/demo"),
        help="where the report and records go (default out/demo)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--mesh",
        metavar="TOPOLOGY",
        default=None,
        help="fly on a field network in a box (couav mesh; root): each UAV's vehicle and agent "
        "in its own network namespace, the ground station in another; full, star, line or an "
        "edge list",
    )
    p.add_argument(
        "--mesh-rate", metavar="RATE", default=None, help="cap every mesh link, e.g. 2mbit"
    )
    p.add_argument(
        "--cut-ground",
        metavar="S",
        type=float,
        default=None,
        help="on a mesh: the ground station out of range of every UAV for S seconds once the "
        "task has begun (default 5 with --mesh; 0: no cut)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from couav.demo.search import DemoOptions, run_demo

    opts = DemoOptions(
        uavs=args.uavs,
        points=args.points,
        area=args.area,
        speed=args.speed,
        speedup=args.speedup,
        seed=args.seed,
        comm_range=args.comm_range,
        headless=args.headless or args.offline,
        autopilot=args.autopilot,
        keep_open=args.keep_open,
        offline=args.offline,
        http=args.http,
        base_port=args.base_port,
        out=args.out,
        progress=not args.no_progress,
        flight=args.flight,
        mesh=args.mesh,
        mesh_rate=args.mesh_rate,
        cut_ground_s=(5.0 if args.mesh else 0.0) if args.cut_ground is None else args.cut_ground,
    )
    if args.home is not None:
        opts.home = args.home
    summary = run_demo(opts)
    print(json.dumps(summary))
    ok = summary["visited"] == summary["points"] and summary["connected_throughout"]
    if "mesh" in summary and opts.cut_ground_s:  # the barrier went on without the ground
        ok = ok and summary["mesh"].get("steps_released_while_ground_cut", 0) > 0
    return 0 if ok else 1
