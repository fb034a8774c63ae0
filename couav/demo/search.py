"""The emergency search end to end: simulate, plan, check energy, fly with step sync, report.

``run_demo`` is what ``couav demo`` (and so ``make demo``) runs:

1. Starts ``couav sim`` (N vehicles), one ``couav agent`` per UAV (above ``HOST_AGENTS_ABOVE``
   UAVs, one ``couav agent --id uav1,uav2,...`` hosting them all) and ``couav monitor``, each
   its own process (``couav.supervise``: own process groups, stopped by pid at the end, on an
   error, on Ctrl-C and on SIGTERM). They meet on a private loopback Zenoh endpoint that the
   demo's own session listens on, so the demo never mixes with another couav on the machine.
   With ``--mesh TOPOLOGY`` (``couav.demo.placement``) the same processes run on a mesh of
   network stacks instead: the demo and the monitor in the ground station's, each UAV's
   vehicle and agent in its own, all reading the mesh's deployment file, and with
   ``--cut-ground S`` the ground station goes out of range mid-task.
2. Plans the search from where the UAVs really stand with the best planner, keeping only the
   synchronisation points that connectivity needs (``couav.plan.handoff``).
3. Predicts each UAV's energy for the task as the agents will fly it (couav's flight model) and
   refuses to fly when a pack would land below the reserve.
4. Shows the plan on the monitor, hands the task to the agents, which fly it with decentralised
   step synchronisation; a progress bar per UAV.
5. Measures what was flown from the agents' flight records and writes ``DIR/report.md``.
"""

from __future__ import annotations

import asyncio
import json
import math
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from couav.agent.flight import TRAJECTORY_TOLERANCE_S
from couav.agent.params import AgentParams
from couav.agent.services.base import Own
from couav.agent.services.collision import CollisionAvoidance
from couav.agent.services.config import CollisionConfig, GeofenceConfig
from couav.agent.services.geofence import FenceKeeping
from couav.agent.step_sync import TimelineSync
from couav.demo import analysis, report
from couav.demo.placement import OnOneMachine, on_mesh
from couav.energy.model import load_vehicle_type
from couav.energy.model.steps import AgentRule
from couav.errors import CouavError, Problem, ValidationError, number_or_problem
from couav.geo import GeoPoint, LocalFrame, grid_positions
from couav.mesh import GS, Topology
from couav.mesh.net import parse_rate
from couav.monitor.plan_view import route_energy
from couav.plan import planners
from couav.plan.handoff import flight_steps
from couav.plan.layers import BAND_M, KEEP_M, SLACK_S, Layers, layers, stacked
from couav.plan.problem import PlanningProblem, random_points
from couav.plan.trajectory import FlightLimits, alone_duration_s, flyable, with_return
from couav.plan.verifier import link_margins
from couav.records import read_record
from couav.supervise import Supervisor
from couav.swarm.distribute import run_task
from couav.swarm.energy_gate import EnergyRefused, energy_gate
from couav.swarm.fleet import Fleet
from couav.swarm.plan_task import LAYER_M, task_from_steps, task_from_trajectories
from couav.swarm.task import TaskGeofence
from couav.swarm.task_file import dump_task
from couav.transport import keys
from couav.transport.bus import Bus
from couav.transport.schemas import MonitorHello, MonitorPlan

TRAJECTORY_ACCEL_SHARE = 0.9  # of the vehicle's acceleration: the trajectories' (the rest tracks)
FENCE_MARGIN_M = 15.0  # the geofence beyond everything the plan flies at its speed
DEFAULT_HOME = GeoPoint(47.397742, 8.545594, 488.0)  # PX4 SITL's home: a field near Zurich
AUTOPILOTS = ("px4", "ardupilot")  # the simulator's personalities (couav sim --autopilot)
HOST_AGENTS_ABOVE = 4
"""Fleets larger than this fly with their agents hosted in one process (``couav agent --id
uav1,uav2,...``); up to it (the default demo, the tests) each agent is its own process."""
HOSTED_TARGET_DEVIATION_M = 1.0
"""Above ``HOST_AGENTS_ABOVE``, the most a rounded corner on a target passes from it: half the
visit radius left for the flight. At ``DemoOptions.target_deviation`` (1.5 m) the 20-UAV demo at
1x missed a target on two seeds of five (3 and 5): the trajectories passed them at 1.58 m, the
tracks at 2.05 and 2.18 m."""
REPLANS = 2
"""Plans at a shorter horizontal range tried where the layers cost the links (``_plan_task``)."""


