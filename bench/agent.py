"""Agent benchmark: what an agent costs, for 1, 5 and 20 UAVs, as processes and hosted together.

    .venv/bin/python -m bench.agent [--counts 1,5,20] [--seconds 15] [--no-today]

For each fleet size N: one ``couav sim --uavs N`` (real time) and N agents (10 Hz status,
recording), either as N ``couav agent`` processes or hosted in one (``couav agent --id
uav1,...,uavN --base-port P``); every UAV takes off and flies a slow leg (``couav cmd``), and
over a window while they fly:

- ``cpu``: the agents' CPU time (user + system, /proc/<pid>/stat) over the window's wall time,
  per agent, as a fraction of one core;
- ``rss_mib``: the agents' resident memory (VmRSS) at the end of the window, per agent (hosted:
  the one process's / N);
- ``pss_mib``: the same processes' proportional set size (/proc/<pid>/smaps_rollup), per
  agent: each shared page (the interpreter, numpy, Zenoh's and MAVSDK's libraries) counted once
  across the processes that map it, so the sum over the machine's processes is what they use
  together; for one agent alone it is near ``rss_mib`` (the simulator and couav cmd share a few
  pages with it), for twenty processes well below;
- ``sim_cpu``: the simulator's, for the whole fleet;
- ``threads``: the first agent process's busiest threads (the main thread runs the event loop:
  the status tick, the guard, the record; MAVSDK's own threads are named ``python``);
- ``status_hz``: the rows per second of each agent's record (one per status published), the
  slowest agent's: a cheaper agent that stopped publishing would show here.

Today's figures come from the same run: the tree at ``bench.baseline.BEFORE`` (its simulator, its
agent, its ``couav cmd``), which has no hosting, flown as processes (``--no-today`` skips it).
Every child runs with its tree first on ``PYTHONPATH`` from a scratch working directory.

Targets (issue #17): at most 1.5 % of a core and 60 MiB per agent at 10 Hz with recording.
The last line of output is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from bench import baseline
from couav.supervise import Supervisor, free_udp_block
from couav.transport.config import free_port

ROOT = Path(__file__).resolve().parents[1]
TICK = os.sysconf("SC_CLK_TCK")
CPU_TARGET, RSS_TARGET = 0.015, 60.0


def stat_cpu_seconds(stat: str) -> float:
    """User + system CPU seconds from the text of a /proc/.../stat file."""
    fields = stat.rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK  # utime, stime


def cpu_seconds(pid: int) -> float:
    return stat_cpu_seconds(Path(f"/proc/{pid}/stat").read_text())


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def pss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
        if line.startswith("Pss:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def record_rate_hz(rec_dir: Path, uav: str) -> float:
    """Rows per second of the agent's record over its last 10 s."""
    files = sorted(rec_dir.glob(f"{uav}-*.csv"))
    if not files:
        return 0.0
    with files[-1].open() as f:
        t = [float(r["t"]) for r in csv.DictReader(f) if r.get("t")]
    if len(t) < 2:
        return 0.0
    last = [x for x in t if x >= t[-1] - 10.0]
    return (len(last) - 1) / max(last[-1] - last[0], 1e-9)


