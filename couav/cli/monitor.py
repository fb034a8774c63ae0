"""``couav monitor``: serve the fleet's web page (http://127.0.0.1:8080/ by default)."""

from __future__ import annotations

import argparse

from couav.cli.options import add_config


def _address(text: str):
    from couav.errors import ValidationError
    from couav.monitor.address import HttpAddress

    try:
        return HttpAddress.parse(text)
    except ValidationError as e:
        raise argparse.ArgumentTypeError(str(e.problems[0].message)) from None


def _positive(text: str) -> float:
    from couav.errors import number_problem

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            number_problem(text)
        ) from None  # must be a number, got string '...'
    if (why := number_problem(v, lo=0, lo_open=True)) is not None:
        raise argparse.ArgumentTypeError(why)
    return v


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("monitor", help="serve the ground station's web monitor")
    p.add_argument(
        "--http",
        type=_address,
        default="127.0.0.1:8080",
        metavar="HOST:PORT",
        help="address to serve the page on (default 127.0.0.1:8080; port 0 picks a free one)",
    )
    add_config(p, "the deployment file (TOML): its [bus] table says how to join")
    p.add_argument(
        "--comm-range",
        type=_positive,
        default=60.0,
        metavar="M",
        help="the fleet's communication range in metres, for link quality (a plan's own range "
        "wins)",
    )
    p.add_argument(
        "--battery-capacity-kj",
        type=_positive,
        default=None,
        metavar="KJ",
        help="usable energy of a full pack, for the predicted energy left at landing",
    )
    p.add_argument(
        "--tiles",
        metavar="DIR|FILE|URL",
        default=None,
        help="map tiles under the grid: a {z}/{x}/{y}.png folder or an .mbtiles file (served at "
        "/tiles/{z}/{x}/{y}.png), or an online http(s) {z}/{x}/{y} template; default: the grid "
        "only ([monitor] tiles in the deployment file)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from couav.monitor import run_monitor
    from couav.monitor.settings import settings_from_file
    from couav.monitor.state import MonitorConfig
    from couav.monitor.tiles import Tiles
    from couav.transport import bus_config_from_file

    cap = args.battery_capacity_kj * 1000.0 if args.battery_capacity_kj else None
    config = MonitorConfig(comm_range_m=args.comm_range, battery_capacity_j=cap)
    # a bad deployment file or tile source: one line, before anything starts
    bus_config = bus_config_from_file(args.config)
    settings = settings_from_file(args.config)
    tiles = Tiles.from_arg(args.tiles or settings.tiles)
    run_monitor(
        args.http,
        bus_config,
        config,
        # the URL carries the commanding secret, as a notebook server's does: open it
        on_ready=lambda url: print(f"couav monitor: serving {url}", flush=True),
        secret=settings.secret,
        tiles=tiles,
    )
    return 0
