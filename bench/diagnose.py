"""The energy diagnosis against an independent truth, and its speed, beside today's implementation.

Each trial writes flight records with one hidden effect from the independent rotorcraft of
``tests/energy/truth`` (its own power model, navigation, battery and sensors, field-sized effects
drawn per seed) and hands only the files and the vehicle type to ``couav energy diagnose --json``,
in a subprocess, as a user runs it: today's (the tree at ``bench.baseline.BEFORE``) and this
tree's. Per effect: named correctly (the hidden effect, parameters within the truth's stated
tolerance), false causes, the extended model's held-out energy error. Then the wall time of both
on 30 flights of 10 minutes. Prints a table, then one JSON line.

    .venv/bin/python -m bench.diagnose [--seeds N] [--today-seeds M] [--flights F] [--lock FILE]

``--lock FILE`` (e.g. the machine's /tmp/couav-slow-tests.lock) holds that lock while trials run,
for at most ``--lock-hold`` s at a time (today's speed run gets its own hold of up to
``--today-timeout``, by default one hold), so a bench of many minutes lets other runs in between.
Today's speed run still going at its timeout is stopped and reported as "still running after N s"
(a lower bound on its time): the bench always ends with its last line. ``--effects ''`` runs the
speed case alone.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import baseline
from tests.energy.truth import EFFECTS, OUT_OF_VOCABULARY, SURVEY_EFFECTS, generate, score

REPO = Path(__file__).resolve().parent.parent
ARGV = [sys.executable, "-c", "import sys; from couav.cli.main import main; sys.exit(main())"]


def diagnose_json(
    paths, vehicle_type, today: bool, timeout: float = 3600
) -> tuple[dict | None, float, str]:
    """``couav energy diagnose PATHS --vehicle-type T --json`` (today's or this tree's): the JSON,
    the wall time, and the error when it failed (or took longer than ``timeout`` s)."""
    argv = ARGV + ["energy", "diagnose", *map(str, paths), "--vehicle-type", str(vehicle_type)]
    argv.append("--json")
    t = time.perf_counter()
    try:
        if today:
            p = baseline.run(argv, capture_output=True, text=True, timeout=timeout)
        else:
            p = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, time.perf_counter() - t, f"still running after {timeout:.0f} s: stopped"
    wall = time.perf_counter() - t
    if p.returncode != 0:
        return None, wall, (p.stderr.strip().splitlines() or ["no output"])[-1]
    return json.loads(p.stdout.strip().splitlines()[-1]), wall, ""


class Lock:
    """The machine lock (a file) held across trials up to ``hold_s`` at a time, then let go so
    that other runs get in between; nothing when ``path`` is None."""

    def __init__(self, path: str | None, hold_s: float) -> None:
        self.path, self.hold_s = path, hold_s
        self._f = None
        self._since = 0.0

    @contextlib.contextmanager
    def held(self, need_s: float = 0.0):
        if self.path is None:
            yield
            return
        if self._f is not None and time.monotonic() - self._since + need_s > self.hold_s:
            self.release()
            time.sleep(5.0)  # a waiting run takes it now (flock is no queue)
        if self._f is None:
            self._f = open(self.path, "a")
            fcntl.flock(self._f, fcntl.LOCK_EX)
            self._since = time.monotonic()
        yield

    def release(self) -> None:
        if self._f is not None:
            fcntl.flock(self._f, fcntl.LOCK_UN)
            self._f.close()
            self._f = None


def trial(effect: str, seed: int, flights: int, today: bool, tmp: Path) -> dict:
    paths, truth = generate(effect, seed, tmp / f"{effect}-{seed}", flights=flights)
    d, wall, err = diagnose_json(paths, truth.vehicle_type, today)
    if d is None:
        return {"effect": effect, "seed": seed, "error": err, "seconds": wall}
    s = score(d, truth)
    s.update(seed=seed, seconds=wall)
    return s


def summarize(rows: list[dict]) -> dict:
    out = {}
    for effect in dict.fromkeys(r["effect"] for r in rows):
        r = [x for x in rows if x["effect"] == effect]
        ok = [x for x in r if "error" not in x]
        out[effect] = {
            "trials": len(r),
            "failed": len(r) - len(ok),
            "named_correctly": float(np.mean([x["named_correctly"] for x in ok])) if ok else 0.0,
            "false_causes": float(np.mean([bool(x["false_causes"]) for x in ok])) if ok else None,
            "extended_energy_pct": float(np.mean([x["extended_energy_pct"] for x in ok]))
            if ok
            else None,
            "baseline_energy_pct": float(np.mean([x["baseline_energy_pct"] for x in ok]))
            if ok
            else None,
        }
    return out


READ = (
    "import sys, time\n"
    "from couav.records import read_record\n"
    "t = time.perf_counter()\n"
    "rs = [read_record(p) for p in sys.argv[1:]]\n"
    "print(time.perf_counter() - t, sum(len(r) for r in rs))\n"
)


def read_times(paths) -> dict:
    """Seconds to read ``paths`` with ``couav.records.read_record``, this tree's and today's, each
    in a fresh process (best of three)."""
    out = {}
    for which, today in (("this_tree", False), ("today", True)):
        argv = [sys.executable, "-c", READ, *map(str, paths)]
        runs = []
        for _ in range(3):
            if today:
                p = baseline.run(argv, capture_output=True, text=True, check=True)
            else:
                p = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, check=True)
            runs.append(float(p.stdout.split()[0]))
        out[f"{which}_s"] = round(min(runs), 3)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="trials per effect, this tree (3)")
    ap.add_argument("--today-seeds", type=int, default=1, help="trials per effect, today's (1)")
    ap.add_argument("--flights", type=int, default=6, help="flights per trial (6)")
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--speed-flights", type=int, default=30)
    ap.add_argument("--speed-minutes", type=float, default=10.0)
    ap.add_argument("--effects", default=",".join(EFFECTS + ("commercial",) + SURVEY_EFFECTS))
    ap.add_argument(
        "--today-timeout",
        type=float,
        default=None,
        help="s for today's 30 flights (1800; with --lock, one hold: --lock-hold): a run still "
        "going then is stopped and reported as such",
    )
    ap.add_argument("--lock", default=None, help="a lock file held while trials run (none)")
    ap.add_argument(
        "--read-only",
        action="store_true",
        help="only the time to read the speed run's records, this tree's and today's",
    )
    ap.add_argument("--lock-hold", type=float, default=480.0, help="s per hold of --lock (480)")
    args = ap.parse_args()
    effects = [e for e in args.effects.split(",") if e]
    if args.today_timeout is None:
        args.today_timeout = args.lock_hold if args.lock else 1800.0
    rows = {"today": [], "new": []}
    lock = Lock(args.lock, args.lock_hold)
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        for effect in effects:
            flights = 12 if effect == "commercial" else args.flights
            for k in range(max(args.seeds, args.today_seeds)):
                seed = args.first_seed + 101 * k + (effects.index(effect))
                for which, n, today in (
                    ("new", args.seeds, False),
                    ("today", args.today_seeds, True),
                ):
                    if k < n:
                        with lock.held(60.0):
                            r = trial(effect, seed, flights, today, tmp)
                        rows[which].append(r)
                        # as it goes: a run stopped early still says what it measured
                        print(
                            f"  {which:5s} {effect} seed {seed}: named {r.get('named')}, "
                            f"E ext {r.get('extended_energy_pct', float('nan')):.2f} %, "
                            f"{r['seconds']:.1f} s {r.get('error', '')}",
                            flush=True,
                        )
        speed_paths, truth = generate(
            "payload", 7, tmp / "speed", flights=args.speed_flights, minutes=args.speed_minutes
        )
        minutes = float(
            np.mean([f["time_s"] for f in truth.flights]) / 60.0 if truth.flights else 0.0
        )
        if args.read_only:
            with lock.held(60.0):
                load = os.getloadavg()[0]
                r = read_times(speed_paths)
            lock.release()
            print(f"reading {len(speed_paths)} records of {minutes:.1f} min: {r}")
            print(json.dumps({"read_records": len(speed_paths)} | r | {"load_1min": load}))
            return 0
        with lock.held(60.0):
            load = os.getloadavg()[0]
            new_d, new_s, new_err = diagnose_json(speed_paths, truth.vehicle_type, False)
        print(f"  speed: this tree {new_s:.1f} s {new_err} (load {load:.1f})", flush=True)
        lock.release()  # a fresh hold for today's long run
        time.sleep(5.0 if args.lock else 0.0)
        with lock.held(args.today_timeout):
            old_load = os.getloadavg()[0]
            old_d, old_s, old_err = diagnose_json(
                speed_paths, truth.vehicle_type, True, timeout=args.today_timeout
            )
        lock.release()
        print(f"  speed: today's {old_s:.1f} s {old_err} (load {old_load:.1f})", flush=True)
    table = {k: summarize(v) for k, v in rows.items()}
    print(
        f"{'effect':17s} | {'this tree: named ok':>19s} {'false':>6s} {'E base %':>8s} "
        f"{'E ext %':>7s} | {'today: named ok':>15s} {'false':>6s} {'E ext %':>7s}"
    )
    for effect in effects:
        n = table["new"].get(effect, {})
        o = table["today"].get(effect, {})

        def f(v, fmt):
            return format(v, fmt) if isinstance(v, (int, float)) else "-"

        print(
            f"{effect:17s} | {f(n.get('named_correctly'), '19.2f')} "
            f"{f(n.get('false_causes'), '6.2f')} {f(n.get('baseline_energy_pct'), '8.2f')} "
            f"{f(n.get('extended_energy_pct'), '7.2f')} | {f(o.get('named_correctly'), '15.2f')} "
            f"{f(o.get('false_causes'), '6.2f')} {f(o.get('extended_energy_pct'), '7.2f')}"
        )
    for x in rows["new"]:
        if not x.get("named_correctly") or x.get("false_causes") or "error" in x:
            print(
                f"  miss: {x['effect']} seed {x['seed']}: named {x.get('named')}, "
                f"truth {x.get('truth')}, estimated {x.get('estimated')} {x.get('error', '')}"
            )
    print(
        f"{args.speed_flights} flights of {minutes:.1f} min: this tree {new_s:.1f} s "
        f"{new_err}, today's {old_s:.1f} s {old_err}"
    )
    vocab = [e for e in effects if e not in ("none", "commercial") + OUT_OF_VOCABULARY]
    new = table["new"]
    out = {
        "seeds_per_effect": args.seeds,
        "flights_per_trial": args.flights,
        "effects": new,
        "today": table["today"],
        "every_effect_named": all(new[e]["named_correctly"] == 1.0 for e in vocab if e in new)
        if any(e in new for e in vocab)
        else None,
        "false_cause_on_none": new.get("none", {}).get("false_causes"),
        "false_cause_out_of_vocabulary": {
            e: new[e]["false_causes"] for e in OUT_OF_VOCABULARY if e in new
        },
        "worst_extended_energy_pct": max(
            (
                v["extended_energy_pct"]
                for v in new.values()
                if v["extended_energy_pct"] is not None
            ),
            default=None,
        ),
        "speed": {
            "flights": args.speed_flights,
            "mean_minutes": round(minutes, 2),
            "seconds": round(new_s, 1),
            "today_seconds": round(old_s, 1),
            "error": new_err or None,
            "today_error": old_err or None,
            "load_1min": round(load, 1),
            "today_load_1min": round(old_load, 1),
        },
        "today_commit": baseline.BEFORE,
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
