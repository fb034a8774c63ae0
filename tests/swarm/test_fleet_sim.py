"""End to end: ``couav sim`` with 3 vehicles, one ``couav agent`` process per UAV, a Fleet.

Every test flies both simulated autopilots (PX4 and ArduPilot), except the cooperation-service
tests (PX4 only). The tests share one simulator and three agents per autopilot (see the ``world``
fixture), except those marked ``own_world``.
"""

from __future__ import annotations

import asyncio
import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import couav
from couav.errors import CommandRejected, UnknownUAV, ValidationError
from couav.supervise import Supervisor, free_udp_block
from couav.swarm.legacy import legacy_to_document
from couav.swarm.validate import check_task
from couav.transport.actions import parse as parse_action
from couav.transport.config import BusConfig, free_port

pytestmark = pytest.mark.slow

SPEEDUP = 10.0
UAVS = ("uav1", "uav2", "uav3")
AUTOPILOTS = ("px4", "ardupilot")
# The cooperation-service tests (they move into the agents, #15): PX4 only, each in a world of its
# own, from the home grid.
px4_only = pytest.mark.parametrize("autopilot", ["px4"], scope="module")
home_grid = pytest.mark.own_world


class World:
    def __init__(self, root: Path, autopilot: str = "px4") -> None:
        self.root = root
        self.autopilot = autopilot  # the simulator's personality (couav sim --autopilot)
        self.sup = Supervisor(root / "logs")
        self.rendezvous = free_port()
        self.env = {"COUAV_RENDEZVOUS": str(self.rendezvous)}
        self.base = free_udp_block(len(UAVS))
        # the module flies many tasks one after another: a quad with a pack big enough for all of
        # them
        from importlib.resources import files

        vehicle = json.loads(files("couav.energy").joinpath("vehicles/quad-3s.json").read_text())
        vehicle["name"], vehicle["battery"]["capacity_mah"] = "quad-3s-test", 60000
        # The simulated autopilot calls a waypoint reached within its nav acceptance radius (2 m)
        # and stops correcting there, while the agent calls a move done within 1 m: with GPS noise
        # the agent may then wait forever. A tighter radius on the vehicle keeps the two consistent.
        vehicle["nav"]["acceptance_radius_m"] = 0.5
        (root / "quad-test.json").write_text(json.dumps(vehicle))
        self.sim = self.sup.couav(
            "sim",
            "sim",
            "--uavs",
            str(len(UAVS)),
            "--base-port",
            str(self.base),
            "--speedup",
            str(SPEEDUP),
            "--spacing",
            "8",
            "--type",
            str(root / "quad-test.json"),
            "--autopilot",
            autopilot,
            env=self.env,
        )
        self.sim.wait_for(rf"uav{len(UAVS)} system_id={len(UAVS)}", 30)
        self.agents = {}
        self.generation = 0
        for i, u in enumerate(UAVS, 1):
            self.start_agent(u, i)
        for u in UAVS:
            self.agents[u].wait_for(rf"couav agent {u} connected", 60)

    def start_agent(self, uav: str, index: int | None = None):
        index = index or UAVS.index(uav) + 1
        self.generation += 1
        rec = self.root / "rec" / f"{uav}-{self.generation}"
        self.agents[uav] = self.sup.couav(
            f"agent-{uav}-{self.generation}",
            "agent",
            "--id",
            uav,
            "--autopilot",
            f"udpin://127.0.0.1:{self.base + index}",
            "--connect-timeout",
            "30",
            "--record",
            str(rec),
            "--status-rate",
            "20",
            env=self.env,
        )
        self.agents[uav].rec_dir = rec
        return self.agents[uav]

    def fleet(self) -> couav.Fleet:
        return couav.Fleet(BusConfig.local(self.rendezvous), name="test")

    def close(self) -> None:
        self.sup.stop_all()

    def reset(self) -> None:
        """Back to every agent alive and every UAV on the ground, disarmed, after whatever the
        last test did (wherever it landed them)."""
        for u in UAVS:
            if not self.agents[u].alive():
                self.start_agent(u).wait_for(rf"couav agent {u} connected", 60)

        async def go():
            async with self.fleet() as fleet:
                await fleet.wait_for_uavs(UAVS, timeout=30)
                up = [u for u, s in fleet.statuses().items() if s.in_air]
                if up:
                    res = await fleet.fan_out(
                        up, lambda u: fleet.command_one(u, "land", {}, wait="done", timeout=90)
                    )
                    assert all(r.ok for r in res.values()), res
                await _settled(fleet)

        run(go())


@pytest.fixture(scope="module", params=AUTOPILOTS)
def autopilot(request) -> str:
    """The simulator's personality (``couav sim --autopilot``)."""
    return request.param


@pytest.fixture(scope="module")
def shared_world(tmp_path_factory, autopilot):
    w = World(tmp_path_factory.mktemp(f"fleet-{autopilot}"), autopilot)
    try:
        yield w
    finally:
        w.close()


