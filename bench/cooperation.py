"""The agents' safety services: encounters flown with and without them, and what they cost.

Part 1 (flight): ``couav sim`` with 4 vehicles and one ``couav agent`` per UAV, commands only
(no application-side service). Each scenario (head-on swap, perpendicular crossing, overtaking,
four UAVs swapping the corners of a 40 m square through its centre) is flown twice in this run:
by agents with their default services (collision avoidance, ``min_sep`` 5 m) and by agents
started with ``--no-service all``. Per scenario: the smallest true separation (the simulator's
truth records, never what the agents saw) and the vehicle seconds until every UAV is at its
target. Part 2 (CPU): one agent's guard (its services and its peer table) at a fleet of 21 (20
peers, each heard at the status rate), against the same guard with every service off: the
process time each adds per status tick, as a share of one core at 10 Hz.

    .venv/bin/python -m bench.cooperation [--speedup 5] [--peers 20] [--ticks 2000] [--no-flight]
                                          [--keep DIR]

Prints a table, then as its last line one JSON object with the figures issue #15 names.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from couav.geo import LocalFrame

UAVS = ("uav1", "uav2", "uav3", "uav4")
ALT = 10.0
MIN_SEP = 5.0  # the agents' default
PARK = {"uav1": (-30, -40), "uav2": (-10, -40), "uav3": (10, -40), "uav4": (30, -40)}

# name: (starts, targets, speeds) in the fleet's frame (east, north), 5 m/s unless given
SCENARIOS: dict[str, tuple[dict, dict, dict]] = {
    # the issue's deadlock: uav1 (0,30)->(40,30), uav2 (34,30)->(-6,30)
    "head-on": ({"uav1": (0, 30), "uav2": (34, 30)}, {"uav1": (40, 30), "uav2": (-6, 30)}, {}),
    "crossing": ({"uav1": (-30, 40), "uav2": (0, 10)}, {"uav1": (30, 40), "uav2": (0, 70)}, {}),
    # uav1 at 5 m/s catches up with uav2 at 2 m/s on the same line
    "overtaking": (
        {"uav1": (-20, 40), "uav2": (-8, 40)},
        {"uav1": (60, 40), "uav2": (30, 40)},
        {"uav2": 2.0},
    ),
    "four corners through the centre": (
        {"uav1": (-20, 20), "uav2": (20, 20), "uav3": (20, 60), "uav4": (-20, 60)},
        {"uav1": (20, 60), "uav2": (-20, 60), "uav3": (-20, 20), "uav4": (20, 20)},
        {},
    ),
}


class World:
    """``couav sim`` (4 vehicles, truth records) and one ``couav agent`` per UAV, each with
    ``agent_args`` (e.g. ``--no-service all``)."""

    def __init__(self, root: Path, speedup: float = 5.0, agent_args: tuple = ()) -> None:
        from importlib.resources import files

        from couav.supervise import Supervisor, free_udp_block
        from couav.transport.config import free_port

        self.root = root
        self.sup = Supervisor(root / "logs")
        self.rendezvous = free_port()
        self.env = {"COUAV_RENDEZVOUS": str(self.rendezvous)}
        base = self.base = free_udp_block(len(UAVS))
        self.agent_args = tuple(agent_args)
        vehicle = json.loads(files("couav.energy").joinpath("vehicles/quad-3s.json").read_text())
        vehicle["name"], vehicle["battery"]["capacity_mah"] = "quad-3s-test", 60000
        vehicle["nav"]["acceptance_radius_m"] = 0.5  # inside the agent's 1 m
        (root / "quad-test.json").write_text(json.dumps(vehicle))
        self.vehicle_type = str(root / "quad-test.json")  # what the energy gate predicts
        self.truth = root / "truth"
        self.sim = self.sup.couav(
            "sim",
            "sim",
            "--uavs",
            str(len(UAVS)),
            "--base-port",
            str(base),
            "--speedup",
            str(speedup),
            "--spacing",
            "10",
            "--type",
            str(root / "quad-test.json"),
            "--record",
            str(self.truth),
            env=self.env,
        )
        try:
            self.sim.wait_for(rf"uav{len(UAVS)} system_id={len(UAVS)}", 30)
            self.agents = {}
            for u in UAVS:
                self.start_agent(u, wait=False)
            for u in UAVS:
                self.agents[u].wait_for(rf"couav agent {u} connected", 60)
        except BaseException:
            self.close()
            raise

    def start_agent(self, uav: str, wait: bool = True) -> None:
        """(Re)start ``uav``'s agent (its vehicle flies on in the simulator meanwhile)."""
        i = UAVS.index(uav) + 1
        self.agents[uav] = self.sup.couav(
            f"agent-{uav}",
            "agent",
            "--id",
            uav,
            "--autopilot",
            f"udpin://127.0.0.1:{self.base + i}",
            "--record",
            str(self.root / "rec" / uav),
            "--status-rate",
            "20",
            *self.agent_args,
            env=self.env,
        )
        if wait:
            self.agents[uav].wait_for(rf"couav agent {uav} connected", 60)

    def fleet(self):
        import couav
        from couav.transport.config import BusConfig

        return couav.Fleet(BusConfig.local(self.rendezvous), name="coop", command_timeout=10)

    def truth_between(
        self, vt0: float, vt1: float, uavs=UAVS, frame: LocalFrame | None = None
    ) -> dict[str, tuple]:
        """Each UAV's true (t, position) on the simulator's clock within [vt0, vt1], in the
        simulator's frame, or in ``frame`` (the fleet's: its origin is a UAV's home as its GPS
        put it, metres from the simulator's)."""
        from couav.records import read_record

        time.sleep(0.6)  # the records are flushed every 0.5 s
        out = {}
        for u in uavs:
            r = read_record(self.truth / f"{u}.truth.csv")
            t, p = np.asarray(r.t, float), r.local_position()
            if frame is not None:
                o = r.meta.origin
                p = p + np.array(frame.to_enu(o["lat"], o["lon"], o["alt"]), float)
            keep = (t >= vt0) & (t <= vt1)
            out[u] = (t[keep], p[keep])
        return out

    async def take_off(self) -> None:
        async with self.fleet() as fleet:
            await fleet.wait_for_uavs(UAVS, timeout=60)
            res = await fleet.takeoff("all", alt=ALT, wait="done", timeout=90)
            assert all(r.ok for r in res.values()), res

    def close(self) -> None:
        self.sup.stop_all()