@dataclass
class DemoOptions:
    uavs: int = 4
    points: int = 30
    area: float = 120.0  # side of the square search area, m
    speed: float = 4.0  # nominal speed, m/s (the field logs' 4 m/s)
    speedup: float = 10.0  # vehicle clock / wall clock
    seed: int = 1
    headless: bool = False  # no monitor process
    out: Path = Path("out/demo")
    comm_range: float = 20.0  # the fleet's communication range, m
    plan_margin: float = (
        5.0  # planned links stay this much shorter than the range (GPS, tracking, altitude layers)
    )
    alt: float = 10.0  # lowest flight altitude above home, m
    layer: float = LAYER_M  # altitude step between UAVs, so that crossing routes never meet, m
    spacing: float = 10.0  # metres between vehicles on the ground
    visit_radius: float = (
        2.0  # a target counts as visited when a flown track passes this close (GPS-class)
    )
    base_port: int | None = None  # simulator UDP base port; None: a free block
    http: str = "127.0.0.1:8080"
    home: GeoPoint = field(default_factory=lambda: DEFAULT_HOME)
    vehicle_type: str = "quad-3s"
    autopilot: str = "px4"  # the simulated autopilot: px4 or ardupilot (couav sim --autopilot)
    reserve_pct: float = 20.0  # refuse a plan that would land a pack below this
    # wall seconds from a step barrier's last arrival until the UAVs move on (the agents see the
    # arrival in telemetry, hear it, command the next leg through MAVSDK; measured on the 2-core
    # machine at 10x: 0.5-1.6 vehicle s a step, varying with the load), flown at the speed-up
    step_latency_s: float = 0.1
    flight: str = "trajectory"  # "trajectory": timed trajectories; "steps": a barrier per waypoint
    corner_deviation: float = (
        2.5  # m: how far a trajectory's rounded corner may pass from the plan's
    )
    target_deviation: float = 1.5  # m: ... and from a target it visits
    # m/s: the fastest the fleet flies to make up what its corners cost against the plan's
    # schedule (within the vehicle type's own limit); None: never faster than the plan. Off by
    # default: at 6 m/s the trajectories were 8-13 % shorter, but at a load of 4-5 the flights
    # of seeds 4 and 5 lost the link (true margins -1.96 / -1.33 m; docs/benchmarks.md, "Flight")
    catch_up_speed: float | None = None
    progress: bool = True
    mesh: str | None = None  # fly on a mesh of network namespaces of this topology (root)
    mesh_rate: str | None = None  # the mesh's per-link rate cap, e.g. 2mbit
    cut_ground_s: float = 0.0  # on a mesh: the ground station out of range this long mid-task
    keep_open: bool = False  # after landing, keep the monitor up for review until Ctrl-C
    offline: bool = False  # no MAVLink, no agents: the simulator's offline mode flies the task

    def layer_separation(self) -> tuple[float, float]:
        """The layers' band (m) and slack (s) for this flight (:func:`layer_separation`). Offline no
        agent flies the task (the simulator follows the timelines): no collision service reacts
        late, no soft sync lets a member fall behind, the layers' own defaults hold."""
        if self.offline:
            return BAND_M, SLACK_S
        return layer_separation(self.speed, self.speedup)

    def fence_margin(self) -> float:
        """How far (m) the geofence stands beyond everything flown (:func:`fence_margin`); offline
        no fence service looks ahead: ``FENCE_MARGIN_M``."""
        return FENCE_MARGIN_M if self.offline else fence_margin(self.speed, self.speedup)

    def check(self) -> None:
        problems = []
        # live: what 2 cores fly in real time; offline: what the planner and the model handle
        for name, hi in (
            ("uavs", 250 if self.offline else 20),
            ("points", 5000 if self.offline else 1000),
        ):
            if (
                n := number_or_problem(
                    getattr(self, name), name, problems, lo=1, hi=hi, integer=True
                )
            ) is not None:
                setattr(self, name, n)  # 4.0 is 4, as range() needs
        for name in (
            "area",
            "speed",
            "speedup",
            "comm_range",
            "alt",
            "spacing",
            "visit_radius",
            "corner_deviation",
            "target_deviation",
        ):
            number_or_problem(getattr(self, name), name, problems, lo=0, lo_open=True)
        if self.catch_up_speed is not None:
            number_or_problem(self.catch_up_speed, "catch_up_speed", problems, lo=0, lo_open=True)
        if self.flight not in ("trajectory", "steps"):
            problems.append(
                Problem("flight", f"must be 'trajectory' or 'steps', got {self.flight!r}")
            )
        if not (
            isinstance(self.plan_margin, (int, float)) and 0 <= self.plan_margin < self.comm_range
        ):
            problems.append(
                Problem("plan_margin", "must be at least 0 and below the communication range")
            )
        number_or_problem(self.cut_ground_s, "cut_ground_s", problems, lo=0, hi=3600)
        if self.mesh is not None:
            try:
                Topology.build(self.mesh, self.uavs)
            except ValidationError as e:
                problems += [
                    Problem(p.path.replace("topology", "mesh", 1), p.message) for p in e.problems
                ]
            try:
                parse_rate(self.mesh_rate)
            except ValidationError as e:
                problems += [Problem("mesh_rate", p.message) for p in e.problems]
        elif self.mesh_rate is not None or self.cut_ground_s:
            problems.append(Problem("mesh", "--mesh-rate and --cut-ground need --mesh"))
        if self.autopilot not in AUTOPILOTS:
            problems.append(
                Problem(
                    "autopilot", f"must be one of {', '.join(AUTOPILOTS)}, got {self.autopilot!r}"
                )
            )
        if self.offline and (self.mesh is not None or self.keep_open):
            problems.append(
                Problem("offline", "flies no processes: not with --mesh or --keep-open")
            )
        if self.keep_open and self.headless:
            problems.append(Problem("keep_open", "keeps the monitor open: not with --headless"))
        if problems:
            raise ValidationError(problems)


# --- ports -------------------------------------------------------------------------------------


def http_or_free(addr: str) -> str:
    """``addr`` when its port is free, else the same host on a port the OS picks."""
    host, _, port = addr.rpartition(":")
    try:
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host or "127.0.0.1", int(port)))
        return addr
    except (OSError, ValueError):
        return f"{host or '127.0.0.1'}:0"


# --- the run -----------------------------------------------------------------------------------


