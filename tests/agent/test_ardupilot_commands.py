"""couav/agent/ardupilot.py's own logic, with MAVSDK's passthrough and MissionRaw replaced by
recorders (no MAVLink): ArduCopter's mode from the heartbeat, refusals, the mission's home at
item 0 and its progress in the agent's items."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from couav.agent import ardupilot
from couav.agent.autopilot import CommandDenied, MissionItem, MissionProgress
from couav.geo import GeoPoint

HOME = GeoPoint(31.887, 118.814, 10.0)


class Direct:
    """MavlinkDirect's two calls: what was sent, and a COMMAND_ACK with ``result``."""

    def __init__(self, result: int = 0) -> None:
        self.result = result
        self.sent: list = []

    def send_command(self, msg):
        self.sent.append(msg)
        return SimpleNamespace(fields_json=json.dumps({"result": self.result}))

    def send_message(self, msg):
        self.sent.append(msg)


@pytest.fixture
def apm(monkeypatch):
    uploaded = []
    monkeypatch.setattr(
        ardupilot,
        "MissionRaw",
        lambda system: SimpleNamespace(upload_mission=lambda items: uploaded.append(list(items))),
    )
    cmds = ardupilot.ArduPilotCommands(SimpleNamespace(get_system_id=lambda: 1), Direct())
    cmds.uploaded = uploaded
    return cmds


def msg(name: str, system_id: int = 1, component_id: int = 1, **fields):
    return SimpleNamespace(
        message_name=name,
        system_id=system_id,
        component_id=component_id,
        fields_json=json.dumps(fields),
    )


def test_the_mode_is_the_heartbeats_custom_mode_by_arducopters_name(apm):
    assert apm.mode == "UNKNOWN"  # no heartbeat yet
    apm.on_message(msg("HEARTBEAT", autopilot=3, custom_mode=17))
    assert apm.mode == "BRAKE" and ardupilot.MODE_ACTIVITY[apm.mode] == "hold"
    apm.on_message(msg("HEARTBEAT", system_id=2, autopilot=3, custom_mode=6))  # another vehicle
    apm.on_message(msg("HEARTBEAT", component_id=154, autopilot=3, custom_mode=6))  # a gimbal
    apm.on_message(msg("HEARTBEAT", autopilot=8, custom_mode=6))  # not an ArduPilot heartbeat
    assert apm.mode == "BRAKE"
    apm.on_message(msg("HEARTBEAT", autopilot=3, custom_mode=8))
    assert apm.mode == "MODE_8"  # a number ArduCopter does not use: named, not hidden


def test_a_refusal_names_arducopters_result_and_a_mode_it_is_in_is_not_asked_again(apm):
    apm.direct.result = 4
    with pytest.raises(CommandDenied, match="takeoff refused by the autopilot: FAILED"):
        apm.takeoff(10.0)
    sent = json.loads(apm.direct.sent[-1].fields_json)
    assert sent["command"] == ardupilot.MAV_CMD_NAV_TAKEOFF and sent["param7"] == 10.0
    apm.on_message(msg("HEARTBEAT", autopilot=3, custom_mode=ardupilot.GUIDED))
    n = len(apm.direct.sent)
    apm.set_mode(ardupilot.GUIDED, "goto")  # already GUIDED: ArduCopter would change nothing
    assert len(apm.direct.sent) == n
    apm.direct.result = 2
    with pytest.raises(CommandDenied, match=r"mission start: AUTO refused .*: DENIED"):
        apm.set_mode(ardupilot.AUTO, "mission start")


def test_a_mission_has_home_at_item_0_speeds_before_their_waypoint_and_whole_second_holds(apm):
    items = [
        MissionItem(31.8871, 118.814, 12.0, speed=3.0, hold_s=2.7),
        MissionItem(31.8872, 118.8141, 12.0),
    ]
    apm.upload_mission(items, HOME)
    raw = apm.uploaded[-1]
    assert [(r.seq, r.command) for r in raw] == [(0, 16), (1, 178), (2, 16), (3, 16)]
    home = raw[0]
    assert home.current == 1 and home.frame == ardupilot.FRAME_GLOBAL
    assert (home.x, home.y, home.z) == (318870000, 1188140000, 10.0)
    assert raw[1].frame == ardupilot.FRAME_MISSION and (raw[1].param1, raw[1].param2) == (1, 3.0)
    assert raw[2].frame == ardupilot.FRAME_RELATIVE_INT and raw[2].param1 == 2.0  # AP_Mission
    assert raw[2].z == 12.0 and raw[3].param1 == 0.0
    # progress counts the agent's items: home and the speed item left out
    assert apm.mission_progress() == MissionProgress(0, 2)
    apm.on_message(msg("MISSION_CURRENT", seq=3))
    assert apm.mission_progress() == MissionProgress(1, 2)
    apm.on_message(msg("MISSION_ITEM_REACHED", seq=3))
    assert apm.mission_progress() == MissionProgress(2, 2)  # the last one reached: all done
    apm.upload_mission(items[:1], HOME)  # a new mission starts from nothing reached
    assert apm.mission_progress() == MissionProgress(0, 1)
