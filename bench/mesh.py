"""couav on a field network in a box: latency per hop, a capped fleet, a cut link, the barrier.

Every part makes its own mesh (``couav.mesh``: a network namespace per host, one radio-like
interface each, multi-hop by IP forwarding; needs root) and removes it, also on failure. All
Zenoh sessions run in child processes inside the hosts, with the mesh's deployment file
(multicast scouting on ``mesh0``, gossip, peers, no router); this process only orchestrates.
Statuses are the full status of a UAV flying a task (466 bytes of payload), published at 10 Hz
by ``tests/mesh/status_peer.py``, one process per UAV host, and every host subscribes to every
status, as agents do for their cooperation services.

- **latency**: a line of 5 hosts (gs - uav1 - ... - uav4), uncapped and capped at 2 Mbit/s per
  link. The ground station's latency (receive time minus send time, one clock for every
  namespace) per sender, i.e. per hop count; the far end's hop count read from the TTL of the
  Zenoh segments that reach gs (``couav.mesh.hops``).
- **cap**: 10 UAVs at 10 Hz on a star (all through gs) and on a line (gs - uav1 - ... -
  uav10), each uncapped (the baseline, same run) and with every link capped at 2 Mbit/s; the
  capped line once more with statuses put without blocking (Zenoh drops under congestion; the
  agent blocks), and the line capped at 1 Mbit/s, below what its busiest link needs. The share
  of its 10 Hz each UAV could publish, the delivered ratio over every (sender, receiver) pair
  (of what the sender published in the window; +-1 at its edges) and the ground station's, the
  gaps in sequence (statuses lost for good), how often gs lost a UAV's liveliness (a session
  that timed out), bytes per second on the busiest link and on all links, and the cost of one
  status stream crossing one link (all link bytes over the stream-link crossings the topology
  implies: what a deployment's rate is sized from).
- **cut**: gs - uav1 - uav2, the link uav1-uav2 cut for 10 s (uav2 out of range of everyone) and
  healed, three times: the time until gs declares uav2 gone (its liveliness) and until its status
  comes again after the heal, and the longest silence at gs of uav1, the host uav2 vanished
  from, whose own link to gs stays up (against its longest silence over 10 s with nothing cut).
  Then short outages (1, 2, 4 s) under a 3 s and a 10 s lease: does the session ride them out
  (no liveliness lost), and the longest status silence at gs.
- **barrier**: the same line of 5 hosts capped at 2 Mbit/s, ``bench/sync.py``'s barrier agents
  in uav1..uav4 and its central monitor in gs: couav's decentralised barrier against the
  paper's central one (every arrival to the ground station's monitor, which confirms to each
  UAV on its own key) and a central broadcast (one release put), interleaved round by round in
  the same processes. There is no central barrier in couav: this is the bench's stand-in for
  the paper's, as in bench/sync.py.

    sudo .venv/bin/python -m bench.mesh [--only latency,cap,cut,barrier] [--window 20]

Last line: one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import sys
import time
from pathlib import Path

from bench import sync
from couav.mesh import GS, Mesh, Topology
from couav.mesh.net import has_capabilities
from couav.supervise import Child
from couav.transport.deployment import bus_config_from_file
from couav.transport.testing import config_json
from tests.mesh.lines import wait_line

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
PEER = str(ROOT / "tests" / "mesh" / "status_peer.py")
SYNC = str(ROOT / "bench" / "sync.py")
RATE_HZ = 10.0
CAP = "2mbit"
CAP_BITS = 2_000_000


def peers(
    mesh: Mesh, publishers: list[str], listeners: list[str], drop: bool = False
) -> dict[str, Child]:
    """A status_peer per host: publishing for the UAVs in ``publishers``, listening elsewhere."""
    conf = str(mesh.deployment_file)
    out = {}
    for h in publishers + listeners:
        args = [PY, PEER, conf] + (["--id", h, "--rate", str(RATE_HZ)] if h in publishers else [])
        args += ["--drop"] if drop else []
        out[h] = Child(mesh.argv(h, args))
    for c in out.values():
        c.expect("ready", 120)
    return out


def report(c: Child) -> dict:
    c.send("report")
    return json.loads(c.expect("report ", 30)[len("report ") :])


def stop(children) -> None:
    for c in children:
        c.stop()


def until_heard(children: dict[str, Child], senders: list[str], timeout: float) -> float:
    """Wait until every host hears every sender (reports reset the counts); returns the time."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        time.sleep(1.0)
        if all(set(senders) - {h} <= set(report(c)) for h, c in children.items()):
            return time.monotonic() - t0
    raise RuntimeError(f"not every host heard {senders} within {timeout:g} s")


