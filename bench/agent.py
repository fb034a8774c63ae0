"""Agent benchmark: what one agent costs on its companion computer, and how fast it acknowledges.

    .venv/bin/python -m bench.agent [--seconds 20]

A ``couav sim`` (one vehicle, real time) and a ``couav agent`` (10 Hz status, recording)
run as separate processes on free loopback ports; this process is the ground station.
The UAV takes off and flies a slow leg; while it flies:

- ``agent_rss_mib``: the agent process's resident memory (VmRSS) at the end of the window;
- ``agent_cpu_fraction``: its CPU time (user + system) over the window / the window's wall
  time, as a fraction of one core;
- ``cmd_to_ack_ms_median`` / ``_p99``: a ``set_speed`` command put on the bus -> its
  ``accepted`` ack received here (one every 100 ms; the agent validates, queues and acks);
- ``status_rate_hz``: statuses received per second.

Baseline in the same run: a bare process that imports the same libraries (MAVSDK, Zenoh,
numpy, shapely, pymap3d) and holds one open Zenoh session, idle (``baseline_rss_mib``,
``baseline_cpu_fraction``): what any Python agent pays before doing anything.

Targets: under 80 MiB and under 10 % of one core (a Raspberry Pi class computer).
The last line of output is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

from couav.supervise import Supervisor, free_udp_port
from couav.transport.config import free_port
from tests.agent.ground import Ground  # the test-side ground station

ROOT = Path(__file__).resolve().parents[1]

BASELINE = """
import sys, time
import mavsdk, numpy, shapely, pymap3d, zenoh
from couav.transport.bus import Bus, BusConfig
bus = Bus(BusConfig.local())
print("baseline ready", flush=True)
time.sleep(float(sys.argv[1]))
bus.close()
"""

TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # utime, stime


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def measure(pid: int, seconds: float) -> tuple[float, float]:
    c0, t0 = cpu_seconds(pid), time.monotonic()
    time.sleep(seconds)
    c1, t1 = cpu_seconds(pid), time.monotonic()
    return (c1 - c0) / (t1 - t0), rss_mib(pid)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--seconds", type=float, default=20.0, help="measurement window while flying (default 20)"
    )
    args = ap.parse_args()
    window = args.seconds

    tmp = Path(tempfile.mkdtemp(prefix="couav-bench-agent-"))
    udp, rendezvous = free_udp_port(), free_port()
    env = {"COUAV_RENDEZVOUS": str(rendezvous)}
    with Supervisor(tmp / "logs") as sup:
        sim = sup.couav("sim", "sim", "--uavs", "1", "--base-port", str(udp - 1), env=env)
        sim.wait_for(r"uav1 system_id=1", 30)
        g = Ground("u1", rendezvous)
        try:
            g.start_heartbeat(0.5)
            agent = sup.couav(
                "agent",
                "agent",
                "--id",
                "u1",
                "--autopilot",
                f"udpin://127.0.0.1:{udp}",
                "--record",
                str(tmp / "rec"),
                "--status-rate",
                "10",
                env=env,
            )
            agent.wait_for(r"couav agent u1 connected", 40)
            g.wait(lambda: len(g.status) >= 5, 15, "status")
            cid = g.send("takeoff", alt=10)
            assert g.final(cid, 60).state == "done", g.acks
            g.send("set_speed", speed=2.0)
            g.send("goby", north=200, east=0)  # 100 s at 2 m/s: flying for the whole window
            g.status_where(lambda s: s.vy > 1.0, 30, "flying")

            # ack latency while flying, and the agent's cost over the same window
            lat_ms: list[float] = []
            stop = threading.Event()

            def ack_probe() -> None:
                n = 0
                while not stop.is_set():
                    n += 1
                    t_put = time.time()
                    c = g.send("set_speed", speed=2.0, cmd_id=f"probe{n}")
                    try:
                        g.ack(c, "accepted", 2.0)
                        with g.lock:
                            lat_ms.append((g.ack_rx[(c, "accepted")] - t_put) * 1000.0)
                    except AssertionError:  # no ack within 2 s: counted as lost
                        lost.append(c)
                    stop.wait(0.1)

            lost: list[str] = []
            n_status0 = len(g.status)
            t_status0 = time.monotonic()
            probe = threading.Thread(target=ack_probe, daemon=True)
            probe.start()
            agent_cpu, agent_rss = measure(agent.pid, window)
            stop.set()
            probe.join(5)
            status_rate = (len(g.status) - n_status0) / (time.monotonic() - t_status0)
            still_flying = g.last().in_air
        finally:
            g.close()
        base = sup.start("baseline", [sys.executable, "-c", BASELINE, str(window + 5)], env=env)
        base.wait_for("baseline ready", 30)
        time.sleep(1.0)
        base_cpu, base_rss = measure(base.pid, min(window, 10.0))

    lat = sorted(x for x in lat_ms if x == x)
    med = statistics.median(lat) if lat else float("nan")
    p99 = lat[min(len(lat) - 1, int(0.99 * len(lat)))] if lat else float("nan")
    rows = [
        (
            "agent_rss_mib",
            f"{agent_rss:.1f}",
            "< 80",
            f"baseline {base_rss:.1f} MiB (libraries + one Zenoh session)",
        ),
        ("agent_cpu_fraction", f"{agent_cpu:.3f}", "< 0.10", f"baseline {base_cpu:.3f} (idle)"),
        ("cmd_to_ack_ms_median", f"{med:.2f}", "", f"p99 {p99:.2f} ms over {len(lat)} commands"),
        ("status_rate_hz", f"{status_rate:.2f}", "10", f"flying the whole window: {still_flying}"),
    ]
    print(
        f"agent benchmark: one agent, 10 Hz status, flying, {window:g} s window (machine shared "
        "with others)"
    )
    print(f"{'figure':24} {'value':>10} {'target':>8}  note")
    for name, value, target, note in rows:
        print(f"{name:24} {value:>10} {target:>8}  {note}")
    print(
        json.dumps(
            {
                "agent_rss_mib": round(agent_rss, 1),
                "agent_cpu_fraction": round(agent_cpu, 4),
                "cmd_to_ack_ms_median": round(med, 2),
                "cmd_to_ack_ms_p99": round(p99, 2),
                "cmd_samples": len(lat),
                "cmd_acks_lost": len(lost),
                "status_rate_hz": round(status_rate, 2),
                "baseline_rss_mib": round(base_rss, 1),
                "baseline_cpu_fraction": round(base_cpu, 4),
                "window_s": window,
                "flying": bool(still_flying),
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
