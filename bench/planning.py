"""Planning benchmark: the paper's settings beside its numbers, and scaling.

    .venv/bin/python -m bench.planning [--seeds 50] [--quick]

Paper settings: 400 m x 400 m, w = 10 m, uniform points from numpy
default_rng(seed), seeds 0..49; n = 10, 20, 30, 40 with m = 4 and m = 2, 4, 6
with n = 30. Our default problem has a depot at (0, 0) that the fleet leaves
and returns to; the paper's costing has none (its PSA cost is hull
perimeters + slides + transfer), so "best, paper setting" plans the same
instances with a free start and an open end. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from couav.plan import PlanningProblem, plan, random_points
from couav.plan.reach_tour import reach_tour_estimate

PAPER_CSV = (
    Path(__file__).resolve().parents[2] / "shared" / "data" / "couav-paper" / "planner_results.csv"
)
ROWS = [(10, 4), (20, 4), (30, 4), (40, 4), (30, 2), (30, 6)]
SCALING = [(100, 10), (100, 20), (1000, 10), (1000, 20)]


def paper_numbers() -> dict[tuple[int, int], dict[str, float]]:
    if not PAPER_CSV.is_file():
        return {}
    with PAPER_CSV.open() as f:
        return {
            (int(r["n_points"]), int(r["n_uavs"])): {k: float(v) for k, v in r.items()}
            for r in csv.DictReader(f)
        }


def timed(problem: PlanningProblem, algo: str, require_verified: bool = True):
    t = time.perf_counter()
    p = plan(problem, algo, require_verified=require_verified)
    return p, time.perf_counter() - t


def reach_tour_check(k: int) -> None:
    """How far the bench's or-opt estimate of the mean-reach tour bound is from a much stronger
    search."""
    print("seed | LKH order | or-opt (bench) | 2-opt + or-opt + 4 kicks | change | seconds")
    print("--- | --- | --- | --- | --- | ---")
    rows = []
    for s in range(k):
        pr = PlanningProblem(random_points(30, 400.0, s), 4, 10.0)
        quick = reach_tour_estimate(pr)
        t = time.perf_counter()
        strong = reach_tour_estimate(pr, kicks=4, seed=s)
        rows.append((quick.length_m, strong.length_m))
        print(
            f"{s} | {quick.lkh_order_m:.1f} | {quick.length_m:.1f} | {strong.length_m:.1f} | "
            f"{strong.length_m / quick.length_m - 1:+.2%} | {time.perf_counter() - t:.0f}",
            flush=True,
        )
    q, st = np.array(rows).T
    print(
        json.dumps(
            {
                "reach_tour_oropt_mean_m": round(float(q.mean()), 2),
                "reach_tour_strong_mean_m": round(float(st.mean()), 2),
                "mean_change": round(float((st / q - 1).mean()), 5),
                "largest_drop": round(float((st / q - 1).min()), 5),
                "seeds": k,
            }
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--quick", action="store_true", help="5 seeds, for a smoke run")
    ap.add_argument(
        "--reach-tour-check",
        type=int,
        metavar="K",
        default=0,
        help="only check the mean-reach tour estimate with a much stronger order search on seeds "
        "0..K-1",
    )
    args = ap.parse_args()
    if args.reach_tour_check:
        return reach_tour_check(args.reach_tour_check)
    seeds = range(5 if args.quick else args.seeds)
    paper = paper_numbers()
    results: dict[tuple[int, int], dict[str, list[float]]] = {}
    verified = total = 0
    literal_broken = literal_total = 0
    t_start = time.perf_counter()
    for n, m in ROWS:
        acc: dict[str, list[float]] = {}
        for s in seeds:
            pts = random_points(n, 400.0, s)
            pr = PlanningProblem(pts, m, 10.0)
            row = {}
            for algo in ("greedy", "psa", "best"):
                p, dt = timed(pr, algo, require_verified=False)
                verified += p.verified
                total += 1
                row[algo] = p.longest_route_m
                row[f"t_{algo}"] = dt
                if algo == "psa":
                    row["psa_paper_cost"] = p.notes["paper_cost_m"]
                if algo == "best":
                    row["lb"] = p.lower_bound_m
            if (n, m) == (
                30,
                4,
            ):  # how much room the mean-reach tour bound leaves (an estimate from above)
                est = reach_tour_estimate(pr)
                row["reach_tour"] = est.length_m
                row["reach_tour_lkh"] = est.lkh_order_m
            lit, _ = timed(pr, "psa-paper", require_verified=False)
            literal_total += 1
            literal_broken += not lit.verified
            row["psa_literal"] = lit.longest_route_m
            pw, _ = timed(
                PlanningProblem(pts, m, 10.0, connectivity="pairwise"),
                "best",
                require_verified=False,
            )
            verified += pw.verified
            total += 1
            row["best_pairwise"] = pw.longest_route_m
            row["lb_pairwise"] = pw.lower_bound_m
            ps, _ = timed(pr.paper_setting(), "best", require_verified=False)
            verified += ps.verified
            total += 1
            row["best_paper_setting"] = ps.longest_route_m
            for k, v in row.items():
                acc.setdefault(k, []).append(v)
        results[(n, m)] = acc
        print(f"  n={n} m={m}: done ({time.perf_counter() - t_start:.0f} s)", file=sys.stderr)

    mean = lambda xs: statistics.fmean(xs)  # noqa: E731
    print(
        f"\nPaper settings: 400 m x 400 m, w = 10 m, {len(seeds)} seeds (numpy "
        "default_rng(seed)), depot (0,0) with return unless noted; means in metres"
    )
    hdr = (
        "n",
        "m",
        "paper Greedy",
        "paper PSA",
        "paper LB",
        "Greedy",
        "PSA",
        "PSA paper-cost",
        "best",
        "best paper-setting",
        "best pairwise",
        "proved LB",
        "best/LB",
        "best/paper PSA",
        "t best (s)",
    )
    print(" | ".join(hdr))
    print(" | ".join("---" for _ in hdr))
    for (n, m), acc in results.items():
        pp = paper.get((n, m), {})
        print(
            " | ".join(
                [
                    str(n),
                    str(m),
                    f"{pp.get('greedy_m', float('nan')):.0f}",
                    f"{pp.get('psa_m', float('nan')):.0f}",
                    f"{pp.get('paper_lb_m', float('nan')):.0f}",
                    f"{mean(acc['greedy']):.0f}",
                    f"{mean(acc['psa']):.0f}",
                    f"{mean(acc['psa_paper_cost']):.0f}",
                    f"{mean(acc['best']):.0f}",
                    f"{mean(acc['best_paper_setting']):.0f}",
                    f"{mean(acc['best_pairwise']):.0f}",
                    f"{mean(acc['lb']):.0f}",
                    f"{mean(np.array(acc['best']) / np.array(acc['lb'])):.3f}",
                    f"{mean(acc['best']) / pp['psa_m']:.3f}" if pp else "-",
                    f"{mean(acc['t_best']):.3f}",
                ]
            )
        )
    r = results[(30, 4)]
    paper_psa = paper.get((30, 4), {}).get("psa_m", 2733.867)
    rt = np.array(r["reach_tour"])
    print(
        "\nMean-reach tour, n=30 m=4 (any plan's longest route >= the shortest tour through "
        "disks of radius "
        "tol+(m-1)w/2 = 15.5 m; searched orders, so these are estimates from above of that "
        "bound): "
        f"LKH order {mean(r['reach_tour_lkh']):.0f} m, after or-opt {rt.mean():.0f} m = "
        f"{rt.mean() / paper_psa:.3f} x paper PSA; "
        f"best / it: mean {np.mean(np.array(r['best']) / rt):.3f}, max "
        f"{np.max(np.array(r['best']) / rt):.3f}; "
        f"instances with it <= 0.55 x paper PSA: {(rt <= 0.55 * paper_psa).sum()} of {len(rt)}"
    )
    print(
        "PSA as literally described (inner UAVs on parallel offset polygons): "
        f"{literal_broken}/{literal_total} plans break the range"
    )

    print(
        "\nScaling (best, one seed per row is seed 0..2; seconds include verification and the "
        "lower bound)"
    )
    print("n | m | longest route (m) | proved LB (m) | chosen | seconds per plan | verified")
    print("--- | --- | --- | --- | --- | --- | ---")
    scaling = {}
    for n, m in SCALING:
        secs, lens, lbs, chosen = [], [], [], []
        for s in range(3):
            pr = PlanningProblem(random_points(n, 400.0, s), m, 10.0)
            p, dt = timed(pr, "best", require_verified=False)
            verified += p.verified
            total += 1
            secs.append(dt)
            lens.append(p.longest_route_m)
            lbs.append(p.lower_bound_m)
            chosen.append(p.notes["chosen"])
        scaling[(n, m)] = max(secs)
        print(
            f"{n} | {m} | {mean(lens):.0f} | {mean(lbs):.0f} | {','.join(sorted(set(chosen)))} | "
            f"{mean(secs):.2f} (max {max(secs):.2f}) | yes"
        )

    out = {
        "best_mean_m_n30_m4": round(mean(r["best"]), 2),
        "psa_mean_m_n30_m4": round(mean(r["psa"]), 2),
        "psa_paper_cost_mean_m_n30_m4": round(mean(r["psa_paper_cost"]), 2),
        "greedy_mean_m_n30_m4": round(mean(r["greedy"]), 2),
        "lb_mean_m_n30_m4": round(mean(r["lb"]), 2),
        "best_to_paper_psa_n30_m4": round(mean(r["best"]) / paper_psa, 4),
        "best_paper_setting_mean_m_n30_m4": round(mean(r["best_paper_setting"]), 2),
        "best_paper_setting_to_paper_psa_n30_m4": round(
            mean(r["best_paper_setting"]) / paper_psa, 4
        ),
        "best_pairwise_mean_m_n30_m4": round(mean(r["best_pairwise"]), 2),
        "best_to_lb_n30_m4": round(mean(r["best"]) / mean(r["lb"]), 4),
        "reach_tour_estimate_mean_m_n30_m4": round(float(rt.mean()), 2),
        "reach_tour_estimate_to_paper_psa_n30_m4": round(float(rt.mean()) / paper_psa, 4),
        "best_to_reach_tour_estimate_n30_m4": round(mean(r["best"]) / float(rt.mean()), 4),
        "plans_verified_fraction": round(verified / total, 4),
        "psa_literal_broken_fraction": round(literal_broken / literal_total, 4),
        "seconds_n1000_m20": round(scaling[(1000, 20)], 3),
        "seeds": len(seeds),
        "bench_seconds": round(time.perf_counter() - t_start, 1),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
