"""The step barrier's late joiner: how far apart the members are released when one member's task
starts after the others have arrived.

N agents, each a separate process with its own Zenoh session (a full mesh on loopback, multicast
off, free ports), all up before the rounds (as a fleet's agents are before a task). Each round is a
new task of all N: N-1 members start it and arrive at its first barrier at once; the last member
starts it DELAY later (0.1, 0.3, 0.6, 1.0 s in turn) and arrives as it starts: the others'
arrivals went out before it listened. The figure is the release skew (last release - first
release, ``time.monotonic()``, one clock for every process on Linux) and the late member's wait.

Two ways, alternating round by round in the same processes:

- ``couav``: :class:`couav.agent.step_sync.StepBarrier` as it is (its first barrier's catch-up
  query goes out as it arrives);
- ``resync``: the same barrier with that query off, so the late member catches up at its first
  periodic resync (``resync_s``, 0.25 s), what the barrier did before (the baseline).

    .venv/bin/python -m bench.late_join [--agents 4] [--rounds 8]

Last line: one JSON object (``skew_ms_median``/``skew_ms_max`` and ``late_wait_ms_median`` for
couav, the same with ``resync_`` for the baseline, and the load average).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import time

from couav.agent.step_sync import StepBarrier
from couav.supervise import Child
from couav.transport import keys
from couav.transport.bus import Bus
from couav.transport.config import BusConfig, free_port
from couav.transport.testing import config_json

DELAYS_S = (0.1, 0.3, 0.6, 1.0)
WAYS = ("couav", "resync")


async def agent(uav: str, members: list[str], config: BusConfig) -> None:
    loop = asyncio.get_running_loop()
    barriers: dict[str, StepBarrier] = {}
    with Bus(config) as bus:
        bus.declare_liveliness(keys.alive(uav))
        print("ready", flush=True)
        while line := await loop.run_in_executor(None, sys.stdin.readline):
            cmd = json.loads(line)
            task = cmd["task"]
            if cmd["op"] == "arrive":
                b = StepBarrier(bus, task, uav, members, incarnation=f"{uav}-{os.getpid()}")
                await b.start()
                if cmd["way"] == "resync":
                    b._first_arrival = False  # the baseline: the barrier before its first query
                barriers[task] = b
                rel = await b.arrive_and_wait(0, timeout=10.0)
                print(f"released {task} {rel.arrived_at:.6f} {rel.released_at:.6f}", flush=True)
            elif cmd["op"] == "close":
                barriers.pop(task).close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument(
        "--agent", nargs=3, metavar=("UAV", "MEMBERS", "CONFIG"), help=argparse.SUPPRESS
    )
    args = ap.parse_args()
    if args.agent:
        uav, members, conf = args.agent
        asyncio.run(agent(uav, members.split(","), BusConfig(**json.loads(conf))))
        return
    members = [f"uav{i + 1}" for i in range(args.agents)]
    port = free_port()
    hub = Bus(BusConfig.for_test(port))
    conf = config_json(BusConfig.for_test(None, [port]))
    kids = {
        u: Child.python("-m", "bench.late_join", "--agent", u, ",".join(members), conf)
        for u in members
    }
    rows: dict[str, list[tuple[float, float, float]]] = {w: [] for w in WAYS}
    try:
        for c in kids.values():
            c.expect("ready", 30)
        time.sleep(1.0)  # the mesh completes
        *early, late = members
        for r in range(args.rounds):
            for way in WAYS[r % 2 :] + WAYS[: r % 2]:
                task, delay = f"{way}-{r}", DELAYS_S[r % len(DELAYS_S)]

                def send(u: str, op: str, task: str = task, way: str = way) -> None:
                    kids[u].proc.stdin.write(
                        json.dumps({"op": op, "task": task, "way": way}) + "\n"
                    )
                    kids[u].proc.stdin.flush()

                for u in early:
                    send(u, "arrive")
                time.sleep(delay)
                send(late, "arrive")
                got = {}
                for u in members:
                    parts = kids[u].expect(f"released {task} ", 15).split()
                    got[u] = (float(parts[2]), float(parts[3]))
                releases = [rel for _, rel in got.values()]
                rows[way].append(
                    (delay, max(releases) - min(releases), got[late][1] - got[late][0])
                )
                for u in members:
                    send(u, "close")
    finally:
        for c in kids.values():
            c.stop()
        hub.close()
    load = os.getloadavg()[0]
    print(f"{args.agents} agents, the last one's task starts 0.1-1.0 s late; load {load:.2f}")
    print("| way | round skews (ms) | skew median | skew max | late's wait median |")
    print("|---|---|---|---|---|")
    out: dict[str, float] = {"agents": args.agents, "rounds": args.rounds, "load": round(load, 2)}
    for way in WAYS:
        skews = [s * 1000 for _, s, _ in rows[way]]
        waits = [w * 1000 for _, _, w in rows[way]]
        print(
            f"| {way} | {', '.join(f'{s:.1f}' for s in skews)} | {statistics.median(skews):.1f} "
            f"| {max(skews):.1f} | {statistics.median(waits):.1f} |"
        )
        pre = "" if way == "couav" else "resync_"
        out[f"{pre}skew_ms_median"] = round(statistics.median(skews), 1)
        out[f"{pre}skew_ms_max"] = round(max(skews), 1)
        out[f"{pre}late_wait_ms_median"] = round(statistics.median(waits), 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
