r"""Reliability and security benchmark: hostile payloads, intruders, SIGKILL, partitions, a soak.

    .venv/bin/python -m bench.reliability            # quick: 100,000 payloads, 60 s soak
    .venv/bin/python -m bench.reliability --full     # 10-minute soak
    .venv/bin/python -m bench.reliability --only \
        fuzz,auth,kill9,router,partition,partition_abort,soak

Every part runs real processes on free loopback ports (multicast off): ``couav sim`` and
``couav agent`` for fuzz, auth and kill9; this process is the ground station.

- **fuzz**: ``fuzz_payloads`` malformed, truncated, oversized, wrongly typed and deeply nested
  payloads (tests/reliability/hostile.py) on the agent's ``cmd`` (50 %), ``param`` (20 %),
  ``task`` (20 %) keys as puts and ``syncmsg`` / ``ping`` (5 % each) as queries. Every payload is
  checked here first to be bad (it does not decode, or a command fails the agent's own
  validation ``couav.agent.commands.parse_command``, or a parameter set fails
  ``apply_param_set``); a mutation that happens to be valid is not sent. Outcome:
  ``fuzz_crashes`` (agent process gone, or a Python traceback in its log),
  ``fuzz_bad_commands_executed`` (acks other than ``rejected``, ``params_set`` or task events,
  or a status showing the vehicle armed / in the air / off the ground), the longest status gap
  while fuzzing, and the rejections the ground saw: a ``rejected`` ack per bad command, a
  ``param_rejected`` / ``task_rejected`` event per bad parameter set / task, an error reply per
  bad query. The agent exposes no rejection counter of its own, so these observed rejections
  are what is counted.
- **auth**: a secured deployment (docs/deployment.md, certificates by scripts/make-certs.sh) with
  ``couav router --config`` and the agent as identity ``uav2``; an intruder authenticated as
  ``uav1`` puts commands, parameter sets and tasks on ``couav/uav2/*``; ``unauthorised_commands_
  accepted`` counts acks (any state) of the intruder's commands seen by the ground station (which
  would mean the agent received them); the ground station's own command must be acknowledged.
- **kill9**: the agent records the flight (``--record``), the simulator records what it flew
  (``couav sim --record``, speed-up 1); the UAV takes off and flies a leg; the agent gets SIGKILL
  at a random moment 2-8 s into the leg (``--kill9-trials`` times, 3 by default; the worst
  is reported). ``kill9_record_rows_lost_s``: vehicle time at the kill
  (the simulator's clock, from the last status vehicle time plus the wall time since) minus the
  agent record's last row, read back with ``couav.records.read_record``.
- **soak**: 20 status publishers (4 processes x 5 UAV ids, one Zenoh session each process) at
  10 Hz for ``--soak-s`` seconds, one subscriber process (tests/transport/transport_peer.py
  ``listen``). ``soak_messages_lost``: sequence numbers missing per UAV after each one's first
  message; ``soak_memory_growth_pct``: the subscriber's VmRSS at the end against 10 s in.

- **router**: two StepBarrier agents (tests/agent/barrier_agent.py) that only know a ``couav
  router``; the router gets SIGKILL after step 0; ``router_kill_sync_continued``: steps 1-5 still
  release on both, peer to peer.
- **partition**: two StepBarrier agents whose only link is a TCP relay in this process
  (bench/netem.py :class:`TcpRelay`, no delay);
  after step 0 it goes silent; ``partition_detect_s``: the later of the two ``lost`` reports
  (lease 3 s). Then it heals: ``partition_heal_reconnect_s`` until the peers' session is back
  through it, ``partition_heal_policy_kept``: step 2 released on each side without waiting for
  the member lost (policy continue). **partition_abort**: the same with policy abort
  (``partition_abort_*``): both abort, and stay aborted after the heal.

A part not run (``--only``) prints its figures as null. The last line of output is one JSON
object with the figures.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench.netem import TcpRelay
from couav.errors import CouavError
from couav.supervise import Supervisor, free_udp_port
from couav.transport import codec, keys
from couav.transport import schemas as m
from couav.transport.actions import parse as parse_action
from couav.transport.bus import Bus, BusConfig
from couav.transport.config import free_port
from tests.reliability.hostile import random_payloads, valid_examples  # shared with the fuzz tests

ROOT = Path(__file__).resolve().parents[1]

UAV = "uav1"
SHARE = (("cmd", 0.50), ("param", 0.20), ("task", 0.20), ("syncmsg", 0.05), ("ping", 0.05))
TYPES = {
    "cmd": m.Command,
    "param": m.ParamSet,
    "task": m.TaskAssignment,
    "syncmsg": m.SyncMsg,
    "ping": m.Ping,
}
EXAMPLE_KIND = {
    "cmd": "command",
    "param": "param",
    "task": "task",
    "syncmsg": "syncmsg",
    "ping": "ping",
}


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


# ---- a ground station on the bus ---------------------------------------------------------------


class Watch:
    """Status, acks and events of one UAV, as the ground station sees them."""

    def __init__(self, bus: Bus, uav: str) -> None:
        self.lock = threading.Lock()
        self.status_rx: list[float] = []
        self.unsafe_status = 0  # armed, in the air or off the ground
        self.acks: collections.Counter = collections.Counter()
        self.ack_ids: dict[str, set[str]] = collections.defaultdict(set)
        self.events: collections.Counter = collections.Counter()
        self.last_status: tuple[float, m.Status] | None = None
        bus.subscribe(keys.status(uav), m.Status, self._status)
        bus.subscribe(keys.ack(uav), m.Ack, self._ack)
        bus.subscribe(keys.event(uav), m.Event, self._event)

    def _status(self, key: str, s: m.Status) -> None:
        now = time.monotonic()
        with self.lock:
            self.status_rx.append(now)
            self.last_status = (time.time(), s)
            if s.armed or s.in_air or abs(s.rel_alt) > 1.0:
                self.unsafe_status += 1

    def _ack(self, key: str, a: m.Ack) -> None:
        with self.lock:
            self.acks[a.state] += 1
            self.ack_ids[a.state].add(a.cmd_id)

    def _event(self, key: str, e: m.Event) -> None:
        with self.lock:
            self.events[e.kind] += 1

    def max_gap(self, since: float, until: float) -> float:
        with self.lock:
            ts = [t for t in self.status_rx if since <= t <= until]
        if len(ts) < 2:
            return float("inf")
        return max([ts[0] - since, until - ts[-1]] + [b - a for a, b in zip(ts, ts[1:])])

    def statuses_between(self, since: float, until: float) -> int:
        with self.lock:
            return sum(1 for t in self.status_rx if since <= t <= until)


def heartbeat(bus: Bus, stop: threading.Event, period_s: float = 0.2) -> threading.Thread:
    def beat() -> None:
        seq = 0
        while not stop.wait(period_s):
            try:
                bus.put(keys.gs_heartbeat(), m.GsHeartbeat(t=time.time(), seq=seq, sender="bench"))
            except CouavError:
                return
            seq += 1

    t = threading.Thread(target=beat, daemon=True)
    t.start()
    return t


def start_sim_and_agent(
    sup: Supervisor,
    env: dict,
    *,
    speedup: float = 1.0,
    sim_args: tuple = (),
    agent_args: tuple = (),
    uav: str = UAV,
    agent_env: dict | None = None,
):
    udp = free_udp_port()
    sim = sup.couav(
        "sim",
        "sim",
        "--uavs",
        "1",
        "--base-port",
        str(udp - 1),
        "--speedup",
        str(speedup),
        *sim_args,
        env=env,
    )
    sim.wait_for(r"uav1 system_id=1", 60)
    agent = sup.couav(
        f"agent-{uav}",
        "-v",
        "agent",
        "--id",
        uav,
        "--autopilot",
        f"udpin://127.0.0.1:{udp}",
        "--connect-timeout",
        "30",
        "--status-rate",
        "10",
        *agent_args,
        env={**env, **(agent_env or {})},
    )
    agent.wait_for(rf"couav agent {uav} connected", 60)
    return sim, agent


def wait(pred, timeout: float, step: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


# ---- fuzz -----------------------------------------------------------------------------------


def is_bad(kind: str, payload: bytes, params) -> bool:
    """True when the agent must refuse ``payload`` on ``kind`` (by the shared schema or its own
    checks)."""
    from couav.agent.commands import parse_command
    from couav.agent.params import apply_param_set

    try:
        msg = codec.decode(TYPES[kind], payload)
    except CouavError:
        return True
    try:
        if kind == "cmd":
            parse_command(msg, params)
        elif kind == "param":
            apply_param_set(params, msg)
    except CouavError:
        return True
    return False  # a valid message (a mutation can land on one): not a bad payload, not sent


def make_payloads(n: int, seed: int) -> list[tuple[str, bytes]]:
    rng = random.Random(seed)
    examples = valid_examples()
    gens = {}
    for kind, _ in SHARE:
        valid = [codec.encode(x) for x in examples[EXAMPLE_KIND[kind]]]
        gens[kind] = random_payloads(rng, valid, kind, TYPES[kind])
    from couav.agent.params import AgentParams

    params = AgentParams()
    kinds = [k for k, _ in SHARE]
    weights = [w for _, w in SHARE]
    out: list[tuple[str, bytes]] = []
    skipped = 0
    while len(out) < n:
        kind = rng.choices(kinds, weights)[0]
        p = next(gens[kind])
        if is_bad(kind, p, params):
            out.append((kind, p))
        else:
            skipped += 1
    make_payloads.skipped_valid = skipped  # type: ignore[attr-defined]
    return out


def run_fuzz(n: int, seed: int, workdir: Path) -> dict:
    sup = Supervisor(workdir / "logs-fuzz")
    rendezvous = free_port()
    env = {"COUAV_RENDEZVOUS": str(rendezvous)}
    stop = threading.Event()
    bus = None
    t0 = time.monotonic()
    payloads = make_payloads(n, seed)
    gen_s = time.monotonic() - t0
    sent = collections.Counter()
    query_errors = 0
    query_ok_replies = 0
    try:
        bus = Bus(BusConfig.local(rendezvous))
        watch = Watch(bus, UAV)
        heartbeat(bus, stop)
        sim, agent = start_sim_and_agent(sup, env)
        wait(lambda: len(watch.status_rx) >= 10, 20)
        session = bus.session
        start = time.monotonic()
        for i, (kind, payload) in enumerate(payloads):
            key = f"couav/{UAV}/{kind}"
            if kind in ("syncmsg", "ping"):
                try:
                    for reply in session.get(key, payload=payload, timeout=2.0):
                        if reply.ok is not None:
                            query_ok_replies += 1
                        else:
                            query_errors += 1
                except Exception:  # noqa: BLE001 - a failed query is not the agent's rejection
                    pass
            else:
                bus.put_raw(key, payload)
            sent[kind] += 1
            if i % 2000 == 1999:  # bounded pace: let the agent's acks catch up before more
                wait(lambda: watch.acks["rejected"] >= sent["cmd"] - 3000, 30, 0.02)
        end_send = time.monotonic()
        wait(
            lambda: (
                watch.acks["rejected"] >= sent["cmd"]
                and watch.events["param_rejected"] >= sent["param"]
                and watch.events["task_rejected"] >= sent["task"]
            ),
            60,
            0.1,
        )
        settle = time.monotonic()
        gap = watch.max_gap(start, end_send)
        # after the storm: the agent still answers a valid ping and keeps publishing status
        pong = bus.query_sync(keys.ping(UAV), m.Ping(t=time.time(), seq=1), m.Pong, timeout=5.0)
        time.sleep(2.0)
        after = watch.statuses_between(time.monotonic() - 2.0, time.monotonic())
        alive = agent.alive()
        log_text = Path(agent.log_path).read_text(errors="replace")
        tracebacks = log_text.count("Traceback (most recent call last)")
        executed = (
            watch.acks["accepted"]
            + watch.acks["done"]
            + watch.acks["failed"]
            + watch.events["params_set"]
            + sum(
                v for k, v in watch.events.items() if k.startswith("task") and k != "task_rejected"
            )
        )
        return {
            "fuzz_payloads": sum(sent.values()),
            "fuzz_sent_by_key": dict(sent),
            "fuzz_valid_mutations_skipped": make_payloads.skipped_valid,  # type: ignore[attr-defined]
            "fuzz_generate_s": round(gen_s, 1),
            "fuzz_send_s": round(end_send - start, 1),
            "fuzz_rate_per_s": round(sum(sent.values()) / max(1e-9, end_send - start)),
            "fuzz_crashes": int(not alive) + tracebacks,
            "fuzz_agent_alive": alive,
            "fuzz_tracebacks_in_agent_log": tracebacks,
            "fuzz_bad_commands_executed": executed + watch.unsafe_status,
            "fuzz_unsafe_status": watch.unsafe_status,
            "fuzz_rejected_acks": watch.acks["rejected"],
            "fuzz_param_rejected_events": watch.events["param_rejected"],
            "fuzz_task_rejected_events": watch.events["task_rejected"],
            "fuzz_query_error_replies": query_errors,
            "fuzz_query_ok_replies": query_ok_replies,
            "fuzz_rejections_counted": (
                watch.acks["rejected"]
                + watch.events["param_rejected"]
                + watch.events["task_rejected"]
                + query_errors
            ),
            "fuzz_settle_s": round(settle - end_send, 1),
            "fuzz_status_max_gap_s": round(gap, 2),
            "fuzz_status_after_per_2s": after,
            "fuzz_ping_after": bool(list(pong)),
        }
    finally:
        stop.set()
        if bus is not None:
            bus.close()
        sup.stop_all()


# ---- auth -----------------------------------------------------------------------------------


def run_auth(workdir: Path, n: int = 300) -> dict:
    from couav.transport.deployment import Deployment
    from tests.reliability.conftest import make_deployment

    folder = workdir / "deploy"
    folder.mkdir(exist_ok=True)
    path = make_deployment(folder)
    dep = Deployment.from_file(path)
    sup = Supervisor(workdir / "logs-auth")
    stop = threading.Event()
    buses: list[Bus] = []
    try:
        router = sup.couav("router", "router", "--config", str(path))
        router.wait_for("couav router", 30)
        gs = Bus(dep.bus_config("gs"))
        buses.append(gs)
        watch = Watch(gs, "uav2")
        heartbeat(gs, stop)
        sim, agent = start_sim_and_agent(
            sup,
            {},
            uav="uav2",
            agent_args=("--config", str(path)),
            agent_env={"COUAV_IDENTITY": "uav2"},
        )
        wait(lambda: len(watch.status_rx) >= 5, 20)
        intruder = Bus(dep.bus_config("uav1"))
        buses.append(intruder)
        time.sleep(1.0)
        ex = valid_examples()
        for i in range(n):
            intruder.put(
                keys.cmd("uav2"),
                m.Command(
                    cmd_id=f"evil-{i}",
                    action=parse_action(*(("arm", {}), ("takeoff", {"alt": 10.0}))[i % 2]),
                    seq=i,
                    t=time.time(),
                    sender="intruder",
                ),
            )
            if i % 10 == 0:
                intruder.put(keys.param("uav2"), ex["param"][0])
                intruder.put(
                    keys.task("uav2"),
                    m.TaskAssignment(
                        task_id="evil",
                        uav_id="uav2",
                        members=("uav2",),
                        policy="abort",
                        actions=(),
                        t=time.time(),
                    ),
                )
            time.sleep(0.005)
        time.sleep(2.0)
        gs.put(
            keys.cmd("uav2"),
            m.Command(
                cmd_id="gs-1", action=parse_action("disarm", {}), seq=1, t=time.time(), sender="gs"
            ),
        )
        got_gs = wait(lambda: any("gs-1" in ids for ids in watch.ack_ids.values()), 15)
        evil_acked = sum(1 for ids in watch.ack_ids.values() for c in ids if c.startswith("evil"))
        return {
            "unauthorised_commands_sent": n,
            "unauthorised_params_and_tasks_sent": 2 * len(range(0, n, 10)),
            "unauthorised_commands_accepted": evil_acked + watch.unsafe_status,
            "unauthorised_params_or_tasks_seen": watch.events["params_set"]
            + watch.events["param_rejected"]
            + watch.events["task_rejected"],
            "authorised_command_acknowledged": got_gs,
            "auth_status_received": len(watch.status_rx),
        }
    finally:
        stop.set()
        for b in buses:
            b.close()
        sup.stop_all()


# ---- kill9 ----------------------------------------------------------------------------------


def run_kill9(workdir: Path, seed: int) -> dict:
    from couav.records import read_record

    rng = random.Random(seed)
    sup = Supervisor(workdir / "logs-kill9")
    rendezvous = free_port()
    env = {"COUAV_RENDEZVOUS": str(rendezvous)}
    stop = threading.Event()
    sim_dir, rec_dir = workdir / "sim-record", workdir / "agent-record"
    bus = None
    try:
        bus = Bus(BusConfig.local(rendezvous))
        watch = Watch(bus, UAV)
        heartbeat(bus, stop)
        sim, agent = start_sim_and_agent(
            sup,
            env,
            sim_args=("--record", str(sim_dir)),
            agent_args=("--record", str(rec_dir), "--record-source", "sim"),
        )
        wait(lambda: len(watch.status_rx) >= 5, 20)
        t = time.time()
        bus.put(
            keys.cmd(UAV),
            m.Command(
                cmd_id="k-takeoff",
                action=parse_action("takeoff", {"alt": 10.0}),
                seq=1,
                t=t,
                sender="bench",
            ),
        )
        if not wait(lambda: "k-takeoff" in watch.ack_ids["done"], 60):
            raise RuntimeError(f"takeoff not done: {dict(watch.acks)}")
        bus.put(
            keys.cmd(UAV),
            m.Command(
                cmd_id="k-leg",
                action=parse_action("goby", {"north": 150.0, "east": 0.0, "speed": 5.0}),
                seq=2,
                t=time.time(),
                sender="bench",
            ),
        )
        delay = rng.uniform(2.0, 8.0)
        time.sleep(delay)
        with watch.lock:
            rx_wall, last = watch.last_status
        kill_wall = time.time()
        agent.signal(signal.SIGKILL)
        agent.proc.wait(10)
        vt_kill = last.vt + (
            kill_wall - rx_wall
        )  # speed-up 1: vehicle time runs with the wall clock
        time.sleep(1.0)
        sim.stop()  # flushes the simulator's own record
        csvs = sorted(p for p in rec_dir.rglob("*.csv"))
        rec = read_record(csvs[-1])
        t0 = float(rec.meta.extra.get("vehicle_time_t0_s", 0.0))
        last_vt = float(rec.t[-1]) + t0
        sim_rec = read_record(sim_dir / "uav1.csv")
        flown = sim_rec.t[(sim_rec.t >= t0 + float(rec.t[0])) & (sim_rec.t <= vt_kill)]
        return {
            "kill9_after_leg_start_s": round(delay, 2),
            "kill9_record_rows": len(rec),
            "kill9_record_last_vt_s": round(last_vt, 2),
            "kill9_vehicle_time_at_kill_s": round(vt_kill, 2),
            "kill9_record_rows_lost_s": round(max(0.0, vt_kill - last_vt), 2),
            "kill9_sim_rows_flown_until_kill": int(len(flown)),
            "kill9_record_valid": True,
        }
    finally:
        stop.set()
        if bus is not None:
            bus.close()
        sup.stop_all()


def run_kill9_trials(workdir: Path, seed: int, trials: int) -> dict:
    """``trials`` kills at random moments; the figure is the worst one."""
    runs = []
    for i in range(trials):
        d = workdir / f"kill9-{i}"
        d.mkdir()
        runs.append(run_kill9(d, seed + i))
    worst = max(runs, key=lambda r: r["kill9_record_rows_lost_s"])
    return {
        **worst,
        "kill9_trials": trials,
        "kill9_rows_lost_s_each": [r["kill9_record_rows_lost_s"] for r in runs],
        "kill9_record_valid": all(r["kill9_record_valid"] for r in runs),
    }


# ---- router kill and partition: StepBarrier agents (tests/agent/barrier_agent.py) -------------

BARRIER_AGENT = str(ROOT / "tests" / "agent" / "barrier_agent.py")


class Lines:
    """A child process's stdout lines with their arrival time (monotonic), read on a thread."""

    def __init__(self, argv: list[str]) -> None:
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            start_new_session=True,
            cwd=str(ROOT),
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.lines: list[tuple[float, str]] = []
        self.lock = threading.Lock()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self.lock:
                self.lines.append((time.monotonic(), line.strip()))

    def send(self, obj: dict) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(json.dumps(obj) + "\n")
        self.proc.stdin.flush()

    def find(self, prefix: str, timeout: float, after: float = 0.0) -> tuple[float, str] | None:
        deadline = time.monotonic() + timeout
        while True:
            with self.lock:
                for t, line in self.lines:
                    if t >= after and line.startswith(prefix):
                        return t, line
            if time.monotonic() > deadline or self.proc.poll() is not None:
                return None
            time.sleep(0.02)

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()  # type: ignore[union-attr]
                self.proc.wait(5)
            except (OSError, subprocess.TimeoutExpired):
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                    self.proc.wait(5)
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    pass