def thread_times(pid: int) -> dict[int, tuple[str, float]]:
    """Each thread of ``pid``: its name and CPU seconds (MAVSDK's threads are named after the
    process, ``python``; Zenoh's after their runtime: ``rx-0``, ``tx-0``, ``net-0``, ...)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            raw = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except FileNotFoundError:  # ended meanwhile
            continue
        name = raw.split("(", 1)[1].rsplit(")", 1)[0]
        out[int(tid)] = (name, stat_cpu_seconds(raw))
    return out


def by_thread(before: dict, after: dict, seconds: float, main_tid: int) -> list[tuple[str, float]]:
    """The busiest threads over the window, as fractions of a core (the main thread named)."""
    rows = []
    for tid, (name, cpu) in after.items():
        used = (cpu - before.get(tid, (name, 0.0))[1]) / seconds
        rows.append(("main" if tid == main_tid else f"{name}/{tid}", round(used, 4)))
    return sorted(rows, key=lambda r: -r[1])[:6]


def fly(tree: str, n: int, hosted: bool, window: float, scratch: Path) -> dict:
    """One configuration: N UAVs in the air, the agents' cost over ``window`` seconds."""
    out = Path(tempfile.mkdtemp(prefix=f"{tree}-{n}-", dir=scratch))
    root = str(baseline.tree()) if tree == "today" else str(ROOT)
    env = {"COUAV_RENDEZVOUS": str(free_port()), "PYTHONPATH": root}
    base = free_udp_block(n)
    ids = [f"uav{i + 1}" for i in range(n)]
    rec = out / "rec"
    common = ("--record", str(rec), "--status-rate", "10")
    with Supervisor(out / "logs") as sup:
        sim = sup.couav("sim", "sim", "--uavs", str(n), "--base-port", str(base), env=env)
        sim.wait_for(rf"uav{n} system_id={n}", 60)
        if hosted:
            agents = [
                sup.couav(
                    "agents",
                    "agent",
                    "--id",
                    ",".join(ids),
                    "--base-port",
                    str(base),
                    *common,
                    env=env,
                )
            ]
            for u in ids:
                agents[0].wait_for(rf"couav agent {u} connected", 120)
        else:
            agents = []
            for i, u in enumerate(ids):
                url = f"udpin://127.0.0.1:{base + i + 1}"
                agents.append(
                    sup.couav(u, "agent", "--id", u, "--autopilot", url, *common, env=env)
                )
            for u, a in zip(ids, agents):
                a.wait_for(rf"couav agent {u} connected", 120)

        def cmd(*args: str) -> None:
            c = sup.couav("cmd", "cmd", ",".join(ids), *args, env=env)
            if c.proc.wait(180) != 0:
                raise RuntimeError(f"couav cmd {' '.join(args)} failed: {c.lines()[-3:]}")

        cmd("takeoff", "alt=10", "--wait", "done", "--timeout", "120")
        cmd("set_speed", "speed=2", "--timeout", "30")
        cmd("goby", "north=200", "east=0", "--timeout", "30")  # 100 s at 2 m/s: the whole window
        time.sleep(3.0)
        pids = [a.pid for a in agents]
        th0 = thread_times(pids[0])
        c0, s0, t0 = sum(cpu_seconds(p) for p in pids), cpu_seconds(sim.pid), time.monotonic()
        time.sleep(window)
        c1, s1, t1 = sum(cpu_seconds(p) for p in pids), cpu_seconds(sim.pid), time.monotonic()
        threads = by_thread(th0, thread_times(pids[0]), t1 - t0, pids[0])
        rss, pss = sum(rss_mib(p) for p in pids), sum(pss_mib(p) for p in pids)
        alive = all(a.alive() for a in agents)
    rates = [record_rate_hz(rec, u) for u in ids]
    return {
        "cpu": round((c1 - c0) / (t1 - t0) / n, 4),
        "rss_mib": round(rss / n, 1),
        "pss_mib": round(pss / n, 1),
        "sim_cpu": round((s1 - s0) / (t1 - t0), 3),
        "status_hz": round(min(rates), 2),
        "alive": alive,
        "threads": threads,  # the first agent process's busiest threads
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--counts", default="1,5,20", help="fleet sizes (default 1,5,20)")
    ap.add_argument("--seconds", type=float, default=15.0, help="measurement window (default 15)")
    ap.add_argument("--no-today", action="store_true", help="skip today's tree")
    args = ap.parse_args()
    counts = [int(x) for x in args.counts.split(",")]
    scratch = Path(tempfile.mkdtemp(prefix="couav-bench-agent-"))
    os.chdir(scratch)  # python -m puts the working directory first: no tree from there
    load0 = os.getloadavg()[0]
    runs: list[tuple[str, int, str, dict]] = []
    for n in counts:
        plans = ([] if args.no_today else [("today", False)]) + [("new", False)]
        if n > 1:
            plans.append(("new", True))
        for tree, hosted in plans:
            mode = "hosted" if hosted else "processes"
            print(f"... {tree}, {n} agents as {mode}", flush=True)
            runs.append((tree, n, mode, fly(tree, n, hosted, args.seconds, scratch)))
    load1 = os.getloadavg()[0]

    print(
        f"agent benchmark: 10 Hz status, recording, flying; {args.seconds:g} s window; load "
        f"average {load0:.2f} at the start, {load1:.2f} at the end"
    )
    print(
        f"{'tree':6} {'agents':>6} {'as':10} {'cpu/agent':>10} {'RSS/agent':>10} "
        f"{'PSS/agent':>10} {'sim cpu':>8} {'status Hz':>9}"
    )
    for tree, n, mode, r in runs:
        print(
            f"{tree:6} {n:>6} {mode:10} {r['cpu']:>10.4f} {r['rss_mib']:>10.1f} "
            f"{r['pss_mib']:>10.1f} {r['sim_cpu']:>8.3f} {r['status_hz']:>9.2f}"
        )
    print(f"targets: cpu/agent <= {CPU_TARGET}, MiB/agent <= {RSS_TARGET:g} (the new tree's)")
    print("busiest threads of the first agent process (fraction of a core):")
    for tree, n, mode, r in runs:
        busy = ", ".join(f"{name} {cpu:.4f}" for name, cpu in r["threads"])
        print(f"  {tree:6} {n:>3} {mode:10} {busy}")
    figures = {f"{tree}_{mode}_{n}": r for tree, n, mode, r in runs}
    new = [r for tree, _, _, r in runs if tree == "new"]
    print(
        json.dumps(
            {
                **figures,
                "cpu_target_met": all(r["cpu"] <= CPU_TARGET for r in new),
                "rss_target_met": all(r["rss_mib"] <= RSS_TARGET for r in new),
                "pss_target_met": all(r["pss_mib"] <= RSS_TARGET for r in new),
                "window_s": args.seconds,
                "load": [round(load0, 2), round(load1, 2)],
                "baseline_commit": baseline.BEFORE[:12],
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
