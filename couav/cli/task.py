"""``couav task validate|convert|run``: task files from the command line."""

from __future__ import annotations

import asyncio
import sys
from typing import Any

from couav.cli.options import add_config
from couav.errors import CouavError, ValidationError


def register(sub) -> None:
    p = sub.add_parser("task", help="validate, convert and run task files")
    tsub = p.add_subparsers(
        dest="task_command", metavar="SUBCOMMAND", required=True, parser_class=type(p)
    )

    v = tsub.add_parser(
        "validate", help="check a task file (every problem, with its action and key)"
    )
    v.add_argument(
        "file", help="task file: JSON or YAML, couav's format or the original platform's"
    )
    v.set_defaults(func=run_validate)

    c = tsub.add_parser("convert", help="convert an original CoUAV task file to couav's format")
    c.add_argument("file", help="the original platform's JSON task file")
    c.add_argument(
        "-o", "--output", required=True, help="where to write the task (.json, .yaml or .yml)"
    )
    m = c.add_mutually_exclusive_group()
    m.add_argument(
        "--cid-map", metavar="CID=ID,...", help="UAV id for each CID, e.g. 1=alpha,2=bravo"
    )
    m.add_argument("--ids", metavar="ID,...", help="UAV ids given to the CIDs in CID order")
    c.add_argument("--name", help="task name (default: the file's name)")
    c.add_argument(
        "--renumber-steps",
        action="store_true",
        help="number each UAV's steps in file order (the old meaning of Step)",
    )
    c.add_argument(
        "--finish",
        choices=("land", "rtl"),
        help="append this action to a UAV whose task does not end with land",
    )
    c.add_argument(
        "--goto-datum",
        choices=("wgs84",),
        help="the go-to coordinates are WGS-84 (the old platform assumed GCJ-02)",
    )
    c.add_argument("--policy", choices=("abort", "continue", "replan"), default="abort")
    c.set_defaults(func=run_convert)

    r = tsub.add_parser("run", help="distribute a task to the live agents and follow it to the end")
    r.add_argument("file")
    r.add_argument(
        "--policy",
        choices=("abort", "continue", "replan"),
        help="override the task's policy for a dead member",
    )
    add_config(r)
    r.add_argument("--timeout", type=float, default=3600.0, help="give up after this many seconds")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
    r.add_argument(
        "--vehicle",
        metavar="TYPE",
        help="vehicle type (name or JSON file) the energy check predicts (default quad-3s)",
    )
    r.add_argument(
        "--force",
        action="store_true",
        help="fly even when the energy check says a battery cannot finish the task",
    )
    r.set_defaults(func=run_run)


def _cid_map(args) -> dict[int, str] | list[str] | None:
    if args.cid_map:
        table = {}
        for part in args.cid_map.split(","):
            cid, sep, uav = part.partition("=")
            if not sep or not cid.strip().isdigit():
                raise ValidationError(f"--cid-map: expected CID=ID, got {part!r}")
            table[int(cid)] = uav.strip()
        return table
    if args.ids:
        return [s.strip() for s in args.ids.split(",")]
    return None


def _print_problems(problems) -> None:
    for p in problems:
        print(str(p))
    print(f"{len(problems)} problem{'s' if len(problems) != 1 else ''}", file=sys.stderr)


def run_validate(args) -> int:
    from couav.swarm.task_file import load_task, validate_file
    from couav.swarm.validate import describe

    problems = validate_file(args.file)
    if problems:
        _print_problems(problems)
        return 1
    print(f"ok: {describe(load_task(args.file))}")
    return 0


def run_convert(args) -> int:
    from couav.swarm.task_file import convert_file
    from couav.swarm.validate import describe

    kw = dict(
        cid_map=_cid_map(args),
        renumber_steps=args.renumber_steps,
        finish=args.finish,
        goto_datum=args.goto_datum,
        policy=args.policy,
    )
    if args.name:
        kw["name"] = args.name
    try:
        task = convert_file(args.file, args.output, **kw)
    except ValidationError as e:
        _print_problems(e.problems)
        hints = [
            m
            for m, hit in (
                ("--renumber-steps", any("out of order" in p.message for p in e.problems)),
                ("--finish land", any("last action must be land" in p.message for p in e.problems)),
            )
            if hit
        ]
        if hints:
            print(
                f"nothing written; to repair these, convert with {' '.join(hints)}", file=sys.stderr
            )
        return 1
    print(f"wrote {args.output}: {describe(task)}")
    return 0


def run_run(args) -> int:
    from couav.swarm.task_file import load_task
    from couav.transport.deployment import bus_config_from_file

    task = load_task(args.file, args.policy)  # every problem before anything moves
    report = asyncio.run(
        _run_with_progress(
            task,
            bus_config_from_file(args.config),
            args.timeout,
            not args.no_progress,
            vehicle_type=args.vehicle,
            force=args.force,
        )
    )
    print(report.summary())
    return 0 if report.completed else 1


async def _run_with_progress(
    task, bus_config, timeout: float, progress: bool, vehicle_type=None, force=False
):
    """Open a Fleet, wait for the task's UAVs, run it with a progress bar per UAV (after the
    energy gate: ``vehicle_type``, ``force``)."""
    from couav.swarm.fleet import Fleet
    from couav.swarm.steps import split_steps

    async with Fleet(bus_config, name="task-run") as fleet:
        try:
            await fleet.wait_for_uavs(task.uavs, timeout=15.0)
        except CouavError:
            missing = [u for u in task.uavs if not fleet.is_alive(u)]
            raise ValidationError(
                f"no live agent for {', '.join(missing)} (alive: {', '.join(fleet.uavs) or 'none'})"
            ) from None
        bars: dict[str, Any] = {}
        if progress:
            from tqdm import tqdm

            for i, (u, steps) in enumerate(split_steps(task).items()):
                bars[u] = tqdm(total=len(steps), desc=u, position=i, unit="step", leave=True)

        def on_progress(p) -> None:
            bar = bars.get(p.uav_id)
            if bar is not None:
                bar.n = p.steps_done
                bar.set_postfix_str(p.state)
                bar.refresh()

        try:
            return await fleet.run(
                task,
                timeout=timeout,
                on_progress=on_progress,
                vehicle_type=vehicle_type,
                force=force,
            )
        finally:
            for bar in bars.values():
                bar.close()
