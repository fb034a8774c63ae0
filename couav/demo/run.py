"""``couav demo``: the paper's emergency search, planned, flown and watched, on one machine.

1. Starts ``couav sim`` (N vehicles), one ``couav agent`` per UAV and ``couav monitor``,
   each its own process (``couav.supervise``: own process groups, stopped by pid at the
   end, on an error and on Ctrl-C). They meet on a private loopback Zenoh endpoint, so
   the demo never mixes with another couav on the machine.
2. Draws random targets, plans connected routes with the best planner, predicts each
   UAV's energy with couav's flight model and refuses to fly when a pack would land
   below the reserve.
3. Shows the plan on the monitor, hands the task to the agents (``couav.Fleet.run``),
   which fly it with decentralised step synchronisation; a progress bar per UAV.
4. Writes ``DIR/report.md`` with PNG plots (flown over planned trajectories, energy
   predicted against flown, the smallest link margin over time) and returns the figures.
"""

from __future__ import annotations

import asyncio
import logging
import math
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from couav.errors import CouavError, ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.supervise import Supervisor
from couav.transport import Bus, BusConfig, free_port, keys, loopback

log = logging.getLogger("couav.demo")

HOME = GeoPoint(47.397742, 8.545594, 488.0)
VEHICLE = "quad-3s"
SPACING_M = 5.0
RESERVE_SOC = 0.25  # refuse a plan that would land any pack below 25 %
VISIT_RADIUS_M = 3.0  # a target is visited when a UAV's flown path passes this close (GPS and controller)


@dataclass(frozen=True)
class DemoConfig:
    uavs: int = 4
    points: int = 30
    area: float = 120.0
    speed: float = 4.0
    speedup: float = 10.0
    seed: int = 1
    comm_range: float = 40.0
    alt: float = 15.0
    link_margin: float = 4.0  # m: the planner keeps the links this much under the range (GPS, tracking error)
    headless: bool = False
    http: str = "127.0.0.1:8080"
    out: str = "out/demo"

    def __post_init__(self) -> None:
        problems = []
        if not 1 <= self.uavs <= 20:
            problems.append(("uavs", "must be between 1 and 20"))
        if not 1 <= self.points <= 500:
            problems.append(("points", "must be between 1 and 500"))
        for name, lo, hi in (("area", 10, 2000), ("speed", 0.5, 15), ("speedup", 0.5, 50), ("comm_range", 5, 2000),
                             ("alt", 3, 100)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                problems.append((name, f"must be in [{lo}, {hi}], got {v!r}"))
        if not (isinstance(self.link_margin, (int, float)) and 0 <= self.link_margin < self.comm_range):
            problems.append(("link_margin", f"must be in [0, comm_range), got {self.link_margin!r}"))
        if problems:
            from couav.errors import Problem

            raise ValidationError([Problem(p, m) for p, m in problems])


@dataclass
class Track:
    """What the demo heard from one UAV: wall time, local position, vehicle time, battery power."""

    t: list[float] = field(default_factory=list)
    enu: list[tuple[float, float, float]] = field(default_factory=list)
    vt: list[float] = field(default_factory=list)
    power: list[float] = field(default_factory=list)


def _http_free(addr: str) -> str:
    host, _, port = addr.rpartition(":")
    try:
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host or "127.0.0.1", int(port)))
        return addr
    except (OSError, ValueError):
        return f"{host or '127.0.0.1'}:0"


