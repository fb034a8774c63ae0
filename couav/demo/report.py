"""The demo's report: ``report.md`` with PNG plots a person would rather look at than read."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from couav.demo.analysis import FlownTrack  # noqa: E402

# above this many UAVs the trajectories' legend names the line styles, not every UAV: 200 entries
# (100 UAVs) hid the plot, and placing them took 5 % of the 100-UAV offline demo
LEGEND_PER_UAV_MAX = 10


def plot_trajectories(
    path: Path,
    planned: Sequence[np.ndarray],
    tracks: Sequence[FlownTrack],
    points: np.ndarray,
    visited: np.ndarray,
) -> None:
    fig, ax = plt.subplots(figsize=(7, 7))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    per_uav = len(tracks) <= LEGEND_PER_UAV_MAX
    for i, (wp, tr) in enumerate(zip(planned, tracks)):
        c = colours[i % len(colours)]
        named = per_uav or i == 0
        who = f"{tr.uav_id} " if per_uav else ""
        ax.plot(
            wp[:, 0],
            wp[:, 1],
            "--",
            color=c,
            lw=1,
            alpha=0.7,
            label=f"{who}planned" if named else None,
        )
        ax.plot(
            tr.xyz[:, 0], tr.xyz[:, 1], "-", color=c, lw=1.6, label=f"{who}flown" if named else None
        )
    ax.scatter(
        points[visited, 0],
        points[visited, 1],
        marker="o",
        s=30,
        c="green",
        label="target visited",
        zorder=3,
    )
    if (~visited).any():
        ax.scatter(
            points[~visited, 0],
            points[~visited, 1],
            marker="x",
            s=50,
            c="red",
            label="target missed",
            zorder=3,
        )
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("Flown trajectories over the planned routes")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="best" if per_uav else "upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_energy(
    path: Path,
    ids: Sequence[str],
    predicted_kj: Sequence[float],
    sigma_kj: Sequence[float],
    flown_kj: Sequence[float],
) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(len(ids))
    ax.bar(
        x - 0.2,
        predicted_kj,
        0.4,
        yerr=[2 * s for s in sigma_kj],
        capsize=4,
        label="predicted (±2σ)",
    )
    ax.bar(x + 0.2, flown_kj, 0.4, label="flown (battery V·I)")
    ax.set_xticks(x, ids)
    ax.set_ylabel("energy (kJ)")
    ax.set_title("Energy predicted before take-off against energy flown")
    ax.grid(axis="y", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_link_margin(path: Path, t: np.ndarray, margin: np.ndarray, comm_range: float) -> None:
    fig, ax = plt.subplots(figsize=(7, 3.5))
    if len(t):
        ax.plot(t - t[0], margin, lw=1.2)
    ax.axhline(0, color="red", lw=1, ls="--", label="graph breaks below 0")
    ax.set_xlabel("time (s, vehicle clock)")
    ax.set_ylabel("link margin (m)")
    ax.set_title(
        f"Smallest link margin of the fleet (range {comm_range:g} m minus longest spanning-tree "
        "link)"
    )
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(out: Path, summary: dict, rows: list[dict]) -> Path:
    """``summary``: the demo's JSON figures; ``rows``: one dict per UAV for the table."""
    lines = [
        "# couav demo: emergency search",
        "",
        f"{summary['uavs']} UAVs searched {summary['points']} targets; {summary['visited']} "
        "visited; "
        f"fleet connected throughout: **{summary['connected_throughout']}** "
        f"(smallest link margin {summary.get('min_link_margin_m', float('nan')):.1f} m).",
        f"Longest planned route {summary['longest_route_m']:.0f} m; flight time "
        f"{summary['flight_time_s']:.0f} s "
        f"on the vehicles' clock.",
        "",
        "| UAV | planned route (m) | predicted energy (kJ) | flown energy (kJ) | error |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        err = (
            (r["flown_kj"] - r["predicted_kj"]) / r["flown_kj"] * 100
            if r["flown_kj"]
            else float("nan")
        )
        lines.append(
            f"| {r['id']} | {r['route_m']:.0f} | {r['predicted_kj']:.1f} ± {r['sigma_kj']:.1f} | "
            f"{r['flown_kj']:.1f} | {err:+.1f} % |"
        )
    source = (
        "the simulator's packs (its truth records)"
        if summary.get("energy_flown_from") == "simulator"
        else "the agents' flight records"
    )
    lines += [
        "",
        f"Flown energy: {source}, from arming to disarming; error: (flown - predicted) / flown.",
        "",
        "![trajectories](trajectories.png)",
        "",
        "![energy](energy.png)",
        "",
        "![link margin](link_margin.png)",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