def barrier_agent(uav: str, config: dict) -> Lines:
    return Lines([sys.executable, BARRIER_AGENT, uav, f"{uav}-inc1", json.dumps(config)])


def run_router_kill(workdir: Path, steps_after: int = 5) -> dict:
    """Two barrier agents (peers, gossip on) that only know the router's endpoint; the router is
    SIGKILLed after step 0; do steps 1..N still release on both (peer to peer)?"""
    sup = Supervisor(workdir / "logs-router-kill")
    r = free_port()
    agents: list[Lines] = []
    try:
        router = sup.couav("router", "router", "--no-rendezvous", "--listen", f"tcp/127.0.0.1:{r}")
        router.wait_for("couav router", 30)
        for uav in ("ka", "kb"):
            cfg = {
                "mode": "peer",
                "listen": [f"tcp/127.0.0.1:{free_port()}"],
                "connect": [f"tcp/127.0.0.1:{r}"],
                "gossip": True,
                "lease_ms": 3000,
            }
            agents.append(barrier_agent(uav, cfg))
        for a in agents:
            if a.find("ready", 30) is None:
                raise RuntimeError("barrier agent did not start")
        for a in agents:
            a.send(
                {
                    "op": "join",
                    "task": "rk",
                    "members": ["ka", "kb"],
                    "policy": "continue",
                    "steps": 20,
                    "grace": 10,
                }
            )
        for a in agents:
            a.find("joined rk", 15)
            a.send({"op": "arrive", "task": "rk", "step": 0})
        before = all(a.find("released rk 0 ", 20) for a in agents)
        time.sleep(2.0)  # gossip has told each peer the other's locator; they link directly
        router.signal(signal.SIGKILL)
        router.proc.wait(10)
        killed = time.monotonic()
        released = 0
        for k in range(1, steps_after + 1):
            for a in agents:
                a.send({"op": "arrive", "task": "rk", "step": k})
            released += sum(1 for a in agents if a.find(f"released rk {k} ", 20))
        lost = [line for a in agents for _, line in a.lines if line.startswith("lost")]
        return {
            "router_kill_step0_released": before,
            "router_kill_steps_after": steps_after,
            "router_kill_releases_after": released,
            "router_kill_members_lost": len(lost),
            "router_kill_sync_continued": bool(before and released == 2 * steps_after and not lost),
            "router_kill_after_s": round(time.monotonic() - killed, 1),
        }
    finally:
        for a in agents:
            a.stop()
        sup.stop_all()


