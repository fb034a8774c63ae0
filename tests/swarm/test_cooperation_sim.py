"""The agents protect their UAVs themselves: ``couav sim``, four ``couav agent`` processes and
commands (a Fleet that only sends commands, as ``couav cmd`` does, and ``couav cmd`` itself); no
application-side service, no ground station logic.

Separations are measured on the simulator's TRUE positions (``couav sim --record``: one
``uavN.truth.csv`` per vehicle, on the simulator's clock, which is the vehicles' boot clock),
never on what the agents saw: GPS puts every reported position a metre or two off, and the
agents must keep ``min_sep`` through that. One simulator and one set of agents serve every test
of the module (in order: the UAVs fly on from where the previous test left them). The world and
the encounters are ``bench/cooperation.py``'s, which flies the same scenarios with the services
off for comparison.
"""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bench.cooperation import (
    ALT,
    MIN_SEP,
    PARK,
    SCENARIOS,
    UAVS,
    World,
    closest,
    encounter,
    fly_all,
    vt_now,
)
from couav.swarm.validate import check_task

pytestmark = pytest.mark.slow

# make test flies the encounters, the couav cmd goto refused for connectivity and the task fence
# held at the fence (the list); make test-extended the rest, beyond the suite's budget: the
# hovering UAV stepping aside (14 s) and the pushed one brought back (6 s), which passed in every
# run since 00:15 UTC 2026-12-21, the planned move paced for connectivity and the re-plan of a lost
# member (~35 s each; both pass since 03:00 UTC 2026-12-21, after the pace and the re-plan fixes)
EXTENDED = pytest.mark.extended

SPEEDUP = 5.0


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    w = World(tmp_path_factory.mktemp("coop"), SPEEDUP)
    try:
        asyncio.run(w.take_off())
        yield w
    finally:
        w.close()


@pytest.mark.parametrize("name", SCENARIOS)
def test_encounters_keep_the_minimum_separation_and_everyone_reaches_its_target(world, name):
    starts, targets, speeds = SCENARIOS[name]

    async def go():
        async with world.fleet() as fleet:
            events: list = []
            fleet.on_event(lambda ev: events.append(ev))
            vt0, vt1 = await encounter(fleet, starts, targets, events, speeds)
            ends = {u: fleet.position(u) for u in targets}
            return vt0, vt1, events, ends

    vt0, vt1, events, ends = asyncio.run(go())
    d, pair = closest(world.truth_between(vt0, vt1, list(starts)))
    said = [(e.id, e.kind, e.message) for e in events if e.kind.startswith("collision")]
    assert d >= MIN_SEP, (name, d, pair, said)
    assert any(k == "collision_avoid" for _, k, _ in said), said  # a real conflict, resolved
    assert not any(k == "collision_hold" for _, k, _ in said), said  # by sidestepping: no stall
    for u, p in ends.items():  # each was done (within 1 m, as its agent saw it); still near it
        assert np.linalg.norm(p[:2] - np.asarray(targets[u])) < 3.0, (u, p, targets[u])
    assert vt1 - vt0 < 45.0, (name, vt1 - vt0)  # vehicle seconds; ~15-25 s for these moves


@EXTENDED
def test_a_uav_hovering_on_anothers_path_steps_aside_and_both_end_where_they_belong(world):
    async def go():
        async with world.fleet() as fleet:
            events: list = []
            fleet.on_event(lambda ev: events.append(ev))
            starts = {"uav1": (-30, 30), "uav2": (0, 30)}
            vt0, vt1 = await encounter(fleet, starts, {"uav1": (30, 30)}, events)
            await asyncio.sleep(3.0)  # uav2 comes back to where it hovers
            return vt0, vt1, events, fleet.position("uav2")

    vt0, vt1, events, hover = asyncio.run(go())
    d, _ = closest(world.truth_between(vt0, vt1, ["uav1", "uav2"]))
    assert d >= MIN_SEP, d
    kinds = {(e.id, e.kind) for e in events}
    assert ("uav2", "collision_avoid") in kinds  # the hovering one steps aside too (reciprocal)
    assert np.linalg.norm(hover[:2] - np.array([0.0, 30.0])) < 2.0, hover


