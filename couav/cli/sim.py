"""``couav sim``: N simulated PX4 or ArduPilot vehicles on MAVLink, until interrupted."""

from __future__ import annotations

import argparse
import asyncio
import math
import signal
import sys
from pathlib import Path

from couav.errors import ValidationError
from couav.geo import GeoPoint


def _home(text: str) -> GeoPoint:
    try:
        return GeoPoint.parse(text)
    except ValidationError as e:
        raise argparse.ArgumentTypeError(f"--home: {e}") from None


def _wind(text: str) -> tuple[float, float]:
    """``SPEED,FROM_DEG`` (meteorological: where it blows from) -> ENU vector toward (m/s)."""
    parts = text.split(",")
    try:
        speed, from_deg = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--wind: expected SPEED,FROM_DEG, got {text!r}") from None
    if not (math.isfinite(speed) and speed >= 0 and math.isfinite(from_deg)):
        raise argparse.ArgumentTypeError(
            f"--wind: speed must be >= 0 and the direction finite, got {text!r}"
        )
    toward = math.radians(from_deg + 180.0)  # compass bearing the air moves toward
    return (speed * math.sin(toward), speed * math.cos(toward))


def _ids(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(k) for k in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--only: expected system ids like 2 or 1,3, got {text!r}"
        ) from None


FLAGS = {
    "uavs": "--uavs",
    "base_port": "--base-port",
    "spacing": "--spacing",
    "speedup": "--speedup",
    "wind": "--wind",
    "only": "--only",
    "autopilot": "--autopilot",
    "params": "--params",
}
"""The simulator's config fields by the flags that set them (errors name the flag:
couav.cli.main)."""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sim",
        help="run simulated PX4 or ArduPilot vehicles that MAVSDK can fly",
        description="Simulated PX4 or ArduCopter multirotors on MAVLink/UDP. Vehicle i has "
        "system id i "
        "and sends to 127.0.0.1:(BASE_PORT+i): connect MAVSDK with "
        "udpin://127.0.0.1:<BASE_PORT+i>.",
    )
    p.add_argument("--uavs", type=int, default=1, help="number of vehicles (default 1)")
    p.add_argument(
        "--base-port",
        type=int,
        default=14540,
        help="vehicle i sends to BASE_PORT+i (default 14540)",
    )
    p.add_argument(
        "--home",
        type=_home,
        default=None,
        help="LAT,LON,ALT of the home point (default PX4 SITL's)",
    )
    p.add_argument(
        "--spacing",
        type=float,
        default=5.0,
        help="metres between vehicles on the ground grid (default 5)",
    )
    p.add_argument(
        "--type",
        dest="vehicle_type",
        default="quad-3s",
        help="vehicle type name or file (default quad-3s)",
    )
    p.add_argument(
        "--wind",
        type=_wind,
        default=(0.0, 0.0),
        help="SPEED,FROM_DEG: steady wind, m/s and where it comes from",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        help="vehicle time runs this many times faster than real time",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of every random element (default 0)")
    p.add_argument(
        "--only",
        type=_ids,
        default=(),
        metavar="K[,K...]",
        help="simulate only these vehicles of the --uavs grid (system ids), e.g. one per "
        "companion computer, each in its own place",
    )
    p.add_argument(
        "--autopilot",
        default="px4",
        metavar="{px4,ardupilot}",
        help="the autopilot the vehicles behave as (default px4)",
    )
    p.add_argument(
        "--params",
        type=Path,
        default=None,
        metavar="FILE",
        help="parameters every vehicle boots with, NAME VALUE per line (ArduPilot's .param "
        "format; a field log's .param file flies as that vehicle)",
    )
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        metavar="DIR",
        help="write a flight record per vehicle here",
    )
    p.add_argument(
        "--offline",
        type=Path,
        default=None,
        metavar="TASK",
        help="no MAVLink: fly the task file's routes in the simulated world as couav's agents fly "
        "them (step barriers included), write the records into --record DIR and exit",
    )
    p.set_defaults(func=run)


def run_offline(args) -> int:
    import json
    import time

    from couav.energy.feasibility import routes_from_task
    from couav.swarm.task_file import load_task
    from sim.offline import fly_routes
    from sim.wind import WindSpec

    if args.record is None:
        raise ValidationError("--offline writes the flight records: give --record DIR", "record")
    t0 = time.perf_counter()
    task = load_task(args.offline)
    routes = routes_from_task(task, args.vehicle_type)
    we, wn = args.wind  # --wind's vector (toward) back to a speed and where it blows from
    toward = math.degrees(math.atan2(we, wn))
    wind = WindSpec(speed_mps=math.hypot(we, wn), from_deg=(toward + 180.0) % 360.0)
    home = GeoPoint(task.origin.lat, task.origin.lon, task.origin.alt) if task.origin else None
    flights = fly_routes(routes, seed=args.seed, wind=wind, **({"home": home} if home else {}))
    for f in flights:
        f.write(args.record, estimate=True)
    print(
        json.dumps(
            {
                "task": task.name,
                "uavs": len(flights),
                "flight_time_s": round(max(f.flight_time_s for f in flights), 1),
                "energy_j": {f.measured.meta.uav_id: round(f.energy_j, 1) for f in flights},
                "records": str(args.record),
                "wall_s": round(time.perf_counter() - t0, 2),
            }
        ),
        flush=True,
    )
    return 0


def run(args) -> int:
    if args.offline is not None:
        return run_offline(args)
    from sim.fleet import DEFAULT_HOME, FleetConfig, run_fleet

    config = FleetConfig(
        uavs=args.uavs,
        base_port=args.base_port,
        home=args.home or DEFAULT_HOME,
        spacing_m=args.spacing,
        vehicle_type=args.vehicle_type,
        wind_enu=args.wind,
        speedup=args.speedup,
        seed=args.seed,
        record_dir=args.record,
        only=args.only,
        autopilot=args.autopilot,
        param_file=args.params,
    )

    def ready(fleet) -> None:
        if fleet.param_values:
            renamed = "".join(
                f", {old} read as {new}" for old, new in sorted(fleet.param_renames.items())
            )
            print(f"parameters: {len(fleet.param_values)} from {args.params}{renamed}", flush=True)
        for v in fleet.vehicles:
            print(
                f"uav{v.system_id} system_id={v.system_id} {config.address(v.system_id)}",
                flush=True,
            )
        print(
            f"couav sim: {len(fleet.vehicles)} vehicle(s) ({config.autopilot}), speed-up "
            f"{config.speedup:g}x; Ctrl-C to stop",
            flush=True,
        )

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await run_fleet(config, stop, ready)

    asyncio.run(main())
    print("couav sim: stopped", file=sys.stderr, flush=True)
    return 0