@pytest.fixture
def world(request, tmp_path_factory, autopilot):
    """The module's simulator and agents for this autopilot, reset (every agent alive, every UAV
    landed and disarmed, wherever the last test left it: the simulated autopilot flies its GPS
    estimate, as the agent sees it, so a long session does not drift apart). A test marked
    ``own_world`` gets a fresh one of its own: the cooperation-service tests start from the home
    grid."""
    if request.node.get_closest_marker("own_world") is None:
        w = request.getfixturevalue("shared_world")
        w.reset()
        yield w
        return
    w = World(tmp_path_factory.mktemp("fleet"), autopilot)
    try:
        yield w
    finally:
        w.close()


def run(coro):
    return asyncio.run(coro)


def sync_task(
    legs: dict[str, list[float]], policy: str = "abort", name: str = "sync3"
) -> couav.swarm.task.Task:
    """Each UAV: takeoff (sync), then one east leg per step (sync), then land. Legs differ in
    length, so the barriers really make the fast ones wait."""
    acts = []
    for u, lengths in legs.items():
        acts.append(
            {"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": 8 + 2 * UAVS.index(u)}
        )
        for k, east in enumerate(lengths, 1):
            acts.append(
                {
                    "kind": "goby",
                    "uav": u,
                    "step": k,
                    "sync": True,
                    "north": 0.0,
                    "east": east,
                    "speed": 5,
                }
            )
        acts.append({"kind": "land", "uav": u, "step": len(lengths) + 1, "sync": False})
    return check_task({"name": name, "policy": policy, "actions": acts})


def events_of(agent) -> list[dict]:
    out = []
    for f in sorted(Path(agent.rec_dir).glob("*.events.jsonl")):
        out += [json.loads(line) for line in f.read_text().splitlines() if line.strip()]
    return out


def records_of(agent):
    from couav.records import read_record

    return [read_record(p) for p in sorted(Path(agent.rec_dir).glob("*.csv"))]


# ---- cooperation services (first: the UAVs are still on their home grid) -------------------------


class Track:
    """Every status seen, for separation and connectivity checks over a whole flight."""

    def __init__(self, fleet) -> None:
        self.fleet = fleet
        self.samples: list[dict[str, np.ndarray]] = []
        fleet.on_status(
            lambda st: self.samples.append(
                {u: p for u in fleet.uavs if (p := fleet.position(u)) is not None}
            )
        )

    def min_distance(self, a: str, b: str) -> float:
        return min(float(np.linalg.norm(s[a] - s[b])) for s in self.samples if a in s and b in s)

    def min_distance_under_way(self, a: str, b: str, moved: float = 3.0) -> float:
        """The pair's closest approach once either has left where it was first seen by ``moved`` m
        (horizontally): what a collision service controls. On the home grid they start 8 m apart,
        which the simulated GPS bias can make look like 6 m before anyone moves."""
        first = next(s for s in self.samples if a in s and b in s)
        return min(
            float(np.linalg.norm(s[a] - s[b]))
            for s in self.samples
            if a in s
            and b in s
            and max(np.linalg.norm((s[u] - first[u])[:2]) for u in (a, b)) > moved
        )


async def _settled(fleet, uavs=UAVS, timeout: float = 40.0) -> None:
    """Wait until the UAVs are alive, on the ground and disarmed. (A takeoff sent while the
    autopilot is about to auto-disarm after a landing can be refused: wait that out.)"""
    await fleet.wait_for_uavs(uavs, timeout=timeout)
    await fleet.until(
        lambda: all(
            (s := fleet.statuses().get(u)) is not None and not s.in_air and not s.armed
            for u in uavs
        ),
        timeout,
        f"{', '.join(uavs)} landed and disarmed",
    )


async def _airborne(fleet, alts: dict[str, float]) -> None:
    res = await fleet.fan_out(
        alts, lambda u: fleet.command_one(u, "takeoff", {"alt": alts[u]}, wait="done", timeout=60)
    )
    assert all(r.ok for r in res.values()), res


async def _arrive(fleet, uav: str, target, tol: float = 2.0, timeout: float = 60.0) -> None:
    await fleet.until(
        lambda: (
            (p := fleet.position(uav)) is not None
            and np.linalg.norm(p[:2] - np.asarray(target)[:2]) < tol
            and uav not in fleet.legs
        ),
        timeout,
        f"{uav} at {target}",
    )