def _couav(world, *args, timeout=60):
    env = dict(os.environ, **world.env)
    return subprocess.run(
        [sys.executable, "-m", "couav.cli.main", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


async def _set_params(fleet, **params) -> None:
    from couav.transport import keys
    from couav.transport.schemas import ParamSet

    for u in UAVS:
        fleet.bus.put(keys.param(u), ParamSet(**params, t=time.time()))
    await asyncio.sleep(1.0)


def test_a_couav_cmd_goto_that_would_disconnect_the_fleet_is_refused_and_it_stays_connected(
    world,
):
    from couav.agent.services.connectivity import connected

    comm = 60.0

    async def go():
        await _park(world)
        async with world.fleet() as fleet:
            await fleet.wait_for_uavs(UAVS, timeout=10)
            await _set_params(fleet, comm_range_m=comm)
            try:
                # uav4 told to fly 150 m east of the others: out of everyone's range
                args = ("cmd", "uav4", "goto", "north=-40", "east=180", "--wait", "done")
                r = await asyncio.to_thread(_couav, world, *args)
                # a move that keeps it in range is flown
                ok = await fleet.goto_enu("uav4", 45.0, -40.0, alt=ALT, wait="done", timeout=30)
                return r, ok, {u: fleet.position(u) for u in UAVS}
            finally:
                await _set_params(fleet, comm_range_m=1e6)

    r, ok, pos = asyncio.run(go())
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "CommandRefused" in r.stdout and "refused: connectivity" in r.stdout, r.stdout
    assert "beyond the communication range 60 m" in r.stdout, r.stdout
    assert ok.state == "done", ok
    assert connected(np.array([p[:2] for p in pos.values()]), comm), pos


async def _park(world) -> None:
    """Every UAV in the air at its parking spot (one an earlier test left landed takes off)."""
    async with world.fleet() as fleet:
        await fleet.wait_for_uavs(UAVS, timeout=10)
        if not all(fleet.status(u).in_air for u in UAVS):
            res = await fleet.takeoff("all", alt=ALT, wait="done", timeout=90)
            assert all(r.ok for r in res.values()), res
        await fly_all(fleet, PARK)


@EXTENDED
def test_a_planned_move_inside_a_task_that_would_break_the_link_is_held_until_it_would_not(
    world,
):
    """The task gives the range (``comm_range_m``, 30 m): from their parking spots 20 m apart,
    uav2 is sent 45 m north at 5 m/s while uav1 and uav3 on either side follow 30 m at 1.5 m/s
    (where they end, uav2's target is 25 m from each). Flown as planned uav2 would leave the range
    of both some 22 m ahead of them; its agent paces it (held, it waited for them while they,
    seeing it stand, waited for it: the deadlock this test found), everyone arrives and the link
    graph never comes apart."""
    asyncio.run(_park(world))
    comm = 30.0
    moves = {"uav1": (30.0, 1.5), "uav2": (45.0, 5.0), "uav3": (30.0, 1.5)}

    async def go():
        async with world.fleet() as fleet:
            await fleet.wait_for_uavs(UAVS, timeout=10)
            frame = fleet.frame
            here = {u: fleet.position(u) for u in moves}
            acts = []
            for u, (north, speed) in moves.items():
                e, n = here[u][:2]
                acts += [
                    {"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": ALT},
                    {
                        "kind": "goto",
                        "uav": u,
                        "step": 1,
                        "sync": True,
                        "north": float(n + north),
                        "east": float(e),
                        "alt": ALT,
                        "speed": speed,
                    },
                    {"kind": "hold", "uav": u, "step": 2, "sync": False, "hold_s": 1.0},
                    {"kind": "land", "uav": u, "step": 2, "sync": False},
                ]
            o = frame.origin
            task = check_task(
                {
                    "name": "reach",
                    "origin": {"lat": o.lat, "lon": o.lon, "alt": o.alt},
                    "start": {
                        u: {"east": float(p[0]), "north": float(p[1])} for u, p in here.items()
                    },
                    "comm_range_m": comm,
                    "actions": acts,
                }
            )
            events: list = []
            fleet.on_event(lambda ev: events.append(ev))
            track: list = []
            fleet.on_status(lambda st: track.append({u: fleet.position(u) for u in moves}))
            vt0 = vt_now(fleet)
            report = await fleet.run(task, timeout=150)
            return report, events, track, vt0, vt_now(fleet)

    report, events, track, vt0, vt1 = asyncio.run(go())
    said = [
        (e.id, e.kind, e.message) for e in events if "connectivity" in e.kind or "task" in e.kind
    ]
    assert report.completed, (report.summary(), said)
    paces = [e for e in events if e.kind == "connectivity_pace"]
    assert paces and paces[0].id == "uav2" and paces[0].data["task"] == report.task_id, said
    # the ones it must keep in range never stand waiting for it (uav2 itself may be held for the
    # moment its step starts before theirs: they are not moving yet, no pace keeps the links)
    assert not any(e.kind == "connectivity_hold" and e.id != "uav2" for e in events), said
    assert any(e.kind == "connectivity_clear" and e.id == "uav2" for e in events), said
    from couav.agent.services.connectivity import connected

    apart = [
        s
        for s in track
        if all(p is not None for p in s.values())
        and not connected(np.array([p[:2] for p in s.values()]), comm)
    ]
    assert not apart, f"{len(apart)} of {len(track)} samples disconnected"
    # and it did fly its 45 m: from the truth, uav2's end is 45 m north of its start
    truth = world.truth_between(vt0, vt1, ["uav2"])["uav2"][1]
    assert truth[:, 1].max() - truth[0, 1] > 42.0


# ---- fence and divergence: the UAV pushed behind its agent's back --------------------------


def _sim_udp_ports(pid: int) -> list[int]:
    """The UDP ports the simulator process has bound (one per vehicle), from /proc."""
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


def push(world, system_id: int, lat: float, lon: float) -> None:
    """What a second ground station or a pilot's stick does: a MAVLink DO_REPOSITION straight to
    the vehicle, which flies there; its agent is not told."""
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


@EXTENDED
def test_a_uav_pushed_off_its_leg_is_brought_back_by_its_agent(world):
    asyncio.run(_park(world))

    async def go():
        async with world.fleet() as fleet:
            await fleet.wait_for_uavs(UAVS, timeout=10)
            events: list = []
            fleet.on_event(lambda ev: events.append(ev))
            start = fleet.position("uav3")
            target = start[:2] + np.array([0.0, 50.0])
            move = asyncio.ensure_future(
                fleet.goto_enu("uav3", *target, alt=ALT, speed=5.0, wait="done", timeout=60)
            )
            await fleet.until(lambda: fleet.position("uav3")[1] - start[1] > 15, 20, "under way")
            p = fleet.position("uav3")
            lat, lon, _ = fleet.frame.to_geodetic(float(p[0]) + 15.0, float(p[1]), 0.0)
            push(world, 3, float(lat), float(lon))
            ack = await move
            return ack, events, fleet.position("uav3"), target

    ack, events, end, target = asyncio.run(go())
    reissues = [e for e in events if e.kind == "divergence_reissue" and e.id == "uav3"]
    assert reissues and reissues[0].data["deviation_m"] > 3.0, [(e.kind, e.message) for e in events]
    assert ack.state == "done" and np.linalg.norm(end[:2] - target) < 1.5


def test_a_task_fence_breach_is_held_at_the_fence_and_the_task_goes_on(world):
    """A task with a geofence (sent with the task): uav4 flies a leg 5 m inside its east edge;
    mid-leg something pushes the vehicle east behind its agent's back. The agent holds it inside
    the fence (before it is 3 m off its leg, where divergence would bring it back), then (the
    fence action ``resume``) flies the task on: the task completes and no position the agent
    reported was outside the fence."""
    asyncio.run(_park(world))

    async def go():
        async with world.fleet() as fleet:
            await fleet.wait_for_uavs(UAVS, timeout=10)
            frame = fleet.frame
            o = frame.origin
            p = fleet.position("uav4")
            e, n = float(p[0]), float(p[1])
            fence = [[e - 15, n - 10], [e + 5, n - 10], [e + 5, n + 60], [e - 15, n + 60]]
            acts = [
                {"kind": "takeoff", "uav": "uav4", "step": 0, "sync": True, "alt": ALT},
                {
                    "kind": "goto",
                    "uav": "uav4",
                    "step": 1,
                    "sync": True,
                    "north": n + 50,
                    "east": e,
                    "alt": ALT,
                    "speed": 2,  # 25 vehicle s on the leg: the push lands mid-leg under load too
                },
                {"kind": "land", "uav": "uav4", "step": 2, "sync": False},
            ]  # (a task ends landed: the next test's _park takes off again)
            task = check_task(
                {
                    "name": "fenced",
                    "origin": {"lat": o.lat, "lon": o.lon, "alt": o.alt},
                    "start": {"uav4": {"east": e, "north": n}},
                    "geofence": {"polygon": fence, "max_alt": 30},
                    "actions": acts,
                }
            )
            events: list = []
            fleet.on_event(lambda ev: events.append(ev))
            seen: list = []
            fleet.on_status(
                lambda st: seen.append(fleet.position("uav4")) if st.id == "uav4" else None
            )
            run = asyncio.ensure_future(fleet.run(task, timeout=120))
            await fleet.until(lambda: fleet.position("uav4")[1] - n > 10, 30, "uav4 under way")
            q = fleet.position("uav4")
            lat, lon, _ = frame.to_geodetic(float(q[0]) + 30.0, float(q[1]), 0.0)  # 25 m outside
            push(world, 4, float(lat), float(lon))
            report = await run
            return report, events, seen, fence

    report, events, seen, fence = asyncio.run(go())
    said = [(e.id, e.kind, e.message) for e in events if e.id == "uav4"]
    assert report.completed, (report.summary(), said)
    holds = [e for e in events if e.kind == "geofence_hold" and e.id == "uav4"]
    assert holds and holds[0].data.get("task") == report.task_id, said
    assert not any(e.kind == "geofence_breach" for e in events), said
    from shapely.geometry import Point, Polygon

    poly = Polygon(fence)
    outside = [s for s in seen if s is not None and not poly.buffer(0.5).covers(Point(s[:2]))]
    assert not outside, (outside[:3], said)


@EXTENDED
def test_a_lost_members_targets_are_replanned_by_the_survivors_and_flown(world):
    """Policy replan, with no ground station deciding anything: uav2's agent is killed once it
    has reached its first target (off to the side, where its vehicle then hovers); uav1 and uav3
    each compute the same re-plan of uav2's two remaining targets and fly their shares before
    landing. From the simulator's truth, a survivor passes within 3 m of each of them."""
    import signal

    asyncio.run(_park(world))
    lane = {"uav1": 0.0, "uav2": 20.0, "uav3": 40.0}  # east of each UAV's lane
    first = {"uav1": (0.0, 10.0), "uav2": (60.0, -20.0), "uav3": (40.0, 10.0)}

    async def go():
        async with world.fleet() as fleet:
            await fleet.wait_for_uavs(UAVS, timeout=10)
            o = fleet.frame.origin
            acts = []
            for u, e in lane.items():
                fe, fn = first[u]
                acts += [
                    {"kind": "takeoff", "uav": u, "step": 0, "sync": True, "alt": ALT},
                    {"kind": "goto", "uav": u, "step": 1, "sync": True, "east": fe, "north": fn},
                    {"kind": "goto", "uav": u, "step": 2, "sync": True, "east": e, "north": 40.0},
                    {"kind": "goto", "uav": u, "step": 3, "sync": True, "east": e, "north": 70.0},
                    {"kind": "land", "uav": u, "step": 4, "sync": False},
                ]  # fmt: skip
            task = check_task(
                {
                    "name": "replan",
                    "policy": "replan",
                    "origin": {"lat": o.lat, "lon": o.lon, "alt": o.alt},
                    "start": {u: {"east": float(PARK[u][0]), "north": float(PARK[u][1])}
                              for u in lane},
                    "comm_range_m": 200.0,
                    "actions": acts,
                }
            )  # fmt: skip
            events: list = []

            def on_event(ev):
                events.append(ev)
                if (ev.id, ev.kind, ev.data.get("step")) == ("uav2", "step_arrived", 1):
                    world.agents["uav2"].signal(signal.SIGKILL)

            fleet.on_event(on_event)
            vt0 = vt_now(fleet)
            report = await fleet.run(task, timeout=180, vehicle_type=world.vehicle_type)
            return report, events, vt0, vt_now(fleet, ["uav1", "uav3"]), fleet.frame

    try:
        report, events, vt0, vt1, frame = asyncio.run(go())
    finally:
        world.start_agent("uav2")
    said = [(e.id, e.kind, e.message) for e in events if "replan" in e.kind or "lost" in e.kind]
    assert report.uavs["uav2"].state == "lost", report.summary()
    assert sorted(report.replanned.get("uav2", [])) == ["uav1", "uav3"], said
    assert report.completed, (report.summary(), said)
    assert not report.not_visited, report.summary()
    truth = world.truth_between(vt0, vt1, ["uav1", "uav3"], frame)  # the lanes' frame
    for north in (40.0, 70.0):  # uav2's targets of steps 2 and 3
        d = min(
            np.linalg.norm(p[:, :2] - [lane["uav2"], north], axis=1).min()
            for _, p in truth.values()
        )
        assert d < 3.0, (north, d, said)
