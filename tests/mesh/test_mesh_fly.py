"""couav across the mesh, unchanged: a field network of three hosts, two UAVs flying through it.

The line gs - uav1 - uav2 (uav2 is two links from the ground station). In each UAV's namespace a
``couav sim --only K`` (its one vehicle; MAVLink stays inside the host, as on a companion
computer) and a ``couav agent``; in the ground station's a Fleet (``ground.py``). Every process
reads the deployment file the mesh wrote: multicast scouting on ``mesh0``, gossip, no router.
The tests run in order on the one flight.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import pytest

from couav.mesh import Mesh, Topology
from couav.records import read_record
from couav.supervise import Child, Supervisor
from tests.mesh.conftest import left_behind, needs_namespaces, new_run, until
from tests.mesh.lines import forget, wait_line

pytestmark = [pytest.mark.slow, needs_namespaces]

REPO = Path(__file__).resolve().parents[2]
PY = sys.executable
COUAV = [PY, "-m", "couav.cli.main"]
UAVS = ("uav1", "uav2")
LEASE_S = 3.0  # the mesh deployment's lease
CUT_S = 10.0  # a UAV out of range, as the issue has it
M_PER_DEG = 111_320.0


class Field:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.mesh = Mesh.up(Topology.build("line", 2), run=new_run("tf"))
        self.sup = Supervisor(root / "logs")
        self.ground: Child | None = None
        conf = str(self.mesh.deployment_file)
        # the autopilot's acceptance radius inside the agent's 1 m "done", as tests/swarm's fleet
        # flies it: with GPS noise a vehicle that stops correcting at 2 m can keep the agent
        # waiting for its last metre (and the barrier with it)
        vehicle = json.loads((REPO / "couav/energy/vehicles/quad-3s.json").read_text())
        vehicle["name"], vehicle["nav"]["acceptance_radius_m"] = "quad-3s-mesh", 0.5
        (root / "quad-mesh.json").write_text(json.dumps(vehicle))
        sims = [
            self.sup.start(
                f"sim{k}",
                self.mesh.argv(
                    f"uav{k}",
                    [
                        *COUAV,
                        "sim",
                        "--uavs",
                        "2",
                        "--only",
                        str(k),
                        "--speedup",
                        "10",
                        "--spacing",
                        "8",
                        "--type",
                        str(root / "quad-mesh.json"),
                    ],
                ),
            )
            for k in (1, 2)
        ]
        for s in sims:
            s.wait_for(r"couav sim: 1 vehicle", 90)
        self.agents = {
            u: self.sup.start(
                u,
                self.mesh.argv(
                    u,
                    [
                        *COUAV,
                        "agent",
                        "--id",
                        u,
                        "--autopilot",
                        f"udpin://127.0.0.1:{14540 + k}",
                        "--config",
                        conf,
                        "--record",
                        str(root / "rec" / u),
                        "--record-source",
                        "sim",
                    ],
                ),
            )
            for k, u in enumerate(UAVS, 1)
        }
        self.ground = Child(self.mesh.argv("gs", [PY, str(REPO / "tests/mesh/ground.py"), conf]))
        self.ground.expect("started", 60)
        for a in self.agents.values():
            a.wait_for("connected to", 90)
        self.ask({"op": "ready", "uavs": list(UAVS)})
        wait_line(self.ground, "ready", 90)

    def ask(self, cmd: dict) -> None:
        assert self.ground is not None
        self.ground.send(json.dumps(cmd))

    def status(self, uav: str) -> dict | None:
        self.ask({"op": "status", "uav": uav})
        return json.loads(wait_line(self.ground, "status", 10)[len("status ") :])

    def events(self, uav: str) -> list[dict]:
        out = []
        for f in sorted((self.root / "rec" / uav).glob("*.events.jsonl")):
            out += [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
        return out

    def close(self) -> None:
        try:
            if self.ground is not None:
                self.ground.stop()
            self.sup.stop_all()
        finally:
            self.mesh.down()


@pytest.fixture(scope="module")
def field(tmp_path_factory):
    f = Field(tmp_path_factory.mktemp("mesh-field"))
    run = f.mesh.run
    try:
        yield f
    finally:
        f.close()
        assert left_behind(run) == [], "the flight's mesh left namespaces behind"


def test_the_far_uavs_status_reaches_the_ground_station_over_two_links(field):
    probe = Child(
        field.mesh.argv(
            "gs",
            [
                PY,
                "-m",
                "couav.mesh.hops",
                "--from",
                field.mesh.address("uav2"),
                "--count",
                "20",
                "--timeout",
                "10",
            ],
        )
    )
    try:
        probe.expect("capturing", 10)
        got = json.loads(probe.expect("{", 20))
    finally:
        probe.stop()
    # the agent's own Zenoh segments, forwarded once by uav1: TTL 63, two links
    assert got["packets"] == 20 and got["ttl"] == 63 and got["hops"] == 2, got
    assert got["protocols"] == {"tcp": 20}
    st = field.status("uav2")
    assert st is not None and st["gps_ok"] and time.time() - st["t"] < 2.0


def test_a_uav_out_of_range_for_10_s_drops_off_rejoins_and_flew_its_command_once(field):
    for u, alt in (("uav1", 10), ("uav2", 12)):
        field.ask({"op": "cmd", "uav": u, "kind": "takeoff", "args": {"alt": alt}})
    for _ in UAVS:
        assert wait_line(field.ground, "ack", 90).split()[2] == "done"
    start = field.status("uav2")
    # 40 m north at 2 m/s: 20 s of vehicle time, 2 s of wall time at 10x, flown out of range
    field.ask(
        {"op": "cmd", "uav": "uav2", "kind": "goby", "args": {"north": 40, "east": 0, "speed": 2}}
    )
    assert until(
        lambda: (field.status("uav2") or {}).get("cmd_id") not in (None, start["cmd_id"]), 10
    ), "the goby never started"
    forget(field.ground)
    field.mesh.cut("uav1", "uav2")  # uav2's only link: out of range of everyone
    cut_at = time.time()
    lost = wait_line(field.ground, "alive uav2 false", LEASE_S + 6)
    # the ground station cannot know how the command ended: it says so, it does not guess
    assert "UAVGone" in wait_line(field.ground, "error cmd", 5)
    time.sleep(max(0.0, cut_at + CUT_S - time.time()))
    field.mesh.heal("uav1", "uav2")
    healed_at = time.time()
    back = wait_line(field.ground, "alive uav2 true", 30)
    heard = wait_line(field.ground, "heard uav2", 10)
    detect_s = float(lost.split()[3]) - cut_at
    rejoin_s = float(back.split()[3]) - healed_at
    print(
        f"cut detected after {detect_s:.1f} s, rejoined {rejoin_s:.1f} s after the heal, "
        f"status {float(heard.split()[2]) - healed_at:.1f} s after"
    )
    assert detect_s <= LEASE_S + 2.0
    end = field.status("uav2")
    assert time.time() - end["t"] < 2.0 and end["cmd_id"] is None
    north, east = _moved(start, end)
    assert abs(north - 40) < 3 and abs(east) < 3, (north, east)  # flown once, to the end
    assert not [x for x in field.ground.seen if x.startswith("alive uav1 false")]


def test_a_command_sent_into_a_short_outage_arrives_after_it_and_runs_once(field):
    """Under the lease the session survives: TCP holds the command and the Fleet's
    retransmissions of it, and delivers them all at once after the heal."""
    field.ask({"op": "counters"})
    before = json.loads(wait_line(field.ground, "counters", 10)[len("counters ") :])
    start = field.status("uav2")
    forget(field.ground)
    field.mesh.cut("uav1", "uav2")
    field.ask(
        {"op": "cmd", "uav": "uav2", "kind": "goby", "args": {"north": -20, "east": 0, "speed": 5}}
    )
    time.sleep(1.0)  # TCP's next retransmission (1.4 s after the first loss) then gets through
    field.mesh.heal("uav1", "uav2")
    _, _, state, done_at = wait_line(field.ground, "ack uav2", 30).split()
    assert state == "done"
    field.ask({"op": "counters"})
    after = json.loads(wait_line(field.ground, "counters", 10)[len("counters ") :])
    assert after["retransmissions"] > before["retransmissions"]  # the command went out twice+
    # acks go at a higher priority than statuses and may overtake them: a status sent after it
    end = until(lambda: (s := field.status("uav2")) and s["t"] > float(done_at) and s, 5)
    north, east = _moved(start, end)
    assert abs(north + 20) < 3 and abs(east) < 3, (north, east)  # and was flown once
    assert not [x for x in field.ground.seen if x.startswith("alive uav2 false")]


def _moved(a: dict, b: dict) -> tuple[float, float]:
    north = (b["lat"] - a["lat"]) * M_PER_DEG
    east = (b["lon"] - a["lon"]) * M_PER_DEG * math.cos(math.radians(a["lat"]))
    return north, east


def test_the_barrier_releases_every_step_with_the_ground_station_cut_off(field):
    """The agents synchronise among themselves: gs out of range of everyone changes nothing."""
    legs = {"uav1": 10.0, "uav2": 40.0}  # uav1 must wait for uav2 at every barrier
    acts = []
    for u, east in legs.items():
        acts.append(
            {"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": 10 if u == "uav1" else 12}
        )  # airborne already: a start line
        for step in range(1, 4):
            acts.append(
                {
                    "kind": "goby",
                    "uav": u,
                    "step": step,
                    "sync": True,
                    "north": 0.0,
                    "east": east * (-1) ** step,
                    "speed": 5,
                }
            )
        acts.append({"kind": "land", "uav": u, "step": 4, "sync": False})
    field.ask({"op": "task", "task": {"name": "meshsync", "policy": "abort", "actions": acts}})
    assert until(lambda: all((field.status(u) or {}).get("task") for u in UAVS), 15), (
        field.ground.seen[-5:]
    )
    field.mesh.isolate("gs")
    cut_at = time.time()
    try:

        def released(u: str) -> list[dict]:
            return [e for e in field.events(u) if e["kind"] == "step_released" and e["t"] >= cut_at]

        # every goby's barrier (steps 1-3) released while gs was out of range (step 0, the
        # start line, may have gone before the cut)
        def gobys_released() -> bool:
            return all({1, 2, 3} <= {e["data"]["step"] for e in released(u)} for u in UAVS)

        assert until(gobys_released, 60, step=0.2), {
            u: [(e["kind"], e["data"]) for e in field.events(u) if e["t"] > cut_at] for u in UAVS
        }
        freed_at = time.time()
    finally:
        field.mesh.rejoin("gs")
    for u in UAVS:
        rel = [e for e in released(u) if e["data"]["step"] > 0]
        assert [e["data"]["step"] for e in rel] == [1, 2, 3]
        assert all(e["data"]["lost"] == [] for e in rel), rel
        assert all(cut_at < e["t"] < freed_at for e in rel)
    # every goby step: the two released together, and the one that arrived first (uav1, whose
    # legs are a quarter of uav2's: 0.2 s against 0.8 s at 10x) waited there for the other
    # every goby step: the one that arrived first (uav1, whose legs are a quarter of uav2's: 0.2 s
    # against 0.8 s at 10x) waited there for the other. How far apart the two were released is
    # printed, not asserted: Zenoh can stall a session next to a host that vanished for ~10 s
    # (docs/deployment.md), and a barrier step in that window is released late on one side
    for step in (1, 2, 3):
        ev = {u: next(e for e in released(u) if e["data"]["step"] == step) for u in UAVS}
        assert max(e["data"]["waited_s"] for e in ev.values()) > 0.3, ev
        print(f"step {step} released {abs(ev['uav1']['t'] - ev['uav2']['t']):.2f} s apart")
    report = json.loads(wait_line(field.ground, "task", 60)[len("task ") :])
    print("ground station's view of the task:", report)
    for u in UAVS:
        assert until(lambda u=u: (s := field.status(u)) and not s["in_air"], 60)


def test_no_record_row_was_lost_while_a_uav_was_out_of_range(field):
    for a in field.agents.values():
        a.stop()  # closes each record
    for u in UAVS:
        files = sorted((field.root / "rec" / u).glob(f"{u}-*.csv"))
        assert files, f"{u} left no record"
        t = read_record(files[-1]).t
        # a row per status tick (0.1 s of wall time, 1 s of vehicle time at 10x); the tick also
        # puts the status, which Zenoh may hold while the links it goes on are full (well under
        # a second measured): a recorder stopped by the lost links would leave a longer hole
        gap = float((t[1:] - t[:-1]).max())
        print(f"{u}: longest hole in the record {gap:.1f} s of vehicle time")
        assert gap < 15.0, f"{u}: a hole of {gap:.1f} s of vehicle time in its record"
        assert t[-1] - t[0] > 10 * (CUT_S + 5)  # the record spans the cut (10x speed-up)
