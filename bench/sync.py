"""Step synchronisation: decentralised barrier vs the paper's central monitor.

For N = 4, 10, 20 agents, each a separate process with its own Zenoh session (a full
mesh on loopback, multicast off, free ports), the three barriers run in the same processes:

- decentralised (couav): :class:`couav.agent.step_sync.StepBarrier`; every agent
  publishes its arrival and releases itself when it has seen the last one (one hop);
- central, the paper's way: every agent sends its arrival to one monitor process, which
  counts and then sends a confirmation to each UAV on its own key, one after another (the
  paper's monitor holds one TCP connection per UAV and confirms on each: two hops, N puts);
- central, broadcast: the same monitor releases everyone with ONE put on a key all agents
  subscribe to (kinder to the central way than the paper: the fan-out is Zenoh's, not the
  monitor's).

The three alternate round by round, in a rotating order (so machine load hits all alike).

Each round, every agent waits a random 0-SPREAD ms (so arrivals are spread), arrives, and
records its arrival and release times (``time.monotonic()``, one clock for every process
on Linux). The figure is the time from the round's last arrival (taken just before its
put) to its last release (taken on the agent's event loop, where a runner would go on).

Kept alike for the two, so that only the barrier differs: the same processes, sessions and
transport options (express puts, same priority); arrivals are counted on Zenoh's thread
(the barrier's own callback; the monitor's callback) and each agent's event loop is woken
once, by a future resolved with ``call_soon_threadsafe``.

Where the time goes is printed too (medians over rounds, ms after the last arrival's put):
when the first and the last other agent heard the release on Zenoh's thread, the hop from
there to the agent's loop and, for the central way, when the monitor heard the last arrival
and how long its release put took.

With ``--link-delay-ms 0,2,5,10`` the same is then run, for each delay L, in a routed topology
where a hop costs what a radio hop costs: one ``couav router`` process, every agent and the
monitor its Zenoh client through its own port of one relay process (``bench/netem.py tcp``)
that holds every chunk L ms each way, in order. A decentralised release then crosses two
delayed legs (agent -> router -> agents), a central one four (agent -> router -> monitor ->
router -> agents); the three barriers share the topology, the processes and the relay.

    .venv/bin/python -m bench.sync [--rounds 40] [--sizes 4,10,20] [--link-delay-ms 0,2,5,10]

Last line: one JSON object (``sync_ms_median_n20``, ``central_ms_median_n20`` and
``sync_to_central_ratio_n20`` against the paper's way, ``central_broadcast_ms_median_n20`` and
``sync_to_central_broadcast_ratio_n20`` against the broadcast, the same for every N, the
breakdown, and the load average; per delay the same keys ending in ``_delay<L>ms``, e.g.
``sync_to_central_ratio_n20_delay5ms``, and how late the relay wrote its chunks).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from couav.agent.step_sync import StepBarrier
from couav.supervise import Child
from couav.transport import keys
from couav.transport.bus import Bus
from couav.transport.config import BusConfig, free_port, loopback
from couav.transport.schemas import SyncArrival
from couav.transport.testing import config_json

DEC, CEN, CENB = (
    "bench-dec",
    "bench-cen",
    "bench-cenb",
)  # decentralised; central per UAV (paper); broadcast
MODES = (DEC, CEN, CENB)
MONITOR = "central"


def release_key(task: str, uav: str | None = None) -> str:
    # The bench's own keys for the central monitor's release (not part of couav's scheme):
    # one per UAV for the paper's way (its own "connection"), one for all for the broadcast.
    return f"couav/bench/release/{task}" + (f"/{uav}" if uav else "")


async def wait_go() -> None:
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, sys.stdin.readline)


async def agent(
    uav: str, members: list[str], rounds: int, spread_s: float, config: BusConfig
) -> None:
    loop = asyncio.get_running_loop()
    rng = random.Random(uav)
    out = []
    with Bus(config) as bus:
        bus.declare_liveliness(keys.alive(uav))
        # central: (mode, step) -> released (on the loop); release seen on Zenoh's thread
        released: dict[tuple[str, int], asyncio.Future[None]] = {}
        heard: dict[tuple[str, int], float] = {}

        def release_step(mode: str, step: int) -> None:
            fut = released.setdefault((mode, step), loop.create_future())
            if not fut.done():
                fut.set_result(None)

        def on_release(
            _key: str, msg: SyncArrival
        ) -> None:  # Zenoh's thread, like the barrier's count
            heard.setdefault((msg.task_id, msg.step), time.monotonic())
            loop.call_soon_threadsafe(release_step, msg.task_id, msg.step)

        def time_out(fut: asyncio.Future[None]) -> None:
            if not fut.done():
                fut.set_exception(TimeoutError("no central release in 30 s"))

        bus.subscribe(release_key(CEN, uav), SyncArrival, on_release)  # its own confirmation
        bus.subscribe(release_key(CENB), SyncArrival, on_release)  # the broadcast
        async with StepBarrier(
            bus, DEC, uav, members, incarnation=f"{uav}-{rng.random()}", join_grace_s=60.0
        ) as barrier:
            print("ready", flush=True)
            await wait_go()
            for r in range(rounds):
                for mode in MODES[r % 3 :] + MODES[: r % 3]:
                    await asyncio.sleep(rng.uniform(0.0, spread_s))
                    if mode == DEC:
                        rel = await barrier.arrive_and_wait(r, timeout=30.0)
                        out.append((mode, r, rel.arrived_at, rel.released_at, rel.known_at))
                    else:
                        fut = released.setdefault((mode, r), loop.create_future())
                        timer = loop.call_later(30.0, time_out, fut)
                        t0 = time.monotonic()
                        bus.put(
                            keys.sync(mode, r, uav),
                            SyncArrival(
                                task_id=mode, step=r, id=uav, t=time.time(), incarnation=uav
                            ),
                            express=True,
                        )
                        await fut
                        t1 = time.monotonic()
                        timer.cancel()
                        out.append((mode, r, t0, t1, heard.get((mode, r), t1)))
            barrier.finish()
            await asyncio.sleep(0.5)  # let the others see the finish before the token goes
    print("result " + json.dumps(out), flush=True)


async def monitor(members: list[str], config: BusConfig) -> None:
    """The paper's flight monitor: collect every arrival of a step, then release all.

    For the paper's way it confirms to each UAV on that UAV's own key, one put after another
    (the paper: one TCP connection per UAV, a confirmation sent on each); for the broadcast
    variant, one put that every agent hears. It counts on Zenoh's thread, as the barrier does,
    so neither pays a loop hop before deciding. Each UAV's key is put once before the rounds
    (its publisher declared, as the paper's connections are open before the task). On a
    "dump" line it prints, per mode and step, when it heard the last arrival and when its last
    release put returned.
    """
    loop = asyncio.get_running_loop()
    n = len(members)
    arrived: dict[tuple[str, int], set[str]] = {}
    timing: dict[str, dict[int, tuple[float, float]]] = {CEN: {}, CENB: {}}
    with Bus(config) as bus:
        bus.declare_liveliness(keys.gs_alive())

        def release(mode: str, step: int) -> SyncArrival:
            return SyncArrival(
                task_id=mode, step=step, id=MONITOR, t=time.time(), incarnation=MONITOR
            )

        def on_arrival(_key: str, msg: SyncArrival) -> None:
            got = arrived.setdefault((msg.task_id, msg.step), set())
            if msg.id in got:
                return
            got.add(msg.id)
            if len(got) == n:
                heard = time.monotonic()
                if msg.task_id == CEN:
                    for u in (
                        members
                    ):  # one confirmation per UAV, each on its own key, one after another
                        bus.put(release_key(CEN, u), release(CEN, msg.step), express=True)
                else:
                    bus.put(release_key(CENB), release(CENB, msg.step), express=True)
                timing[msg.task_id][msg.step] = (heard, time.monotonic())

        for u in members:  # "open the connections": declare each UAV's publisher before the rounds
            bus.put(release_key(CEN, u), release(CEN, 1_000_000), express=True)
        bus.put(release_key(CENB), release(CENB, 1_000_000), express=True)
        bus.subscribe(keys.sync_task(CEN), SyncArrival, on_arrival)
        bus.subscribe(keys.sync_task(CENB), SyncArrival, on_arrival)
        print("ready", flush=True)
        await loop.run_in_executor(None, sys.stdin.readline)  # "dump"
        print("monitor " + json.dumps(timing), flush=True)
        await loop.run_in_executor(None, sys.stdin.read)  # until stdin closes


@dataclass(frozen=True)
class Round:
    """One barrier round, in ms after the last arrival's put (one clock for every process)."""

    last_release: float  # the figure: the last agent's release on its event loop
    first_heard: float  # the first other agent saw the release on Zenoh's thread
    last_heard: float  # the last one did
    loop_hop: float  # median over agents: Zenoh's thread -> the agent's event loop
    monitor_heard: float | None = None  # central: the monitor saw the last arrival
    monitor_put: float | None = None  # central: its release put(s) took this long


def summarise(
    rows: list[tuple],
    monitor_timing: dict[str, dict[int, tuple[float, float]]],
    n: int,
    warmup: int,
    rounds: int,
) -> dict[str, list[Round]]:
    out: dict[str, list[Round]] = {m: [] for m in MODES}
    for mode in MODES:
        for r in range(warmup, rounds):
            pts = [(a, b, k) for m, rr, a, b, k in rows if m == mode and rr == r]
            if len(pts) != n:
                continue
            last = max(a for a, _, _ in pts)
            others = [(a, b, k) for a, b, k in pts if a != last] or pts
            heard = sorted(k for _, _, k in others)
            mon = monitor_timing.get(mode, {}).get(r)
            out[mode].append(
                Round(
                    last_release=(max(b for _, b, _ in pts) - last) * 1e3,
                    first_heard=(heard[0] - last) * 1e3,
                    last_heard=(heard[-1] - last) * 1e3,
                    loop_hop=statistics.median(b - k for _, b, k in others) * 1e3,
                    monitor_heard=None if mon is None else (mon[0] - last) * 1e3,
                    monitor_put=None if mon is None else (mon[1] - mon[0]) * 1e3,
                )
            )
    return out


RELAY = str(Path(__file__).resolve().parent / "netem.py")


def run_size(
    n: int, rounds: int, warmup: int, spread_ms: float, link_delay_ms: float | None = None
) -> tuple[dict[str, list[Round]], dict | None]:
    """One N: the three barriers interleaved; ``(rounds by barrier, the relay's statistics)``.

    ``link_delay_ms=None``: the peer mesh on loopback (every process a peer, gossip completes the
    mesh). Otherwise the routed topology: one ``couav router``, every agent and the monitor a Zenoh
    client of it through its own port of one ``netem.py tcp`` process that holds every chunk
    ``link_delay_ms`` each way. A decentralised release then crosses two delayed legs (agent ->
    router -> agents), a central one four (agent -> router -> monitor -> router -> agents).
    """
    members = [f"b{i:02d}" for i in range(n)]
    children: list[Child] = []
    hub: Bus | None = None
    relay: Child | None = None
    try:
        if link_delay_ms is None:
            port = free_port()
            hub = Bus(BusConfig.for_test(port))
            confs = [config_json(BusConfig.for_test(None, [port]))] * (n + 1)
        else:
            router_port = free_port()
            router = Child(
                [
                    sys.executable,
                    "-m",
                    "couav.cli.main",
                    "router",
                    "--no-rendezvous",
                    "--listen",
                    loopback(router_port),
                ]
            )
            children.append(router)
            router.expect("couav router", 60)
            relay = Child.python(
                RELAY,
                "tcp",
                "--target-port",
                str(router_port),
                "--count",
                str(n + 1),
                "--delay-ms",
                str(link_delay_ms),
            )
            children.append(relay)
            ports = [int(p) for p in relay.expect("ports ", 30)[len("ports ") :].split(",")]
            hub = Bus(
                BusConfig.for_test(None, [router_port], mode="client")
            )  # counts the alive, undelayed
            confs = [config_json(BusConfig.for_test(None, [p], mode="client")) for p in ports]
        mon = Child.python(
            __file__, "--role", "monitor", "--members", ",".join(members), "--config", confs[0]
        )
        children.append(mon)
        agents = []
        for u, conf in zip(members, confs[1:]):
            agents.append(
                Child.python(
                    __file__,
                    "--role",
                    "agent",
                    "--id",
                    u,
                    "--members",
                    ",".join(members),
                    "--rounds",
                    str(rounds),
                    "--spread-ms",
                    str(spread_ms),
                    "--config",
                    conf,
                )
            )
        children += agents
        for c in [mon, *agents]:
            c.expect("ready", 120)
        deadline = time.monotonic() + 60
        while len(hub.alive(keys.all_alive())) < n and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)  # let gossip finish the mesh
        rows, timing = fly_rounds(agents, mon, rounds)
        relay_stats = None
        if relay is not None:
            relay.send("stats")
            relay_stats = json.loads(relay.expect("relay ", 30)[len("relay ") :])
    finally:
        for c in reversed(children):  # the processes first, then the relay and the router
            c.stop()
        if hub is not None:
            hub.close()
    return summarise(rows, timing, n, warmup, rounds), relay_stats


