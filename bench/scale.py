"""Scale benchmark: a hundred UAVs offline, twenty live on this machine (issue #17).

    .venv/bin/python -m bench.scale [--parts handoff,offline,twenty,demo] [--seed 5]
                                    [--speedup 10] [--today-timeout 300] [--no-today]

- ``handoff``: the 100-UAV, 2,000-target plan (the offline part's problem, planned once by this
  tree) to flight steps (``couav.plan.handoff.flight_steps``: the search for sync points, each
  window checked exactly for connectivity), by this tree and by main at the start of this work
  (``HANDOFF_BEFORE``, stopped at ``--today-timeout``) on the same routes; this tree's schedule
  is then verified connected throughout (``verify``, the exact check), and where both finished
  their sync points are compared.
- ``offline``: ``couav demo --offline --uavs 100 --points 2000 --area 400 --range 30`` (plan,
  verify, flight steps, timed trajectories, altitude layers, energy check, fly with the
  simulator's offline mode, report): its wall time (target: under 60 s), targets visited,
  connected throughout (the records' 3-D link margin), the layers flown; then the same command
  by main before this work (``OFFLINE_BEFORE``: rows written one by one, a layer per UAV),
  stopped at ``--today-timeout``. At the demo's default range (20 m, planned at 15) no fast
  candidate of the best planner keeps 100 UAVs leaving their start grid connected and its
  greedy fallback takes minutes: 30 m (planned at 25) is the range this part flies. It flies
  the demo's default timed trajectories: with ``--flight steps`` (a barrier at each of 2,000
  waypoints) the energy check refuses the task (every pack runs empty before landing).
- ``twenty``: the simulator's offline mode alone, 20 UAVs x 10 min (the fleet of
  tests/sim/test_offline.py::test_twenty_uavs_fly_ten_minutes, whose 3 s limit lived in that
  test), best of three, against today's tree in the same run.
- ``demo``: ``couav demo --headless --uavs 20 --points 60 --area 200 --seed S --speedup X``: its
  wall time and the CPU of the demo and every process it started (getrusage of the children),
  targets visited, connected throughout; today's tree flies the same command (``--no-today``
  skips it), stopped at 10 minutes.

Every child runs with its tree first on ``PYTHONPATH`` from a scratch working directory. The last
line is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import baseline

ROOT = Path(__file__).resolve().parents[1]

TWENTY = """
import json, time
import numpy as np
from couav.energy.model import WaypointMission
from sim.offline import FlightSpec, simulate
from sim.wind import WindSpec
rng = np.random.default_rng(2)
specs = [FlightSpec(WaypointMission(np.column_stack([rng.uniform(-300, 300, (30, 2)),
                                             np.full(30, 15.0)]).tolist(), speed_mps=5.0),
                    wind=WindSpec(3, 270, 0.7)) for _ in range(20)]
simulate(specs[:1], max_time_s=5)  # compile outside the clock
walls = []
for _ in range(3):
    t0 = time.perf_counter()
    out = simulate(specs, max_time_s=600)
    walls.append(time.perf_counter() - t0)
assert len(out) == 20 and all(abs(f.measured.t[-1] - 600) < 0.2 for f in out)
print(json.dumps({"wall_s": min(walls)}))
"""

HANDOFF_BEFORE = "bd6aa93f9026b36f9eae048ae718cb975b2423ed"  # main before the galloping search
OFFLINE_BEFORE = "f8206a6f41189bd0365e68cd7f4b35b4eb073979"  # main before block records, layers

PLAN_100 = """
import json, sys, time
import numpy as np
from couav.demo.search import DemoOptions, _problem
from couav.geo import grid_positions
from couav.plan import planners
a = json.loads(sys.argv[1])
o = DemoOptions(uavs=100, points=2000, area=400.0, comm_range=a["range"], seed=a["seed"])
problem = _problem(o, np.array([p[:2] for p in grid_positions(o.uavs, o.spacing)]))
t0 = time.perf_counter()
plan = planners.plan(problem, "best")
np.savez(a["out"], *[r.waypoints for r in plan.routes])
print(json.dumps({"plan_s": time.perf_counter() - t0, "verified": plan.verified}))
"""

HANDOFF = """
import json, sys, time
import numpy as np
from couav.demo.search import DemoOptions, _problem
from couav.geo import grid_positions
from couav.plan.handoff import flight_steps
from couav.plan.routes import Route, TimedRoutes
a = json.loads(sys.argv[1])
o = DemoOptions(uavs=100, points=2000, area=400.0, comm_range=a["range"], seed=a["seed"])
problem = _problem(o, np.array([p[:2] for p in grid_positions(o.uavs, o.spacing)]))
z = np.load(a["routes"])
routes = TimedRoutes(tuple(Route(z[f"arr_{j}"]) for j in range(len(z.files))))
t0 = time.perf_counter()
steps = flight_steps(problem, routes)
out = {"steps_s": time.perf_counter() - t0, "syncs": list(steps.sync_points),
       "duration_s": steps.duration_s}