@px4_only
@home_grid
def test_a_move_that_would_break_connectivity_is_held_until_it_would_not(world):
    from couav.swarm.services.connectivity import LinkLimits, is_connected, link_graph
    from couav.swarm.services.runner import ConnectivityConfig, CooperationServices

    comm = 30.0

    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet)
            await _airborne(fleet, {"uav1": 8.0, "uav2": 12.0, "uav3": 16.0})
            base = {u: fleet.position(u) for u in UAVS}
            track = Track(fleet)
            cfg = ConnectivityConfig(comm_range=comm, horizon_s=12.0, ping_period_s=0.5)
            async with CooperationServices(fleet, connectivity=cfg) as svc:
                far = base["uav2"][:2] + np.array([0.0, 45.0])
                await fleet.goto_enu("uav2", *far, alt=12.0, speed=5.0)
                await fleet.until(
                    lambda: any(e.kind == "connectivity_hold" for e in svc.events), 10, "a hold"
                )
                await asyncio.sleep(1.5)
                moved = float(np.linalg.norm(fleet.position("uav2")[:2] - base["uav2"][:2]))
                assert moved < comm / 2, (
                    moved,
                    [(e.uav_id, e.kind, e.message) for e in svc.events],
                )  # held near where it started
                # uav1 and uav3 follow north: now uav2's move keeps everyone connected
                for u in ("uav1", "uav3"):
                    await fleet.goto_enu(
                        u,
                        *(base[u][:2] + np.array([0.0, 30.0])),
                        alt=fleet.position(u)[2],
                        speed=5.0,
                    )
                await _arrive(fleet, "uav2", far, timeout=90)
                await _arrive(fleet, "uav1", base["uav1"][:2] + np.array([0.0, 30.0]))
            await fleet.command(list(UAVS), "land", wait="done", timeout=60)
            return track, svc.events, svc.quality

    track, events, quality = run(go())
    kinds = [(e.uav_id, e.kind) for e in events]
    assert ("uav2", "connectivity_hold") in kinds and ("uav2", "connectivity_clear") in kinds
    assert ("gs", "uav1") in quality and quality[
        ("gs", "uav1")
    ].loss == 0.0  # links measured by ping
    limits = LinkLimits(comm)
    broken = [s for s in track.samples if len(s) == 3 and not is_connected(link_graph(s, limits))]
    assert not broken, f"{len(broken)} of {len(track.samples)} samples disconnected"


@px4_only
@home_grid
def test_a_planned_move_inside_a_task_that_would_break_connectivity_is_held_until_it_would_not(
    world,
):
    """Step 1 of a task sends uav2 60 m north at 5 m/s while uav1 and uav3 follow 30 m at 1.5 m/s:
    flown as planned, uav2 would leave the 30 m range of both. The service pauses uav2's task
    (the task stays alive) and resumes it once the others have come far enough; the task completes
    and the link graph never comes apart."""
    from couav.swarm.services.connectivity import LinkLimits, is_connected, link_graph
    from couav.swarm.services.runner import ConnectivityConfig, CooperationServices

    comm = 30.0
    north = {"uav1": (30.0, 1.5), "uav2": (60.0, 5.0), "uav3": (30.0, 1.5)}
    acts = []
    for u, (n, speed) in north.items():
        acts += [
            {"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": 8 + 4 * UAVS.index(u)},
            {
                "kind": "goto",
                "uav": u,
                "step": 1,
                "sync": True,
                "north": n,
                "east": 0.0,
                "alt": 8 + 4 * UAVS.index(u),
                "speed": speed,
            },
            {"kind": "land", "uav": u, "step": 2, "sync": False},
        ]
    task = check_task({"name": "reach", "policy": "abort", "actions": acts})

    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet)
            track = Track(fleet)
            cfg = ConnectivityConfig(comm_range=comm, horizon_s=12.0, ping_period_s=0.0)
            async with CooperationServices(fleet, connectivity=cfg) as svc:
                report = await fleet.run(task, timeout=180)
            return report, track, svc.events

    report, track, events = run(go())
    said = [(e.uav_id, e.kind, e.message) for e in events]
    assert report.completed, (report.summary(), said)
    kinds = [(e.uav_id, e.kind) for e in events]
    assert ("uav2", "connectivity_hold") in kinds and ("uav2", "connectivity_clear") in kinds, said
    hold = next(e for e in events if e.kind == "connectivity_hold")
    assert hold.data["task"] == report.task_id and "paused" in hold.message
    agent = [(e["kind"], e["data"]) for e in events_of(world.agents["uav2"])]
    assert any(k == "task_paused" and d["by"] == "connectivity" for k, d in agent)
    assert any(k == "task_resumed" for k, _ in agent) and not any(
        k == "task_failed" for k, _ in agent
    )
    # it did reach its target 60 m north, after the pause
    assert (
        max(s["uav2"][1] for s in track.samples if "uav2" in s) - track.samples[0]["uav2"][1] > 55.0
    )
    limits = LinkLimits(comm)
    broken = [s for s in track.samples if len(s) == 3 and not is_connected(link_graph(s, limits))]
    assert not broken, f"{len(broken)} of {len(track.samples)} samples disconnected"


