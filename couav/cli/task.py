"""``couav task validate|convert|run``: task files from the command line."""

from __future__ import annotations

import sys

from couav.errors import ValidationError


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
    c.add_argument("--policy", choices=("abort", "continue"), default="abort")
    c.set_defaults(func=run_convert)

    r = tsub.add_parser("run", help="distribute a task to the live agents and follow it to the end")
    r.add_argument("file")
    r.add_argument(
        "--policy",
        choices=("abort", "continue"),
        help="override the task's policy for a dead member",
    )
    r.add_argument("--config", help="deployment file (TOML)")
    r.add_argument("--timeout", type=float, default=3600.0, help="give up after this many seconds")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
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
    from couav.swarm.validate import describe, load_task, validate_file

    problems = validate_file(args.file)
    if problems:
        _print_problems(problems)
        return 1
    print(f"ok: {describe(load_task(args.file))}")
    return 0


def run_convert(args) -> int:
    from couav.swarm.legacy import convert_file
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
    from couav.swarm.run import run_task_file

    report = run_task_file(
        args.file,
        policy=args.policy,
        config=args.config,
        timeout=args.timeout,
        progress=not args.no_progress,
    )
    print(report.summary())
    return 0 if report.completed else 1
