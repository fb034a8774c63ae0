"""MAVLink-mode cost: 20 simulated vehicles in real time, their telemetry read by ONE MAVSDK
instance.

``couav sim --uavs 20 --speedup 1`` runs in its own process; this process holds one MAVSDK
(native 4.x) with 20 ``udpin`` connections, arms and takes off every vehicle and reads position,
battery and flight mode of all of them. The figure is the simulator process's CPU time
(``/proc/<pid>/stat`` utime + stime) over a window, as a share of the machine's 2 cores. Baseline
in the same run: one vehicle, same everything, so the per-vehicle cost is visible.

Run alone: ``.venv/bin/python -m bench.sim_mavlink [--mavlink-window 20]``; ``bench/sim.py`` calls
:func:`measure` and merges its figures. Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from couav.supervise import Child, free_udp_block

CORES = 2
TICK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # utime, stime


async def _fly_and_read(sim, n: int, window_s: float) -> dict:
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    tasks = []
    try:
        for i in range(1, n + 1):
            await mavsdk.add_any_connection(sim.url(i))
        deadline = time.monotonic() + 30
        while await mavsdk.system_count() < n and time.monotonic() < deadline:
            await asyncio.sleep(0.1)
        systems = await mavsdk.get_systems()
        assert len(systems) == n, f"MAVSDK found {len(systems)} of {n} vehicles"
        counts = {"position": 0, "battery": 0, "flight_mode": 0}

        async def read(gen, key):
            async for _ in gen:
                counts[key] += 1

        plugins = []
        for s in systems:
            tel, act = TelemetryAsync(s), ActionAsync(s)
            plugins.append((s, tel, act))
            tasks += [
                asyncio.create_task(read(tel.subscribe_position(), "position")),
                asyncio.create_task(read(tel.subscribe_battery(), "battery")),
                asyncio.create_task(read(tel.subscribe_flight_mode(), "flight_mode")),
            ]
        # everyone hovering, so the physics and the streams are those of flight
        for _s, tel, act in plugins:
            async for h in tel.subscribe_health():
                if h.is_armable and h.is_global_position_ok:
                    break
            await act.set_takeoff_altitude(5.0)
            await act.arm()
            await act.takeoff()
        await asyncio.sleep(8.0)  # climb out
        c0, m0, t0 = _cpu_s(sim.proc.pid), time.process_time(), time.monotonic()
        k0 = dict(counts)
        await asyncio.sleep(window_s)
        wall = time.monotonic() - t0
        cpu = _cpu_s(sim.proc.pid) - c0
        mav_cpu = time.process_time() - m0
        rates = {k: (counts[k] - k0[k]) / wall / n for k in counts}
        connected = sum([await s.is_connected() for s, _, _ in plugins])
        return {
            "sim_cpu_s": cpu,
            "wall_s": wall,
            "mavsdk_cpu_s": mav_cpu,
            "rates": rates,
            "connected": connected,
        }
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        mavsdk.destroy()


@dataclass
class _Sim:
    proc: Child
    base_port: int

    def url(self, system_id: int) -> str:
        return f"udpin://127.0.0.1:{self.base_port + system_id}"


@contextlib.contextmanager
def _start_sim(uavs: int):
    """``couav sim`` in real time in its own process group, stopped by its pid when done."""
    base = free_udp_block(uavs)
    argv = [sys.executable, "-m", "couav.cli.main", "sim", "--uavs", str(uavs)]
    argv += ["--base-port", str(base), "--speedup", "1", "--seed", "1"]
    with Child(argv, name="couav-sim", stdin=False) as child:
        child.wait_for(r"^couav sim:", 60)
        yield _Sim(child, base)


def _one(n: int, window_s: float) -> dict:
    with _start_sim(n) as sim:
        return asyncio.run(_fly_and_read(sim, n, window_s))


def measure(args: argparse.Namespace) -> dict:
    from mavsdk import LogLevel, log_subscribe

    log_subscribe(
        lambda level, message, file, line: level < LogLevel.WARN
    )  # MAVSDK's debug chatter off
    window = float(getattr(args, "mavlink_window", 20.0) or 20.0)
    n = 20
    full = _one(n, window)
    base = _one(1, window)
    frac = full["sim_cpu_s"] / full["wall_s"] / CORES
    base_frac = base["sim_cpu_s"] / base["wall_s"] / CORES
    print(
        f"MAVLink mode, real time, one MAVSDK reading every vehicle ({window:.0f} s window, "
        "machine shared)"
    )
    print(
        f"{'vehicles':>9s} {'sim CPU s':>10s} {'share of 2 cores':>17s} {'pos/s per uav':>14s} "
        f"{'bat/s':>7s} {'MAVSDK CPU s':>13s} {'connected':>10s}"
    )
    for k, r in ((n, full), (1, base)):
        print(
            f"{k:9d} {r['sim_cpu_s']:10.2f} {r['sim_cpu_s'] / r['wall_s'] / CORES:17.3f} "
            f"{r['rates']['position']:14.1f} {r['rates']['battery']:7.1f} "
            f"{r['mavsdk_cpu_s']:13.2f} "
            f"{r['connected']:>6d}/{k}"
        )
    per_vehicle = (frac - base_frac) / (n - 1)
    print(f"per extra vehicle: {per_vehicle * CORES * 100:.2f} % of one core")
    return {
        "mavlink_vehicles": n,
        "mavlink_cpu_fraction": round(frac, 4),
        "mavlink_cpu_fraction_1_vehicle": round(base_frac, 4),
        "mavlink_position_hz_per_vehicle": round(full["rates"]["position"], 1),
        "mavlink_connected": full["connected"],
        "mavlink_mavsdk_cpu_fraction": round(full["mavsdk_cpu_s"] / full["wall_s"] / CORES, 4),
        "mavlink_window_s": window,
        "load_avg_1m": round(os.getloadavg()[0], 2),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--mavlink-window", type=float, default=20.0, help="measurement window, wall seconds"
    )
    args, _ = ap.parse_known_args()
    print(json.dumps(measure(args)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