class Ticker:
    """One progress bar per UAV (steps done of steps in its task)."""

    def __init__(self, ids: list[str], enabled: bool) -> None:
        self.bars = {}
        if enabled:
            from tqdm import tqdm

            self.bars = {
                u: tqdm(
                    total=1,
                    desc=f"{u:>6}",
                    position=i,
                    unit="step",
                    leave=True,
                    file=sys.stderr,
                    bar_format="{desc} {bar} {n_fmt}/{total_fmt} steps {postfix}",
                )
                for i, u in enumerate(ids)
            }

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
    print(f"couav demo: {text}", file=sys.stderr, flush=True)


@dataclass
class Flown:
    """What the flying part decided and measured, for the report."""

    problem: PlanningProblem
    plan: object
    steps: object
    feasibility: object
    task_seconds: float
    trajectories: object = None  # couav.plan.trajectory.Trajectories when flown so
    layers: Layers | None = None  # each UAV's altitude layer (couav.plan.layers)


def run_demo(opts: DemoOptions) -> dict:
    """Run the whole demo; returns the final figures (the CLI prints them as JSON)."""
    opts.check()
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)

    def on_term(signum, frame):  # SIGTERM ends the demo like Ctrl-C: everything started is stopped
        raise KeyboardInterrupt

    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGTERM, on_term) if main else None
    try:
        if opts.offline:
            return _run_offline(opts, out)
        if opts.mesh is None:
            return _run(opts, out, OnOneMachine(out, opts.uavs, opts.base_port))
        http = None if opts.headless else http_or_free(opts.http)
        with on_mesh(opts.mesh, opts.uavs, opts.mesh_rate, opts.cut_ground_s, http) as place:
            return _run(opts, out, place)
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def _run(opts: DemoOptions, out: Path, place: OnOneMachine) -> dict:
    rec_dir = out / "records"
    for old in rec_dir.glob("*"):  # the report reads this run's records only
        old.unlink()
    ids = [f"uav{i + 1}" for i in range(opts.uavs)]
    frame = LocalFrame(opts.home)
    base = place.base_port
    home = f"{opts.home.lat},{opts.home.lon},{opts.home.alt}"
    conf = str(place.bus_file)  # what every child reads

    bus = Bus(place.bus)
    url = None
    summary = None
    try:
        with Supervisor(out / "logs") as sup:
            if not opts.headless:
                mon = sup.start(
                    "monitor",
                    place.argv(
                        GS,
                        "monitor",
                        "--http",
                        place.monitor_http(http_or_free(opts.http)),
                        "--config",
                        conf,
                        "--comm-range",
                        str(opts.comm_range),
                    ),
                )
                url = place.expose(mon.wait_for(r"serving (http://\S+)", 60).group(1))
                where = f" (forwarded into {place.mesh.namespace(GS)})" if place.mesh else ""
                _say(f"monitor at {url}{where}")
            sims = [
                sup.start(
                    name,
                    place.argv(
                        host,
                        "sim",
                        "--uavs",
                        str(opts.uavs),
                        *only,
                        "--base-port",
                        str(base),
                        "--home",
                        home,
                        "--spacing",
                        str(opts.spacing),
                        "--speedup",
                        str(opts.speedup),
                        "--seed",
                        str(opts.seed),
                        "--type",
                        opts.vehicle_type,
                        "--autopilot",
                        opts.autopilot,
                        "--record",
                        str(out / "sim"),
                    ),
                )
                for name, host, only in place.sims(ids)
            ]
            for sim in sims:
                sim.wait_for(r"couav sim: \d+ vehicle", 90)
            if place.mesh is None and opts.uavs > HOST_AGENTS_ABOVE:
                # one process for every agent (one MAVSDK, one Zenoh session): on the bus each is
                # its own agent, and twenty interpreters do not fight the simulator for 2 cores
                agents = [
                    sup.start(
                        "agents",
                        place.argv(
                            GS,
                            "agent",
                            "--id",
                            ",".join(ids),
                            "--base-port",
                            str(base),
                            "--config",
                            conf,
                            "--record",
                            str(rec_dir),
                        ),
                    )
                ]
                for u in ids:
                    agents[0].wait_for(rf"couav agent {u} connected to", 120)
            else:
                agents = [
                    sup.start(
                        u,
                        place.argv(
                            u,
                            "agent",
                            "--id",
                            u,
                            "--autopilot",
                            f"udpin://127.0.0.1:{base + i + 1}",
                            "--config",
                            conf,
                            "--record",
                            str(rec_dir),
                        ),
                    )
                    for i, u in enumerate(ids)
                ]
                for a in agents:
                    a.wait_for(r"connected to", 90)
            on = f", on {place.mesh.describe().splitlines()[0]}" if place.mesh else ""
            _say(
                f"simulator with {opts.uavs} UAVs at {opts.speedup:g}x, {opts.uavs} agents "
                f"connected{on}"
            )
            flown = asyncio.run(_fly(opts, bus, ids, sup, place))
            for a in agents:  # SIGTERM: each agent closes its record and leaves its UAV safe
                a.stop()
            if opts.keep_open and url is not None:
                for sim in sims:
                    sim.stop()
                summary = _summary(opts, out, frame, ids, rec_dir, flown, place)
                _keep_open(url, summary["report"], mon)
    finally:
        bus.close()
    if summary is None:
        summary = _summary(opts, out, frame, ids, rec_dir, flown, place)
    return summary