def closest(truth: dict[str, tuple]) -> tuple[float, tuple[str, str]]:
    """The smallest true 3-D distance of any pair (tracks interpolated on a common time base)."""
    best = (math.inf, ("", ""))
    ids = sorted(truth)
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            (ta, pa), (tb, pb) = truth[a], truth[b]
            t = np.union1d(ta, tb)
            t = t[(t >= max(ta[0], tb[0])) & (t <= min(ta[-1], tb[-1]))]
            qa = np.column_stack([np.interp(t, ta, pa[:, k]) for k in range(3)])
            qb = np.column_stack([np.interp(t, tb, pb[:, k]) for k in range(3)])
            d = float(np.linalg.norm(qa - qb, axis=1).min())
            if d < best[0]:
                best = (d, (a, b))
    return best


def vt_now(fleet, uavs=UAVS) -> float:
    return max(fleet.status(u).vt for u in uavs)


async def fly_all(fleet, targets: dict, speeds: dict | None = None, timeout: float = 60.0):
    """Send every UAV its go-to at once (fleet frame, east/north); wait until each is done."""
    speeds = speeds or {}
    res = await asyncio.gather(
        *(
            fleet.goto_enu(
                u, *targets[u], alt=ALT, speed=speeds.get(u, 5.0), wait="done", timeout=timeout
            )
            for u in targets
        ),
        return_exceptions=True,
    )
    assert all(getattr(r, "state", None) == "done" for r in res), res


async def encounter(
    fleet, starts: dict, targets: dict, events: list, speeds: dict | None = None
) -> tuple[float, float]:
    """Put the UAVs at ``starts`` (the others parked away), then send them all to ``targets`` at
    once; the vehicle times the moves began and ended (every UAV back within 3 m of its target:
    one that arrived first may have stepped aside for another since)."""
    await fleet.wait_for_uavs(UAVS, timeout=10)
    parked = {u: PARK[u] for u in UAVS if u not in starts}
    await fly_all(fleet, {**starts, **parked})
    await asyncio.sleep(1.0)
    del events[:]
    vt0 = vt_now(fleet)
    await fly_all(fleet, targets, speeds)

    def there() -> bool:
        return all(np.linalg.norm(fleet.position(u)[:2] - targets[u]) < 3.0 for u in targets)

    await fleet.until(there, 20.0, "every UAV back at its target")
    return vt0, vt_now(fleet)


