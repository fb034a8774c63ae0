"""Monitor feed benchmark: bytes per second to one page at 20 UAVs, and render time per frame.

    .venv/bin/python -m bench.monitor [--uavs 20] [--warmup 60] [--seconds 10] [--no-browser]

For each of two trees, in this one run: ``before`` (the tree at ``bench.baseline.BEFORE``, run
in its own processes with that tree's ``couav``) and ``after`` (this tree):

1. a ``couav monitor`` process on free loopback ports;
2. a publisher process (that tree's ``couav.transport``) speaking for ``--uavs`` UAVs at 10 Hz:
   each circles 20 m around its own centre at 5 m/s with a draining battery, so trails and
   energy curves grow as in flight;
3. after ``--warmup`` seconds (60 s fills the trails the monitor keeps: 600 points), one
   client reads ``GET /api/stream`` for ``--seconds`` and counts the bytes: the first frame
   apart (a page's first frame is the whole view), then the steady rate
   (``bytes_per_s_*``); ``GET /api/state`` once (``state_bytes_*``);
4. the page in headless Chromium (Debian's, driven by Playwright) for ``--seconds``: the time of
   each ``render()`` call and of the whole frame handler (parse, apply, render), both measured
   by wrapping the page's own functions from outside, the same way for both trees.

Target (issue 18): under 50 kB/s to a 20-UAV page at 10 Hz. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

from bench import baseline

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = os.environ.get("COUAV_CHROMIUM", "/usr/bin/chromium")
TARGET_BYTES_PER_S = 50_000

PUBLISHER = r"""
import math, sys, time
from couav.geo import GeoPoint, LocalFrame
from couav.transport import Bus, BusConfig, keys
try:  # the message module's name differs between the two trees
    from couav.transport.schemas import Status
except ImportError:
    from couav.transport.messages import Status
port, n, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
home = GeoPoint(47.397742, 8.545594, 488.0)
frame = LocalFrame(home)
bus = Bus(BusConfig.for_test(None, [port]))
ids = [f"uav{i + 1}" for i in range(n)]
tokens = [bus.declare_liveliness(keys.alive(u)) for u in ids]
print("publisher ready", flush=True)
t0 = time.monotonic()
k = 0
while time.monotonic() - t0 < seconds:
    t = time.monotonic() - t0
    for i, u in enumerate(ids):
        ph = 0.25 * t + i
        e, nn = 12.0 * i + 20 * math.cos(ph), 20 * math.sin(ph)
        lat, lon, alt = frame.to_geodetic(e, nn, 20.0)
        ve, vn = -5 * math.sin(ph), 5 * math.cos(ph)
        bus.put(keys.status(u), Status(
            id=u, t=time.time(), vt=t, lat=float(lat), lon=float(lon), alt=float(alt),
            rel_alt=20.0, vx=ve, vy=vn, vz=0.0, heading=math.degrees(math.atan2(ve, vn)) % 360,
            armed=True, mode="MISSION", in_air=True, battery_v=16.4 - 0.001 * t, battery_a=12.0,
            battery_pct=max(0.0, 95.0 - 0.01 * t), gps_ok=True, step=1, task="search",
            home_lat=home.lat, home_lon=home.lon, home_alt=home.alt), block=False)
    k += 1
    time.sleep(max(0.0, t0 + k * 0.1 - time.monotonic()))
