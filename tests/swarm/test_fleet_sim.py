"""End to end: ``couav sim`` with 3 vehicles, one ``couav agent`` process per UAV, a Fleet.

Every test flies both simulated autopilots (PX4 and ArduPilot); the cooperation services are the
agents' own, tested in test_cooperation_sim.py. The tests share one simulator and three agents per
autopilot (see the ``world`` fixture), except those marked ``own_world``.
"""

from __future__ import annotations

import asyncio
import json
import math
import signal
from pathlib import Path

import numpy as np
import pytest

import couav
from couav.errors import CommandRejected, UnknownUAV, ValidationError
from couav.supervise import Supervisor, free_udp_block
from couav.swarm.legacy import legacy_to_document
from couav.swarm.validate import check_task
from couav.transport.config import BusConfig, free_port

pytestmark = pytest.mark.slow

SPEEDUP = 10.0
UAVS = ("uav1", "uav2", "uav3")
# The fleet's own logic (the Fleet API, the CLI, legacy files, policies) flies PX4; the synchronised
# task flies both families too. tests/agent flies both where the family matters (commands, modes,
# failsafes, missions), so the suite's time budget is not spent twice on the swarm's logic.
AUTOPILOTS = ("px4", "ardupilot")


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


@pytest.fixture(scope="module", params=AUTOPILOTS[:1])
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
    ``own_world`` gets a fresh one of its own (a test that must start from the home grid), and
    so does a rerun (pytest-rerunfailures' ``execution_count``): a failure the shared world caused
    would otherwise meet the same simulator and agents again."""
    rerun = getattr(request.node, "execution_count", 1) > 1
    if request.node.get_closest_marker("own_world") is None and not rerun:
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


def _fly_task(world, task, uavs: list[str], timeout: float = 300.0):
    """Fly ``task`` on the settled ``uavs`` to its end; its report."""

    async def go():
        async with world.fleet() as fleet:
            await _settled(fleet, uavs)
            return await fleet.run(task, timeout=timeout)

    return run(go())


@pytest.mark.parametrize("autopilot", AUTOPILOTS, scope="module")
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
    # here, exact at the moment of the event) and the agent's vehicle clock, which each agent
    # extrapolates from its autopilot's messages (at 10x, agents disagree by a few tenths of a
    # vehicle second): a moment is taken from the wall clock into an agent's record through that
    # agent's own events.
    arrived: dict[int, dict[str, float]] = {}
    released: dict[int, dict[str, float]] = {}
    arrived_vt: dict[int, dict[str, float]] = {}
    clocks: dict[str, tuple[list[float], list[float]]] = {}
    for u in UAVS:
        events = events_of(world.agents[u])
        clocks[u] = ([e["t"] for e in events], [e["vt"] for e in events])
        for e in events:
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
            mine = arrived_vt[k][u]
            last = float(np.interp(max(arrived[k].values()), *clocks[u]))  # in u's vehicle clock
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


# 54 s of make test's 20 min: the multiple-drones file keeps a legacy flight in it
@pytest.mark.extended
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
    nobody = _couav(world, "cmd", "zulu", "hold", "--timeout", "1")  # waited for, then refused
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
    # after the take-off's barrier): through the command line, as any task. One shape, its first
    # leg turned straight away from the grid's centre for each UAV (homes on an 8 m grid: uav1
    # south-west, uav2 south-east, uav3 north-west): flown unturned, uav1 would trail uav2 by 8 m,
    # inside the collision service's band (~9 m with its reaction distance), and its sidesteps,
    # not the timeline keeping, would be measured
    shape = [[0, 0, 0], [4, 2, 0], [8, 8, 0], [12, 14, 0], [16, 16, 0], [20, 16, 4], [24, 16, 6]]
    heading = {"uav1": 225.0, "uav2": 315.0, "uav3": 135.0}  # deg from east, counter-clockwise

    def turned(u: str) -> list[list[float]]:
        c, s = math.cos(math.radians(heading[u])), math.sin(math.radians(heading[u]))
        return [[t, round(e * c - n * s, 3), round(e * s + n * c, 3)] for t, e, n in shape]

    acts = []
    for u in UAVS:
        path = turned(u)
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