# ---- latency per hop --------------------------------------------------------------------------


def run_latency(window: float) -> dict:
    figures: dict = {}
    for rate in (None, CAP):
        suffix = "" if rate is None else f"_{rate}"
        with Mesh.up(Topology.build("line", 4), rate=rate) as mesh:
            uavs = list(mesh.topology.uavs)
            kids = peers(mesh, uavs, [GS])
            try:
                until_heard({GS: kids[GS]}, uavs, 60)
                report(kids[GS])  # reset
                far = mesh.address(uavs[-1])
                probe = Child(
                    mesh.argv(GS, [PY, "-m", "couav.mesh.hops", "--from", far, "--count", "50"])
                )
                probe.expect("capturing", 10)
                time.sleep(window)
                got = report(kids[GS])
                ttl = json.loads(probe.expect("{", 20))
                probe.stop()
            finally:
                stop(kids.values())
            print(f"\nline of 5 hosts, links {rate or 'uncapped'}: status latency at gs")
            print(f"{'sender':>7} {'hops':>5} {'median ms':>10} {'p90 ms':>8} {'received':>9}")
            for u in uavs:
                hops = mesh.topology.hops(u, GS)
                r = got[u]
                print(
                    f"{u:>7} {hops:>5} {r['latency_ms_median']:>10.2f} "
                    f"{r['latency_ms_p90']:>8.2f} {r['received']:>9}"
                )
                figures[f"latency_ms_median_hops{hops}{suffix}"] = r["latency_ms_median"]
                figures[f"latency_ms_p90_hops{hops}{suffix}"] = r["latency_ms_p90"]
            print(
                f"  {uavs[-1]}'s Zenoh segments at gs: TTL {ttl['ttl']} -> {ttl['hops']} links "
                f"({ttl['packets']} packets, {ttl['protocols']})"
            )
            figures[f"far_end_hops_by_ttl{suffix}"] = ttl["hops"]
    return figures


# ---- a capped fleet ---------------------------------------------------------------------------


def run_cap(window: float, n: int = 10) -> dict:
    """Each topology uncapped (the baseline, same run) and capped at 2 Mbit/s."""
    figures: dict = {}
    print(f"\n{n} UAVs at {RATE_HZ:g} Hz, every host subscribing to every status")
    print(
        f"{'topology':>9} {'links':>9} {'puts':>6} {'sent':>6} {'delivered':>10} "
        f"{'worst pair':>11} {'gs':>6} {'gaps':>5} {'lost':>5} {'busiest kbit/s':>15} "
        f"{'all kbit/s':>11} "
        f"{'stream B/s':>11}"
    )
    runs = [("star", None, False), ("star", CAP, False), ("line", None, False)]
    runs += [("line", CAP, False), ("line", CAP, True), ("line", "1mbit", False)]
    for kind, rate, drop in runs:
        with Mesh.up(Topology.build(kind, n), rate=rate) as mesh:
            t = mesh.topology
            uavs = list(t.uavs)
            kids = peers(mesh, uavs, [GS], drop)
            try:
                until_heard(kids, uavs, 120)
                for c in kids.values():
                    report(c)  # reset
                    c.seen.clear()
                before = mesh.link_bytes()
                t0 = time.monotonic()
                time.sleep(window)
                got = {h: report(c) for h, c in kids.items()}
                secs = time.monotonic() - t0
                after = mesh.link_bytes()
                drops = sum(
                    1 for x in kids[GS].seen if x.startswith("alive ") and x.split()[2] == "false"
                )
            finally:
                stop(kids.values())
        figures.update(_cap_figures(t, got, secs, before, after, rate, n, drop, drops))
    return figures