bus.close()
"""

# times the page's frame handler and its render(), from outside, for either tree's page
INIT_SCRIPT = r"""
(() => {
  window.__frames = []; window.__renders = [];
  const ES = window.EventSource;
  window.EventSource = function (url, opts) {
    const es = new ES(url, opts);
    let handler = null;
    Object.defineProperty(es, "onmessage", {
      set(fn) { handler = fn; es.addEventListener("message", (m) => {
        const t0 = performance.now(); handler(m); window.__frames.push(performance.now() - t0);
      }); },
      get() { return handler; },
    });
    return es;
  };
})();
"""
WRAP_RENDER = """() => { const r = window.render;
  window.render = function () { const t0 = performance.now(); r();
    window.__renders.push(performance.now() - t0); }; }"""


class Child:
    def __init__(self, argv: list[str], env: dict, cwd: Path, log: Path) -> None:
        self.log = open(log, "w")
        self.lines: list[str] = []
        self.p = subprocess.Popen(
            argv,
            env=env,
            cwd=cwd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        for line in self.p.stdout:
            self.log.write(line)
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.monotonic() + timeout
        rx = re.compile(pattern)
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if m := rx.search(line):
                    return m
            if self.p.poll() is not None:
                break
            time.sleep(0.1)
        raise RuntimeError(f"no /{pattern}/ (log {self.log.name}): {self.lines[-10:]}")

    def stop(self) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, 15)
            try:
                self.p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, 9)
                self.p.wait(5)
        self.log.close()


def read_stream(url: str, seconds: float) -> tuple[int, int, int]:
    """``(first frame bytes, bytes after it, frames after it)`` of ``seconds`` of the stream."""
    first, rest, frames = 0, 0, 0
    buf = b""
    deadline = time.monotonic() + seconds
    with urllib.request.urlopen(url, timeout=10) as r:
        while time.monotonic() < deadline:
            chunk = r.read1(65536)
            if not chunk:
                break
            buf += chunk
            while b"\n\n" in buf:
                frame, buf = buf.split(b"\n\n", 1)
                if not frame.startswith(b"data:"):
                    continue
                if first == 0:
                    first = len(frame) + 2
                else:
                    rest += len(frame) + 2
                    frames += 1
    return first, rest, frames


def browser_times(page_url: str, seconds: float, profile: Path) -> dict:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(profile),
            executable_path=CHROMIUM,
            headless=True,
            args=["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run"],
            viewport={"width": 1600, "height": 950},
        )
        try:
            pg = ctx.new_page()
            pg.add_init_script(INIT_SCRIPT)
            pg.goto(page_url)
            pg.wait_for_selector("#fleet tbody tr", timeout=20000)
            pg.wait_for_timeout(1000)
            pg.evaluate(WRAP_RENDER)
            pg.evaluate("() => { window.__frames = []; window.__renders = []; }")
            pg.wait_for_timeout(seconds * 1000)
            frames = pg.evaluate("() => window.__frames")
            renders = pg.evaluate("() => window.__renders")
        finally:
            ctx.close()

    def stats(xs: list[float]) -> tuple[float | None, float | None]:
        if not xs:
            return None, None
        xs = sorted(xs)
        return round(statistics.median(xs), 2), round(xs[min(len(xs) - 1, int(0.95 * len(xs)))], 2)

    fm, fp = stats(frames)
    rm, rp = stats(renders)
    return {
        "frame_ms_median": fm,
        "frame_ms_p95": fp,
        "render_ms_median": rm,
        "render_ms_p95": rp,
        "frames": len(frames),
    }


def measure(which: str, args, tmp: Path) -> dict:
    if which == "before":
        env, cwd = baseline.env(), baseline.tree()
    else:
        env, cwd = dict(os.environ, PYTHONPATH=str(ROOT)), Path(tmp)
    from couav.transport import free_port

    port = free_port()
    dep = tmp / f"{which}.toml"
    dep.write_text(f'[bus]\nlisten = ["tcp/127.0.0.1:{port}"]\nrendezvous = "off"\n')
    py = sys.executable
    flag = "--zenoh" if which == "before" else "--config"  # the BEFORE tree's name for it
    mon = Child(
        [py, "-m", "couav.cli.main", "monitor", "--http", "127.0.0.1:0", flag, str(dep)],
        env,
        cwd,
        tmp / f"{which}-monitor.log",
    )
    pub = None
    try:
        page_url = mon.wait_for(r"serving (http://\S+)", 60).group(1)
        base = re.match(r"(http://[^/]+/)", page_url).group(1)
        total = args.warmup + args.seconds * 3 + 30
        pub = Child(
            [py, "-c", PUBLISHER, str(port), str(args.uavs), str(total)],
            env,
            cwd,
            tmp / f"{which}-publisher.log",
        )
        pub.wait_for("publisher ready", 60)
        print(
            f"  {which}: warming up {args.warmup:g} s (trails and energy curves grow)", flush=True
        )
        time.sleep(args.warmup)
        with urllib.request.urlopen(base + "api/state", timeout=10) as r:
            state = json.loads(r.read())
            state_bytes = len(json.dumps(state, separators=(",", ":")))
        n_uavs = len(state["uavs"])
        first, rest, frames = read_stream(base + "api/stream", args.seconds)
        out = {
            "uavs_seen": n_uavs,
            "state_bytes": state_bytes,
            "first_frame_bytes": first,
            "bytes_per_s": round(rest / args.seconds),
            "frames_per_s": round(frames / args.seconds, 2),
        }
        if not args.no_browser:
            out.update(browser_times(page_url, args.seconds, tmp / f"{which}-profile"))
        return out
    finally:
        if pub is not None:
            pub.stop()
        mon.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--uavs", type=int, default=20)
    ap.add_argument("--warmup", type=float, default=60.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--no-browser", action="store_true")
    args = ap.parse_args()
    if not args.no_browser and not shutil.which(CHROMIUM):
        print(f"{CHROMIUM} is missing: run scripts/ensure-chromium.sh", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    res = {}
    with tempfile.TemporaryDirectory(prefix="bench-monitor-") as d:
        for which in ("before", "after"):
            res[which] = measure(which, args, Path(d))
    b, a = res["before"], res["after"]
    keys = (
        "uavs_seen",
        "state_bytes",
        "first_frame_bytes",
        "bytes_per_s",
        "frames_per_s",
        "frame_ms_median",
        "frame_ms_p95",
        "render_ms_median",
        "render_ms_p95",
    )
    print(
        f"\nmonitor feed: {args.uavs} UAVs at 10 Hz, after {args.warmup:g} s, over "
        f"{args.seconds:g} s (before = {baseline.BEFORE[:10]}, same run)"
    )
    print(f"{'figure':20} {'before':>12} {'after':>12}")
    for k in keys:
        if k in b or k in a:
            print(f"{k:20} {str(b.get(k)):>12} {str(a.get(k)):>12}")
    print(f"target: bytes_per_s after < {TARGET_BYTES_PER_S}")
    out = {
        "uavs": args.uavs,
        "status_rate_hz": 10,
        "warmup_s": args.warmup,
        "window_s": args.seconds,
        **{f"{k}_before": b.get(k) for k in keys},
        **{f"{k}_after": a.get(k) for k in keys},
        "bytes_per_s_reduction": round(b["bytes_per_s"] / max(a["bytes_per_s"], 1), 1),
        "target_bytes_per_s": TARGET_BYTES_PER_S,
        "target_met": a["bytes_per_s"] < TARGET_BYTES_PER_S,
        "baseline_commit": baseline.BEFORE,
        "load_avg_1m": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(),
        "wall_s": round(time.monotonic() - t0, 1),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
