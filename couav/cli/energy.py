"""``couav energy``: diagnose measured flights, fit a model, predict a plan, convert a log."""

from __future__ import annotations

import argparse
import json
import sys
import warnings


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "energy", help="energy models, flight logs, diagnosis, plan feasibility"
    )
    sub = p.add_subparsers(dest="energy_command", metavar="ACTION", parser_class=type(p))
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])

    d = sub.add_parser(
        "diagnose", help="what the simulation gets wrong about measured flights, and why"
    )
    d.add_argument(
        "measured",
        nargs="+",
        metavar="MEASURED",
        help="flight records (.csv) or logs (.log .bin .tlog .ulg)",
    )
    d.add_argument("--model", help="fitted model file (its vehicle type is used)")
    d.add_argument(
        "--vehicle-type", help="vehicle type name or JSON file (default: from the records)"
    )
    d.add_argument("--report", metavar="DIR", help="write a Markdown report with plots to DIR")
    d.add_argument("--json", action="store_true", help="print one JSON object")
    d.add_argument(
        "--save-model",
        metavar="FILE",
        help="write the model these flights calibrate (every named cause, motion included) for "
        "`couav energy predict --model FILE`",
    )
    d.set_defaults(func=run_diagnose)

    f = sub.add_parser("fit", help="fit a physics model to measured flights of one vehicle type")
    f.add_argument("measured", nargs="+", metavar="MEASURED")
    f.add_argument("--vehicle-type", help="vehicle type (default: from the records)")
    f.add_argument(
        "--causes", default="", help="comma-separated effects to fit too (e.g. wind,battery_sag)"
    )
    f.add_argument("-o", "--out", required=True, help="model file to write (JSON)")
    f.set_defaults(func=run_fit)

    pr = sub.add_parser("predict", help="energy and verdict per UAV for a plan")
    pr.add_argument(
        "plan",
        metavar="PLAN|TASK",
        help="plan JSON/YAML (uavs with waypoints, or a `couav plan` "
        "document), or a swarm task file",
    )
    pr.add_argument("--model", action="append", help="fitted model file (once per vehicle type)")
    pr.add_argument("--vehicle-type", help="vehicle type for plans that do not say")
    pr.add_argument(
        "--reserve", type=float, default=0.2, help="battery share to land with (default 0.2)"
    )
    pr.add_argument("--json", action="store_true")
    pr.set_defaults(func=run_predict)

    c = sub.add_parser("convert", help="turn a flight log into a flight record (CSV + JSON)")
    c.add_argument("log", metavar="LOG")
    c.add_argument(
        "out",
        metavar="OUT",
        help="output record path (NAME or NAME.csv); several flights: NAME-2...",
    )
    c.set_defaults(func=run_convert)


def _warnings_to_stderr() -> None:
    warnings.showwarning = lambda m, c, f, lineno, file=None, line=None: print(
        f"warning: {m}", file=sys.stderr
    )


def run_diagnose(args: argparse.Namespace) -> int:
    from couav.energy.diagnosis import diagnose
    from couav.energy.diagnosis.report import write_report
    from couav.energy.estimators.physics import PhysicsModel

    _warnings_to_stderr()
    model = PhysicsModel.load(args.model) if args.model else None
    d = diagnose(
        args.measured, vehicle=args.vehicle_type, model=model, keep_comparisons=bool(args.report)
    )
    if args.report:
        path = write_report(d, args.report)
        if not args.json:
            print(f"report: {path}")
    if args.save_model:
        path = d.model().save(args.save_model)
        if not args.json:
            print(f"model: {path}")
    if args.json:
        print(json.dumps(d.as_dict()))
    else:
        print(d.summary())
    return 0


def run_fit(args: argparse.Namespace) -> int:
    from couav.energy.diagnosis.core import load_measured, vehicle_for
    from couav.energy.estimators.physics import PhysicsModel

    _warnings_to_stderr()
    records = load_measured(args.measured)
    veh = vehicle_for(records, args.vehicle_type)
    causes = [c for c in args.causes.split(",") if c]
    m = PhysicsModel.fit(records, veh, causes)
    path = m.save(args.out)
    h = m.heldout
    print(
        f"{path}: {veh.name}, {len(m.flights)} flights, held-out energy error "
        f"{h.get('energy_error_pct', float('nan')):.2f} % ({h.get('cv', 'not validated')}), "
        f"prediction sigma {100 * m.energy_rel_sigma:.2f} %"
    )
    return 0


def run_predict(args: argparse.Namespace) -> int:
    from couav.energy.estimators.physics import PhysicsModel
    from couav.energy.feasibility import predict_plan, read_plan, routes_from_task
    from couav.errors import ValidationError
    from couav.swarm.task import parse_task
    from couav.swarm.task_file import read_document

    _warnings_to_stderr()
    models = [PhysicsModel.load(m) for m in args.model or []]
    doc = read_document(args.plan)
    if isinstance(doc, dict) and "actions" in doc:  # a swarm task file
        task, problems = parse_task(doc)
        if problems:
            raise ValidationError(problems)
        vt = args.vehicle_type or (models[0].vehicle.name if len(models) == 1 else None)
        if vt is None:
            raise ValidationError(
                "a task file does not say the vehicle type: pass --vehicle-type (or one --model)"
            )
        routes = routes_from_task(task, vt)
    else:
        routes = read_plan(args.plan, args.vehicle_type)
    f = predict_plan(routes, models or None, reserve=args.reserve)
    if args.json:
        print(json.dumps(f.as_dict()))
        return 0 if f.feasible else 3
    for v in f.uavs:
        print(
            f"{v.uav_id:10s} {v.vehicle_type:10s} {'OK  ' if v.feasible else 'FAIL'} energy "
            f"{v.energy_j / 1000:7.1f} "
            f"± {v.energy_sigma_j / 1000:.1f} kJ, {v.flight_time_s:6.0f} s, {v.distance_m:7.0f} "
            "m, battery left "
            f"{v.battery_left_pct:5.1f} % ({v.battery_left_low_pct:.1f} % at "
            f"{f.confidence_sigma:g} sigma)" + (f"  {v.reason}" if v.reason else "")
        )
    for s in f.suggestions:
        print(f"  to make it feasible: {s}")
    print("plan feasible" if f.feasible else "plan NOT feasible")
    return 0 if f.feasible else 3


def run_convert(args: argparse.Namespace) -> int:
    from pathlib import Path

    from couav.energy.logs import read_flights
    from couav.records import write_record

    _warnings_to_stderr()
    flights = read_flights(args.log)
    out = Path(args.out)
    stem = out.with_suffix("") if out.suffix == ".csv" else out
    for k, r in enumerate(flights):
        p = write_record(stem if k == 0 else stem.with_name(f"{stem.name}-{k + 1}"), r)
        print(f"{p}: {len(r)} rows, {r.t[-1]:.1f} s")
    return 0
