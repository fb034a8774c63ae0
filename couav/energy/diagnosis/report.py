"""The diagnosis as a Markdown report with PNG plots (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from couav.energy.calibration.effects import model_voltage
from couav.energy.diagnosis.core import Diagnosis
from couav.energy.metrics import cumulative_distance


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_report(d: Diagnosis, out_dir: str | Path) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plt = _plt()
    figs = []
    for k, c in enumerate(d.comparisons):
        fig, ax = plt.subplots(2, 1, figsize=(9, 6.5), sharex=False)
        s = c.sampled
        ax[0].plot(s.t, s.power, color="0.5", lw=0.8, label="measured")
        ax[0].plot(s.t, c.baseline_power, lw=1.0, label="baseline model along the flight")
        ax[0].plot(s.t, c.extended_power, lw=1.0, label="extended model along the flight")
        for sim, name in (
            (c.baseline, "baseline re-simulated"),
            (c.extended, "extended re-simulated"),
        ):
            ax[0].plot(sim.t, sim["power"], lw=0.8, ls="--", label=name)
        ax[0].set_ylabel("power (W)")
        ax[0].set_title(f"{c.name}: power, simulated against measured (held out)")
        ax[0].legend(fontsize=7, ncol=2)
        ax[1].plot(c.measured.t, cumulative_distance(c.measured), color="0.3", label="measured")
        ax[1].plot(c.baseline.t, cumulative_distance(c.baseline), label="baseline re-simulated")
        ax[1].plot(
            c.extended.t, cumulative_distance(c.extended), ls="--", label="extended re-simulated"
        )
        ax[1].set_xlabel("time (s)")
        ax[1].set_ylabel("distance (m)")
        ax[1].legend(fontsize=7)
        fig.tight_layout()
        name = f"flight-{k + 1}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        figs.append((c.name, name))
    cause_figs = []
    for cause in d.causes:
        name = _cause_plot(plt, d, cause.name, out)
        if name:
            cause_figs.append((cause.name, name))
    md = [
        "# Energy diagnosis",
        "",
        f"{len(d.flights)} flights of `{d.vehicle_type}`: " + ", ".join(d.flights),
        "",
        "Every figure below is held out: each flight is predicted by a model fitted without it.",
        "",
        "The energy error splits into its power part (the model's power along the measured "
        "motion) and its time part (the re-simulated motion against that).",
        "",
        "| model | energy error % | power part % | time part % | time error % | "
        "distance error % | power RMSE W |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, e in (("baseline", d.baseline), ("extended", d.extended)):
        md.append(
            f"| {label} | {e.energy_error_pct:.2f} | {e.energy_power_part_pct:.2f} | "
            f"{e.energy_time_part_pct:.2f} | {e.time_error_pct:.2f} | "
            f"{e.distance_error_pct:.2f} | {e.power_rmse_w:.1f} |"
        )
    md += [
        "",
        f"Gain (baseline energy error / extended): **{d.gain:.2f}**; by channel: "
        + ", ".join(f"{k} {v:.2f}" for k, v in d.gain_by_channel.items()),
        "",
        "## Causes",
        "",
    ]
    if not d.causes:
        md.append("**none**: no candidate cut the held-out error enough.")
    for c in d.causes:
        md.append(
            f"- **{c.name}**: "
            + ", ".join(
                f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                for k, v in c.params.items()
            )
        )
    md += ["", "## Unexplained", ""]
    md += [f"- {x}" for x in d.unexplained.get("said", [])] or ["- nothing above 1 %"]
    md += [
        "",
        f"Test: {d.test}.",
        "",
        "| candidate | channel | given | held-out error without % | with % | flights improved | "
        "named | note |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def pct(t, k):
        v = t.get(k)
        return "" if v is None else f"{v:.2f}"

    for t in d.tested:
        imp = t.get("flights_improved")
        md.append(
            f"| {t['cause']} | {t['channel']} | {', '.join(t.get('given', [])) or '-'} | "
            f"{pct(t, 'heldout_error_pct_without')} | {pct(t, 'heldout_error_pct_with')} | "
            f"{'' if imp is None else f'{100 * imp:.0f} %'} | {'yes' if t['named'] else ''} | "
            f"{t.get('note', '')} |"
        )
    for cname, f in cause_figs:
        md += ["", f"### Residuals against {cname}", "", f"![{cname}]({f})"]
    md += ["", "## Flights", ""]
    for fname, f in figs:
        md += [f"### {fname}", "", f"![{fname}]({f})", ""]
    if d.warnings:
        md += ["## Left out", ""] + [f"- {w}" for w in d.warnings]
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n", encoding="utf-8")
    return path


def _cause_plot(plt, d: Diagnosis, cause: str, out: Path) -> str | None:
    if not d.comparisons:
        return None
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for c in d.comparisons:
        s = c.sampled
        res = s.power - c.baseline_power
        use = s.airborne & np.isfinite(res)
        if cause == "wind":
            e = d.extended_effects
            w = np.array([e.wind_e, e.wind_n])
            vh = s.vel[:, :2]
            x = vh @ w / max(np.linalg.norm(w), 1e-9)
            ax.scatter(x[use], res[use], s=3, alpha=0.4, label=c.name)
            ax.set_xlabel("ground velocity along the fitted wind (m/s)")
        elif cause == "speed":
            ax.scatter(
                np.hypot(s.vel[use, 0], s.vel[use, 1]), res[use], s=3, alpha=0.4, label=c.name
            )
            ax.set_xlabel("horizontal speed (m/s)")
        elif cause == "climb":
            ax.scatter(s.vel[use, 2], res[use], s=3, alpha=0.4, label=c.name)
            ax.set_xlabel("climb rate (m/s)")
        elif cause == "acceleration":
            kin = np.sum(s.acc * s.vel, axis=1)
            ax.scatter(kin[use], res[use], s=3, alpha=0.4, label=c.name)
            ax.set_xlabel("a . v (W/kg)")
        elif cause in ("payload", "air_density"):
            x = s.payload_kg if cause == "payload" else s.air_density
            ax.scatter([x], [np.nanmean(res[use])], s=30, label=c.name)
            ax.set_xlabel("payload (kg)" if cause == "payload" else "air density (kg/m^3)")
        elif cause == "battery_sag":
            from couav.energy.calibration.effects import Effects

            v0 = model_voltage(s, d.extended_effects and c.measured and _veh(d), Effects())
            ok = np.isfinite(s.voltage) & np.isfinite(s.current)
            ax.scatter(s.current[ok], (v0 - s.voltage)[ok], s=3, alpha=0.4, label=c.name)
            ax.set_xlabel("current (A)")
            ax.set_ylabel("OCV(charge used) - measured voltage (V)")
        elif cause == "gps_noise":
            ax.scatter(
                [np.nanmax(cumulative_distance(c.measured))],
                [np.nanmax(cumulative_distance(c.baseline))],
                s=30,
                label=c.name,
            )
            ax.set_xlabel("measured distance (m)")
            ax.set_ylabel("re-simulated distance (m)")
    if cause not in ("battery_sag", "gps_noise"):
        ax.set_ylabel("measured - baseline power (W)")
    ax.set_title(f"baseline residuals against {cause}")
    ax.legend(fontsize=7, markerscale=3)
    fig.tight_layout()
    name = f"cause-{cause}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _veh(d: Diagnosis):
    from couav.energy.model import load_vehicle_type

    return load_vehicle_type(d.vehicle_type)
