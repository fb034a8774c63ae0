"""Simulator benchmark: the offline mode's speed (and, from bench/sim_mavlink.py, the MAVLink mode's
cost).

Offline: 20 UAVs each flying a 10-minute mission (30 random waypoints over 600 m x 600 m at 5 m/s,
3 m/s wind with gusts, 5 Hz GPS), as flight records. Baseline measured in the same run: the same
physics stepped one vehicle at a time through ``sim.world.SimulatedUAV`` (how a naive offline loop
over the MAVLink-mode objects would do it).

Run: ``.venv/bin/python -m bench.sim [--repeats 5]`` (best of the repeats). Last line: one JSON
object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from bench import sim_mavlink
from couav.energy.model import WaypointMission
from sim.offline import FlightSpec, simulate
from sim.wind import WindSpec
from sim.world import SimulatedUAV, UAVConfig

N_UAVS = 20
SIM_S = 600.0


def _missions(seed: int = 0) -> list[WaypointMission]:
    rng = np.random.default_rng(seed)
    return [
        WaypointMission(
            np.column_stack([rng.uniform(-300, 300, (30, 2)), np.full(30, 15.0)]).tolist(),
            speed_mps=5.0,
        )
        for _ in range(N_UAVS)
    ]


def offline_figures(repeats: int) -> dict:
    missions = _missions()
    specs = [
        FlightSpec(m, wind=WindSpec(3.0, 270.0, 0.7), uav_id=f"uav{i + 1}")
        for i, m in enumerate(missions)
    ]
    t0 = time.perf_counter()
    simulate(specs[:1], max_time_s=1.0)
    warmup = time.perf_counter() - t0  # loading numba's cache (or compiling, on a fresh checkout)
    walls, cpus = {}, {}
    for dt in (0.1, 0.05):
        w, c = [], []
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            flights = simulate(specs, dt=dt, max_time_s=SIM_S)
            w.append(time.perf_counter() - t0)
            c.append(time.process_time() - c0)
        assert len(flights) == N_UAVS and all(f.measured.t[-1] >= SIM_S - 0.3 for f in flights)
        walls[dt], cpus[dt] = min(w), min(c)  # best of the repeats: the machine is shared
    # Baseline: one SimulatedUAV at a time, the same physics, for 60 s, scaled to 600 s.
    base_s = 60.0
    t0 = time.perf_counter()
    for i, m in enumerate(missions):
        u = SimulatedUAV(UAVConfig(uav_id=str(i), wind=WindSpec(3.0, 270.0, 0.7), seed=i))
        u.start_mission(m)
        for _ in range(int(base_s / 0.1)):
            u.step(0.1)
    base_wall = (time.perf_counter() - t0) * SIM_S / base_s
    return {
        "warmup_s": warmup,
        "wall_dt01": walls[0.1],
        "wall_dt005": walls[0.05],
        "baseline_wall": base_wall,
        "cpu_dt01": cpus[0.1],
        "cpu_dt005": cpus[0.05],
    }


def mavlink_figures(args: argparse.Namespace) -> dict:
    """20 MAVLink vehicles in real time, their telemetry read by one MAVSDK (bench.sim_mavlink)."""
    return sim_mavlink.measure(args)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    args, _ = ap.parse_known_args()
    off = offline_figures(args.repeats)
    rt = SIM_S / off["wall_dt01"]
    print(f"offline mode: {N_UAVS} UAVs x {SIM_S:.0f} s simulated (gusts + GPS, records at 5 Hz)")
    print(f"{'variant':44s} {'wall s':>8s} {'x real time':>12s} {'CPU s':>8s} {'x (CPU)':>9s}")
    print(
        f"{'batched fleet, dt 0.1 s (default)':44s} {off['wall_dt01']:8.3f} {rt:12.0f} "
        f"{off['cpu_dt01']:8.3f} "
        f"{SIM_S / off['cpu_dt01']:9.0f}"
    )
    print(
        f"{'batched fleet, dt 0.05 s':44s} {off['wall_dt005']:8.3f} "
        f"{SIM_S / off['wall_dt005']:12.0f} "
        f"{off['cpu_dt005']:8.3f} {SIM_S / off['cpu_dt005']:9.0f}"
    )
    print(
        f"{'baseline: one SimulatedUAV at a time, dt 0.1':44s} {off['baseline_wall']:8.3f} "
        f"{SIM_S / off['baseline_wall']:12.0f}"
    )
    print(
        f"numba cache load / compile before the first flight: {off['warmup_s']:.2f} s (not in "
        "the figures)"
    )
    figures = {
        "offline_uavs": N_UAVS,
        "offline_sim_seconds": SIM_S,
        "offline_wall_s": round(off["wall_dt01"], 4),
        "offline_realtime_factor": round(rt, 1),
        "offline_dt_s": 0.1,
        "offline_cpu_s": round(off["cpu_dt01"], 4),
        "offline_cpu_realtime_factor": round(SIM_S / off["cpu_dt01"], 1),
        "offline_realtime_factor_dt005": round(SIM_S / off["wall_dt005"], 1),
        "offline_baseline_realtime_factor": round(SIM_S / off["baseline_wall"], 1),
    }
    figures.update(mavlink_figures(args))
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