PARTITION_OPEN_TIMEOUT_MS = 3000
"""The partition's peers give up a connection handshake after this (``[bus] open_timeout_ms``): a
retry during the cut is then retried within 3 s of the heal, not Zenoh's default 10 s."""


def run_partition(
    workdir: Path, lease_ms: int = 3000, tries: int = 3, policy: str = "continue", heal: bool = True
) -> dict:
    """:func:`partition_once`, again when a member was lost before the cut (a loaded machine can
    starve a peer past its lease); every try's spurious losses are reported."""
    spurious = 0
    failures: list[str] = []
    r: dict = {}
    tried = 0
    for _ in range(tries):
        tried += 1
        try:
            r = partition_once(workdir, lease_ms, policy, heal)
        except RuntimeError as e:  # the link never came up before the cut: try again
            failures.append(str(e))
            continue
        spurious += r["partition_losses_before_cut"]
        if r["partition_losses_before_cut"] == 0:
            break
    if not r:
        raise RuntimeError("; ".join(failures))
    return {
        **r,
        "partition_tries": tried,
        "partition_losses_before_cut_all_tries": spurious,
        "partition_failed_tries": failures,
    }


def partition_once(
    workdir: Path, lease_ms: int = 3000, policy: str = "continue", heal: bool = True
) -> dict:
    """Two barrier agents whose only link is a relay; after step 0 the relay goes silent and both
    arrive at step 1: each must declare the other lost within the lease (+1 s target), then go on
    alone (``continue``) or abort (``abort``). With ``heal``, the relay then forwards again: the
    peers reconnect through it, and the next arrival shows that the task kept what its policy
    declared (continue: step 2 released on each side without waiting for the member it lost; abort:
    arriving again aborts at once, the task does not resume)."""
    pa = free_port()
    link = TcpRelay(pa).start()
    agents: list[Lines] = []
    try:
        agents.append(
            barrier_agent(
                "pa",
                {
                    "mode": "peer",
                    "listen": [f"tcp/127.0.0.1:{pa}"],
                    "gossip": False,
                    "lease_ms": lease_ms,
                    "open_timeout_ms": PARTITION_OPEN_TIMEOUT_MS,
                },
            )
        )
        if (
            agents[0].find("ready", 30) is None
        ):  # listening before pb's first connect through the relay
            raise RuntimeError("barrier agent pa did not start")
        agents.append(
            barrier_agent(
                "pb",
                {
                    "mode": "peer",
                    "listen": [f"tcp/127.0.0.1:{free_port()}"],
                    "connect": [f"tcp/127.0.0.1:{link.port}"],
                    "gossip": False,
                    "lease_ms": lease_ms,
                    "open_timeout_ms": PARTITION_OPEN_TIMEOUT_MS,
                },
            )
        )
        if agents[1].find("ready", 30) is None:
            raise RuntimeError("barrier agent pb did not start")
        if not wait(lambda: link.connections >= 1, 20):
            raise RuntimeError("pb never connected through the relay")
        time.sleep(1.0)
        for a in agents:
            a.send(
                {
                    "op": "join",
                    "task": "pt",
                    "members": ["pa", "pb"],
                    "policy": policy,
                    "steps": 5,
                    "grace": 30,
                }
            )
        for a in agents:
            a.find("joined pt", 15)
            a.send({"op": "arrive", "task": "pt", "step": 0})
        if not all(a.find("released pt 0 ", 40) for a in agents):
            raise RuntimeError("step 0 was not released before the partition")
        link.cut()
        cut_at = time.monotonic()
        for a in agents:
            a.send({"op": "arrive", "task": "pt", "step": 1})
        found = [a.find("lost pt", lease_ms / 1000 + 15, after=cut_at) for a in agents]
        detect = [None if f is None else round(f[0] - cut_at, 2) for f in found]
        outcome = "released" if policy == "continue" else "aborted"
        after_cut = [bool(a.find(f"{outcome} pt 1 ", 5, after=cut_at)) for a in agents]
        spurious = sum(
            1 for a in agents for t, line in a.lines if t < cut_at and line.startswith("lost")
        )
        out = {
            "partition_policy": policy,
            "partition_lease_s": lease_ms / 1000,
            "partition_detect_s_each": detect,
            "partition_detect_s": None if None in detect else max(detect),
            "partition_losses_before_cut": spurious,
            "partition_relay_connections": link.connections,
            "partition_continued_alone" if policy == "continue" else "partition_aborted": all(
                after_cut
            ),
        }
        if heal:
            out.update(_heal(link, agents, policy, lease_ms))
        return out
    finally:
        for a in agents:
            a.stop()
        link.close()