def _run_offline(opts: DemoOptions, out: Path) -> dict:
    """The same search without MAVLink or a bus: planned, verified and checked as the live demo
    does, flown by the simulator's offline mode (``couav sim --offline``, a process of its own:
    couav never imports the simulator) as the agents would fly it, barriers included, and reported
    from the navigation estimate the agents would have recorded."""
    rec_dir = out / "records"
    rec_dir.mkdir(parents=True, exist_ok=True)
    for old in rec_dir.glob("*"):
        old.unlink()
    ids = [f"uav{i + 1}" for i in range(opts.uavs)]
    t0 = time.monotonic()
    problem = _problem(opts, np.array([p[:2] for p in grid_positions(opts.uavs, opts.spacing)]))
    plan, steps, task, _fence, feas, trajectories, layering = _plan_task(opts, ids, problem)
    t_fly = time.monotonic()
    with Supervisor(out / "logs") as sup:
        sim = sup.couav(
            "sim",
            "sim",
            "--offline",
            str(out / "task.json"),
            "--record",
            str(rec_dir),
            "--seed",
            str(opts.seed),
            "--type",
            opts.vehicle_type,
        )
        done = sim.wait_for(r'^\{"task"', 3600)
        if sim.proc.wait(60) != 0:
            raise CouavError(f"the offline simulator failed: {sim.lines()[-1:]}")
    flown = json.loads(done.string)
    _say(
        f"flown offline: {opts.uavs} UAVs, {flown['flight_time_s']:.0f} s of flight in "
        f"{time.monotonic() - t_fly:.1f} s"
    )
    f = Flown(problem, plan, steps, feas, flown["flight_time_s"], trajectories, layering)
    frame = LocalFrame(opts.home)
    summary = _report(
        opts, out, frame, ids, rec_dir, f, record_of=lambda u: rec_dir / f"{u}.estimate.csv"
    )
    summary["wall_s"] = round(time.monotonic() - t0, 1)
    (out / "result.json").write_text(json.dumps(summary, indent=2))
    return summary


def _summary(
    opts: DemoOptions,
    out: Path,
    frame: LocalFrame,
    ids: list[str],
    rec_dir: Path,
    flown: Flown,
    place: OnOneMachine,
) -> dict:
    """The report from the agents' records (with --keep-open, written before the review)."""
    clocks = analysis.shared_clocks(rec_dir, ids, opts.speedup) if place.mesh else {}
    summary = _report(opts, out, frame, ids, rec_dir, flown, clocks)
    if place.mesh is not None:
        summary["mesh"] = place.figures(rec_dir)
        (out / "result.json").write_text(json.dumps(summary, indent=2))
    return summary


def _keep_open(url: str, report_path: str, monitor) -> None:
    """The flight is over and reported: the monitor stays up (trails, energy curves, events)
    until Ctrl-C or SIGTERM, or until the monitor itself stops."""
    _say(f"landed; report in {report_path}")
    _say(f"the monitor stays up for review at {url} (Ctrl-C to stop)")
    try:
        while monitor.alive():
            time.sleep(0.5)
        _say("the monitor stopped")
    except KeyboardInterrupt:
        _say("stopping the monitor")


def _problem(opts: DemoOptions, starts: np.ndarray) -> PlanningProblem:
    """The search's planning problem from where the UAVs stand."""
    return PlanningProblem(
        points=random_points(opts.points, opts.area, opts.seed),
        n_uavs=opts.uavs,
        comm_range=opts.comm_range - opts.plan_margin,
        depot=(0.0, 0.0),
        return_to_depot=False,
        starts=starts,
        speed=opts.speed,
    )


@dataclass(frozen=True, eq=False)
class _Laid:
    """A plan laid out to fly: its sync points, trajectories (None: steps) and layers."""

    plan: object
    steps: object
    trajectories: object
    layering: Layers
    limits: FlightLimits | None
    flown: list  # every horizontal path flown or planned (what the geofence must hold)
    planned_range_m: float


def _as_the_services_see(velocity: np.ndarray, speedup: float) -> Own:
    """A UAV in the air as its agent's cooperation services see it at the demo's speed-up: their
    reaction times (a status period, a command's latency of 0.05 wall s) are wall time, so in
    vehicle seconds they grow with the speed-up."""
    return Own(
        "demo",
        np.zeros(3),
        velocity,
        True,
        0.0,
        speedup,
        period_s=speedup / AgentParams().status_rate_hz,
        command_lag_s=0.05 * speedup,
    )


def layer_separation(speed_mps: float, speedup: float) -> tuple[float, float]:
    """How near (m) and how far apart in time (s) two UAVs of one altitude layer may pass and
    still meet the agents' collision service in this flight: the ``band_m`` and ``slack_s`` of
    :func:`couav.plan.layers.conflicts`, never below its defaults (``BAND_M``, ``SLACK_S``).

    The band is the radius the service keeps for a pair met head-on at the cruise speed
    (:meth:`CollisionAvoidance.radius`), with its reaction time (a status period and a command's
    latency) and a peer's status age in vehicle seconds: a wall period is ``speedup`` vehicle
    seconds, so at 10x the radius is 21 m where ``BAND_M`` is 12 (layer-mates planned 12 m apart
    sidestepped each other there, the 20-UAV demo's seed 4 at 10x). The slack is the phase gap
    the soft synchronisation lets two members reach: one behind by up to twice its tolerance
    (where its reference stops, :class:`couav.agent.trajectory.ReferenceClock`) and the
    references apart by the sync's slack (that seed's layer-mates met 6.8 s apart, where
    ``SLACK_S`` is 5)."""
    own = _as_the_services_see(np.zeros(3), speedup)
    radius = CollisionAvoidance(CollisionConfig()).radius(
        own, np.array([2.0 * speed_mps]), np.array([own.period_s])
    )
    slack = 2.0 * TRAJECTORY_TOLERANCE_S + TimelineSync.SLACK_S
    return max(BAND_M, float(radius[0])), max(SLACK_S, slack)


