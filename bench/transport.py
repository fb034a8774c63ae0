"""Transport benchmark: latency, fan-in, liveliness detection, over real Zenoh sessions in
separate processes on 127.0.0.1 (multicast off, free ports).

    .venv/bin/python -m bench.transport [--quick]

Figures (the last line of output is one JSON object with them):
- ``status_latency_ms_median`` / ``_p99``: one-way latency of a Status (couav Bus: encode,
  publish, receive, decode and validate) from a child process to this one; the clock is the
  machine's wall clock, shared by both. Baseline in the same run: the same bytes through a
  raw Zenoh publisher/subscriber without couav (``raw_latency_ms_*``).
- ``fanin_publishers`` / ``fanin_delivered_ratio``: 50 publishers (5 processes x 10 UAV ids)
  at 10 Hz for 10 s into one ``couav/*/status`` subscriber; every publisher waits until the
  subscriber matches and all start at the same instant, so the count is after links are up.
- ``liveliness_kill9_ms``: SIGKILL of a peer holding a token -> the watcher sees it go (median).
  Baseline: a clean exit (``liveliness_exit_ms``).
- ``liveliness_hang_s``: SIGSTOP of a peer -> the watcher sees its token go; the lease is
  tuned (``lease_ms``), since a frozen process keeps its TCP socket open.
- ``status_encode_us`` / ``status_decode_us`` / ``status_build_encode_us``: microseconds per
  ``Status`` through the codec alone (no network): encode a built message (the new codec checks
  it by decoding what it would send), decode and validate its bytes, and build one from its
  fields then encode it (the old messages validated when built). Baseline in the same run: the
  tree at ``bench/baseline.py``'s ``BEFORE`` (``*_before_us``), timed by the same code in its own
  process; each figure is the best of 7 rounds of 2000.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

from bench import baseline
from couav.supervise import Child
from couav.transport import Bus, BusConfig, codec, free_port, keys
from couav.transport import schemas as m
from couav.transport.testing import config_json

ROOT = Path(__file__).resolve().parents[1]

HANG_LEASE_MS = 1000
HANG_KEEP_ALIVE = 4


def status(uav_id: str, seq: int, t: float | None = None) -> m.Status:
    return m.Status(
        id=uav_id,
        t=time.time() if t is None else t,
        vt=float(seq),
        lat=47.3977,
        lon=8.5456,
        alt=488.0,
        rel_alt=20.0,
        vx=1.2,
        vy=-0.4,
        vz=0.0,
        heading=271.5,
        armed=True,
        mode="MISSION",
        in_air=True,
        battery_v=15.8,
        battery_a=9.3,
        battery_pct=76.0,
        gps_ok=True,
        step=2,
        task="survey",
        queue_len=seq,
        cmd_id="c-000123",
    )


# ---- the codec alone: today's tree against BEFORE's, the same code in a process each -------

CODEC_TIMING = r"""
import json, time
import couav.transport as t

FIELDS = dict(
    id="uav1", t=1.7e9, vt=12.5, lat=47.3977, lon=8.5456, alt=488.0, rel_alt=20.0, vx=1.2,
    vy=-0.4, vz=0.0, heading=271.5, armed=True, mode="MISSION", in_air=True, battery_v=15.8,
    battery_a=9.3, battery_pct=76.0, gps_ok=True, step=2, task="survey", queue_len=3,
    cmd_id="c-000123",
)
if hasattr(t, "codec"):  # this tree: msgspec structs, checked on encode and decode
    from couav.transport import codec, schemas
    Status, encode, decode = schemas.Status, codec.encode, codec.decode
else:  # BEFORE: validating dataclasses
    from couav.transport import messages
    Status, encode, decode = messages.Status, messages.encode, messages.decode

msg = Status(**FIELDS)
data = encode(msg)
assert decode(Status, data) == msg


def best_us(fn, n=2000, rounds=7):
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