def fly_rounds(agents: list[Child], mon: Child, rounds: int) -> tuple[list[tuple], dict]:
    """Start the agents' rounds; every agent's rows and the monitor's timing once all are done."""
    for c in agents:
        c.send("go")
    rows = []
    for c in agents:
        rows += json.loads(c.expect("result ", 60 + rounds * 5)[len("result ") :])
    mon.send("dump")
    timing = {
        m: {int(k): tuple(v) for k, v in per.items()}
        for m, per in json.loads(mon.expect("monitor ", 30)[len("monitor ") :]).items()
    }
    return rows, timing


def median_of(rs: list[Round], name: str) -> float | None:
    xs = [getattr(r, name) for r in rs if getattr(r, name) is not None]
    return round(statistics.median(xs), 3) if xs else None


STAGES = ("first_heard", "last_heard", "loop_hop", "monitor_heard", "monitor_put")


def print_header() -> None:
    print(
        f"{'N':>3} {'barrier':<18} {'rounds':>6} {'median':>7} {'p90':>7} {'max':>7} | "
        f"{'heard 1st':>9} "
        f"{'heard last':>10} {'loop hop':>8} {'mon heard':>9} {'mon put':>7}   (ms after the "
        "last arrival's put)"
    )


def report(
    by_mode: dict[str, list[Round]], n: int, suffix: str, figures: dict[str, float | None]
) -> None:
    """Print one N's rows and add its figures (keys end in ``n<N><suffix>``)."""
    for mode, label in (
        (DEC, "decentralised"),
        (CEN, "central (paper)"),
        (CENB, "central broadcast"),
    ):
        rs = by_mode[mode]
        xs = sorted(r.last_release for r in rs)
        med = statistics.median(xs)
        p90 = xs[min(len(xs) - 1, int(0.9 * len(xs)))]
        key = {DEC: "sync", CEN: "central", CENB: "central_broadcast"}[mode]
        parts = {s: median_of(rs, s) for s in STAGES}
        cells = " ".join(
            f"{'-' if parts[s] is None else f'{parts[s]:.2f}':>{w}}"
            for s, w in zip(STAGES, (9, 10, 8, 9, 7))
        )
        print(f"{n:>3} {label:<18} {len(xs):>6} {med:>7.2f} {p90:>7.2f} {xs[-1]:>7.2f} | {cells}")
        figures[f"{key}_ms_median_n{n}{suffix}"] = round(med, 3)
        figures[f"{key}_ms_p90_n{n}{suffix}"] = round(p90, 3)
        for s in STAGES:
            if parts[s] is not None:
                figures[f"{key}_{s}_ms_n{n}{suffix}"] = parts[s]
    sync = figures[f"sync_ms_median_n{n}{suffix}"]
    figures[f"sync_to_central_ratio_n{n}{suffix}"] = round(
        sync / figures[f"central_ms_median_n{n}{suffix}"], 3
    )
    figures[f"sync_to_central_broadcast_ratio_n{n}{suffix}"] = round(
        sync / figures[f"central_broadcast_ms_median_n{n}{suffix}"], 3
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=("bench", "agent", "monitor"), default="bench")
    ap.add_argument("--id")
    ap.add_argument("--members")
    ap.add_argument("--config")
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--sizes", default="4,10,20")
    ap.add_argument(
        "--spread-ms",
        type=float,
        default=200.0,
        help="each agent arrives a random 0..SPREAD ms after the previous release",
    )
    ap.add_argument(
        "--link-delay-ms",
        default="",
        help="also run, for each of these one-way delays (e.g. 0,2,5,10), the routed topology with "
        "every process-router leg delayed by that much each way",
    )
    args = ap.parse_args()
    if args.role == "agent":
        asyncio.run(
            agent(
                args.id,
                args.members.split(","),
                args.rounds,
                args.spread_ms / 1000.0,
                BusConfig(**json.loads(args.config)),
            )
        )
        return 0
    if args.role == "monitor":
        asyncio.run(monitor(args.members.split(","), BusConfig(**json.loads(args.config))))
        return 0

    try:
        delays = (
            [float(d) for d in args.link_delay_ms.split(",") if d.strip()]
            if args.link_delay_ms
            else []
        )
    except ValueError:
        ap.error(
            f"--link-delay-ms {args.link_delay_ms!r} is not a comma-separated list of milliseconds"
        )
    if any(not 0 <= d <= 1000 for d in delays):
        ap.error("--link-delay-ms: each delay must be in 0..1000 ms")
    sizes = [int(s) for s in args.sizes.split(",")]
    figures: dict[str, float | None] = {"load_avg_1m_start": round(os.getloadavg()[0], 2)}
    for delay in [None, *delays]:
        if delay is None:
            print(
                "peer mesh on loopback (every process a peer; a release is one hop, a central "
                "one two)"
            )
        else:
            print(
                f"\nrouted, {delay:g} ms each way on every process-router leg (one couav router, "
                "every process "
                "its client through the delay relay; decentralised: 2 delayed legs, central: 4)"
            )
        print_header()
        for n in sizes:
            by_mode, relay_stats = run_size(n, args.rounds, args.warmup, args.spread_ms, delay)
            report(by_mode, n, "" if delay is None else f"_delay{delay:g}ms", figures)
            if relay_stats is not None:
                print(
                    f"    relay: {relay_stats['chunks']} chunks; written after their due time by "
                    f"{relay_stats['late_ms_median']} ms (median), {relay_stats['late_ms_p99']} "
                    "ms (p99)"
                )
                figures[f"relay_late_ms_median_n{n}_delay{delay:g}ms"] = relay_stats[
                    "late_ms_median"
                ]
                figures[f"relay_late_ms_p99_n{n}_delay{delay:g}ms"] = relay_stats["late_ms_p99"]
    figures["load_avg_1m_end"] = round(os.getloadavg()[0], 2)
    print(
        "time from the last arrival to the last release; the three barriers interleaved round by "
        "round in the same "
        f"processes; load average {figures['load_avg_1m_start']} at the start, "
        f"{figures['load_avg_1m_end']} at the end "
        f"({os.cpu_count()} cores)"
    )
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