@px4_only
@home_grid
def test_a_service_pause_that_the_barrier_would_keep_for_ever_is_lifted_with_an_event(world):
    """Step 1: uav2 flies 60 m north while uav1 and uav3 only hover a moment. The connectivity
    service pauses uav2 (it would leave the 30 m range); uav1 and uav3 reach barrier 1 and wait for
    uav2, which waits for them to come closer: nothing would ever move. The service sees every other
    member waiting at the barrier, lifts the pause with an event, and the task completes."""
    from couav.swarm.services.runner import ConnectivityConfig, CooperationServices

    acts = []
    for u in UAVS:
        alt = 8 + 4 * UAVS.index(u)
        step1 = (
            {
                "kind": "goto",
                "uav": u,
                "step": 1,
                "sync": True,
                "north": 60.0,
                "east": 0.0,
                "alt": alt,
                "speed": 5,
            }
            if u == "uav2"
            else {"kind": "hold", "uav": u, "step": 1, "sync": True, "hold_s": 1.0}
        )
        acts += [
            {"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": alt},
            step1,
            {"kind": "land", "uav": u, "step": 2, "sync": False},
        ]
    task = check_task({"name": "stall", "policy": "abort", "actions": acts})

    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet)
            cfg = ConnectivityConfig(comm_range=30.0, horizon_s=12.0, ping_period_s=0.0)
            heard = []  # the services' events as any application hears them: on couav/<id>/event
            stop = fleet.on_event(
                lambda ev: heard.append(ev) if ev.data.get("source") == "services" else None
            )
            stream = fleet.event_stream()

            async def first_lift():
                async for ev in stream:
                    if ev.kind == "pause_lifted":
                        return ev

            lift = asyncio.ensure_future(first_lift())
            async with CooperationServices(fleet, connectivity=cfg) as svc:
                report = await fleet.run(task, timeout=150)
            streamed = await asyncio.wait_for(lift, 10)
            stop()
            assert streamed.id == "uav2" and streamed.data["source"] == "services"
            assert {e.kind for e in heard} >= {"connectivity_hold", "pause_lifted"}
            return report, svc.events

    report, events = run(go())
    said = [(e.uav_id, e.kind, e.message) for e in events]
    assert report.completed, (report.summary(), said)
    kinds = [(e.uav_id, e.kind) for e in events]
    assert ("uav2", "connectivity_hold") in kinds, said
    lifted = [e for e in events if e.kind == "pause_lifted"]
    assert lifted and lifted[0].uav_id == "uav2" and lifted[0].data["cause"] == "deadlock", said
    assert lifted[0].data["step"] == 1 and lifted[0].data["task"] == report.task_id
    # it was lifted only once both others waited at barrier 1 (from their own records)
    waits = [
        e["t"]
        for u in ("uav1", "uav3")
        for e in events_of(world.agents[u])
        if e["kind"] == "step_arrived"
        and e["data"].get("task") == report.task_id
        and e["data"]["step"] == 1
    ]
    assert len(waits) == 2 and lifted[0].t >= max(waits)
    # and not paused again for that step: one hold, one lift
    assert kinds.count(("uav2", "connectivity_hold")) == 1


@px4_only
@home_grid
def test_crossing_paths_never_come_closer_than_the_minimum_separation(world):
    from couav.swarm.services.collision import separation_along
    from couav.swarm.services.runner import CollisionConfig, CooperationServices
    from couav.swarm.services.state import Leg, UAVState

    min_sep = 6.0

    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet)
            await _airborne(fleet, {"uav2": 10.0, "uav3": 10.0})
            p1, p2 = fleet.position("uav2"), fleet.position("uav3")
            d = (p2 - p1)[:2] / np.linalg.norm((p2 - p1)[:2])
            perp = np.array([-d[1], d[0]])
            # they swap sides: the tracks cross half way, 35 m (7 s) ahead: the yielder needs about
            # 13 m to brake from 5 m/s at the vehicle's 1 m/s² (plus the latency of a loaded
            # machine)
            # the ends are 23 m apart: a yielder resumes only with min_sep + resume_margin to spare,
            # which ends 8 m apart (6 m through the simulated GPS bias) would not leave it. uav2 and
            # uav3 are diagonal on the home grid (11.3 m): the one that goes first passes the
            # other's start about 11 m away, not 7.8 m (uav1-uav2, 8 m), which the GPS bias brought
            # to 5.5 m
            t1, t2 = p2[:2] + 70 * perp + 6 * d, p1[:2] + 70 * perp - 6 * d
            # Without the service this is a collision course: the commanded straight paths, flown at
            # the commanded speed from where each UAV is now, pass closer than the minimum. (From
            # the commands, not from what the service sees after them: it may already hold the
            # yielder.)
            planned = [
                UAVState(u, p, np.zeros(3), Leg(p, np.r_[t, p[2]], 5.0))
                for u, p, t in (("uav2", p1, t1), ("uav3", p2, t2))
            ]
            t_cpa, d_cpa = separation_along(*planned, horizon=60.0)
            assert d_cpa < min_sep / 2 and t_cpa > 3.0, (t_cpa, d_cpa)
            track = Track(fleet)
            async with CooperationServices(
                fleet, collision=CollisionConfig(min_sep=min_sep, horizon_s=10.0)
            ) as svc:
                await fleet.goto_enu("uav2", *t1, alt=10.0, speed=5.0)
                await fleet.goto_enu("uav3", *t2, alt=10.0, speed=5.0)
                await _arrive(fleet, "uav2", t1)
                await _arrive(fleet, "uav3", t2)
            await fleet.command(["uav2", "uav3"], "land", wait="done", timeout=60)
            return track, svc.events

    track, events = run(go())
    kinds = [(e.uav_id, e.kind) for e in events]
    assert ("uav3", "collision_hold") in kinds and (
        "uav3",
        "collision_clear",
    ) in kinds  # the fixed rule: uav3 yields
    assert ("uav2", "collision_hold") not in kinds
    assert track.min_distance_under_way("uav2", "uav3") >= min_sep, (
        track.min_distance_under_way("uav2", "uav3"),
        [(e.t, e.uav_id, e.kind, e.message) for e in events],
    )