def _cap_figures(
    t: Topology,
    got: dict,
    secs: float,
    before: dict,
    after: dict,
    rate,
    n: int,
    drop: bool,
    drops: int,
) -> dict:
    uavs = list(t.uavs)
    sent = {u: got[u]["_sent"] for u in uavs}
    pairs = [(s, r) for r in t.hosts for s in uavs if s != r]
    # of what each sender published, the share each receiver got (the network's loss) ...
    ratios = {(s, r): min(1.0, got[r].get(s, {}).get("received", 0) / sent[s]) for s, r in pairs}
    # ... and of its 10 Hz, the share it could publish (a put held back by a congested link)
    sent_ratio = statistics.mean(sent.values()) / (RATE_HZ * secs)
    gs_ratio = statistics.mean(v for (s, r), v in ratios.items() if r == GS)
    per_link = {k: (after[k] - before[k]) / secs for k in after}
    busiest = max(per_link, key=per_link.get)
    per_stream = sum(per_link.values()) / sum(t.hops(s, r) for s, r in pairs)
    gaps = sum(got[r].get(s, {}).get("missing", 0) for s, r in pairs)
    print(
        f"{t.kind:>9} {rate or 'uncapped':>9} {'drop' if drop else 'block':>6} {sent_ratio:>6.3f} "
        f"{statistics.mean(ratios.values()):>10.4f} {min(ratios.values()):>11.4f} "
        f"{gs_ratio:>6.4f} {gaps:>5} {drops:>5} {per_link[busiest] * 8 / 1e3:>15.0f} "
        f"{sum(per_link.values()) * 8 / 1e3:>11.0f} {per_stream:>11.0f}"
    )
    sfx = f"_{t.kind}_n{n}" + ("" if rate is None else f"_{rate}") + ("_drop" if drop else "")
    return {
        f"cap_sent_ratio{sfx}": round(sent_ratio, 4),
        f"cap_delivered_ratio{sfx}": round(statistics.mean(ratios.values()), 4),
        f"cap_delivered_ratio_worst_pair{sfx}": round(min(ratios.values()), 4),
        f"cap_delivered_ratio_gs{sfx}": round(gs_ratio, 4),
        f"cap_sequence_gaps{sfx}": gaps,
        f"cap_uavs_lost_at_gs{sfx}": drops,
        f"cap_busiest_link_kbit_s{sfx}": round(per_link[busiest] * 8 / 1e3, 1),
        f"cap_all_links_kbit_s{sfx}": round(sum(per_link.values()) * 8 / 1e3, 1),
        f"cap_stream_link_bytes_s{sfx}": round(per_stream, 1),
    }


# ---- a cut link -------------------------------------------------------------------------------


def run_cut(cut_s: float = 10.0, trials: int = 3) -> dict:
    figures: dict = {}
    detect, recover, stall = [], [], []
    with Mesh.up(Topology.build("line", 2), lease_ms=3000) as mesh:
        kids = peers(mesh, ["uav1", "uav2"], [GS])
        gs = kids[GS]
        try:
            until_heard({GS: gs}, ["uav1", "uav2"], 60)
            report(gs)
            time.sleep(cut_s)  # the baseline: uav1's longest silence at gs with nothing cut
            quiet = report(gs)["uav1"]["gap_s_max"]
            for _ in range(trials):
                gs.seen.clear()
                report(gs)
                mesh.cut("uav1", "uav2")
                cut_at = time.time()
                lost = wait_line(gs, "alive uav2 false", 15)
                time.sleep(max(0.0, cut_at + cut_s - time.time()))
                mesh.heal("uav1", "uav2")
                healed_at = time.time()
                heard = wait_line(gs, "heard uav2", 60)
                detect.append(float(lost.split()[3]) - cut_at)
                recover.append(float(heard.split()[2]) - healed_at)
                # uav1, the neighbour uav2 vanished from, and its link to gs never cut
                stall.append(report(gs)["uav1"]["gap_s_max"])
                time.sleep(2.0)
        finally:
            stop(kids.values())
    print(f"\nuav2 out of range for {cut_s:g} s (lease 3 s), {trials} times")
    print(f"  gone at gs after {', '.join(f'{x:.1f}' for x in detect)} s")
    print(f"  its status at gs again {', '.join(f'{x:.1f}' for x in recover)} s after the heal")
    print(
        f"  meanwhile uav1 (whose link to gs was never cut) was silent at gs for up to "
        f"{', '.join(f'{x:.1f}' for x in stall)} s (with nothing cut: {quiet:.1f} s)"
    )
    figures["cut_neighbour_silence_s"] = stall
    figures["cut_neighbour_silence_s_baseline"] = quiet
    figures["cut_detect_s"] = [round(x, 2) for x in detect]
    figures["cut_recover_s"] = [round(x, 2) for x in recover]
    figures["cut_detect_s_median"] = round(statistics.median(detect), 2)
    figures["cut_recover_s_median"] = round(statistics.median(recover), 2)

    print("\nshort outages: does the session ride them out?")
    print(f"{'lease s':>8} {'outage s':>9} {'session':>8} {'silence at gs s':>16}")
    for lease_ms in (3000, 10_000):
        with Mesh.up(Topology.build("line", 2), lease_ms=lease_ms) as mesh:
            kids = peers(mesh, ["uav1", "uav2"], [GS])
            gs = kids[GS]
            try:
                until_heard({GS: gs}, ["uav1", "uav2"], 60)
                for outage in (1.0, 2.0, 4.0):
                    report(gs)
                    gs.seen.clear()
                    mesh.cut("uav1", "uav2")
                    cut_at = time.monotonic()
                    time.sleep(outage)
                    mesh.heal("uav1", "uav2")
                    # a session that will not ride it out is gone a lease after the cut began
                    survived = not _dropped(gs, cut_at + lease_ms / 1e3 + 2.0)
                    if not survived:
                        wait_line(gs, "heard uav2", 60)
                    time.sleep(1.0)
                    silence = report(gs)["uav2"]["gap_s_max"]
                    print(
                        f"{lease_ms / 1e3:>8g} {outage:>9g} "
                        f"{'kept' if survived else 'lost':>8} {silence:>16.1f}"
                    )
                    key = f"outage{outage:g}s_lease{lease_ms // 1000}s"
                    figures[f"{key}_session_kept"] = survived
                    figures[f"{key}_silence_s"] = silence
                    time.sleep(2.0)
            finally:
                stop(kids.values())
    return figures