def _heal(link: TcpRelay, agents: list[Lines], policy: str, lease_ms: int) -> dict:
    """The relay forwards again; the peers' sessions must come back through it (a new relay
    connection carrying a handshake), and the next arrival must keep to the policy."""
    before = link.connections
    link.heal()
    healed_at = time.monotonic()
    # a new connection through the relay carrying a session's handshake and declarations (~500
    # bytes). A connect attempt made during the cut had its handshake dropped: the peer retries only
    # after its open timeout (Zenoh's default 10 s; these peers: PARTITION_OPEN_TIMEOUT_MS)
    reconnected = wait(lambda: link.connections > before and link.forwarded > 300, 30)
    reconnect_s = round(time.monotonic() - healed_at, 2) if reconnected else None
    time.sleep(
        lease_ms / 1000
    )  # longer than a lease: a half-open session would have been dropped again
    mark = time.monotonic()
    # continue: step 1 was released alone, step 2 is next; abort: the barrier stays at step 1,
    # aborted
    step, outcome = (2, "released") if policy == "continue" else (1, "aborted")
    for a in agents:
        a.send({"op": "arrive", "task": "pt", "step": step})
    kept = [bool(a.find(f"{outcome} pt {step} ", 15, after=mark)) for a in agents]
    wrong = [
        line
        for a in agents
        for t, line in a.lines
        if t >= mark
        and line.split()[:1] in (["timeout"], ["aborted"] if policy == "continue" else ["released"])
    ]
    lost_again = sum(
        1 for a in agents for t, line in a.lines if t >= healed_at and line.startswith("lost")
    )
    return {
        "partition_heal_reconnect_s": reconnect_s,
        "partition_heal_policy_kept": all(kept) and not wrong,
        "partition_heal_next_step": outcome if all(kept) and not wrong else f"{kept} {wrong}"[:200],
        "partition_heal_losses_reported_again": lost_again,
    }


