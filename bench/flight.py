"""How a fleet flies its plan: timed trajectories against stop-and-go, and the energy prediction.

For each seed, ``couav demo`` (4 UAVs, 30 targets, its default options otherwise) is run twice in
this one bench run, on the same plan (the same targets, the same grid of starts): once flying
timed trajectories on the fleet's clock (``--flight trajectory``, the default) and once as
the CoUAV platform flew (``--flight steps``: a go-to per waypoint, a step barrier at each). Every
figure comes from the demo's own JSON (the agents' flight records, the simulator's truth records,
the agents' events): per UAV the energy flown (the simulator's battery from arming to disarming;
the agents' records beside it) and predicted before take-off, the prediction's error against
both, the hover while waiting; per flight the flight time against the plan's own duration (the
schedule and the way home, timed by the vehicles' own motion) plus take-off and landing and
against the same sync points timed as if they turned instantly, the timeline error, connectivity
(reported and true positions) and the targets visited.

    .venv/bin/python -m bench.flight [--seeds 1,2,3,4,5] [--modes trajectory,steps] [--out DIR]
        [--lock /tmp/couav-slow-tests.lock]

With ``--lock FILE`` each demo runs under ``flock FILE`` (the machine-wide lock of the shared
development machine): one demo at a time holds it, not the whole bench.

Prints a table, then as its last line one JSON object with the figures issue #16 and item 6 of
issue #13 name.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEMO_TIMEOUT_S = 1800


def run_demo(mode: str, seed: int, out: Path, lock: str | None = None) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "couav.cli.main",
        "demo",
        "--headless",
        "--no-progress",
        "--flight",
        mode,
        "--seed",
        str(seed),
        "--out",
        str(out),
    ]
    if lock:  # the demo's own time is bounded, not its wait for the lock (a long queue)
        cmd = ["flock", lock, "timeout", str(DEMO_TIMEOUT_S), *cmd]
    t0 = time.monotonic()
    try:
        p = subprocess.run(
            cmd, cwd=REPO, capture_output=True, text=True, timeout=None if lock else DEMO_TIMEOUT_S
        )
    except subprocess.TimeoutExpired:
        return {"error": f"no result within {DEMO_TIMEOUT_S} s", "wall_s": DEMO_TIMEOUT_S}
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        return {"error": (p.stderr.strip().splitlines() or ["no output"])[-1], "wall_s": 0}
    doc = json.loads(lines[-1])
    doc["wall_s"] = round(time.monotonic() - t0, 1)
    doc["exit"] = p.returncode
    doc["load_avg_1m"] = round(os.getloadavg()[0], 2)
    return doc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3,4,5")
    ap.add_argument("--modes", default="trajectory,steps")
    ap.add_argument("--out", default="out/bench-flight")
    ap.add_argument("--lock", default=None, help="run each demo under flock on this file")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    modes = args.modes.split(",")
    runs: dict[str, dict[int, dict]] = {m: {} for m in modes}
    for seed in seeds:
        for m in modes:
            r = run_demo(m, seed, Path(args.out) / f"{m}-{seed}", args.lock)
            runs[m][seed] = r
            print(f"seed {seed} {m}: {json.dumps(r)}", file=sys.stderr, flush=True)

    head = (
        f"{'mode':<11}{'seed':>5}{'flight s':>10}{'plan s':>8}{'instant s':>10}{'alone s':>8}"
        f"{'traj s':>8}"
        f"{'ratio':>7}{'/traj':>7}{'lag s':>6}{'wait s max':>11}{'(planned)':>10}"
        f"{'tl err s':>9}{'visited':>8}{'margin':>8}{'true':>7}{'flown kJ':>10}"
        f"{'pred err %':>22}{'vs records %':>22}"
    )
    print(head)
    for m in modes:
        for seed in seeds:
            r = runs[m][seed]
            if "error" in r:
                print(f"{m:<11}{seed:>5}  failed: {r['error']}")
                continue
            errs = ",".join(f"{e:+.1f}" for e in r["prediction_error_pct"])
            rec = ",".join(f"{e:+.1f}" for e in r.get("prediction_error_recorded_pct", []))
            tl = r.get("timeline_error_s_max")
            true_m = r.get("min_link_margin_true_m", float("nan"))
            alone, traj = r.get("trajectory_alone_s"), r.get("trajectory_duration_s")
            per_traj = r.get("flight_to_trajectory_ratio")
            lag = r.get("trajectory_lag_s_max")
            planned = r.get("planned_hover_s")
            instant = r.get("plan_instant_duration_s")
            print(
                f"{m:<11}{seed:>5}{r['flight_time_s']:>10.1f}{r['plan_duration_s']:>8.1f}"
                f"{'-' if instant is None else f'{instant:.1f}':>10}"
                f"{'-' if alone is None else f'{alone:.1f}':>8}"
                f"{'-' if traj is None else f'{traj:.1f}':>8}"
                f"{r['flight_time_ratio']:>7.3f}{'-' if per_traj is None else f'{per_traj:.3f}':>7}"
                f"{'-' if lag is None else f'{lag:.1f}':>6}"
                f"{max(r['hover_wait_s']):>11.1f}"
                f"{'-' if planned is None else f'{max(planned):.1f}':>10}"
                f"{'-' if tl is None else f'{tl:.2f}':>9}{r['visited']:>5}/{r['points']:<2}"
                f"{r['min_link_margin_m']:>8.2f}{true_m:>7.2f}"
                f"{sum(r['energy_flown_kj']) / len(r['energy_flown_kj']):>10.2f}{errs:>22}"
                f"{rec:>22}"
            )

    def ok(m):
        return [runs[m][s] for s in seeds if "error" not in runs[m][s]]

    figures: dict = {"seeds": seeds}
    for m in modes:
        good = ok(m)
        if not good:
            figures[m] = {"runs_ok": 0}
            continue
        pred = [abs(e) for r in good for e in r["prediction_error_pct"]]
        figures[m] = {
            "runs_ok": len(good),
            "runs_failed": len(seeds) - len(good),
            "flight_time_s": [r["flight_time_s"] for r in good],
            "flight_time_ratio_max": max(r["flight_time_ratio"] for r in good),
            "hover_wait_s_max": max(max(r["hover_wait_s"]) for r in good),
            "timeline_error_s_max": max((r["timeline_error_s_max"] or 0.0) for r in good),
            "connected_throughout": all(r["connected_throughout"] for r in good),
            "min_link_margin_m": min(r["min_link_margin_m"] for r in good),
            "min_link_margin_true_m": min(
                r.get("min_link_margin_true_m", float("inf")) for r in good
            ),
            "every_target_visited": all(r["visited"] == r["points"] for r in good),
            # by the simulator's truth (above: by the agents' tracks)
            "visited_true": [r.get("visited_true") for r in good],
            "energy_flown_kj_mean": round(
                sum(sum(r["energy_flown_kj"]) / len(r["energy_flown_kj"]) for r in good)
                / len(good),
                2,
            ),
            "prediction_error_pct_worst": max(pred),
            "energy_flown_from": sorted({r.get("energy_flown_from", "records") for r in good}),
            "prediction_error_recorded_pct_worst": max(
                (abs(e) for r in good for e in r.get("prediction_error_recorded_pct", [])),
                default=None,
            ),
            "load_avg_1m": [r["load_avg_1m"] for r in good],
        }
        if m == "trajectory":
            # what the fleet added to its trajectories, and the hover beyond what the plan asks
            figures[m]["flight_to_trajectory_ratio_max"] = max(
                r["flight_to_trajectory_ratio"] for r in good
            )
            # hover_wait_s is the hover beyond what the plan asks; planned_hover_s the plan's own
            figures[m]["planned_hover_s_max"] = max(max(r["planned_hover_s"]) for r in good)
            figures[m]["hover_s_max"] = max(max(r["hover_s"]) for r in good)
            figures[m]["trajectory_lag_s_max"] = max(r["trajectory_lag_s_max"] for r in good)
            # against the same sync points timed as if the vehicles turned instantly (the plan's
            # duration before its schedule was timed by the vehicles' own motion)
            inst = [r["flight_to_instant_ratio"] for r in good if "flight_to_instant_ratio" in r]
            if inst:
                figures[m]["flight_to_instant_ratio_max"] = max(inst)
            figures[m]["min_link_margin_planned_m"] = min(
                r.get("min_link_margin_planned_m", float("inf")) for r in good
            )
            # where the time over the plan's instant turns goes: the vehicle (each route flown
            # alone within the same limits), the formation (every UAV slowing at every UAV's
            # corners), the flight (tracking, the agents' latencies)
            alone = [r for r in good if r.get("trajectory_alone_s")]
            if alone:
                figures[m]["alone_to_plan_ratio_max"] = round(
                    max(r["trajectory_alone_s"] / r["plan_duration_s"] for r in alone), 3
                )
                figures[m]["trajectory_to_alone_ratio_max"] = round(
                    max(r["trajectory_duration_s"] / r["trajectory_alone_s"] for r in alone), 3
                )
    if "trajectory" in modes and "steps" in modes:
        lower = []
        for s in seeds:
            a, b = runs["trajectory"][s], runs["steps"][s]
            if "error" in a or "error" in b:
                continue
            lower.append(all(x < y for x, y in zip(a["energy_flown_kj"], b["energy_flown_kj"])))
        figures["trajectory_energy_lower_every_uav"] = bool(lower) and all(lower)
        figures["trajectory_energy_lower_seeds"] = f"{sum(lower)}/{len(lower)}"
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
