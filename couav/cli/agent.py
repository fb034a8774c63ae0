"""``couav agent``: run the UAV agent for one autopilot until SIGINT/SIGTERM."""

from __future__ import annotations

import dataclasses

from couav.cli.options import add_config


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "agent",
        help="run the UAV agent for one autopilot",
        description="Connect to one autopilot (MAVSDK connection URL) and serve it on "
        "the couav bus: status, commands, parameters, tasks, exceptions.",
    )
    p.add_argument("--id", required=True, metavar="ID", help="this UAV's id, e.g. uav1")
    p.add_argument(
        "--autopilot",
        required=True,
        metavar="URL",
        help="MAVSDK connection URL, e.g. udpin://127.0.0.1:14541 (the simulator's vehicle 1)",
    )
    add_config(p)
    p.add_argument("--record", metavar="DIR", help="write the flight record into DIR")
    p.add_argument(
        "--record-source",
        choices=("field", "sim"),
        default="field",
        help="the record's 'source' metadata: 'sim' when the autopilot is simulated (default "
        "field)",
    )
    p.add_argument("--params", metavar="FILE", help="initial parameters (YAML or JSON)")
    p.add_argument("--status-rate", type=float, metavar="HZ", help="status rate (default 10 Hz)")
    p.add_argument(
        "--replay-window",
        type=float,
        default=10.0,
        metavar="S",
        help="refuse a command sent more than S seconds ago or ahead of this clock (default 10)",
    )
    p.add_argument(
        "--connect-timeout",
        type=float,
        default=30.0,
        metavar="S",
        help="give up when no autopilot is heard within S seconds (default 30)",
    )
    p.set_defaults(func=run)


FLAGS = {
    "uav_id": "--id",
    "replay_window_s": "--replay-window",
    "connect_timeout_s": "--connect-timeout",
}
"""AgentConfig's fields by the flags that set them (errors name the flag: couav.cli.main)."""


def run(args) -> int:
    from pathlib import Path

    from couav.agent.agent import AgentConfig, serve
    from couav.agent.params import AgentParams, load_params_file
    from couav.errors import check_number
    from couav.transport.deployment import bus_config_from_file

    params = load_params_file(args.params) if args.params else AgentParams()
    if args.status_rate is not None:
        rate = check_number(args.status_rate, "--status-rate", lo=0.1, hi=100.0)
        params = dataclasses.replace(params, status_rate_hz=rate)
    config = AgentConfig(
        uav_id=args.id,
        autopilot_url=args.autopilot,
        bus=bus_config_from_file(args.config) if args.config else None,
        record_dir=Path(args.record) if args.record else None,
        params=params,
        connect_timeout_s=args.connect_timeout,
        record_source=args.record_source,
        replay_window_s=args.replay_window,
    )

    def ready(agent) -> None:
        where = f", recording to {agent.recorder.dir}" if agent.recorder else ""
        print(
            f"couav agent {agent.uav_id} connected to {args.autopilot} (bus "
            f"{agent.bus.zid}){where}",
            flush=True,
        )

    serve(config, ready)
    return 0