@px4_only
@home_grid
def test_a_crossing_inside_a_task_keeps_the_minimum_separation_by_pausing_the_yielder(world):
    """The collision service acts on UAVs flying a task: it pauses the yielder's task (which stays
    alive, so its barrier waits for it) and resumes it when clear; the task still completes."""
    from couav.swarm.services.runner import CollisionConfig, CooperationServices

    min_sep = 6.0

    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet)
            frame = fleet.frame
            homes = {
                u: np.array(frame.to_enu(st.home_lat, st.home_lon, st.home_alt))
                for u in ("uav2", "uav3")
                if (st := fleet.status(u)) is not None
            }
            d = (homes["uav3"] - homes["uav2"])[:2] / np.linalg.norm(
                (homes["uav3"] - homes["uav2"])[:2]
            )
            perp = np.array([-d[1], d[0]])
            # they swap sides on the way out: the tracks cross half way, 35 m ahead (see the test
            # above); the ends are 23 m apart, so the one that waits is not kept waiting by the
            # other hovering there
            ends = {
                "uav2": homes["uav3"][:2] + 70 * perp + 6 * d,
                "uav3": homes["uav2"][:2] + 70 * perp - 6 * d,
            }
            acts = []
            for u in ("uav2", "uav3"):
                e, n = (
                    ends[u] - homes[u][:2]
                )  # a task's north/east are metres from the UAV's own home
                acts += [
                    {"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": 10},
                    {
                        "kind": "goto",
                        "uav": u,
                        "step": 1,
                        "sync": True,
                        "north": float(n),
                        "east": float(e),
                        "alt": 10,
                        "speed": 5,
                    },
                    {"kind": "land", "uav": u, "step": 2, "sync": False},
                ]
            task = check_task({"name": "cross", "policy": "abort", "actions": acts})
            track = Track(fleet)
            async with CooperationServices(
                fleet, collision=CollisionConfig(min_sep=min_sep, horizon_s=10.0)
            ) as svc:
                report = await fleet.run(task, timeout=120)
            return report, track, svc.events

    report, track, events = run(go())
    kinds = [(e.uav_id, e.kind) for e in events]
    assert report.completed, (report.summary(), [(e.uav_id, e.kind, e.message) for e in events])
    assert ("uav3", "collision_hold") in kinds and ("uav3", "collision_clear") in kinds, kinds
    assert ("uav2", "collision_hold") not in kinds
    hold = next(e for e in events if e.kind == "collision_hold")
    assert hold.data["task"] == report.task_id and "paused" in hold.message
    agent = [(e["kind"], e["data"]) for e in events_of(world.agents["uav3"])]
    paused = [d for k, d in agent if k == "task_paused"]
    assert paused and paused[0]["by"] == "collision" and paused[0]["task"] == report.task_id
    assert any(k == "task_resumed" for k, _ in agent)
    assert not any(k == "task_failed" for k, _ in agent)  # paused, never pre-empted
    assert track.min_distance_under_way("uav2", "uav3") >= min_sep, track.min_distance_under_way(
        "uav2", "uav3"
    )


@px4_only
@home_grid
def test_a_uav_pushed_off_its_path_is_brought_back(world):
    from couav.swarm.services.runner import CooperationServices, DivergenceConfig
    from couav.transport import keys
    from couav.transport.schemas import Command

    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet)
            await _airborne(fleet, {"uav3": 12.0})
            start = fleet.position("uav3")
            target = start[:2] + np.array([0.0, 50.0])
            async with CooperationServices(
                fleet, divergence=DivergenceConfig(threshold=3.0, settle_s=1.5)
            ) as svc:
                await fleet.goto_enu("uav3", *target, alt=12.0, speed=5.0)
                await fleet.until(
                    lambda: fleet.position("uav3")[1] - start[1] > 15, 30, "uav3 under way"
                )
                # the gust: something outside the fleet's plan shoves uav3 15 m east (it pre-empts
                # the goto)
                fleet.bus.put(
                    keys.cmd("uav3"),
                    Command(
                        cmd_id="gust-1",
                        action=parse_action("goby", {"north": 0.0, "east": 15.0}),
                        priority="high",
                        seq=1,
                        t=time.time(),
                        sender="wind",
                    ),
                )
                await fleet.until(
                    lambda: any(e.kind == "divergence_reissue" for e in svc.events),
                    30,
                    "a re-issue",
                )
                await _arrive(fleet, "uav3", target, tol=1.5)
            await fleet.command_one("uav3", "land", wait="done", timeout=60)
            return svc.events

    events = run(go())
    assert [e.kind for e in events].count("divergence_reissue") >= 1


def _fly_task(world, task, uavs: list[str], timeout: float = 300.0):
    """Fly ``task`` on the settled ``uavs`` to its end; its report."""

    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet, uavs)
            return await fleet.run(task, timeout=timeout)

    return run(go())


def _sim_udp_ports(pid: int) -> list[int]:
    """The UDP ports the simulator process has bound (one per vehicle), from /proc."""
    import os

    inodes = []
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.append(link[8:-1])
    ports = {}
    for line in Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        ports[f[9]] = int(f[1].split(":")[1], 16)
    return [ports[i] for i in inodes if i in ports]


