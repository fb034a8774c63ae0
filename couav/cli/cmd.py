"""``couav cmd ID|all KIND [KEY=VALUE ...]``: send one command, print each acknowledgement."""

from __future__ import annotations

import json

from couav.cli.options import add_config
from couav.errors import ValidationError


def register(sub) -> None:
    p = sub.add_parser(
        "cmd",
        help="send one command to a UAV (or all) and print the acknowledgement",
        description="Examples: couav cmd uav1 takeoff alt=10; couav cmd all rtl; "
        "couav cmd uav2 goby north=20 east=0 --wait done",
    )
    p.add_argument("target", metavar="ID|all", help="a UAV id, several separated by commas, or all")
    p.add_argument(
        "kind", help="arm, disarm, takeoff, goto, goby, set_speed, hold, land, rtl, mission"
    )
    p.add_argument(
        "args", nargs="*", metavar="KEY=VALUE", help="arguments, e.g. alt=10 lat=47.39 lon=8.54"
    )
    p.add_argument(
        "--wait",
        choices=("accepted", "done"),
        default="accepted",
        help="print when accepted (default) or when done",
    )
    p.add_argument("--timeout", type=float, default=5.0, metavar="S")
    p.add_argument("--priority", choices=("normal", "high"), default="normal")
    add_config(p)
    p.set_defaults(func=run)


def parse_args(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValidationError(f"expected KEY=VALUE, got {pair!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def run(args) -> int:
    from couav.swarm.fleet import command_once
    from couav.transport.deployment import bus_config_from_file

    targets = args.target if args.target == "all" else [t for t in args.target.split(",") if t]
    results = command_once(
        targets,
        args.kind,
        parse_args(args.args),
        wait=args.wait,
        timeout=args.timeout,
        priority=args.priority,
        config=bus_config_from_file(args.config) if args.config else None,
    )
    for uav, r in results.items():
        if r.ok:
            print(f"{uav}: {r.value.state}" + (f" ({r.value.reason})" if r.value.reason else ""))
        else:
            print(f"{uav}: {type(r.error).__name__}: {r.error}")
    return 0 if all(r.ok for r in results.values()) else 1
