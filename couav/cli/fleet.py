"""``couav fleet status``: the UAVs alive now."""

from __future__ import annotations

from couav.cli.options import add_config


def register(sub) -> None:
    p = sub.add_parser("fleet", help="the fleet: who is alive, and their state")
    fsub = p.add_subparsers(
        dest="fleet_command", metavar="SUBCOMMAND", required=True, parser_class=type(p)
    )
    s = fsub.add_parser(
        "status", help="table of the UAVs alive now (id, mode, armed, position, battery, step)"
    )
    add_config(s)
    s.add_argument(
        "--wait",
        type=float,
        default=2.0,
        metavar="S",
        help="listen this long for agents (default 2 s)",
    )
    s.set_defaults(func=run_status)


def run_status(args) -> int:
    from couav.swarm.fleet import fleet_snapshot, format_status_table
    from couav.transport.deployment import bus_config_from_file

    rows = fleet_snapshot(bus_config_from_file(args.config) if args.config else None, args.wait)
    print(format_status_table(rows))
    return 0