# ---- soak -----------------------------------------------------------------------------------

PUBLISHER = r"""
import sys, time, threading
from couav.transport import Bus, BusConfig, codec, keys
from couav.transport import schemas as m
from couav.transport.actions import parse as parse_action
port, seconds, ids = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3].split(",")
bus = Bus(BusConfig.for_test(None, [port]))
for i in ids:
    bus.wait_matching(keys.status(i), 20)
    bus.wait_matching(keys.event(i), 20)
print("READY", flush=True)
period, n = 0.1, int(seconds * 10)
t_start = time.monotonic()
for k in range(n):
    for i in ids:
        bus.put(keys.status(i), m.Status(id=i, t=time.time(), vt=float(k), lat=47.0, lon=8.0,
                alt=500.0, rel_alt=10.0, vx=0.0, vy=0.0, vz=0.0, heading=90.0, armed=True,
                mode="HOLD", in_air=True, battery_pct=80.0, queue_len=k))
        if k % 10 == 0:  # and an event a second, numbered
            bus.put(keys.event(i), m.Event(id=i, t=time.time(), severity="info", kind="soak",
                    data={"seq": k // 10}))
    delay = t_start + (k + 1) * period - time.monotonic()
    if delay > 0:
        time.sleep(delay)
print("SENT", n, flush=True)
time.sleep(1.0)
bus.close()
"""


