"""The emergency search end to end: simulate, plan, check energy, fly with step sync, report.

``run_demo`` is what ``couav demo`` (and so ``make demo``) runs. It starts the
simulator, one agent per UAV and the monitor as separate processes (as a
ground station and a fleet would run them), plans the search from where the
UAVs really stand with the best planner, predicts each battery's energy before
take-off, flies the plan as a synchronised task, and measures what was flown
from the agents' flight records. Every process it started is stopped when it
ends, also on Ctrl-C or an error.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from couav.demo import analysis, report
from couav.energy.predict import UAVRoute, predict_plan
from couav.errors import CouavError, ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.plan import base as planner
from couav.plan.handoff import flight_steps
from couav.plan.problem import Problem, random_points
from couav.records import read_record
from couav.supervise import Supervisor
from couav.swarm.fleet import Fleet
from couav.swarm.plan_task import task_from_steps
from couav.swarm.run import run_task
from couav.transport import keys
from couav.transport.config import BusConfig
from couav.transport.messages import MonitorPlan

log = logging.getLogger(__name__)

DEFAULT_HOME = GeoPoint(47.397742, 8.545594, 488.0)  # PX4 SITL's home: a field near Zurich


@dataclass
class DemoOptions:
    uavs: int = 4
    points: int = 30
    area: float = 120.0           # side of the square search area, m
    speed: float = 4.0            # nominal speed, m/s (the field logs' 4 m/s)
    speedup: float = 10.0         # vehicle clock / wall clock
    seed: int = 1
    headless: bool = False        # no monitor process
    out: Path = Path("out/demo")
    comm_range: float = 20.0      # the fleet's communication range, m
    plan_margin: float = 5.0      # planned links stay this much shorter than the range (GPS, tracking, altitude layers)
    alt: float = 10.0             # lowest flight altitude above home, m
    layer: float = 2.0            # altitude step between UAVs, m
    spacing: float = 5.0          # metres between vehicles on the ground
    visit_radius: float = 2.0     # a target counts as visited when a flown track passes this close (GPS-class)
    base_port: int = 14540
    http: str = "127.0.0.1:8080"
    home: GeoPoint = field(default_factory=lambda: DEFAULT_HOME)
    vehicle_type: str = "quad-3s"
    progress: bool = True

    def check(self) -> None:
        problems = []
        if self.uavs < 1:
            problems.append(("uavs", "need at least one UAV"))
        if self.points < 1:
            problems.append(("points", "need at least one target"))
        for name in ("area", "speed", "speedup", "comm_range", "alt", "spacing", "visit_radius"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                problems.append((name, f"must be a positive number, got {v!r}"))
        if not 0 <= self.plan_margin < self.comm_range:
            problems.append(("plan_margin", "must be at least 0 and below the communication range"))
        if problems:
            from couav.errors import Problem as P

            raise ValidationError([P(k, m) for k, m in problems])


class Ticker:
    """One progress bar per UAV (steps done of steps in its task)."""

    def __init__(self, ids: list[str], total: int, enabled: bool) -> None:
        self.bars = {}
        if enabled:
            from tqdm import tqdm

            self.bars = {u: tqdm(total=total, desc=f"{u:>6}", position=i, unit="step", leave=True,
                                 bar_format="{desc} {bar} {n_fmt}/{total_fmt} steps {postfix}", file=sys.stderr)
                         for i, u in enumerate(ids)}

    def update(self, p) -> None:
        bar = self.bars.get(p.uav_id)
        if bar is not None:
            bar.total = p.steps_total
            bar.n = p.steps_done
            bar.set_postfix_str(p.state)
            bar.refresh()

    def close(self) -> None:
        for b in self.bars.values():
            b.close()


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


async def _fly(opts: DemoOptions, config: BusConfig, frame: LocalFrame, ids: list[str]):
    """Plan from where the UAVs stand, check energy, publish the plan, fly it; returns what was decided."""
    async with Fleet(config, name="demo", origin=opts.home) as fleet:
        await fleet.wait_for_uavs(ids, timeout=60)
        starts = np.array([fleet.position(u)[:2] for u in ids])
        points = random_points(opts.points, opts.area, opts.seed)
        problem = Problem(points=points, n_uavs=opts.uavs, comm_range=opts.comm_range - opts.plan_margin,
                          depot=(0.0, 0.0), return_to_depot=False, starts=starts, speed=opts.speed)
        t0 = time.monotonic()
        plan = await asyncio.to_thread(planner.plan, problem, "best")
        steps = flight_steps(problem, plan.routes)
        _say(f"planned {opts.points} targets for {opts.uavs} UAVs in {time.monotonic() - t0:.1f} s: longest route "
             f"{plan.longest_route_m:.0f} m (proved lower bound {plan.lower_bound_m:.0f} m), verified: {plan.verified}, "
             f"{len(steps.sync_points) - 1} synchronised steps")

        alts = [opts.alt + j * opts.layer for j in range(opts.uavs)]
        routes = [UAVRoute(u, opts.vehicle_type,
                           [[float(x - starts[j][0]), float(y - starts[j][1]), alts[j]] for _, x, y in steps.waypoints[j][1:]]
                           + [[0.0, 0.0, alts[j]]], speed_mps=opts.speed)
                  for j, u in enumerate(ids)]
        feas = predict_plan(routes)
        for v in feas.uavs:
            _say(f"  {v.uav_id}: {v.energy_j / 1000:.1f} ± {v.energy_sigma_j / 1000:.1f} kJ, "
                 f"{v.battery_left_pct:.0f} % left at landing: {'ok' if v.feasible else 'NOT FEASIBLE ' + v.reason}")
        if not feas.feasible:
            raise CouavError("the plan is not feasible on these batteries: " +
                             "; ".join(f"{v.uav_id}: {', '.join(v.suggestions) or v.reason}" for v in feas.uavs if not v.feasible))

        task = task_from_steps(steps, ids, opts.home, alt_m=opts.alt, layer_m=opts.layer, name="search")
        energies = {v.uav_id: v.energy_j for v in feas.uavs}
        view = {
            "name": "search", "origin": opts.home.as_dict(), "comm_range_m": opts.comm_range,
            "targets": [[float(x), float(y)] for x, y in points],
            "routes": [{"uav": u, "points": [[float(x), float(y), alts[j]] for _, x, y in steps.routes[j].waypoints],
                        "times": [float(t) for t, _, _ in steps.routes[j].waypoints], "energy_j": energies[u]}
                       for j, u in enumerate(ids)],
        }
        fleet.bus.put(keys.monitor_plan(), MonitorPlan(plan=view, started=True, t=time.time()))

        ticker = Ticker(ids, len(steps.sync_points) + 1, opts.progress)
        try:
            rep = await run_task(fleet, task, on_progress=ticker.update, timeout=3600)
        finally:
            ticker.close()
        if not rep.completed:
            raise CouavError(f"the task did not complete: {rep.reason}")
        _say(f"task completed in {rep.duration_s:.0f} s wall time")
        return problem, plan, steps, feas, alts


def run_demo(opts: DemoOptions) -> dict:
    opts.check()
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    rec_dir = out / "records"
    for old in rec_dir.glob("*"):  # the report reads this run's records only
        old.unlink()
    frame = LocalFrame(opts.home)
    ids = [f"uav{i + 1}" for i in range(opts.uavs)]
    config = BusConfig.local()
    home = f"{opts.home.lat},{opts.home.lon},{opts.home.alt}"

    with Supervisor(out / "logs") as sup:
        sim = sup.couav("sim", "sim", "--uavs", str(opts.uavs), "--base-port", str(opts.base_port), "--home", home,
                        "--spacing", str(opts.spacing), "--speedup", str(opts.speedup), "--seed", str(opts.seed),
                        "--type", opts.vehicle_type, "--record", str(out / "sim"))
        sim.wait_for(r"couav sim: \d+ vehicle", 90)
        agents = [sup.couav(u, "agent", "--id", u, "--autopilot", f"udpin://127.0.0.1:{opts.base_port + i + 1}",
                            "--record", str(rec_dir)) for i, u in enumerate(ids)]
        if not opts.headless:
            mon = sup.couav("monitor", "monitor", "--http", opts.http, "--comm-range", str(opts.comm_range))
            url = mon.wait_for(r"serving (http://\S+)", 60).group(1)
            _say(f"monitor: {url}")
        for a in agents:
            a.wait_for(r"connected", 90)
        _say(f"{opts.uavs} agents connected to their simulated autopilots")
        problem, plan, steps, feas, alts = asyncio.run(_fly(opts, config, frame, ids))
        for a in agents:  # SIGTERM: each agent closes its record and leaves its UAV safe
            a.stop()
        sim.stop()

    tracks = []
    for u in ids:
        files = sorted(p for p in rec_dir.glob(f"{u}-*.csv") if not p.name.endswith(".truth.csv"))
        if not files:
            raise CouavError(f"{u} left no flight record in {rec_dir}")
        tracks.append(analysis.track_from_record(read_record(files[-1]), frame))
    visited = analysis.visited_targets(tracks, problem.points, opts.visit_radius)
    ts, margin = analysis.link_margin(tracks, opts.comm_range)
    airborne = [tr.t[tr.xyz[:, 2] > 1.0] for tr in tracks]
    flight_time = (max(a[-1] for a in airborne if len(a)) - min(a[0] for a in airborne if len(a))) if any(len(a) for a in airborne) else 0.0

    report.plot_trajectories(out / "trajectories.png", [w[:, 1:] for w in steps.waypoints], tracks, problem.points, visited)
    pred_kj = [v.energy_j / 1000 for v in feas.uavs]
    sig_kj = [v.energy_sigma_j / 1000 for v in feas.uavs]
    flown_kj = [tr.energy_j / 1000 for tr in tracks]
    report.plot_energy(out / "energy.png", ids, pred_kj, sig_kj, flown_kj)
    report.plot_link_margin(out / "link_margin.png", ts, margin, opts.comm_range)
    summary = {
        "uavs": opts.uavs, "points": opts.points, "visited": int(visited.sum()),
        "connected_throughout": bool(len(margin) > 0 and margin.min() > 0) if opts.uavs > 1 else True,
        "min_link_margin_m": round(float(margin.min()), 2) if len(margin) else None,
        "longest_route_m": round(plan.longest_route_m, 1), "lower_bound_m": round(plan.lower_bound_m, 1),
        "plan_verified": plan.verified, "flight_time_s": round(float(flight_time), 1),
        "energy_predicted_kj": [round(x, 2) for x in pred_kj], "energy_flown_kj": [round(x, 2) for x in flown_kj],
    }
    rows = [{"id": u, "route_m": float(steps.routes[j].length), "predicted_kj": pred_kj[j], "sigma_kj": sig_kj[j],
             "flown_kj": flown_kj[j]} for j, u in enumerate(ids)]
    summary["report"] = str(report.write_report(out, summary, rows))
    (out / "result.json").write_text(json.dumps(summary, indent=2))
    return summary