def _dropped(gs: Child, deadline: float) -> bool:
    """Did gs see uav2's liveliness go before ``deadline`` (``time.monotonic()``)?"""
    while True:
        if any(x.startswith("alive uav2 false") for x in gs.seen):
            return True
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        try:
            gs.expect("alive uav2 false", left)
        except TimeoutError:
            return False


# ---- the barrier ------------------------------------------------------------------------------


def run_barrier(rounds: int, warmup: int = 3, spread_ms: float = 200.0) -> dict:
    figures: dict = {}
    with Mesh.up(Topology.build("line", 4), rate=CAP) as mesh:
        uavs = list(mesh.topology.uavs)
        conf = config_json(bus_config_from_file(mesh.deployment_file))
        members = ",".join(uavs)
        mon = Child(
            mesh.argv(GS, [PY, SYNC, "--role", "monitor", "--members", members, "--config", conf])
        )
        agents = [
            Child(
                mesh.argv(
                    u,
                    [
                        PY,
                        SYNC,
                        "--role",
                        "agent",
                        "--id",
                        u,
                        "--members",
                        members,
                        "--rounds",
                        str(rounds),
                        "--spread-ms",
                        str(spread_ms),
                        "--config",
                        conf,
                    ],
                )
            )
            for u in uavs
        ]
        try:
            for c in [mon, *agents]:
                c.expect("ready", 120)
            time.sleep(5.0)  # scouting and gossip: every agent linked to every other
            rows, timing = sync.fly_rounds(agents, mon, rounds)
        finally:
            stop([*agents, mon])
    by_mode = sync.summarise(rows, timing, len(uavs), warmup, rounds)
    print(f"\nthe barrier on a line of 5 hosts, links {CAP} ({rounds - warmup} rounds each)")
    sync.print_header()
    sync.report(by_mode, len(uavs), "_mesh_line5_2mbit", figures)
    return figures


# ---- main -------------------------------------------------------------------------------------


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="latency,cap,cut,barrier")
    ap.add_argument("--window", type=float, default=20.0, help="seconds of traffic measured")
    ap.add_argument("--rounds", type=int, default=30, help="barrier rounds per kind")
    args = ap.parse_args()
    if not has_capabilities():
        print(
            "bench/mesh.py needs root (CAP_SYS_ADMIN and CAP_NET_ADMIN): it makes network "
            "namespaces",
            file=sys.stderr,
        )
        return 1

    def end(signum, frame):  # SIGTERM ends it like Ctrl-C: every mesh comes down on the way out
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, end)
    parts = [p.strip() for p in args.only.split(",") if p.strip()]
    for part in parts:
        if part not in ("latency", "cap", "cut", "barrier"):
            ap.error(f"unknown part {part!r} (latency, cap, cut, barrier)")
    figures: dict = {"load_avg_1m_start": round(os.getloadavg()[0], 2)}
    for part in parts:
        if part == "latency":
            figures.update(run_latency(args.window / 2))
        elif part == "cap":
            figures.update(run_cap(args.window))
        elif part == "cut":
            figures.update(run_cut())
        else:
            figures.update(run_barrier(args.rounds))
    figures["load_avg_1m_end"] = round(os.getloadavg()[0], 2)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