def _udp_base(n: int) -> int:
    """A base port whose next n UDP ports are free (vehicle i sends to base+i)."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + n >= 65535:
            continue
        socks = []
        try:
            for i in range(1, n + 1):
                u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(u)
                u.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for u in socks:
                u.close()
    raise CouavError("no free block of UDP ports for the simulator")


def run_demo(cfg: DemoConfig) -> dict:
    """Run the whole demo; returns the final figures (the CLI prints them as JSON)."""
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    stop = threading.Event()

    def on_term(signum, frame):  # SIGTERM ends the demo like Ctrl-C: everything started is stopped
        stop.set()
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term) if threading.current_thread() is threading.main_thread() else None
    try:
        with Supervisor(out / "logs") as sup:
            return _run(cfg, out, sup)
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def _say(cfg: DemoConfig, text: str) -> None:
    print(f"couav demo: {text}", file=sys.stderr if cfg.headless else sys.stdout, flush=True)


def _run(cfg: DemoConfig, out: Path, sup: Supervisor) -> dict:
    ids = [f"uav{i + 1}" for i in range(cfg.uavs)]
    zport = free_port()
    mon_toml = out / "monitor.toml"
    mon_toml.write_text(f'[bus]\nlisten = ["{loopback(zport)}"]\nrendezvous = "off"\n')
    peer_toml = out / "peer.toml"
    peer_toml.write_text(f'[bus]\nconnect = ["{loopback(zport)}"]\nlisten = ["{loopback(0)}"]\nrendezvous = "off"\n')
    from couav.energy.model import load_vehicle_type

    b = load_vehicle_type(VEHICLE).battery
    capacity_kj = b.cells * 3.7 * b.capacity_mah / 1000.0 * 3.6
    monitor = sup.couav("monitor", "monitor", "--http", _http_free(cfg.http), "--zenoh", str(mon_toml),
                        "--comm-range", str(cfg.comm_range), "--battery-capacity-kj", f"{capacity_kj:.1f}")
    url = monitor.wait_for(r"serving (http://\S+)", 30).group(1)
    _say(cfg, f"monitor at {url}")
    base = _udp_base(cfg.uavs)
    sim = sup.couav("sim", "sim", "--uavs", str(cfg.uavs), "--base-port", str(base), "--speedup", str(cfg.speedup),
                    "--seed", str(cfg.seed), "--home", f"{HOME.lat},{HOME.lon},{HOME.alt}",
                    "--spacing", str(SPACING_M), "--type", VEHICLE, "--record", str(out / "sim-records"))
    sim.wait_for(r"couav sim: \d+ vehicle", 60)
    agents = [sup.couav(u, "agent", "--id", u, "--autopilot", f"udpin://127.0.0.1:{base + i + 1}",
                        "--zenoh", str(peer_toml), "--record", str(out / "records")) for i, u in enumerate(ids)]
    for a in agents:
        a.wait_for(r"connected to", 60)
    _say(cfg, f"simulator with {cfg.uavs} UAVs at {cfg.speedup:g}x, {cfg.uavs} agents up")
    return asyncio.run(_fly(cfg, out, sup, ids, BusConfig(listen=(loopback(0),), connect=(loopback(zport),)), url))


async def _fly(cfg: DemoConfig, out: Path, sup: Supervisor, ids: list[str], bus_config: BusConfig, url: str) -> dict:
    from couav.transport.messages import MonitorHello, MonitorPlan
    from couav.monitor.plan_view import plan_view_from_routes
    from couav.plan import base as planning
    from couav.plan.problem import Problem, random_points
    from couav.swarm.fleet import Fleet
    from couav.swarm.validate import check_task
    from couav.demo import mission, report

    frame = LocalFrame(HOME)
    tracks = {u: Track() for u in ids}

    def on_status(st) -> None:
        tr = tracks.get(st.id)
        if tr is None:
            return
        e, n, up = frame.to_enu(st.lat, st.lon, st.alt)
        tr.t.append(time.monotonic())
        tr.enu.append((float(e), float(n), float(up)))
        tr.vt.append(st.vt)
        tr.power.append(st.battery_v * st.battery_a if st.battery_v is not None and st.battery_a is not None
                        else float("nan"))

    bus = Bus(bus_config)
    try:
        async with Fleet(bus=bus, name="demo") as fleet:
            fleet.on_status(on_status)
            await fleet.wait_for_uavs(ids, timeout=30.0)
            await fleet.until(lambda: all((s := fleet.status(u)) is not None and s.gps_ok for u in ids), 30.0,
                              "every UAV with a GPS fix")
            starts = np.array([tracks[u].enu[-1][:2] for u in ids])
            # plan
            targets = random_points(cfg.points, cfg.area, cfg.seed) - cfg.area / 2
            problem = Problem(points=targets, n_uavs=cfg.uavs, comm_range=cfg.comm_range - cfg.link_margin,
                              speed=cfg.speed,
                              starts=starts, return_to_depot=False)
            plan = await asyncio.get_running_loop().run_in_executor(None, planning.plan, problem, "best")
            st = mission.stations_of(plan.routes)
            _say(cfg, f"plan ({plan.algo}): {cfg.points} targets, longest route {plan.longest_route_m:.0f} m "
                      f"(lower bound {plan.lower_bound_m:.0f} m), {st.steps} synchronised steps")
            # energy before takeoff
            energy = mission.predict_energy(st, starts, alt=cfg.alt, speed=cfg.speed, vehicle=VEHICLE)
            low = [u for u, s in zip(ids, energy["soc_end"]) if s < RESERVE_SOC]
            if low:
                raise CouavError(f"energy check: {', '.join(low)} would land below {RESERVE_SOC:.0%} "
                                 "of its battery; nothing flies")
            _say(cfg, "energy check: every UAV lands with at least "
                      f"{min(energy['soc_end']):.0%} (predicted {sum(energy['energy_j']) / 1000:.1f} kJ in all)")
            half = float(np.abs(np.vstack([st.pos.reshape(-1, 2), targets])).max()) + 10.0
            doc = mission.search_task(st, ids, starts, origin=HOME, alt=cfg.alt, speed=cfg.speed,
                                      name=f"search-{cfg.seed}", geofence_half_m=half)
            task = check_task(doc)  # every rule of a task file, before anything moves
            view = plan_view_from_routes(plan.routes, targets, ids, alt=cfg.alt, name=task.name, origin=HOME,
                                         geofence=[(-half, -half), (half, -half), (half, half), (-half, half)],
                                         comm_range_m=cfg.comm_range, energy_j=energy["energy_j"])
            shown = {"msg": MonitorPlan(plan=view.to_json(), started=False, t=time.time())}
            bus.queryable(keys.monitor_plan(), MonitorHello, lambda k, m: shown["msg"])
            bus.put(keys.monitor_plan(), shown["msg"])
            # fly
            bars = _bars(cfg, ids)
            t0 = time.monotonic()
            shown["msg"] = MonitorPlan(plan=view.to_json(), started=True, t=time.time())
            bus.put(keys.monitor_plan(), shown["msg"])

            def progress(p) -> None:
                sup.check()
                if bars:
                    bar = bars[p.uav_id]
                    bar.total = p.steps_total
                    bar.n = p.steps_done
                    bar.set_postfix_str(p.state)
                    bar.refresh()

            try:
                result = await fleet.run(task, on_progress=progress, timeout=max(600.0, 20 * max(energy["flight_s"])))
            finally:
                for bar in (bars or {}).values():
                    bar.close()
            flight_wall_s = time.monotonic() - t0
            _say(cfg, result.summary().splitlines()[0])
            await asyncio.sleep(1.0)  # the last statuses after landing
    finally:
        bus.close()
    return report.write(out, cfg=cfg, ids=ids, targets=targets, plan=plan, stations=st, starts=starts,
                        tracks=tracks, energy=energy, result=result, flight_wall_s=flight_wall_s,
                        visit_radius=VISIT_RADIUS_M, url=url)


def _bars(cfg: DemoConfig, ids: list[str]):
    if cfg.headless:
        return None
    from tqdm import tqdm

    return {u: tqdm(total=1, desc=u, unit="step", position=i, leave=True, dynamic_ncols=True)
            for i, u in enumerate(ids)}