def _redirect_behind_the_agents_back(world, system_id: int, lat: float, lon: float) -> None:
    """What a second ground station (or a pilot's stick) does: a MAVLink DO_REPOSITION straight to
    the vehicle, which flies there and holds; its agent is not told and still waits for its
    target."""
    import socket

    from pymavlink.dialects.v20 import common as C

    mav = C.MAVLink(None, srcSystem=200, srcComponent=190)
    msg = mav.command_int_encode(
        system_id,
        1,
        C.MAV_FRAME_GLOBAL_INT,
        C.MAV_CMD_DO_REPOSITION,
        0,
        0,
        -1.0,
        0,
        0,
        float("nan"),
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        float("nan"),
    )
    data = msg.pack(mav)
    ports = _sim_udp_ports(world.sim.pid)
    assert ports, "no UDP socket of the simulator found"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for port in ports:  # only the vehicle with that system id acts on it
            sock.sendto(data, ("127.0.0.1", port))


@px4_only
@home_grid
def test_a_uav_pushed_off_its_path_inside_a_task_is_brought_back(world):
    """Mid-leg, uav3's autopilot is sent 15 m east behind its agent's back and holds there: the task
    would wait for ever. The divergence service sees it off its planned leg and not on its way,
    re-issues the task's current target (a pause and resume: the task stays alive), and the task
    completes with uav3 at its target."""
    from couav.swarm.services.runner import CooperationServices, DivergenceConfig

    acts = [
        {"kind": "takeoff", "uav": "uav3", "step": 0, "sync": True, "alt": 12},
        {
            "kind": "goto",
            "uav": "uav3",
            "step": 1,
            "sync": True,
            "north": 50.0,
            "east": 0.0,
            "alt": 12,
            "speed": 5,
        },
        {"kind": "land", "uav": "uav3", "step": 2, "sync": False},
    ]
    task = check_task({"name": "pushed", "policy": "abort", "actions": acts})

    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet, ["uav3"])
            frame = fleet.frame
            st = fleet.status("uav3")
            home = np.array(frame.to_enu(st.home_lat, st.home_lon, st.home_alt))
            track = Track(fleet)
            async with CooperationServices(
                fleet, divergence=DivergenceConfig(threshold=3.0, settle_s=1.5)
            ) as svc:
                run_ = asyncio.ensure_future(fleet.run(task, timeout=150))

                def under_way() -> bool:
                    if run_.done():
                        raise AssertionError(run_.result().summary())
                    s, p = fleet.status("uav3"), fleet.position("uav3")
                    return s is not None and s.step == 1 and p is not None and p[1] - home[1] > 15

                await fleet.until(under_way, 60, "uav3 under way in step 1")
                st = fleet.status(
                    "uav3"
                )  # where its agent flies it (from its own home, in its own estimate)
                target = np.array(frame.to_enu(st.target_lat, st.target_lon, st.target_alt))[:2]
                p = fleet.position("uav3")
                lat, lon, _ = frame.to_geodetic(float(p[0]) + 15.0, float(p[1]), 0.0)
                _redirect_behind_the_agents_back(world, 3, float(lat), float(lon))
                await fleet.until(
                    lambda: any(e.kind == "divergence_reissue" for e in svc.events),
                    20,
                    "a re-issue",
                )
                report = await run_
            return report, track, svc.events, target

    report, track, events, target = run(go())
    said = [(e.uav_id, e.kind, e.message) for e in events]
    assert report.completed, (report.summary(), said)
    reissues = [e for e in events if e.kind == "divergence_reissue"]
    assert reissues and reissues[0].data["task"] == report.task_id, said
    agent = [(e["kind"], e["data"]) for e in events_of(world.agents["uav3"])]
    assert any(k == "task_paused" and d["by"] == "divergence" for k, d in agent)
    assert not any(k == "task_failed" for k, _ in agent)
    # it went out of its way (off its leg by more than the threshold), and then reached its target
    # (the agent calls a goto done within 1 m of it; where it lands drifts further, with the GPS
    # bias)
    assert reissues[0].data["deviation"] > 3.0
    assert min(np.linalg.norm(s["uav3"][:2] - target) for s in track.samples if "uav3" in s) < 2.0


def test_three_uavs_fly_a_synchronised_task_and_nobody_starts_a_step_early(world):
    legs = {"uav1": [30.0, 5.0], "uav2": [5.0, 30.0], "uav3": [15.0, 15.0]}
    task = sync_task(legs)

    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet)
            seen = []
            report = await fleet.run(
                task, timeout=240, on_progress=lambda p: seen.append((p.uav_id, p.steps_done))
            )
            return report, seen

    report, seen = run(go())
    assert report.completed, report.summary()
    assert all(p.steps_done == 4 for p in report.uavs.values())
    assert {u for u, _ in seen} == set(UAVS)

    # From the agents' own records. Events carry the wall clock (one clock for every process
    # here, exact at the moment of the event) and the vehicle clock of the last telemetry sample.
    arrived: dict[int, dict[str, float]] = {}
    released: dict[int, dict[str, float]] = {}
    arrived_vt: dict[int, dict[str, float]] = {}
    for u in UAVS:
        for e in events_of(world.agents[u]):
            if e["data"].get("task") == report.task_id and e["kind"] in (
                "step_arrived",
                "step_released",
            ):
                (arrived if e["kind"] == "step_arrived" else released).setdefault(
                    e["data"]["step"], {}
                )[u] = e["t"]
                if e["kind"] == "step_arrived":
                    arrived_vt.setdefault(e["data"]["step"], {})[u] = e["vt"]
    assert sorted(arrived) == [0, 1, 2]
    for k in arrived:
        assert set(arrived[k]) == set(UAVS) == set(released[k])
        last = max(arrived[k].values())
        assert min(released[k].values()) >= last, f"step {k}: released before the last arrival"
    # ...and the commanded target of each UAV stays the step's until the last UAV has arrived.
    for u in UAVS:
        rec = records_of(world.agents[u])[-1]
        t0 = rec.meta.extra["vehicle_time_t0_s"]
        vt = rec.t + t0
        tx = rec["tx"]
        for k in (0, 1):  # steps 1 and 2 are legs east; a new leg means a new commanded east
            mine, last = arrived_vt[k][u], max(arrived_vt[k].values())
            window = (vt >= mine) & (vt < last)
            if window.sum() >= 2:
                xs = tx[window]
                assert (abs(xs - xs[0]) < 0.5).all(), (
                    f"{u} got a new target in step {k + 1} before everyone finished step {k}"
                )
    # the fast ones waited: uav2 finished leg 1 (5 m) well before uav1 (30 m)
    assert arrived_vt[1]["uav1"] - arrived_vt[1]["uav2"] > 2.0


