"""The monitor with the real pieces: `couav sim` and one `couav agent` per UAV, each its own
process."""

from __future__ import annotations

import json
import socket
import sys
import time

import pytest

from tests.monitor.conftest import REPO, Proc, has_widget, start_monitor

# it flies the simulator with two agents at 10x: it takes the machine's slow-test lock, so that
# no other engineer's integration test runs beside it (its landings timed out under load 8)
pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


GOOD_TASK = {
    "version": 1,
    "name": "hop",
    "policy": "abort",
    "actions": [
        {"kind": "takeoff", "uav": "uav1", "step": 0, "sync": True, "alt": 5},
        {"kind": "takeoff", "uav": "uav2", "step": 0, "sync": True, "alt": 5},
        {
            "kind": "goby",
            "uav": "uav1",
            "step": 1,
            "sync": True,
            "north": 10,
            "east": 0,
            "speed": 1,
        },
        {
            "kind": "goby",
            "uav": "uav2",
            "step": 1,
            "sync": True,
            "north": 0,
            "east": 10,
            "speed": 1,
        },
        # a timed trajectory from where each leg ended (m from home: t, east, north)
        {
            "kind": "trajectory",
            "uav": "uav1",
            "step": 2,
            "sync": False,
            "alt": 5,
            "points": [[0, 0, 10], [4, 3, 10], [8, 6, 10]],
        },
        {
            "kind": "trajectory",
            "uav": "uav2",
            "step": 2,
            "sync": False,
            "alt": 5,
            "points": [[0, 10, 0], [4, 10, 3], [8, 10, 6]],
        },
        {"kind": "land", "uav": "uav1", "step": 2, "sync": False},
        {"kind": "land", "uav": "uav2", "step": 2, "sync": False},
    ],
}


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_real_agent_status_and_acknowledged_commands(tmp_path):
    procs: list[Proc] = []
    try:
        mon = start_monitor(tmp_path)
        procs.append(mon.proc)
        peer = tmp_path / "peer.toml"
        peer.write_text(
            f'[bus]\nconnect = ["tcp/127.0.0.1:{mon.zenoh_port}"]\nlisten = ["tcp/127.0.0.1:0"]\n'
            'rendezvous = "off"\n'
        )
        base = _udp_port()
        sim = Proc(
            [
                sys.executable,
                "-m",
                "couav.cli.main",
                "sim",
                "--uavs",
                "2",
                "--base-port",
                str(base),
                "--speedup",
                "10",
            ],
            tmp_path / "sim.log",
        )
        procs.append(sim)
        sim.wait_for("couav sim: 2 vehicle", 30)
        for i in (1, 2):
            a = Proc(
                [
                    sys.executable,
                    "-m",
                    "couav.cli.main",
                    "agent",
                    "--id",
                    f"uav{i}",
                    "--autopilot",
                    f"udpin://127.0.0.1:{base + i}",
                    "--config",
                    str(peer),
                ],
                tmp_path / f"agent{i}.log",
            )
            procs.append(a)
        for a in procs[2:]:
            a.wait_for("connected to", 40)
        s = mon.wait_state(
            lambda s: (
                {
                    u["id"]
                    for u in s["uavs"]
                    if not u["lost"] and u["battery_pct"] is not None and u["gps_ok"]
                }
                == {"uav1", "uav2"}
            ),
            20,
            "both agents' full statuses",
        )
        u1 = next(u for u in s["uavs"] if u["id"] == "uav1")
        assert u1["battery_pct"] is not None and u1["in_air"] is False and u1["armed"] is False
        s = mon.wait_state(
            lambda s: all(
                u["ground_link"] and u["ground_link"]["rtt_ms"] is not None for u in s["uavs"]
            ),
            15,
            "ground-link pings answered by the agents",
        )
        assert all(u["ground_link"]["rtt_ms"] < 500 for u in s["uavs"])
        link = s["links"][0]
        assert (
            link["class"] == "good" and link["distance_m"] < 15
        )  # 5 m apart on the ground, plus GPS noise
        status, body = mon.post(
            "/api/command", {"uav": "all", "kind": "hold", "confirm": True, "timeout": 8}
        )
        assert status == 200, body
        acks = {a["uav"]: a for a in body["acks"]}
        assert set(acks) == {"uav1", "uav2"}
        # the agent answers every command: on the ground a hold is executed or refused, never
        # unanswered
        assert all(a["state"] in ("accepted", "done", "rejected") for a in acks.values()), acks
        assert all(a["cmd_id"].startswith("monitor-") for a in acks.values())
        s = mon.get("/api/state")
        assert {a["cmd_id"] for a in s["acks"]} >= {a["cmd_id"] for a in acks.values()}

        # a valid task file started from the page (goby legs, then a timed trajectory): asks for
        # confirmation, then flies with step sync
        text = json.dumps(GOOD_TASK)
        status, body = mon.post("/api/task/start", {"name": "hop.json", "text": text})
        assert status == 409 and body["needs_confirmation"]
        status, body = mon.post(
            "/api/task/start", {"name": "hop.json", "text": text, "confirm": True}
        )
        assert status == 200 and body["ok"], body
        task_id = body["task"]

        # pause in the middle of the legs (10 m at 1 m/s): both agents hold, the task stays alive;
        # resume
        def ended(s):
            return any(e["kind"] == "task" and "completed in" in e["text"] for e in s["events"])

        mon.wait_state(
            lambda s: all(u["step"] == 1 for u in s["uavs"]), 30, "both UAVs on their legs"
        )
        status, body = mon.post(
            "/api/task/control", {"task": task_id, "kind": "pause", "confirm": True}
        )
        assert status == 200 and [a["state"] for a in body["acks"]] == ["done", "done"], body
        s = mon.wait_state(lambda s: all(u["paused"] for u in s["uavs"]), 5, "both UAVs paused")
        time.sleep(2.0)  # 20 s of vehicle time: the legs would be over by now
        s = mon.get("/api/state")
        assert not ended(s) and all(u["paused"] and u["step"] == 1 for u in s["uavs"]), s["uavs"]
        status, body = mon.post(
            "/api/task/control", {"task": task_id, "kind": "resume", "confirm": True}
        )
        assert status == 200 and [a["state"] for a in body["acks"]] == ["done", "done"], body
        assert all(a["reason"] == "the task goes on" for a in body["acks"]), body
        s = mon.wait_state(
            lambda s: any(e["kind"] == "task" and "completed in" in e["text"] for e in s["events"]),
            60,
            "the task's end",
        )
        (end,) = [e for e in s["events"] if e["kind"] == "task" and "completed in" in e["text"]]
        assert "NOT completed" not in end["text"] and end["severity"] == "info", end
        flown = [e for e in s["events"] if e["kind"] == "trajectory_flown"]
        assert flown and set(flown[0]["uavs"]) == {"uav1", "uav2"}, "the trajectories flown"
        (t,) = [t for t in s["steps"] if t["task"].startswith("hop")]
        assert t["members"] == ["uav1", "uav2"] and t["waiting_for"] == []
        assert t["steps_total"] == 3 and t["steps_done"] == 3, (
            t
        )  # from the agents' task assignments
        mon.wait_state(
            lambda s: all(u["in_air"] is False for u in s["uavs"]),
            20,
            "the task ends with a landing",
        )

        # the GUI-API search example: plan from where they stand, shown first, then flown when asked
        # to
        app = Proc(
            [sys.executable, str(REPO / "examples" / "gui_search_app.py"), "--config", str(peer)],
            tmp_path / "search-app.log",
        )
        procs.append(app)
        app.wait_for("search application ready", 30)
        mon.wait_state(lambda s: has_widget(s, "search", "fly"), 10, "the search panel")
        v = {"uavs": 2, "area": 24, "points": 3, "range": 40, "speed": 4, "seed": 4, "algo": "best"}
        status, body = mon.post("/api/gui/search/event", {"widget": "plan", "values": v})
        assert status == 200 and body["ok"], body
        s = mon.wait_state(
            lambda s: s["plan"] is not None and s["plan"]["name"] == "search-4", 10, "the plan"
        )
        assert s["plan_elapsed_s"] is None and all(not u["in_air"] for u in s["uavs"]), (
            "shown before it flies"
        )
        status, body = mon.post("/api/gui/search/event", {"widget": "fly", "values": v})
        assert status == 200 and body["ok"], body

        def summary(s):
            return next(
                w for w in s["gui"]["search"]["panels"][0]["widgets"] if w["id"] == "summary"
            )["text"]

        s = mon.wait_state(
            lambda s: "completed in" in summary(s) or "failed" in summary(s), 90, "the search flown"
        )
        assert "NOT completed" not in summary(s) and "failed" not in summary(s), (
            summary(s),
            _what_the_uavs_did(s),
        )
        assert s["plan_elapsed_s"] is not None, "the plan's clock started at takeoff"
        assert len(s["visited"]) == 3, f"targets visited on the monitor: {s['visited']}"
    finally:
        for p in reversed(procs):
            p.stop()


def _what_the_uavs_did(s: dict) -> dict:
    """Each UAV's last status as the monitor shows it, and the last events: why a flight
    failed, in the assertion's message."""
    keys = ("mode", "doing", "activity", "held", "in_air", "rel_alt", "step", "task", "paused")
    return {
        "uavs": {u["id"]: {k: u.get(k) for k in keys} for u in s["uavs"]},
        "events": [(e["uav"], e["severity"], e["kind"], e["text"]) for e in s["events"][-12:]],
    }
