"""Step synchronisation: decentralised barrier vs the paper's central monitor.

For N = 4, 10, 20 agents, each a separate process with its own Zenoh session (a full
mesh on loopback, multicast off, free ports), both barriers run in the same processes,
round by round interleaved (so machine load hits both alike):

- decentralised (couav): :class:`couav.agent.step_sync.StepBarrier`; every agent
  publishes its arrival and releases itself when it has seen the last one (one hop);
- central (the paper): every agent sends its arrival to one monitor process, which
  counts and then publishes one release to all (two hops).

Each round, every agent waits a random 0-20 ms (so arrivals are spread), arrives, and
records its arrival and release times (``time.monotonic()``, one clock for every process
on Linux). The figure is the time from the round's last arrival to its last release.

    .venv/bin/python bench/sync.py [--rounds 40] [--sizes 4,10,20]

Last line: one JSON object (``sync_ms_median_n20``, ``central_ms_median_n20``,
``sync_to_central_ratio_n20``, and the same for every N).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from couav.agent.step_sync import StepBarrier  # noqa: E402
from couav.transport import keys  # noqa: E402
from couav.transport.bus import Bus  # noqa: E402
from couav.transport.config import BusConfig, free_port  # noqa: E402
from couav.transport.messages import SyncArrival  # noqa: E402
from couav.transport.testing import Child, config_json  # noqa: E402

DEC, CEN = "bench-dec", "bench-cen"
MONITOR = "central"


def release_key(task: str) -> str:
    # The bench's own key for the central monitor's release (not part of couav's scheme).
    return f"couav/bench/release/{task}"


async def wait_go() -> None:
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, sys.stdin.readline)


async def agent(uav: str, members: list[str], rounds: int, spread_s: float, config: BusConfig) -> None:
    loop = asyncio.get_running_loop()
    rng = random.Random(uav)
    out = []
    with Bus(config) as bus:
        bus.declare_liveliness(keys.alive(uav))
        released: dict[int, asyncio.Event] = {}

        def on_release(_key: str, msg: SyncArrival) -> None:
            released.setdefault(msg.step, asyncio.Event()).set()

        bus.subscribe(release_key(CEN), SyncArrival, on_release, loop=loop)
        async with StepBarrier(bus, DEC, uav, members, incarnation=f"{uav}-{rng.random()}", join_grace_s=60.0) as barrier:
            print("ready", flush=True)
            await wait_go()
            for r in range(rounds):
                for mode in ((DEC, CEN) if r % 2 == 0 else (CEN, DEC)):
                    await asyncio.sleep(rng.uniform(0.0, spread_s))
                    if mode == DEC:
                        rel = await barrier.arrive_and_wait(r, timeout=30.0)
                        out.append((mode, r, rel.arrived_at, rel.released_at))
                    else:
                        ev = released.setdefault(r, asyncio.Event())
                        t0 = time.monotonic()
                        bus.put(keys.sync(CEN, r, uav), SyncArrival(task_id=CEN, step=r, id=uav, t=time.time(),
                                                                    incarnation=uav), express=True)
                        await asyncio.wait_for(ev.wait(), 30.0)
                        out.append((mode, r, t0, time.monotonic()))
            barrier.finish()
            await asyncio.sleep(0.5)  # let the others see the finish before the token goes
    print("result " + json.dumps(out), flush=True)


async def monitor(n: int, config: BusConfig) -> None:
    """The paper's flight monitor: collect every arrival of a step, then release all."""
    loop = asyncio.get_running_loop()
    arrived: dict[int, set[str]] = {}
    with Bus(config) as bus:
        bus.declare_liveliness(keys.gs_alive())

        def on_arrival(_key: str, msg: SyncArrival) -> None:
            got = arrived.setdefault(msg.step, set())
            if msg.id in got:
                return
            got.add(msg.id)
            if len(got) == n:
                bus.put(release_key(CEN), SyncArrival(task_id=CEN, step=msg.step, id=MONITOR, t=time.time(),
                                                      incarnation=MONITOR), express=True)

        bus.subscribe(keys.sync_task(CEN), SyncArrival, on_arrival, loop=loop)
        print("ready", flush=True)
        await loop.run_in_executor(None, sys.stdin.read)  # until stdin closes


def run_size(n: int, rounds: int, warmup: int, spread_ms: float) -> dict[str, list[float]]:
    port = free_port()
    hub = Bus(BusConfig.for_test(port))
    conf = config_json(BusConfig.for_test(None, [port]))
    members = [f"b{i:02d}" for i in range(n)]
    children: list[Child] = []
    try:
        mon = Child.python(__file__, "--role", "monitor", "--n", str(n), "--config", conf)
        children.append(mon)
        for u in members:
            children.append(Child.python(__file__, "--role", "agent", "--id", u, "--members", ",".join(members),
                                         "--rounds", str(rounds), "--spread-ms", str(spread_ms), "--config", conf))
        for c in children:
            c.expect("ready", 120)
        deadline = time.monotonic() + 60
        while len(hub.alive(keys.all_alive())) < n and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)  # let gossip finish the mesh
        for c in children[1:]:
            c.proc.stdin.write("go\n")
            c.proc.stdin.flush()
        rows = []
        for c in children[1:]:
            rows += json.loads(c.expect("result ", 60 + rounds * 5)[len("result "):])
    finally:
        for c in children:
            c.stop()
        hub.close()
    lat: dict[str, list[float]] = {DEC: [], CEN: []}
    for mode in (DEC, CEN):
        for r in range(warmup, rounds):
            pts = [(a, b) for m, rr, a, b in rows if m == mode and rr == r]
            if len(pts) == n:
                lat[mode].append((max(b for _, b in pts) - max(a for a, _ in pts)) * 1000.0)
    return lat


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=("bench", "agent", "monitor"), default="bench")
    ap.add_argument("--id")
    ap.add_argument("--members")
    ap.add_argument("--n", type=int)
    ap.add_argument("--config")
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--sizes", default="4,10,20")
    ap.add_argument("--spread-ms", type=float, default=200.0,
                    help="each agent arrives a random 0..SPREAD ms after the previous release")
    args = ap.parse_args()
    if args.role == "agent":
        asyncio.run(agent(args.id, args.members.split(","), args.rounds, args.spread_ms / 1000.0, BusConfig(**json.loads(args.config))))
        return 0
    if args.role == "monitor":
        asyncio.run(monitor(args.n, BusConfig(**json.loads(args.config))))
        return 0

    figures: dict[str, float] = {}
    print(f"{'N':>3} {'barrier':<15} {'rounds':>6} {'median ms':>10} {'p90 ms':>8} {'max ms':>8}")
    for n in (int(s) for s in args.sizes.split(",")):
        lat = run_size(n, args.rounds, args.warmup, args.spread_ms)
        for mode, label in ((DEC, "decentralised"), (CEN, "central")):
            xs = sorted(lat[mode])
            med = statistics.median(xs)
            p90 = xs[min(len(xs) - 1, int(0.9 * len(xs)))]
            print(f"{n:>3} {label:<15} {len(xs):>6} {med:>10.2f} {p90:>8.2f} {xs[-1]:>8.2f}")
            key = "sync" if mode == DEC else "central"
            figures[f"{key}_ms_median_n{n}"] = round(med, 3)
            figures[f"{key}_ms_p90_n{n}"] = round(p90, 3)
        figures[f"sync_to_central_ratio_n{n}"] = round(figures[f"sync_ms_median_n{n}"] / figures[f"central_ms_median_n{n}"], 3)
    print("time from the last arrival to the last release; the two barriers interleaved round by round in the same processes")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