def test_the_legacy_multiple_drones_file_flies(world, shared_dir):
    doc = json.loads((shared_dir / "data" / "couav-tasks" / "multiple-drones.json").read_text())
    task = check_task(
        legacy_to_document(doc, cid_map={1: "uav1", 2: "uav2"}, name="multiple-drones")
    )
    report = _fly_task(world, task, ["uav1", "uav2"])
    assert report.completed, report.summary()
    assert report.uavs["uav1"].steps_done == report.uavs["uav1"].steps_total


def test_the_legacy_psa_file_converted_with_repairs_flies_to_the_end(world, shared_dir):
    """PSA.json needs ``--renumber-steps --finish land`` to validate; then it flies (15 steps
    each)."""
    doc = json.loads((shared_dir / "data" / "couav-tasks" / "PSA.json").read_text())
    task = check_task(
        legacy_to_document(
            doc, cid_map={1: "uav1", 2: "uav2"}, name="PSA", renumber_steps=True, finish="land"
        )
    )
    report = _fly_task(world, task, ["uav1", "uav2"])
    assert report.completed, report.summary()
    assert all(p.steps_done == p.steps_total == 15 for p in report.uavs.values()), report.summary()


def test_fleet_api_status_commands_ping_sync_msg_and_errors(world):
    async def go():
        async with world.fleet() as fleet:
            await fleet.wait_for_uavs(UAVS, timeout=30)
            st = fleet.status("uav1")
            assert st is not None and st.id == "uav1"
            got = []
            stop = fleet.on_status(got.append)
            stream = fleet.status_stream()
            first = await asyncio.wait_for(stream.__anext__(), 5)
            assert first.id in UAVS
            await stream.aclose()
            stop()
            assert got
            rtt = await fleet.ping("uav2")
            assert 0 < rtt < 1.0
            pings = await fleet.ping_many("all")
            assert set(pings) == set(UAVS) and all(p.ok for p in pings.values())
            reply = await fleet.send_sync_msg("uav3", {"hello": 1})
            assert reply == {"hello": 1}  # the default agent handler echoes
            seen = []
            await fleet.send_sync_msg("uav3", {"x": [1, 2]}, callback=seen.append)
            assert seen == [{"x": [1, 2]}]
            with pytest.raises(UnknownUAV):
                await fleet.command("nobody", "hold")
            with pytest.raises(UnknownUAV):
                await fleet.ping("uav9")
            # a set of UAVs at once; each answers for itself
            res = await fleet.command(["uav1", "uav2"], "set_speed", {"speed": 4.0})
            assert set(res) == {"uav1", "uav2"} and all(
                r.ok and r.value.state == "accepted" for r in res.values()
            )
            # a malformed command never leaves the application (lat without lon: typed, checked)
            with pytest.raises(ValidationError, match="lon: is missing"):
                await fleet.command("uav1", "goto", {"lat": 47.0})
            # one the agent's own rules refuse comes back refused, with its reason (nothing moves)
            res = await fleet.goto("uav1", lat=47.0, lon=8.0, speed=50.0)
            assert not res["uav1"].ok and isinstance(res["uav1"].error, CommandRejected)
            assert "50 m/s is outside (0, 20]" in str(res["uav1"].error)

    run(go())


