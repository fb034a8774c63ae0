"""Hidden-effect sweep of the energy diagnosis: many seeds per effect, truth known only here.

Each trial generates 6 measured-like flights with one effect hidden (or none), hands only the
records to ``couav.energy.diagnose`` and scores the answer (named first, parameters within 20 % /
20 degrees, held-out gain >= 2 on the effect's channel). Prints a table, then one JSON line.

    .venv/bin/python -m bench.diagnose [--seeds N] [--flights F]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np

from couav.energy.diagnosis import diagnose
from couav.energy.diagnosis.synthetic import EFFECTS, generate, score


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=12, help="seeds per effect (default 12)")
    ap.add_argument("--flights", type=int, default=6)
    ap.add_argument("--first-seed", type=int, default=1000)
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    rows = []
    t0 = time.time()
    for effect in EFFECTS:
        for k in range(args.seeds):
            seed = args.first_seed + 97 * k + EFFECTS.index(effect)
            recs, truth = generate(effect, seed, flights=args.flights)
            t = time.time()
            d = diagnose(recs)
            s = score(d, truth)
            s.update(
                seed=seed,
                seconds=time.time() - t,
                baseline_energy_pct=d.baseline.energy_error_pct,
                extended_energy_pct=d.extended.energy_error_pct,
            )
            rows.append(s)
    print(
        f"{'effect':13s} {'trials':>6s} {'named ok':>8s} {'false':>6s} {'params ok':>9s} "
        f"{'gain ok':>7s} "
        f"{'median gain':>11s} {'s/trial':>7s}"
    )
    for effect in EFFECTS:
        r = [x for x in rows if x["effect"] == effect]
        gains = [x["gain"] for x in r if np.isfinite(x["gain"])]
        print(
            f"{effect:13s} {len(r):6d} {np.mean([x['named_correctly'] for x in r]):8.2f} "
            f"{np.mean([x['false_discovery'] for x in r]):6.2f} "
            f"{np.mean([x['params_ok'] for x in r]):9.2f} "
            f"{np.mean([x['gain_ok'] for x in r]):7.2f} "
            f"{np.median(gains) if gains else float('nan'):11.2f} "
            f"{np.mean([x['seconds'] for x in r]):7.2f}"
        )
    misses = [x for x in rows if not (x["named_correctly"] and x["params_ok"] and x["gain_ok"])]
    for x in misses[:20]:
        print(
            f"  miss: {x['effect']} seed {x['seed']}: named {x['named']}, truth {x['truth']}, "
            f"estimated {x['estimated']}, gain {x['gain']:.2f}"
        )
    effect_rows = [x for x in rows if x["effect"] != "none"]
    gains = [x["gain"] for x in effect_rows if np.isfinite(x["gain"])]
    out = {
        "trials": len(rows),
        "seeds_per_effect": args.seeds,
        "flights_per_trial": args.flights,
        "named_correctly_fraction": float(np.mean([x["named_correctly"] for x in rows])),
        "false_discovery_fraction": float(np.mean([x["false_discovery"] for x in rows])),
        "params_recovered_fraction": float(np.mean([x["params_ok"] for x in effect_rows])),
        "gain_at_least_2_fraction": float(np.mean([x["gain_ok"] for x in effect_rows])),
        "median_gain": float(np.median(gains)) if gains else None,
        "none_correct_fraction": float(
            np.mean([x["named_correctly"] for x in rows if x["effect"] == "none"])
        ),
        "seconds": round(time.time() - t0, 1),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