def fence_margin(speed_mps: float, speedup: float) -> float:
    """How far (m) the demo's geofence stands beyond everything flown: ``FENCE_MARGIN_M``, or
    more where the agents' fence look-ahead reaches farther (:meth:`FenceKeeping.stopping_point`
    of a UAV off its command at the cruise speed, with the reaction time of two status periods
    and a command's latency in vehicle seconds: 34 m at 10x). Within 15 m, UAVs turning a corner
    near the area's edge at 10x were held at the fence (6 s on the 20-UAV demo's seed 4: 7 s
    behind the fleet, 12 m out of range)."""
    own = _as_the_services_see(np.array([speed_mps, 0.0, 0.0]), speedup)
    keeper = FenceKeeping(GeofenceConfig(), list, lambda: None, CollisionConfig().accel_mps2)
    return max(FENCE_MARGIN_M, float(np.hypot(*keeper.stopping_point(own)[:2])))


def _lay_out(opts: DemoOptions, problem: PlanningProblem, vt) -> _Laid:
    """Plan (verified), its synchronisation points or timed trajectories, and their layers."""
    points, starts = problem.points, problem.starts
    plan = planners.plan(problem, "best")
    trajectories = limits = None
    if opts.flight == "trajectory":
        limits = FlightLimits(
            TRAJECTORY_ACCEL_SHARE * vt.limits.accel_h_mps2,
            max_deviation_m=opts.corner_deviation,
            target_deviation_m=min(
                opts.target_deviation,
                opts.corner_deviation,
                HOSTED_TARGET_DEVIATION_M if opts.uavs > HOST_AGENTS_ABOVE else math.inf,
            ),
            speed_max_mps=None
            if opts.catch_up_speed is None
            else min(opts.catch_up_speed, vt.limits.max_speed_h_mps),
        )
    # the schedule timed by each UAV's own motion (a flyable per route: 7x flyable's time at 20
    # UAVs, so above HOST_AGENTS_ABOVE the instant-turn schedule, made flyable as one warp)
    steps = flight_steps(problem, plan.routes, limits if opts.uavs <= HOST_AGENTS_ABOVE else None)
    flown = [points, starts, *(r.xy for r in steps.routes.routes)]  # relays range past targets
    if limits is not None:
        back = with_return(
            steps.routes,
            starts,
            opts.speed,
            comm_range=problem.comm_range,
            connectivity=problem.connectivity,
        )
        trajectories = flyable(back, limits, points)
        if opts.uavs <= HOST_AGENTS_ABOVE:  # one flyable per route: 7x flyable's time at 20 UAVs
            trajectories = replace(
                trajectories, alone_duration_s=alone_duration_s(back, limits, points)
            )
        flown += [r.xy for r in trajectories.routes.routes]  # and the rounded corners
        # layers apart only for UAVs whose trajectories come near each other; a barrier at every
        # waypoint shifts each UAV's timing by its own stops, so a task of steps keeps a layer each
        band_m, slack_s = opts.layer_separation()
        layering = layers(
            trajectories.routes,
            opts.comm_range,
            opts.layer,
            problem.connectivity,
            band_m=band_m,
            slack_s=slack_s,
        )
    else:
        layering = Layers(stacked(opts.uavs), math.nan, math.nan, 0)
    return _Laid(plan, steps, trajectories, layering, limits, flown, problem.comm_range)