def _couav(world, *args, timeout=120):
    import os
    import subprocess
    import sys

    env = dict(os.environ, **world.env)
    return subprocess.run(
        [sys.executable, "-m", "couav.cli.main", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def test_command_line_fleet_status_cmd_and_task_run(world, tmp_path):
    st = _couav(world, "fleet", "status", "--wait", "3")
    assert st.returncode == 0, st.stderr
    lines = st.stdout.splitlines()
    assert lines[0].split()[:3] == ["id", "mode", "armed"]
    assert sorted(line.split()[0] for line in lines[1:]) == list(UAVS)

    ack = _couav(world, "cmd", "uav2", "set_speed", "speed=5")
    assert ack.returncode == 0 and ack.stdout.strip() == "uav2: accepted", (ack.stdout, ack.stderr)
    malformed = _couav(world, "cmd", "all", "goto", "lat=47.0")  # refused before it is sent
    assert malformed.returncode == 1 and malformed.stdout == ""
    assert (
        malformed.stderr.strip()
        == "couav cmd: error: action.lon: is missing: lat and lon go together"
    )
    bad = _couav(world, "cmd", "all", "goto", "lat=47.0", "lon=8.0", "speed=50")  # agents refuse it
    assert bad.returncode == 1 and all(
        "CommandRejected" in line for line in bad.stdout.splitlines()
    )
    assert len(bad.stdout.splitlines()) == 3
    nobody = _couav(world, "cmd", "zulu", "hold")
    assert nobody.returncode == 1 and "no live agent 'zulu'" in nobody.stderr

    # a task with an error: refused with every problem, and nothing moves
    acts = [
        {"kind": "takeoff", "uav": "uav1", "step": 0, "sync": True, "alt": 5},
        {"kind": "goby", "uav": "uav1", "step": 1, "sync": False, "north": "ten", "east": 0},
        {"kind": "land", "uav": "uav1", "step": 2, "sync": False},
    ]
    bad_task = tmp_path / "bad.json"
    bad_task.write_text(json.dumps({"actions": acts}))
    r = _couav(world, "task", "run", str(bad_task), "--no-progress")
    assert r.returncode == 1 and "actions[1].north" in r.stderr
    assert all(not s.in_air for s in _statuses(world).values())

    # the three UAVs each fly a timed trajectory (from their own homes, all starting together
    # after the take-off's barrier): through the command line, as any task
    path = [[0, 0, 0], [4, 2, 0], [8, 8, 0], [12, 14, 0], [16, 16, 0], [20, 16, 4], [24, 16, 6]]
    acts = []
    for u in UAVS:
        acts += [
            {"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": 5},
            {"kind": "trajectory", "uav": u, "step": 1, "sync": False, "alt": 5, "points": path},
            {"kind": "land", "uav": u, "step": 1, "sync": False},
        ]
    _statuses(world)  # (waits until every UAV is on the ground and disarmed)
    good = tmp_path / "good.yaml"
    good.write_text(json.dumps({"name": "cli-run", "actions": acts}))
    r = _couav(world, "task", "run", str(good))
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert "completed" in r.stdout and all(f"{u}: done, 2/2 steps" in r.stdout for u in UAVS)
    assert "uav1" in r.stderr  # the progress bar
    for u in UAVS:
        flown = [e for e in events_of(world.agents[u]) if e["kind"] == "trajectory_flown"]
        assert flown and flown[-1]["data"]["duration_s"] == 24
        assert flown[-1]["data"]["timeline_error_s_max"] < 3.0


def _statuses(world):
    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet)
            return fleet.statuses()

    return run(go())


def _kill_mid_task(world, policy: str):
    legs = {"uav1": [10.0, 10.0, 10.0], "uav2": [10.0, 10.0, 10.0], "uav3": [10.0, 60.0, 10.0]}
    task = sync_task(legs, policy=policy, name=f"kill-{policy}")

    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet)
            run_ = asyncio.ensure_future(fleet.run(task, timeout=240))

            # kill uav3 while it flies its long second leg (the others wait at barrier 2)
            def in_step_2():
                if run_.done():  # the task ended before uav3 reached its long leg: say why
                    raise AssertionError(run_.result().summary())
                st = fleet.status("uav3")
                return st is not None and st.step == 2

            await fleet.until(in_step_2, 120, "uav3 in step 2")
            await asyncio.sleep(0.3)
            world.agents["uav3"].signal(signal.SIGKILL)
            report = await run_
            if policy == "abort":  # the report may come a status before their hold shows
                await fleet.until(
                    lambda: all(
                        (s := fleet.status(u)) is not None and s.activity == "hold"
                        for u in ("uav1", "uav2")
                    ),
                    10,
                    "uav1 and uav2 holding after the abort",
                )
            return report, {u: fleet.status(u) for u in ("uav1", "uav2")}

    return run(go())


def test_killing_an_agent_with_policy_abort_stops_everyone(world):
    report, statuses = _kill_mid_task(world, "abort")
    assert not report.completed
    assert report.uavs["uav3"].state == "lost"
    for u in ("uav1", "uav2"):
        p = report.uavs[u]
        assert p.state == "failed" and "uav3" in p.reason, report.summary()
        assert p.steps_done == 2  # they passed barriers 0 and 1, then held at 2
        assert statuses[u].in_air and statuses[u].activity == "hold"
    assert [n.index for n in report.not_visited if n.uav_id == "uav3"]  # its remaining legs


def test_killing_an_agent_with_policy_continue_lets_the_survivors_finish(world):
    report, statuses = _kill_mid_task(world, "continue")
    assert not report.completed  # the task as a whole was not: uav3's targets were not visited
    assert report.uavs["uav3"].state == "lost"
    for u in ("uav1", "uav2"):
        assert report.uavs[u].state == "done", report.summary()
    nv = [n for n in report.not_visited if n.uav_id == "uav3"]
    assert [n.kind for n in nv] == ["goby", "goby"]  # its second (interrupted) and third legs
    assert all(n.target is not None for n in nv)
