"""The monitor with the real pieces: `couav sim` and one `couav agent` per UAV, each its own process."""

from __future__ import annotations

import json
import socket
import sys

import pytest

from tests.monitor.conftest import Proc, start_monitor

pytestmark = pytest.mark.timeout(120)


GOOD_TASK = {
    "version": 1, "name": "hop", "policy": "abort",
    "actions": [
        {"kind": "takeoff", "uav": "uav1", "step": 0, "sync": True, "alt": 5},
        {"kind": "takeoff", "uav": "uav2", "step": 0, "sync": True, "alt": 5},
        {"kind": "goby", "uav": "uav1", "step": 1, "sync": True, "north": 5, "east": 0},
        {"kind": "goby", "uav": "uav2", "step": 1, "sync": True, "north": 0, "east": 5},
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
        peer.write_text(f'[bus]\nconnect = ["tcp/127.0.0.1:{mon.zenoh_port}"]\nlisten = ["tcp/127.0.0.1:0"]\n'
                        'rendezvous = "off"\n')
        base = _udp_port()
        sim = Proc([sys.executable, "-m", "couav.cli.main", "sim", "--uavs", "2", "--base-port", str(base),
                    "--speedup", "5"], tmp_path / "sim.log")
        procs.append(sim)
        sim.wait_for("couav sim: 2 vehicle", 30)
        for i in (1, 2):
            a = Proc([sys.executable, "-m", "couav.cli.main", "agent", "--id", f"uav{i}", "--autopilot",
                      f"udpin://127.0.0.1:{base + i}", "--zenoh", str(peer)], tmp_path / f"agent{i}.log")
            procs.append(a)
        for a in procs[2:]:
            a.wait_for("connected to", 40)
        s = mon.wait_state(lambda s: {u["id"] for u in s["uavs"] if not u["lost"] and u["battery_pct"] is not None
                                      and u["gps_ok"]} == {"uav1", "uav2"}, 20, "both agents' full statuses")
        u1 = next(u for u in s["uavs"] if u["id"] == "uav1")
        assert u1["battery_pct"] is not None and u1["in_air"] is False and u1["armed"] is False
        link = s["links"][0]
        assert link["class"] == "good" and link["distance_m"] < 15  # 5 m apart on the ground, plus GPS noise
        status, body = mon.post("/api/command", {"uav": "all", "kind": "hold", "confirm": True, "timeout": 8})
        assert status == 200, body
        acks = {a["uav"]: a for a in body["acks"]}
        assert set(acks) == {"uav1", "uav2"}
        # the agent answers every command: on the ground a hold is executed or refused, never unanswered
        assert all(a["state"] in ("accepted", "done", "rejected") for a in acks.values()), acks
        assert all(a["cmd_id"].startswith("monitor-") for a in acks.values())
        s = mon.get("/api/state")
        assert {a["cmd_id"] for a in s["acks"]} >= {a["cmd_id"] for a in acks.values()}

        # a valid task file started from the page: asks for confirmation, then flies with step sync
        text = json.dumps(GOOD_TASK)
        status, body = mon.post("/api/task/start", {"name": "hop.json", "text": text})
        assert status == 409 and body["needs_confirmation"]
        status, body = mon.post("/api/task/start", {"name": "hop.json", "text": text, "confirm": True})
        assert status == 200 and body["ok"], body
        s = mon.wait_state(lambda s: any(e["kind"] == "task" and "completed in" in e["text"] for e in s["events"]),
                           60, "the task's end")
        (end,) = [e for e in s["events"] if e["kind"] == "task" and "completed in" in e["text"]]
        assert "NOT completed" not in end["text"] and end["severity"] == "info", end
        (t,) = [t for t in s["steps"] if t["task"].startswith("hop")]
        assert t["members"] == ["uav1", "uav2"] and t["waiting_for"] == []
        assert t["steps_total"] == 3 and t["steps_done"] == 3, t  # from the agents' task assignments
        mon.wait_state(lambda s: all(u["in_air"] is False for u in s["uavs"]), 20, "the task ends with a landing")
    finally:
        for p in reversed(procs):
            p.stop()