def _plan_task(opts: DemoOptions, ids: list[str], problem: PlanningProblem):
    """Plan (verified), the synchronisation points or the timed trajectories, the task and its
    energy check: what flies.

    Where the layers leave the links less than ``KEEP_M`` in 3-D (twenty UAVs that all come
    near each other fly twenty layers, 57 m, and links planned horizontally up to the planning
    range are longer in 3-D by the layers between their ends), the search is planned again with
    its horizontal range shorter by what is missing, times the 3-D link's length over its
    horizontal one (1.5: a 15 m link across 12 m of layers), up to ``REPLANS`` times; the plan
    whose layers keep the largest 3-D margin flies. A plan at a shorter range is connected at the
    problem's own range as well."""
    t0 = time.monotonic()
    vt = load_vehicle_type(opts.vehicle_type)
    laid = _lay_out(opts, problem, vt)
    tried = [laid]
    # never shorter than what links the UAVs where they stand (the plan starts there)
    floor = 1.02 * float(
        problem.comm_range - link_margins(problem.starts[None], problem.comm_range)[0]
    )
    while (
        opts.flight == "trajectory"
        and len(tried) <= REPLANS
        and max(t.layering.margin_3d_m for t in tried) < KEEP_M
    ):
        short = KEEP_M - tried[-1].layering.margin_3d_m
        narrower = max(tried[-1].planned_range_m - min(1.5 * short, 4.0), floor)
        if narrower >= tried[-1].planned_range_m - 0.05:
            break
        _say(
            f"the layers leave the links {tried[-1].layering.margin_3d_m:.2f} m in 3-D: planned "
            f"again at a range of {narrower:.1f} m"
        )
        try:
            tried.append(_lay_out(opts, replace(problem, comm_range=narrower), vt))
        except (CouavError, ValidationError) as e:  # no plan at that range: the best so far
            _say(f"no plan at {narrower:.1f} m ({e})")
            break
    laid = max(tried, key=lambda t: t.layering.margin_3d_m if opts.flight == "trajectory" else 0)
    plan, steps, trajectories, layering, limits, flown = (
        laid.plan,
        laid.steps,
        laid.trajectories,
        laid.layering,
        laid.limits,
        laid.flown,
    )
    # the fence stands fence_margin() beyond everything flown, more by the longer braking of a
    # trajectory that catches up faster than the plan: the agents' fence look-ahead holds a UAV
    # whose stopping point would be outside (at 6 m/s 18 m of braking at 1 m/s^2, not 8)
    margin = opts.fence_margin()
    if limits is not None and limits.speed_max_mps is not None:
        fast = max(limits.speed_max_mps, opts.speed)
        margin += (fast**2 - opts.speed**2) / (2.0 * vt.limits.accel_h_mps2)
    lo = np.min([f.min(axis=0) for f in flown], axis=0) - margin
    hi = np.max([f.max(axis=0) for f in flown], axis=0) + margin
    fence = ((lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1]))
    geofence = TaskGeofence(polygon=fence, max_alt=opts.alt + opts.layer * layering.count + 10.0)
    if trajectories is not None:
        task = task_from_trajectories(
            trajectories.routes,
            ids,
            opts.home,
            alt_m=opts.alt,
            layer_m=opts.layer,
            name=f"search-{opts.seed}",
            geofence=geofence,
            layers=layering.index,
            # the lower layers wait on the ground and the fleet reaches its layers together,
            # except hosted fleets above real time: there a lift-off after its wait came 2.1-7.8
            # vehicle s late (the hosted agents' arm and take-off round trips; 10x seed 2), so
            # neighbours climbed up to 14 m off their layers' gap and the links broke (-2.15 m
            # true); taking off together, neighbours differ by that spread alone while they climb
            climb_speed_mps=(vt.motion.takeoff_speed_mps or vt.limits.speed_up_mps)
            if opts.uavs <= HOST_AGENTS_ABOVE or opts.speedup <= 1.0
            else None,
            # twenty layers, each next to a route it crosses: above each UAV's own home fix
            # adjacent ones flew 1.9 m apart, and collision avoidance sidestepped them off the plan
            shared_alt=opts.uavs > HOST_AGENTS_ABOVE,
            land_together=opts.uavs > HOST_AGENTS_ABOVE,
        )
        how = (
            f"timed trajectories of {trajectories.duration_s:.0f} s (the schedule and the way "
            f"home {trajectories.plan_duration_s:.0f} s), {layering.count} altitude layers "
            f"({layering.conflicts} pairs apart; planned link margin {layering.margin_3d_m:.2f} m "
            f"in 3-D, {layering.margin_m:.2f} m horizontally)"
        )
    else:
        task = task_from_steps(
            steps,
            ids,
            opts.home,
            alt_m=opts.alt,
            layer_m=opts.layer,
            name=f"search-{opts.seed}",
            sync_every_waypoint=True,
            geofence=geofence,
            layers=layering.index,
        )
        how = f"{len(steps.waypoints[0]) - 1} waypoints per UAV, a barrier at each"
    _say(
        f"planned {opts.points} targets in {time.monotonic() - t0:.1f} s: longest route "
        f"{plan.longest_route_m:.0f} m (proved lower bound {plan.lower_bound_m:.0f} m), "
        f"verified: {plan.verified}, {how}"
    )

    dump_task(task, Path(opts.out) / "task.json")  # what flies, for the report and a re-run
    # the same energy gate as Fleet.run and couav task run
    refused = None
    try:
        feas = energy_gate(
            task,
            None,
            opts.vehicle_type,
            reserve=opts.reserve_pct / 100,
            agent_rule=AgentRule(
                arrive_radius_m=AgentParams().acceptance_radius_m,
                barrier_latency_s=opts.step_latency_s * opts.speedup,
            ),
        )
    except EnergyRefused as e:
        refused, feas = e, e.feasibility
    if feas is None:
        raise CouavError("energy check: the energy model cannot fly this plan's task")
    for v in feas.uavs:
        _say(
            f"  {v.uav_id}: {v.energy_j / 1000:.1f} ± {v.energy_sigma_j / 1000:.1f} kJ "
            "predicted, "
            f"{v.battery_left_pct:.0f} % left at landing: "
            f"{'ok' if v.feasible else 'NOT FEASIBLE: ' + v.reason}"
        )
    if refused is not None:
        raise refused
    return plan, steps, task, fence, feas, trajectories, layering