if a["verify"]:
    from couav.plan.verifier import verify
    t0 = time.perf_counter()
    v = verify(problem, steps.routes)
    out.update(verify_s=time.perf_counter() - t0, verified=v.ok)
print(json.dumps(out))
"""


def env_for(tree: str) -> dict[str, str]:
    commit = {"today": baseline.BEFORE, "main": HANDOFF_BEFORE, "offline": OFFLINE_BEFORE}.get(tree)
    root = str(ROOT) if commit is None else str(baseline.tree(commit))
    return dict(os.environ, PYTHONPATH=root, PYTHONUNBUFFERED="1")


def last_json(text: str) -> dict | None:
    for line in reversed(text.splitlines()):
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                return None
    return None


def run_timed(argv: list[str], tree: str, timeout: float) -> dict:
    """``argv`` in ``tree``: wall time, CPU of it and its descendants, its output (last JSON)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    with tempfile.TemporaryFile("w+") as log:
        p = subprocess.Popen(
            argv, env=env_for(tree), stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        try:
            rc = p.wait(timeout)
        except subprocess.TimeoutExpired:  # SIGTERM: the demo stops what it started
            p.terminate()
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            rc = None
        log.seek(0)
        out = log.read()
    wall = time.monotonic() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return {"wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "rc": rc, "out": out}


def couav(*args: str) -> list[str]:
    return [sys.executable, "-m", "couav.cli.main", *args]


def _offline_figures(r: dict, pts: int) -> dict:
    res = last_json(r["out"]) or {}
    planned = re.search(r"planned \d+ targets in ([\d.]+) s", r["out"])
    flown = re.search(r"flight in ([\d.]+) s", r["out"])
    fig = {
        "wall_s": r["wall_s"] if r["rc"] is not None else None,
        "stopped_at_s": None if r["rc"] is not None else r["wall_s"],
        "plan_s": float(planned.group(1)) if planned else None,
        "fly_s": float(flown.group(1)) if flown else None,
        "visited": res.get("visited"),
        "points": pts,
        "connected_throughout": res.get("connected_throughout"),
        "plan_verified": res.get("plan_verified"),
        "min_link_margin_m": res.get("min_link_margin_m"),
        "layers": res.get("layers"),
        "ok": r["rc"] == 0,
    }
    if r["rc"] != 0 and not res:  # the demo exits 1 when not connected: its JSON says why
        fig["error"] = r["out"].strip().splitlines()[-1:]
    return fig


def part_offline(scratch: Path, seed: int, today: bool, today_timeout: float) -> dict:
    """The 100-UAV offline demo by this tree, then by main before this work (``OFFLINE_BEFORE``)
    on the same command, stopped at ``today_timeout``."""
    n, pts, area, comm_range = 100, 2000, 400.0, 30.0
    fig: dict = {}
    for tree in ("new", "offline") if today else ("new",):
        argv = couav(
            "demo",
            "--offline",
            "--uavs",
            str(n),
            "--points",
            str(pts),
            "--area",
            str(area),
            "--range",
            str(comm_range),
            "--seed",
            str(seed),
            "--out",
            str(scratch / f"offline-{tree}"),
        )
        r = run_timed(argv, tree, 600 if tree == "new" else today_timeout)
        fig["new" if tree == "new" else "main"] = _offline_figures(r, pts)
    new = fig["new"]
    fig["offline_100x2000_s"] = new["wall_s"]
    if "main" in fig and new["wall_s"] and (fig["main"]["wall_s"] or fig["main"]["stopped_at_s"]):
        fig["speedup_vs_main"] = round(
            (fig["main"]["wall_s"] or fig["main"]["stopped_at_s"]) / new["wall_s"], 1
        )
    return fig


def part_handoff(scratch: Path, seed: int, today: bool, today_timeout: float) -> dict:
    a = {"range": 30.0, "seed": seed, "out": str(scratch / "plan100.npz")}
    r = run_timed([sys.executable, "-c", PLAN_100, json.dumps(a)], "new", 600)
    got = last_json(r["out"]) if r["rc"] == 0 else None
    if got is None:
        return {"error": r["out"].strip().splitlines()[-1:]}
    fig: dict = {"plan_s": round(got["plan_s"], 1), "plan_verified": got["verified"]}
    runs = {}
    for tree in ("new", "main") if today else ("new",):
        b = {**a, "routes": a["out"], "verify": tree == "new"}
        r = run_timed(
            [sys.executable, "-c", HANDOFF, json.dumps(b)],
            tree,
            600 if tree == "new" else today_timeout,
        )
        runs[tree] = last_json(r["out"]) if r["rc"] == 0 else None
        if runs[tree] is None:
            fig[f"{tree}_stopped_at_s"] = r["wall_s"]
            continue
        fig[f"{tree}_steps_s"] = round(runs[tree]["steps_s"], 1)
        fig[f"{tree}_sync_points"] = len(runs[tree]["syncs"])
        fig[f"{tree}_duration_s"] = round(runs[tree]["duration_s"], 1)
    if runs.get("new"):
        fig["new_verify_s"] = round(runs["new"]["verify_s"], 1)
        fig["new_verified"] = runs["new"]["verified"]
    if runs.get("new") and runs.get("main"):
        fig["same_sync_points"] = runs["new"]["syncs"] == runs["main"]["syncs"]
    return fig


def part_twenty(today: bool) -> dict:
    fig = {}
    for tree in ("new", "today") if today else ("new",):
        r = run_timed([sys.executable, "-c", TWENTY], tree, 300)
        got = last_json(r["out"]) if r["rc"] == 0 else None
        fig[f"{tree}_wall_s"] = round(got["wall_s"], 3) if got else None
        if got:
            fig[f"{tree}_realtime_factor"] = round(600.0 / got["wall_s"], 0)
    return fig


def part_demo(scratch: Path, seed: int, speedup: float, today: bool) -> dict:
    fig = {}
    for tree in ("new", "today") if today else ("new",):
        out = scratch / f"demo-{tree}"
        r = run_timed(
            couav(
                "demo",
                "--headless",
                "--no-progress",
                "--uavs",
                "20",
                "--points",
                "60",
                "--area",
                "200",
                "--seed",
                str(seed),
                "--speedup",
                f"{speedup:g}",
                "--out",
                str(out),
            ),
            tree,
            600,
        )
        res = last_json(r["out"]) or {}
        fig[tree] = {
            "wall_s": r["wall_s"],
            "cpu_s": r["cpu_s"],
            "cores": round(r["cpu_s"] / r["wall_s"], 2) if r["wall_s"] else None,
            "visited": res.get("visited"),
            "connected_throughout": res.get("connected_throughout"),
            "ok": r["rc"] == 0,
        }
        if r["rc"] != 0:
            fig[tree]["error"] = [ln[:300] for ln in r["out"].strip().splitlines()[-2:]]
    return fig


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parts", default="handoff,offline,twenty,demo")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--speedup", type=float, default=10.0, help="the demo's (default 10)")
    ap.add_argument("--today-timeout", type=float, default=300.0)
    ap.add_argument("--no-today", action="store_true", help="skip today's tree")
    args = ap.parse_args()
    parts = args.parts.split(",")
    scratch = Path(tempfile.mkdtemp(prefix="couav-bench-scale-"))
    os.chdir(scratch)  # python -m puts the working directory first: no tree from there
    today = not args.no_today
    load0 = os.getloadavg()[0]
    figures: dict = {}
    if "twenty" in parts:
        figures["twenty_offline"] = part_twenty(today)
    if "handoff" in parts:
        figures["hundred_handoff"] = part_handoff(scratch, args.seed, today, args.today_timeout)
    if "offline" in parts:
        figures["hundred_offline"] = part_offline(scratch, args.seed, today, args.today_timeout)
    if "demo" in parts:
        figures["twenty_demo"] = part_demo(scratch, args.seed, args.speedup, today)
    load1 = os.getloadavg()[0]

    print(f"scale benchmark (load average {load0:.2f} at the start, {load1:.2f} at the end)")
    if "twenty_offline" in figures:
        f = figures["twenty_offline"]
        print(
            f"offline mode, 20 UAVs x 10 min: {f.get('new_wall_s')} s "
            f"(today {f.get('today_wall_s')} s); was a 3 s limit in a test"
        )
    if "hundred_handoff" in figures:
        f = figures["hundred_handoff"]
        print(
            f"flight steps of the 100-UAV plan (planned in {f.get('plan_s')} s): "
            f"{f.get('new_steps_s')} s, {f.get('new_sync_points')} sync points, schedule verified "
            f"{f.get('new_verified')} ({f.get('new_verify_s')} s); main at {HANDOFF_BEFORE[:7]}: "
            f"{f.get('main_steps_s')} s (stopped at {f.get('main_stopped_at_s')} s), "
            f"same sync points {f.get('same_sync_points')}"
        )
    if "hundred_offline" in figures:
        for tree, f in figures["hundred_offline"].items():
            if not isinstance(f, dict):
                continue
            print(
                f"couav demo --offline, 100 UAVs x 2000 targets, {tree}: {f['wall_s']} s "
                f"(target < 60; stopped at {f['stopped_at_s']}), plan {f['plan_s']} s, flown in "
                f"{f['fly_s']} s, visited {f['visited']}/{f['points']}, connected "
                f"{f['connected_throughout']} (min link margin {f['min_link_margin_m']} m, "
                f"layers {f['layers']})"
            )
    if "twenty_demo" in figures:
        for tree, f in figures["twenty_demo"].items():
            print(
                f"couav demo, 20 UAVs, --speedup {args.speedup:g}, {tree}: {f['wall_s']} s wall, "
                f"{f['cpu_s']} s CPU ({f['cores']} cores), visited {f['visited']}/60, connected "
                f"{f['connected_throughout']}, ok {f['ok']}"
            )
    print(
        json.dumps(
            {
                **figures,
                "seed": args.seed,
                "speedup": args.speedup,
                "load": [round(load0, 2), round(load1, 2)],
                "baseline_commit": baseline.BEFORE[:12],
                "offline_baseline_commit": OFFLINE_BEFORE[:12],
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
