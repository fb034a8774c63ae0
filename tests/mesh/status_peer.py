"""One host's traffic for the mesh bench: a UAV's status stream and what this host hears.

Usage (inside a host's namespace): status_peer.py DEPLOYMENT_FILE [--id UAV --rate HZ]. With
``--id`` it holds that UAV's liveliness token and publishes its status at ``--rate`` Hz (a full
status of a UAV flying a task, the size an agent sends; ``vt`` carries a sequence number and
``t`` the send time). Every host subscribes to every status, as agents do for their cooperation
services. Prints ``ready``; then, as they happen, ``alive U true|false T`` and ``heard U T``
(the first status from U after it came back); on the stdin line ``report`` one line ``report
{json}`` with, per sender since the last report, the statuses received, the sequence numbers
missing, the latency (receive time minus send time: one clock for every namespace) and the
longest silence between two of its statuses, and under ``_sent`` how many it published itself
(it puts as the agent does, blocking while its links are congested; ``--drop``: Zenoh drops
instead); exits when stdin closes.
"""

import argparse
import json
import statistics
import sys
import threading
import time

from couav.transport import keys
from couav.transport import schemas as m
from couav.transport.bus import Bus
from couav.transport.deployment import bus_config_from_file


def flying_status(uav: str, seq: int) -> m.Status:
    return m.Status(
        id=uav,
        t=time.time(),
        vt=float(seq),
        lat=47.397742,
        lon=8.545594,
        alt=498.2,
        rel_alt=10.2,
        vx=1.2,
        vy=-3.4,
        vz=0.1,
        heading=123.4,
        armed=True,
        mode="MISSION",
        in_air=True,
        battery_v=11.9,
        battery_a=12.3,
        battery_pct=76.5,
        gps_ok=True,
        step=3,
        task="search-1-abcdef",
        queue_len=0,
        home_lat=47.397742,
        home_lon=8.545594,
        home_alt=488.0,
        target_lat=47.4,
        target_lon=8.55,
        target_alt=498.0,
        target_speed=4.0,
    )


_SAY = threading.Lock()


def say(*parts) -> None:
    with _SAY:  # Zenoh's threads and the main one: whole lines, never interleaved
        sys.stdout.write(" ".join(str(p) for p in parts) + "\n")
        sys.stdout.flush()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--id", default=None)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--drop", action="store_true", help="put without blocking (drop if congested)")
    args = ap.parse_args()
    lock = threading.Lock()
    seqs: dict[str, list[int]] = {}
    lat: dict[str, list[float]] = {}
    last: dict[str, float] = {}
    gap: dict[str, float] = {}
    fresh: set[str] = set()

    def on_status(_key: str, st: m.Status) -> None:
        now = time.time()
        with lock:
            seqs.setdefault(st.id, []).append(int(st.vt))
            lat.setdefault(st.id, []).append(now - st.t)
            if st.id in last:
                gap[st.id] = max(gap.get(st.id, 0.0), now - last[st.id])
            last[st.id] = now
            if st.id in fresh:
                fresh.discard(st.id)
                say("heard", st.id, f"{now:.3f}")

    def on_alive(key: str, alive: bool) -> None:
        uav = key.rsplit("/", 1)[-1]
        say("alive", uav, "true" if alive else "false", f"{time.time():.3f}")
        if alive:
            with lock:
                fresh.add(uav)

    stop = threading.Event()
    sent = [0]
    with Bus(bus_config_from_file(args.config)) as bus:
        bus.subscribe(keys.all_status(), m.Status, on_status)
        bus.watch_liveliness(keys.all_alive(), on_alive, history=False)
        if args.id:
            bus.declare_liveliness(keys.alive(args.id))

            def publish() -> None:
                period, seq = 1.0 / args.rate, 0
                due = time.monotonic()
                while not stop.is_set():
                    # by default as the agent puts its status: a congested link holds it back
                    bus.put(keys.status(args.id), flying_status(args.id, seq), block=not args.drop)
                    seq += 1
                    with lock:
                        sent[0] += 1
                    due += period
                    stop.wait(max(0.0, due - time.monotonic()))

            threading.Thread(target=publish, daemon=True).start()
        say("ready")
        for line in sys.stdin:
            if line.strip() == "report":
                with lock:
                    out = {}
                    for u, got in seqs.items():
                        span = max(got) - min(got) + 1
                        ls = sorted(lat[u])
                        out[u] = {
                            "received": len(got),
                            "distinct": len(set(got)),
                            "missing": span - len(set(got)),
                            "latency_ms_median": round(statistics.median(ls) * 1e3, 3),
                            "latency_ms_p90": round(ls[int(0.9 * (len(ls) - 1))] * 1e3, 3),
                            "gap_s_max": round(gap.get(u, 0.0), 3),
                        }
                    seqs.clear()
                    lat.clear()
                    gap.clear()
                    out["_sent"] = sent[0]
                    sent[0] = 0
                say("report", json.dumps(out))
        stop.set()
    return 0


if __name__ == "__main__":
    sys.exit(main())