async def _fly(
    opts: DemoOptions, bus: Bus, ids: list[str], sup: Supervisor, place: OnOneMachine
) -> Flown:
    """Plan from where the UAVs stand, check energy, publish the plan, fly it."""
    async with Fleet(bus=bus, name="demo", origin=opts.home) as fleet:
        await fleet.wait_for_uavs(ids, timeout=60)
        await fleet.until(
            lambda: all((s := fleet.status(u)) is not None and s.gps_ok for u in ids),
            60.0,
            "every UAV with a GPS fix",
        )
        problem = _problem(opts, np.array([fleet.position(u)[:2] for u in ids]))
        points = problem.points
        plan, steps, task, fence, feas, trajectories, layering = await asyncio.to_thread(
            _plan_task, opts, ids, problem
        )

        verdicts = {v.uav_id: v for v in feas.uavs}
        view = {
            "name": task.name,
            "origin": opts.home.as_dict(),
            "comm_range_m": opts.comm_range,
            "targets": [[float(x), float(y)] for x, y in points],
            "geofence": [list(p) for p in fence],
            "routes": [
                {
                    "uav": u,
                    # the schedule at its waypoints (its rows are denser where vehicle-timed)
                    "points": [
                        [float(x), float(y), opts.alt + int(layering.index[j]) * opts.layer]
                        for _, x, y in steps.waypoints[j]
                    ],
                    "times": [float(t) for t in steps.station_times_s[:, j]],
                    "energy_j": verdicts[u].energy_j,
                }
                for j, u in enumerate(ids)
            ],
        }
        for r in view["routes"]:  # the prediction's energy where it passes each point
            if verdicts[r["uav"]].track is not None:
                at, r["end_s"] = route_energy(r["points"], verdicts[r["uav"]].track)
                r["energy_at"] = list(at)
        shown = MonitorPlan(plan=view, started=True, t=time.time())
        answer = bus.queryable(
            keys.monitor_plan(), MonitorHello, lambda k, m: shown
        )  # a monitor that starts late asks
        bus.put(keys.monitor_plan(), shown)

        ticker = Ticker(ids, opts.progress)

        def progress(p) -> None:
            sup.check()  # a dead simulator or agent ends the demo with its log's name
            ticker.update(p)
            place.note_progress(p)

        t0 = time.monotonic()
        try:
            rep = await run_task(fleet, task, on_progress=progress, timeout=3600, energy=feas)
        finally:
            ticker.close()
            answer.close()
        if not rep.completed:
            raise CouavError(f"the task did not complete: {rep.reason}")
        _say(f"task completed in {time.monotonic() - t0:.0f} s wall time")
        return Flown(problem, plan, steps, feas, time.monotonic() - t0, trajectories, layering)


def _finite(x: float) -> float | None:
    return round(float(x), 2) if math.isfinite(x) else None


def _flow_figures(opts, ids, rec_dir, f, tracks, truth, flight_time, pred_kj, flown_kj) -> dict:
    """How the fleet flew its plan: the flight mode, hover while waiting, the timelines kept,
    the plan's own duration against the flight's, the prediction's error, and the smallest link
    margin of the vehicles' true positions (the simulator's truth records)."""
    level = f.layers.index if f.layers is not None else stacked(len(ids))
    alts = [opts.alt + int(k) * opts.layer for k in level]
    # hover, take-off and landing from the true positions where the simulator wrote them: an
    # agent's record repeats a position its telemetry has not renewed (a loaded machine at 10x:
    # 0.4-1 s at a time, several dozen times a flight), which reads as standing still, and its GPS
    # altitude strays past the cruise altitude's half-metre band, which reads as a descent
    takeoff_alt = None  # every UAV takes off to its own layer (plan_task)
    climbs = [
        analysis.climb_and_descent_s(tr, takeoff_alt or a, land_from_m=a)
        for tr, a in zip(truth or tracks, alts)
    ]
    if f.trajectories is not None:
        plan_s = f.trajectories.plan_duration_s
    else:
        plan_s = (
            f.steps.duration_s
            + max(float(np.linalg.norm(w[-1, 1:] - w[0, 1:])) for w in f.steps.waypoints)
            / opts.speed
        )  # the way home, as the trajectories fly it
    errors = [analysis.timeline_error_s(rec_dir, u) for u in ids if f.trajectories is not None]
    hover = [analysis.hover_s(tr) for tr in (truth or tracks)]
    out_figs = {
        "autopilot": opts.autopilot,
        "flight": opts.flight,
        "hover_s": [round(h, 1) for h in hover],
        "timeline_error_s_max": round(max(errors), 2) if errors else None,
        "plan_duration_s": round(float(plan_s), 1),
        "takeoff_landing_s": round(float(np.mean(climbs)), 1),
        "flight_time_ratio": round((flight_time - float(np.mean(climbs))) / plan_s, 3),
        "prediction_error_pct": [round(100 * (p / fl - 1), 2) for p, fl in zip(pred_kj, flown_kj)],
        "prediction_error_recorded_pct": [
            round(100 * (p / tr.energy_j * 1000 - 1), 2) for p, tr in zip(pred_kj, tracks)
        ],
    }
    if f.trajectories is not None:
        tj = f.trajectories
        out_figs["trajectory_duration_s"] = round(tj.duration_s, 1)
        instant = f.steps.instant_duration_s + plan_s - f.steps.duration_s  # turned instantly
        out_figs["plan_instant_duration_s"] = round(instant, 1)
        out_figs["flight_to_instant_ratio"] = round(
            (flight_time - float(np.mean(climbs))) / instant, 3
        )
        if tj.alone_duration_s is not None:  # the longest route flown alone, same limits
            out_figs["trajectory_alone_s"] = round(tj.alone_duration_s, 1)
        # how closely the fleet kept to its trajectories (flight against what it was given to fly),
        # and the hover the plan itself asks (its handoff windows wait for connectivity)
        out_figs["flight_to_trajectory_ratio"] = round(
            (flight_time - float(np.mean(climbs))) / tj.duration_s, 3
        )
        planned = [
            analysis.FlownTrack(u, r.times, np.column_stack([r.xy, np.full(len(r.xy), a)]), 0.0)
            for u, r, a in zip(ids, tj.routes, alts)
        ]
        planned_hover = [analysis.hover_s(tr) for tr in planned]
        out_figs["planned_hover_s"] = [round(h, 1) for h in planned_hover]
        # the hover no part of the plan asks: waiting for the others (the take-off barrier, the
        # trajectories' common start) and for the autopilot (its switch into offboard)
        out_figs["hover_wait_s"] = [round(max(h - p, 0.0), 1) for h, p in zip(hover, planned_hover)]
        out_figs["trajectory_lag_s_max"] = round(tj.lag_s_max, 2)
        _, planned_margin = analysis.link_margin(planned, opts.comm_range)
        if len(planned_margin):  # the trajectories' own, in 3-D with the altitude layers
            out_figs["min_link_margin_planned_m"] = round(float(planned_margin.min()), 2)
    else:
        out_figs["hover_wait_s"] = out_figs["hover_s"]  # a stop-and-go plan asks no hover
    if truth:
        _, margin = analysis.link_margin(truth, opts.comm_range)
        if len(margin):
            out_figs["min_link_margin_true_m"] = round(float(margin.min()), 2)
        # what the agents' collision service keeps: min_sep between any two whose altitudes are
        # inside its vertical band (layers farther apart cross freely)
        c = CollisionConfig()
        band = c.vertical_sep_m + c.altitude_uncertainty_m
        closest = analysis.closest_pass(truth, band)
        out_figs["closest_pass_true_m"] = round(closest, 2) if math.isfinite(closest) else None
    return out_figs