print(json.dumps({
    "encode_us": best_us(lambda: encode(msg)),
    "decode_us": best_us(lambda: decode(Status, data)),
    "build_encode_us": best_us(lambda: encode(Status(**FIELDS))),
    "bytes": len(data),
}))
"""


def measure_codec(before: bool) -> dict:
    argv = [sys.executable, "-c", CODEC_TIMING]
    if before:
        out = baseline.run(argv, capture_output=True, text=True, check=True)
    else:
        out = subprocess.run(argv, capture_output=True, text=True, check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


# ---- child roles ----------------------------------------------------------------------------


def child_latency(config: BusConfig, count: int, rate: float, raw: bool) -> None:
    import zenoh

    with Bus(config) as bus:
        key = keys.status("lat")
        print("READY", flush=True)
        bus.wait_matching(key, 20)
        time.sleep(0.5)
        if raw:  # baseline: plain Zenoh publisher, payload prepared with its timestamp patched in
            pub = bus.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK
            )
            for i in range(count):
                pub.put(codec.encode(status("lat", i)))
                time.sleep(1.0 / rate)
            pub.undeclare()
        else:
            for i in range(count):
                bus.put(key, status("lat", i))
                time.sleep(1.0 / rate)
        print("SENT", flush=True)
        sys.stdin.read()


def child_fanin(
    config: BusConfig, ids: list[str], start_at: float, duration: float, rate: float
) -> None:
    with Bus(config) as bus:
        print("READY", flush=True)
        for i in ids:
            bus.wait_matching(keys.status(i), 30)
        print("MATCHED", flush=True)
        # every publisher of this process on one schedule, all processes from the same instant
        n = int(duration * rate)
        key_of = {i: keys.status(i) for i in ids}
        while time.time() < start_at:
            time.sleep(0.005)
        for k in range(n):
            due = start_at + k / rate
            delay = due - time.time()
            if delay > 0:
                time.sleep(delay)
            for i in ids:
                bus.put(key_of[i], status(i, k))
        print("SENT", flush=True)
        sys.stdin.read()


def child_token(config: BusConfig, uav_id: str) -> None:
    with Bus(config) as bus:
        bus.declare_liveliness(keys.alive(uav_id))
        print("READY", flush=True)
        sys.stdin.read()


# ---- measurements ---------------------------------------------------------------------------


def spawn(role: str, config: BusConfig, *args: str) -> Child:
    argv = [sys.executable, "-m", "bench.transport", "--child", role]
    return Child([*argv, "--config", config_json(config), *args], cwd=ROOT)


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


def measure_latency(count: int, raw: bool) -> list[float]:
    port = free_port()
    lat: list[float] = []
    done = threading.Event()
    with Bus(BusConfig.for_test(port)) as bus:
        if raw:

            def on_sample(sample) -> None:
                now = time.time()
                import msgpack

                body = msgpack.unpackb(sample.payload.to_bytes())
                lat.append((now - body["t"]) * 1000)
                if len(lat) >= count:
                    done.set()

            sub = bus.session.declare_subscriber(keys.status("lat"), on_sample)
        else:

            def on_status(key: str, s: m.Status) -> None:
                lat.append((time.time() - s.t) * 1000)
                if len(lat) >= count:
                    done.set()

            bus.subscribe(keys.status("lat"), m.Status, on_status)
        child = spawn(
            "latency",
            BusConfig.for_test(None, [port]),
            "--count",
            str(count),
            "--raw",
            str(int(raw)),
        )
        try:
            child.expect("READY", 20)
            done.wait(count / 100 + 30)
        finally:
            child.stop()
            if raw:
                sub.undeclare()
    return lat


def measure_fanin(
    processes: int, per_process: int, duration: float, rate: float
) -> tuple[int, int, int]:
    port = free_port()
    received: set[tuple[str, int]] = set()
    dupes = 0
    lock = threading.Lock()
    with Bus(BusConfig.for_test(port)) as bus:

        def on_status(key: str, s: m.Status) -> None:
            nonlocal dupes
            with lock:
                if (s.id, s.queue_len) in received:
                    dupes += 1
                received.add((s.id, s.queue_len))

        bus.subscribe(keys.all_status(), m.Status, on_status)
        start_at = time.time() + 4.0 + processes * 0.5
        kids = []
        try:
            for p in range(processes):
                ids = ",".join(f"pub{p}-{j}" for j in range(per_process))
                kids.append(
                    spawn(
                        "fanin",
                        BusConfig.for_test(None, [port]),
                        "--ids",
                        ids,
                        "--start-at",
                        repr(start_at),
                        "--duration",
                        str(duration),
                        "--rate",
                        str(rate),
                    )
                )
            for k in kids:
                k.expect("MATCHED", 30)
            if time.time() > start_at:
                print("warning: publishers matched after the common start", file=sys.stderr)
            for k in kids:
                k.expect("SENT", duration + 60)
            time.sleep(1.0)
        finally:
            for k in kids:
                k.stop()
        expected = processes * per_process * int(duration * rate)
        with lock:
            return expected, len(received), dupes


def measure_liveliness(
    kill_sig: int | None, config: BusConfig, rounds: int, timeout: float
) -> list[float]:
    """Seconds from the signal (or clean exit) to the watcher seeing the token go."""
    port = free_port()
    out = []
    watcher_config = BusConfig.for_test(
        port, lease_ms=config.lease_ms, keep_alive=config.keep_alive
    )
    child_config = BusConfig.for_test(
        None, [port], lease_ms=config.lease_ms, keep_alive=config.keep_alive
    )
    with Bus(watcher_config) as bus:
        for r in range(rounds):
            uid = f"victim{r}"
            gone = threading.Event()
            up = threading.Event()
            seen_at: list[float] = []

            def on_change(
                key: str, alive: bool, uid=uid, gone=gone, up=up, seen_at=seen_at
            ) -> None:
                if key != keys.alive(uid):
                    return
                if alive:
                    up.set()
                else:
                    seen_at.append(time.monotonic())
                    gone.set()

            h = bus.watch_liveliness(keys.alive(uid), on_change)
            child = spawn("token", child_config, "--id", uid)
            try:
                child.expect("READY", 20)
                if not up.wait(20):
                    raise RuntimeError("token never appeared")
                time.sleep(0.3)
                t0 = time.monotonic()
                if kill_sig is None:
                    child.proc.stdin.close()
                else:
                    os.kill(child.pid, kill_sig)
                if gone.wait(timeout):
                    out.append(seen_at[0] - t0)
                else:
                    out.append(float("inf"))
            finally:
                child.signal(signal.SIGCONT)
                child.stop()
                h.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--child")
    ap.add_argument("--config")
    ap.add_argument("--count", type=int, default=2000)
    ap.add_argument("--raw", type=int, default=0)
    ap.add_argument("--ids")
    ap.add_argument("--id")
    ap.add_argument("--start-at", type=float)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument(
        "--quick", action="store_true", help="fewer samples and a 3 s fan-in (smoke run)"
    )
    args = ap.parse_args()
    if args.child:
        config = BusConfig(**json.loads(args.config))
        if args.child == "latency":
            child_latency(config, args.count, 200.0, bool(args.raw))
        elif args.child == "fanin":
            child_fanin(config, args.ids.split(","), args.start_at, args.duration, args.rate)
        elif args.child == "token":
            child_token(config, args.id)
        return 0

    count = 300 if args.quick else 2000
    duration = 3.0 if args.quick else 10.0
    rounds = 3 if args.quick else 7
    t_start = time.time()
    codec_now, codec_before = measure_codec(before=False), measure_codec(before=True)
    raw = measure_latency(count, raw=True)
    typed = measure_latency(count, raw=False)
    expected, delivered, dupes = measure_fanin(5, 10, duration, 10.0)
    exit_s = measure_liveliness(None, BusConfig(), rounds, 15)
    kill_s = measure_liveliness(signal.SIGKILL, BusConfig(), rounds, 15)
    hang_s = measure_liveliness(
        signal.SIGSTOP,
        BusConfig(lease_ms=HANG_LEASE_MS, keep_alive=HANG_KEEP_ALIVE),
        max(2, rounds // 2),
        15,
    )
    result = {
        "status_latency_ms_median": round(statistics.median(typed), 3),
        "status_latency_ms_p99": round(pct(typed, 0.99), 3),
        "raw_latency_ms_median": round(statistics.median(raw), 3),
        "raw_latency_ms_p99": round(pct(raw, 0.99), 3),
        "latency_samples": len(typed),
        "status_bytes": len(codec.encode(status("lat", 0))),
        "status_encode_us": round(codec_now["encode_us"], 2),
        "status_decode_us": round(codec_now["decode_us"], 2),
        "status_build_encode_us": round(codec_now["build_encode_us"], 2),
        "status_encode_before_us": round(codec_before["encode_us"], 2),
        "status_decode_before_us": round(codec_before["decode_us"], 2),
        "status_build_encode_before_us": round(codec_before["build_encode_us"], 2),
        "status_bytes_before": codec_before["bytes"],
        "baseline_commit": baseline.BEFORE[:12],
        "fanin_publishers": 50,
        "fanin_rate_hz": 10.0,
        "fanin_duration_s": duration,
        "fanin_expected": expected,
        "fanin_delivered": delivered,
        "fanin_duplicates": dupes,
        "fanin_delivered_ratio": round(delivered / expected, 4),
        "liveliness_exit_ms": round(statistics.median(exit_s) * 1000, 1),
        "liveliness_kill9_ms": round(statistics.median(kill_s) * 1000, 1),
        "liveliness_kill9_ms_max": round(max(kill_s) * 1000, 1),
        "liveliness_hang_s": round(statistics.median(hang_s), 3),
        "liveliness_hang_s_max": round(max(hang_s), 3),
        "hang_lease_ms": HANG_LEASE_MS,
        "hang_keep_alive": HANG_KEEP_ALIVE,
        "load_avg_1m": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
        "wall_s": round(time.time() - t_start, 1),
    }
    rows = [
        ("Status encode (us)", result["status_encode_us"], result["status_encode_before_us"], ""),
        (
            "Status decode + validate (us)",
            result["status_decode_us"],
            result["status_decode_before_us"],
            "",
        ),
        (
            "Status build + encode (us)",
            result["status_build_encode_us"],
            result["status_build_encode_before_us"],
            "",
        ),
        ("Status bytes", result["status_bytes"], result["status_bytes_before"], ""),
        (
            "status latency median (ms)",
            result["status_latency_ms_median"],
            result["raw_latency_ms_median"],
            "<= 1",
        ),
        (
            "status latency p99 (ms)",
            result["status_latency_ms_p99"],
            result["raw_latency_ms_p99"],
            "",
        ),
        ("fan-in delivered ratio (50 pub x 10 Hz)", result["fanin_delivered_ratio"], "", "1.0"),
        (
            "liveliness, SIGKILL (ms)",
            result["liveliness_kill9_ms"],
            result["liveliness_exit_ms"],
            "< 100",
        ),
        (
            f"liveliness, SIGSTOP, lease {HANG_LEASE_MS} ms (s)",
            result["liveliness_hang_s"],
            "",
            "< 3",
        ),
    ]
    print(f"{'figure':44} {'couav':>10} {'baseline':>10} {'target':>8}")
    for name, value, base, target in rows:
        print(f"{name:44} {value!s:>10} {base!s:>10} {target:>8}")
    print(
        f"baselines: the codec of {baseline.BEFORE[:12]} (bench/baseline.py BEFORE); "
        "raw Zenoh pub/sub of the same bytes; clean exit for liveliness. "
        f"load average {result['load_avg_1m']} on {result['cpus']} CPUs"
    )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