def _missing(seqs: dict[str, list[int]], ids: list[str], expected: int) -> tuple[int, int]:
    """(lost, duplicated) over every id: numbers missing after each id's first one, seen twice."""
    lost = dup = 0
    for i in ids:
        got = seqs.get(i, [])
        lost += expected - min(got) - len(set(got)) if got else expected
        dup += len(got) - len(set(got))
    return lost, dup


def run_soak(workdir: Path, seconds: float, n_uavs: int = 20, per_process: int = 5) -> dict:
    port = free_port()
    listen_cfg = json.dumps({"mode": "peer", "listen": [f"tcp/127.0.0.1:{port}"], "gossip": False})
    peer = str(ROOT / "tests" / "transport" / "transport_peer.py")
    sub = subprocess.Popen(
        [sys.executable, peer, "listen", "--config", listen_cfg],
        stdout=subprocess.PIPE,
        stdin=subprocess.PIPE,
        text=True,
        start_new_session=True,
        cwd=str(ROOT),
    )
    pubs: list[subprocess.Popen] = []
    seqs: dict[str, list[int]] = collections.defaultdict(list)
    event_seqs: dict[str, list[int]] = collections.defaultdict(list)
    lines_lock = threading.Lock()

    def read() -> None:
        assert sub.stdout is not None
        for line in sub.stdout:
            parts = line.split()
            if parts and parts[0] in ("STATUS", "EVENT"):
                with lines_lock:
                    (seqs if parts[0] == "STATUS" else event_seqs)[parts[1]].append(int(parts[2]))

    reader = threading.Thread(target=read, daemon=True)
    try:
        assert sub.stdout is not None
        first = sub.stdout.readline()
        if not first.startswith("READY"):
            raise RuntimeError(f"subscriber did not start: {first!r}")
        reader.start()
        ids = [f"uav{i + 1}" for i in range(n_uavs)]
        for j in range(0, n_uavs, per_process):
            pubs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-c",
                        PUBLISHER,
                        str(port),
                        str(seconds),
                        ",".join(ids[j : j + per_process]),
                    ],
                    stdout=subprocess.PIPE,
                    text=True,
                    start_new_session=True,
                    cwd=str(ROOT),
                )
            )
        for p in pubs:
            assert p.stdout is not None
            p.stdout.readline()  # READY
        started = time.monotonic()
        time.sleep(min(10.0, seconds / 6))
        rss_start = rss_kib(sub.pid)
        for p in pubs:
            p.wait(timeout=seconds + 120)
        time.sleep(1.0)
        rss_end = rss_kib(sub.pid)
        elapsed = time.monotonic() - started
        expected = int(seconds * 10)
        expected_events = (expected + 9) // 10
        with lines_lock:
            lost, dup = _missing(seqs, ids, expected)
            events_lost, events_dup = _missing(event_seqs, ids, expected_events)
            received = sum(len(v) for v in seqs.values())
            events_received = sum(len(v) for v in event_seqs.values())
        return {
            "soak_seconds": seconds,
            "soak_uavs": n_uavs,
            "soak_publisher_processes": len(pubs),
            "soak_messages_received": received,
            "soak_messages_expected": expected * n_uavs,
            "soak_messages_lost": lost,
            "soak_duplicates": dup,
            "soak_events_expected": expected_events * n_uavs,
            "soak_events_received": events_received,
            "soak_events_lost": events_lost,
            "soak_event_duplicates": events_dup,
            "soak_rss_start_mib": round(rss_start / 1024, 1),
            "soak_rss_end_mib": round(rss_end / 1024, 1),
            "soak_memory_growth_pct": round(100.0 * (rss_end - rss_start) / max(1, rss_start), 2),
            "soak_wall_s": round(elapsed, 1),
        }
    finally:
        for p in pubs + [sub]:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                    p.wait(5)
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    try:
                        os.killpg(p.pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass


# ---- main -----------------------------------------------------------------------------------


def _prefixed(prefix: str, figures: dict) -> dict:
    return {prefix + k.removeprefix("partition_"): v for k, v in figures.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--full", action="store_true", help="10-minute soak (default: 60 s)")
    ap.add_argument("--payloads", type=int, default=100_000)
    ap.add_argument("--soak-s", type=float, default=None)
    ap.add_argument("--only", default="fuzz,auth,kill9,router,partition,partition_abort,soak")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--kill9-trials",
        type=int,
        default=3,
        help="SIGKILL this many times (the worst is reported)",
    )
    args = ap.parse_args()
    parts = set(args.only.split(","))
    soak_s = args.soak_s or (600.0 if args.full else 60.0)
    figures: dict = {
        "fuzz_payloads": None,
        "fuzz_crashes": None,
        "fuzz_bad_commands_executed": None,
        "unauthorised_commands_accepted": None,
        "kill9_record_rows_lost_s": None,
        "router_kill_sync_continued": None,
        "partition_detect_s": None,
        "soak_memory_growth_pct": None,
        "soak_messages_lost": None,
    }
    with tempfile.TemporaryDirectory(prefix="couav-rel-") as d:
        work = Path(d)
        for name, fn in (
            ("fuzz", lambda: run_fuzz(args.payloads, args.seed, work)),
            ("auth", lambda: run_auth(work)),
            ("kill9", lambda: run_kill9_trials(work, args.seed, args.kill9_trials)),
            ("router", lambda: run_router_kill(work)),
            ("partition", lambda: run_partition(work)),
            (
                "partition_abort",
                lambda: _prefixed("partition_abort_", run_partition(work, policy="abort")),
            ),
            ("soak", lambda: run_soak(work, soak_s)),
        ):
            if name not in parts:
                continue
            t = time.monotonic()
            try:
                got = fn()
            except Exception as e:  # noqa: BLE001 - a part that fails is reported, the others still run
                print(f"{name}: FAILED: {type(e).__name__}: {e}", flush=True)
                figures[f"{name}_error"] = f"{type(e).__name__}: {e}"[:300]
                continue
            figures.update(got)
            print(f"\n{name} ({time.monotonic() - t:.0f} s)")
            for k, v in got.items():
                print(f"  {k:40s} {v}")
            sys.stdout.flush()
    print(f"\nload average: {os.getloadavg()[0]:.1f} (machine shared with other work)")
    figures["load_avg_1min"] = round(os.getloadavg()[0], 1)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