def _report(
    opts: DemoOptions,
    out: Path,
    frame: LocalFrame,
    ids: list[str],
    rec_dir: Path,
    f: Flown,
    clocks: dict | None = None,
    record_of=None,
) -> dict:
    """The figures and plots from each UAV's record (``record_of(id)``: default its agent's latest
    record in ``rec_dir``)."""
    tracks = []
    for u in ids:
        files = (
            sorted(rec_dir.glob(f"{u}-*.csv"))
            if record_of is None
            else [p for p in [record_of(u)] if p.exists()]
        )
        if not files:
            raise CouavError(f"{u} left no flight record in {rec_dir}")
        record = read_record(files[-1])
        tracks.append(analysis.track_from_record(record, frame, (clocks or {}).get(u)))
    points = f.problem.points
    truth = analysis.true_tracks(out / "sim", ids)
    # visited: by the agents' tracks (what the fleet knows, the radius GPS-class); by the
    # simulator's truth beside it: the vehicles navigate on their estimates, which stray 2-3.6 m
    # from the truth at times, so neither count is the other's
    visited = analysis.visited_targets(tracks, points, opts.visit_radius)
    visited_true = analysis.visited_targets(truth, points, opts.visit_radius) if truth else None
    ts, margin = analysis.link_margin(tracks, opts.comm_range)
    airborne = [tr.t[tr.xyz[:, 2] > 1.0] for tr in tracks]
    airborne = [a for a in airborne if len(a)]
    flight_time = max(a[-1] for a in airborne) - min(a[0] for a in airborne) if airborne else 0.0

    pred_kj = [v.energy_j / 1000 for v in f.feasibility.uavs]
    sig_kj = [v.energy_sigma_j / 1000 for v in f.feasibility.uavs]
    # what the packs delivered: the simulator's own battery where it wrote its truth (an agent's
    # record integrates BATTERY_STATUS, which a 10x simulator streams at a tenth of a vehicle Hz,
    # so a take-off's peak or a hover's power is held for 10 s: 1-7 % off per UAV, measured), else
    # the agents' records
    recorded_kj = [tr.energy_j / 1000 for tr in tracks]
    flown_kj = [tr.energy_j / 1000 for tr in truth] if truth else recorded_kj
    report.plot_trajectories(
        out / "trajectories.png", [w[:, 1:] for w in f.steps.waypoints], tracks, points, visited
    )
    report.plot_energy(out / "energy.png", ids, pred_kj, sig_kj, flown_kj)
    report.plot_link_margin(out / "link_margin.png", ts, margin, opts.comm_range)
    summary = {
        "uavs": opts.uavs,
        "points": opts.points,
        "visited": int(visited.sum()),
        "visited_true": None if visited_true is None else int(visited_true.sum()),
        "connected_throughout": bool(len(margin) > 0 and margin.min() > 0)
        if opts.uavs > 1
        else True,
        "min_link_margin_m": round(float(margin.min()), 2) if len(margin) else None,
        **(
            {
                "layers": f.layers.count,
                "planned_link_margin_3d_m": _finite(f.layers.margin_3d_m),
                "planned_link_margin_m": _finite(f.layers.margin_m),
            }
            if f.layers is not None
            else {}
        ),
        "longest_route_m": round(f.plan.longest_route_m, 1),
        "lower_bound_m": round(f.plan.lower_bound_m, 1),
        "plan_verified": f.plan.verified,
        "flight_time_s": round(float(flight_time), 1),
        "energy_predicted_kj": [round(x, 2) for x in pred_kj],
        "energy_flown_kj": [round(x, 2) for x in flown_kj],
        "energy_flown_from": "simulator" if truth else "records",
        "energy_recorded_kj": [round(x, 2) for x in recorded_kj],
        **_flow_figures(opts, ids, rec_dir, f, tracks, truth, flight_time, pred_kj, flown_kj),
    }
    rows = [
        {
            "id": u,
            "route_m": float(f.steps.routes[j].length),
            "predicted_kj": pred_kj[j],
            "sigma_kj": sig_kj[j],
            "flown_kj": flown_kj[j],
        }
        for j, u in enumerate(ids)
    ]
    summary["report"] = str(report.write_report(out, summary, rows))
    (out / "result.json").write_text(json.dumps(summary, indent=2))
    return summary
