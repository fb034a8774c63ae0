"""``couav agent``: run the UAV agent for one autopilot until SIGINT/SIGTERM; several agents in
one process for simulation (``--id uav1,uav2,...``)."""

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
    p.add_argument(
        "--id",
        required=True,
        metavar="ID[,ID...]",
        help="this UAV's id, e.g. uav1; several (uav1,uav2,...) host one agent each in this "
        "process (for simulation: one MAVSDK, one Zenoh session; on the bus each is its own agent)",
    )
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument(
        "--autopilot",
        metavar="URL[,URL...]",
        help="MAVSDK connection URL, e.g. udpin://127.0.0.1:14541 (the simulator's vehicle 1); "
        "one per id",
    )
    where.add_argument(
        "--base-port",
        type=int,
        metavar="P",
        help="the i-th id's autopilot is udpin://127.0.0.1:P+i with system id i, as "
        "`couav sim --base-port P` places its vehicles",
    )
    p.add_argument(
        "--system-id",
        metavar="N[,N...]",
        help="with several ids and --autopilot: the MAVLink system id of each autopilot "
        "(default: the first autopilot heard on each URL)",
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
        "--min-sep",
        type=float,
        metavar="M",
        help="collision avoidance keeps UAVs this far apart (default 5, or [services.collision])",
    )
    p.add_argument(
        "--comm-range",
        type=float,
        metavar="M",
        help="the fleet's communication range: connectivity maintenance is on with it",
    )
    p.add_argument(
        "--no-service",
        action="append",
        default=[],
        metavar="NAME",
        choices=("collision", "connectivity", "geofence", "divergence", "all"),
        help="switch a safety service off (collision, connectivity, geofence, divergence, all); "
        "repeatable",
    )
    p.add_argument(
        "--handler",
        metavar="MODULE:FACTORY",
        help="the application's handler of swarm and sync messages, run beside the agent "
        "(MODULE or FILE.py, and the function that makes it; docs/agent.md)",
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
    "services.collision.min_sep_m": "--min-sep",
    "services.connectivity.comm_range_m": "--comm-range",
}
"""AgentConfig's fields by the flags that set them (errors name the flag: couav.cli.main)."""


def run(args) -> int:
    from pathlib import Path

    from couav.agent.agent import AgentConfig, serve
    from couav.agent.params import AgentParams, load_params_file
    from couav.agent.services.config import SERVICES, services_from_file
    from couav.errors import ValidationError, check_number
    from couav.transport.deployment import bus_config_from_file

    ids = [u.strip() for u in args.id.split(",")]
    if args.base_port is not None:
        check_number(args.base_port, "--base-port", lo=0, hi=65535 - len(ids), integer=True)
        urls = [f"udpin://127.0.0.1:{args.base_port + i + 1}" for i in range(len(ids))]
        system_ids: list[int | None] = list(range(1, len(ids) + 1))
    else:
        urls = [u.strip() for u in args.autopilot.split(",")]
        if len(urls) != len(ids):
            raise ValidationError(f"{len(urls)} URLs for {len(ids)} ids: one each", "--autopilot")
        system_ids = [None] * len(ids)
    if args.system_id is not None:
        try:
            system_ids = [int(v) for v in args.system_id.split(",")]
        except ValueError:
            raise ValidationError(
                f"must be whole numbers N,N,..., got {args.system_id!r}", "--system-id"
            ) from None
        if len(system_ids) != len(ids) or not all(1 <= v <= 255 for v in system_ids):
            raise ValidationError(
                f"must be {len(ids)} system ids in 1..255, got {args.system_id!r}", "--system-id"
            )

    services = services_from_file(args.config)  # the deployment file's [services], then flags
    if args.min_sep is not None:
        sep = check_number(args.min_sep, "--min-sep", lo=0, lo_open=True, hi=1000.0)
        services = services.replace("collision", min_sep_m=sep)
    if args.comm_range is not None:
        rng = check_number(args.comm_range, "--comm-range", lo=0, lo_open=True, hi=1e6)
        services = services.replace("connectivity", comm_range_m=rng)
    for name in args.no_service:
        for n in SERVICES if name == "all" else (name,):
            services = services.replace(n, enabled=False)
    params = load_params_file(args.params) if args.params else AgentParams()
    if args.status_rate is not None:
        rate = check_number(args.status_rate, "--status-rate", lo=0.1, hi=100.0)
        params = dataclasses.replace(params, status_rate_hz=rate)
    if args.comm_range is not None or params.comm_range_m is None:
        params = dataclasses.replace(params, comm_range_m=services.connectivity.comm_range_m)
    configs = [
        AgentConfig(
            uav_id=uid,
            autopilot_url=url,
            bus=bus_config_from_file(args.config, identity=uid if len(ids) > 1 else None)
            if args.config
            else None,
            record_dir=Path(args.record) if args.record else None,
            params=params,
            connect_timeout_s=args.connect_timeout,
            record_source=args.record_source,
            replay_window_s=args.replay_window,
            services=services,
            handler=args.handler,
        )
        for uid, url in zip(ids, urls)
    ]

    def ready(agent) -> None:
        where = f", recording to {agent.recorder.dir}" if agent.recorder else ""
        print(
            f"couav agent {agent.uav_id} connected to {agent.config.autopilot_url} "
            f"({getattr(agent.autopilot, 'family', 'autopilot')}, bus {agent.bus.zid}){where}",
            flush=True,
        )

    if len(configs) == 1 and args.system_id is None and args.base_port is None:
        serve(configs[0], ready)
        return 0
    from couav.agent.host import serve_many

    errors = serve_many(configs, system_ids, ready)
    for uid, e in errors.items():
        print(f"couav agent {uid}: {e}", flush=True)
    return 1 if errors else 0