def fly_scenarios(speedup: float, agent_args: tuple, keep: Path | None = None) -> dict[str, dict]:
    """Every scenario on one world: the smallest true separation and the time to all at target.
    With ``keep``, the world's logs, records and truth stay there (else in a temporary
    directory)."""
    out = {}
    with tempfile.TemporaryDirectory(prefix="couav-coop-") as d:
        root = Path(d)
        if keep is not None:
            root = keep / ("services" if not agent_args else "none")
            root.mkdir(parents=True, exist_ok=True)
        w = World(root, speedup, agent_args)
        try:
            asyncio.run(w.take_off())
            for name, (starts, targets, speeds) in SCENARIOS.items():

                async def go(starts=starts, targets=targets, speeds=speeds):
                    async with w.fleet() as fleet:
                        events: list = []
                        fleet.on_event(events.append)
                        vt0, vt1 = await encounter(fleet, starts, targets, events, speeds)
                        kinds = sorted({e.kind for e in events if e.kind.startswith("collision")})
                        return vt0, vt1, kinds

                try:
                    vt0, vt1, kinds = asyncio.run(go())
                except Exception as e:  # noqa: BLE001 - a failed scenario is a row, not the end
                    out[name] = {"error": f"{type(e).__name__}: {e}"[:300]}
                    continue
                sep, pair = closest(w.truth_between(vt0, vt1, list(starts)))
                out[name] = {
                    "min_sep_m": round(sep, 2),
                    "pair": "-".join(pair),
                    "time_to_targets_s": round(vt1 - vt0, 1),
                    "events": kinds,
                }
        finally:
            w.close()
    return out


# ---- CPU at 20 peers ---------------------------------------------------------------------------


class _Autopilot:
    """What the guard reads of an autopilot: a telemetry snapshot that moves, and commands that
    do nothing."""

    def __init__(self, tel) -> None:
        self.tel = tel

    def telemetry(self):
        return self.tel

    async def goto(self, *a, **k) -> None:
        pass

    async def follow(self, *a, **k) -> None:
        pass


def guard_cpu(n_peers: int, ticks: int, services: bool, rate_hz: float = 10.0) -> dict:
    """Process time per status tick of one agent's guard (every peer's status taken, then one
    decision) at a fleet of ``n_peers`` + 1 flying through each other's space."""
    import dataclasses

    from couav.agent.autopilot import Telemetry
    from couav.agent.services.config import SERVICES, ServicesConfig
    from couav.agent.services.guard import Guard
    from couav.geo import GeoPoint, LocalFrame
    from couav.transport.schemas import Status

    cfg = ServicesConfig().replace("connectivity", comm_range_m=150.0)
    if not services:
        for s in SERVICES:
            cfg = cfg.replace(s, enabled=False)
    home = GeoPoint(47.0, 8.0, 400.0)
    frame = LocalFrame(home)
    rng = np.random.default_rng(1)
    n = n_peers + 1
    pos = rng.uniform(-60, 60, (n, 2))
    vel = rng.normal(0, 3, (n, 2))
    ap = _Autopilot(Telemetry())

    async def run() -> tuple[float, float, int]:
        guard = Guard("u0", ap, cfg, lambda: [], lambda *a, **k: None, comm_range=lambda: 150.0)
        dt, t_upd, t_tick = 1.0 / rate_hz, 0.0, 0.0
        vt = 100.0
        for k in range(ticks):
            pos[:] += vel * dt
            vel[np.abs(pos) > 60] *= -1.0  # stay in the box, keep meeting
            lat, lon, alt = frame.to_geodetic(pos[:, 0], pos[:, 1], np.full(n, ALT))
            now = time.time()
            sts = [
                Status(
                    id=f"u{i}",
                    t=now,
                    vt=vt,
                    mode="OFFBOARD",
                    armed=True,
                    in_air=True,
                    lat=float(lat[i]),
                    lon=float(lon[i]),
                    alt=float(alt[i]),
                    rel_alt=ALT,
                    vx=float(vel[i, 0]),
                    vy=float(vel[i, 1]),
                    vz=0.0,
                    heading=0.0,
                    avoids=True,
                )
                for i in range(1, n)
            ]
            ap.tel = dataclasses.replace(
                Telemetry(),
                connected=True,
                vehicle_time_s=vt,
                lat=float(lat[0]),
                lon=float(lon[0]),
                alt=float(alt[0]),
                rel_alt=ALT,
                vx=float(vel[0, 0]),
                vy=float(vel[0, 1]),
                armed=True,
                in_air=True,
                landed_state="IN_AIR",
                mode="OFFBOARD",
                gps_ok=True,
                home=home,
            )
            if k == 0:
                tgt = frame.point(float(-pos[0, 0]), float(-pos[0, 1]), ALT)
                guard.intend_goto(tgt.lat, tgt.lon, tgt.alt, 5.0)
            c0 = time.process_time()
            for st in sts:
                guard.peers.update("", st)
            c1 = time.process_time()
            guard.tick(ap.tel)
            c2 = time.process_time()
            t_upd += c1 - c0
            t_tick += c2 - c1
            vt += dt
            if k % 20 == 0:
                await asyncio.sleep(0)  # let the guard's own commands run
        await guard.close()
        return t_upd, t_tick, guard.decisions

    t_upd, t_tick, decisions = asyncio.run(run())
    per_tick = (t_upd + t_tick) / ticks
    return {
        "peer_updates_us_per_tick": round(t_upd / ticks * 1e6, 1),
        "decision_us_per_tick": round(t_tick / ticks * 1e6, 1),
        "cpu_pct_of_core": round(per_tick * rate_hz * 100, 3),
        "decisions": decisions,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--peers", type=int, default=20)
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--no-flight", action="store_true", help="only the CPU part")
    ap.add_argument("--keep", type=Path, help="keep the worlds' logs and records in this directory")
    args = ap.parse_args(argv)

    cpu_on = guard_cpu(args.peers, args.ticks, True)
    cpu_off = guard_cpu(args.peers, args.ticks, False)
    added = round(cpu_on["cpu_pct_of_core"] - cpu_off["cpu_pct_of_core"], 3)
    print(f"CPU of one agent's guard at {args.peers} peers, 10 Hz (process time per tick):")
    for label, c in (("services on", cpu_on), ("services off", cpu_off)):
        print(
            f"  {label:13s} peer table {c['peer_updates_us_per_tick']:8.1f} us  "
            f"decision {c['decision_us_per_tick']:8.1f} us  "
            f"= {c['cpu_pct_of_core']:.3f} % of a core"
        )
    print(f"  the services add {added:.3f} % of a core per agent")

    flights: dict[str, dict] = {}
    if not args.no_flight:
        flights["services"] = fly_scenarios(args.speedup, (), args.keep)
        flights["none"] = fly_scenarios(args.speedup, ("--no-service", "all"), args.keep)
        print(f"\nEncounters (couav sim at {args.speedup:g}x, 4 agents, commands only):")
        print(f"{'scenario':34s} {'min sep on':>10s} {'off':>8s} {'time on':>9s} {'off':>8s}")
        for name in SCENARIOS:
            on, off = flights["services"].get(name, {}), flights["none"].get(name, {})
            cells = [
                str(row.get(k, "err"))
                for k in ("min_sep_m", "time_to_targets_s")
                for row in (on, off)
            ]
            print(f"{name:34s} {cells[0]:>10s} {cells[1]:>8s} {cells[2]:>9s} {cells[3]:>8s}")
            for which, row in (("on", on), ("off", off)):
                if "error" in row:
                    print(f"    {which}: {row['error']}")
    scenarios = {
        name: {
            "min_sep_m": flights["services"][name].get("min_sep_m"),
            "min_sep_m_without": flights["none"][name].get("min_sep_m"),
            "time_to_targets_s": flights["services"][name].get("time_to_targets_s"),
            "time_to_targets_s_without": flights["none"][name].get("time_to_targets_s"),
        }
        for name in (SCENARIOS if flights else ())
    }
    print(
        json.dumps(
            {
                "min_sep_target_m": MIN_SEP,
                "speedup": args.speedup,
                "scenarios": scenarios,
                "peers": args.peers,
                "cpu_pct_per_agent_added": added,
                "cpu_with_services": cpu_on,
                "cpu_without_services": cpu_off,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
