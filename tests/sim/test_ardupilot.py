"""The ArduPilot personality on MAVLink, stepped in-process: ArduCopter's modes, refusals and texts,
its parameters and parameter files, GUIDED and AUTO on the leash, RTL, and its failsafes."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as C

from couav.energy.model import WaypointMission, load_vehicle_type
from couav.energy.model.fly import fly
from couav.energy.model.leash import LeashNavigator
from couav.errors import ValidationError
from sim.mavlink.ardupilot.modes import CopterMode, mode_name
from sim.mavlink.ardupilot.params import modernise, read_param_file

from .mavsdk_harness import REPO
from .stepped import Stepped

ACCEPTED, FAILED, UNSUPPORTED = C.MAV_RESULT_ACCEPTED, C.MAV_RESULT_FAILED, C.MAV_RESULT_UNSUPPORTED
GUIDED, AUTO, LOITER, RTL, LAND = 4, 3, 5, 6, 9
FIELD_PARAMS = REPO.parent / "shared" / "data" / "couav-field" / "d2p5_CID1_SPD4.param"


def test_mode_numbers_are_arducopters():
    numbers = {m.name: int(m) for m in CopterMode}
    assert numbers["STABILIZE"] == 0 and numbers["ACRO"] == 1 and numbers["ALT_HOLD"] == 2
    assert numbers["AUTO"] == 3 and numbers["GUIDED"] == 4 and numbers["LOITER"] == 5
    assert numbers["RTL"] == 6 and numbers["CIRCLE"] == 7 and numbers["LAND"] == 9
    assert numbers["POSHOLD"] == 16 and numbers["BRAKE"] == 17 and numbers["SMART_RTL"] == 21
    assert mode_name(17) == "BRAKE" and mode_name(8) == "UNKNOWN(8)"


def test_heartbeat_and_version_say_arducopter():
    s = Stepped()
    s.step(2.0)
    hb = [m for m in s.msgs if m.get_type() == "HEARTBEAT"][-1]
    assert hb.autopilot == C.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == C.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == 0 and hb.base_mode & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # STABILIZE
    assert not hb.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED
    assert s.cmd(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_AUTOPILOT_VERSION)[0] == ACCEPTED
    ver = [m for m in s.msgs if m.get_type() == "AUTOPILOT_VERSION"][-1]
    assert ver.flight_sw_version >> 16 == (4 << 8 | 0)  # 4.0.x
    assert ver.capabilities & C.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not ver.capabilities & C.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE


def test_take_off_only_in_guided_after_arming():
    s = Stepped()
    s.step(1.0)
    takeoff = (C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
    assert s.cmd(*takeoff) == (FAILED, [])  # disarmed: refused without a text, as ArduPilot
    assert s.cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 1) == (ACCEPTED, ["Arming motors"])
    assert s.cmd(*takeoff) == (FAILED, [])  # armed in STABILIZE: no user take-off there
    assert s.ap.mode_label == "STABILIZE" and not s.ap.in_air
    s.goto(0, 20, 10)  # a position target outside GUIDED is ignored
    s.step(2.0)
    assert not s.ap.in_air and np.linalg.norm(s.local()[:2]) < 1.5
    assert s.mode(GUIDED)[0] == ACCEPTED and s.ap.mode_label == "GUIDED"
    assert s.cmd(*takeoff)[0] == ACCEPTED and s.ap.landed_state == C.MAV_LANDED_STATE_TAKEOFF
    s.step(16.0)
    assert abs(s.local()[2] - 10) < 0.5 and s.ap.landed_state == C.MAV_LANDED_STATE_IN_AIR
    assert s.ap.mode_label == "GUIDED"  # stays GUIDED, hovering at the take-off point
    assert s.cmd(*takeoff) == (FAILED, [])  # already flying


def test_arming_refusals_are_arducopters_texts():
    s = Stepped()
    s.step(1.0)
    assert s.mode(AUTO) == (FAILED, ["Flight mode change failed"])  # no mission
    assert s.mode(LAND)[0] == ACCEPTED
    assert s.cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 1) == (FAILED, ["Arm: LAND mode not armable"])
    s.v.params.set("SIM_GPS_FAIL", 1)
    s.step(0.5)
    assert s.mode(GUIDED) == (FAILED, ["Mode change failed: GUIDED requires position"])
    assert s.mode(0)[0] == ACCEPTED  # STABILIZE needs no position: it arms without a fix
    s.step(31.0)
    assert "PreArm: GPS 1: Bad fix" not in s.texts()
    s.v.params.set("SIM_GPS_FAIL", 0)
    assert s.mode(LOITER)[0] == ACCEPTED
    s.v.params.set("SIM_GPS_FAIL", 1)
    s.step(31.0)  # the failing pre-arm check is repeated every 30 s while disarmed
    assert s.texts().count("PreArm: GPS 1: Bad fix") >= 1
    assert s.cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 1) == (FAILED, ["Arm: GPS 1: Bad fix"])


def test_disarm_delay_disarms_an_idle_armed_vehicle():
    s = Stepped(params={"DISARM_DELAY": 4})
    s.step(1.0)
    assert s.cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == ACCEPTED
    s.step(3.0)
    assert s.ap.armed
    s.step(1.5)
    assert not s.ap.armed and s.texts()[-1] == "Disarming motors"


def test_guided_flies_the_leash_and_reselecting_guided_keeps_the_destination():
    s = Stepped()
    s.take_off(10.0)
    s.goto(0.0, 60.0, 10.0)
    speeds = []
    for _ in range(10):
        s.step(1.0)
        speeds.append(float(np.hypot(*s.body.velocity[:2])))
        lag = np.linalg.norm(s.ap.controller_target()[:2] - s.ap.pos[:2])
    assert s.mode(GUIDED) == (ACCEPTED, [])  # the mode it is in: nothing changes
    s.step(20.0)
    assert np.linalg.norm(s.local() - [0, 60, 10]) < 1.0
    assert 3.0 < max(speeds) < 4.0  # WPNAV_SPEED 400 cm/s is a ceiling the leash never reaches
    assert lag > 3.0  # the target runs metres ahead of the vehicle
    lat, lon, _ = s.frame.to_geodetic(0.0, 0.0, 0.0)
    reposition = (C.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, lat, lon, 10)
    assert s.cmd(*reposition, frame=C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)[0] == UNSUPPORTED  # 4.1+


def test_guided_leg_takes_the_flight_models_leash_time():
    """The personality flies AC_WPNav's leash with couav's flight model: a GUIDED leg takes the
    time LeashNavigator needs for it offline (the sim adds GPS noise and the estimate)."""
    s = Stepped()
    s.take_off(10.0)
    start = s.local().copy()
    s.goto(80.0, 0.0, 10.0)
    t = 0.0
    while np.linalg.norm(s.local()[:2] - [80, 0]) > 1.0 and t < 120:
        s.step(0.2)
        t += 0.2
    vt = load_vehicle_type("quad-3s")
    mission = WaypointMission([[80.0, 0.0, 10.0]], speed_mps=4.0, land=False)
    tr = fly([vt], [mission], dt=0.02, start=[[*start[:2], 10.0]], navigator=LeashNavigator)
    d = np.linalg.norm(tr.position[:, 0, :2] - np.array([80.0, 0.0]), axis=1)
    t_model = float(tr.t[np.argmax(d <= 1.0)])
    assert t == pytest.approx(t_model, rel=0.05), (t, t_model)


def test_guided_posvel_targets_move_on_and_stop_after_three_seconds():
    """A trajectory's points (position and velocity, SET_POSITION_TARGET_LOCAL_NED): the target
    moves on at its velocity between points, so a 5 m/s line is flown without the leash's lag;
    the same point repeated (MAVSDK's 20 Hz) does not pull it back; 3 s without a point: the
    velocity is zeroed and it holds the last target."""
    s = Stepped()
    s.take_off(10.0)
    o, up = s.v.origin_local, -(10.0 + s.ap.home_local[2])

    def point(north: float, vn: float) -> None:
        s.send(
            C.MAVLink_set_position_target_local_ned_message(
                0,
                1,
                1,
                C.MAV_FRAME_LOCAL_NED,
                0b110111000000,
                north - o[1],
                -o[0],
                up + o[2],
                vn,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )  # fmt: skip
        )

    lags, last = [], (0.0, 0.0)
    for k in range(200):  # 20 s: ramp to 5 m/s over 5 s, then on at 5 m/s, a point every 0.5 s
        t = k * 0.1
        vn = min(t, 5.0)
        north = 0.5 * t * t if t < 5.0 else 12.5 + 5.0 * (t - 5.0)
        if k % 5 == 0:
            last = (north, vn)
        point(*last)  # between two points, the last one again
        s.step(0.1)
        if t >= 10.0:
            lags.append(north - s.local()[1])
    assert s.ap.mode_label == "GUIDED"
    assert max(abs(x) for x in lags) < 1.5, lags  # the leash alone lags ~5 m at 4 m/s
    last_north = s.local()[1]
    point(last_north, 5.0)  # the last point, still moving, then silence
    s.step(2.0)
    assert np.hypot(*s.body.velocity[:2]) > 4.0  # carried on inside the 3 s
    stop_at = last_north + 5.0 * 3.0  # where the target stops, 3 s on
    s.step(15.0)
    assert np.hypot(*s.body.velocity[:2]) < 0.3  # stopped and holding
    held = s.local().copy()
    # (this test's wall clock ticks in whole seconds: the time-out comes up to 1 s late)
    assert stop_at - 1.0 < held[1] < stop_at + 5.0 + 1.0, (held, stop_at)
    s.step(3.0)  # and holds there (the estimate wanders by GPS noise: a metre or so)
    assert np.linalg.norm(s.local()[:2] - held[:2]) < 1.5


def test_auto_mission_item_zero_is_home_and_waits_for_mission_start():
    s = Stepped()
    items = [
        s.item(0, C.MAV_CMD_NAV_WAYPOINT, 500, 500, 0),  # home: never flown
        s.item(1, C.MAV_CMD_NAV_WAYPOINT, 0, 30),
    ]
    assert s.upload(items) == C.MAV_MISSION_ACCEPTED
    s.step(1.0)
    assert s.mode(GUIDED)[0] == ACCEPTED
    assert s.cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == ACCEPTED
    assert s.mode(AUTO) == (FAILED, ["Auto: Missing Takeoff Cmd", "Flight mode change failed"])
    items.insert(1, s.item(1, C.MAV_CMD_NAV_TAKEOFF, alt=10, at=False))
    items[2] = s.item(2, C.MAV_CMD_NAV_WAYPOINT, 0, 30, p1=2.0)
    items += [
        s.item(3, C.MAV_CMD_DO_CHANGE_SPEED, p1=1, p2=2.0, at=False),
        s.item(4, C.MAV_CMD_NAV_WAYPOINT, 30, 30),
        s.item(5, C.MAV_CMD_NAV_RETURN_TO_LAUNCH, alt=0, at=False),
    ]
    assert s.upload(items) == C.MAV_MISSION_ACCEPTED
    assert s.mode(AUTO)[0] == ACCEPTED
    s.step(3.0)
    assert not s.ap.in_air  # armed in AUTO on the ground: waits for the pilot (or MISSION_START)
    assert s.cmd(C.MAV_CMD_MISSION_START) == (ACCEPTED, [])
    currents, reached, far = [], [], 0.0
    for _ in range(200):
        for m in s.step(1.0):
            if m.get_type() == "MISSION_CURRENT" and (not currents or currents[-1] != m.seq):
                currents.append(m.seq)
            if m.get_type() == "MISSION_ITEM_REACHED" and m.seq not in reached:
                reached.append(m.seq)
        far = max(far, float(np.linalg.norm(s.local()[:2])))
        if not s.ap.armed:
            break
    assert currents == [1, 2, 4, 5] and reached == [1, 2, 3, 4, 5]
    assert far < 50  # item 0's point, 700 m away, was never flown to
    assert "Reached command #2" in s.texts() and "Reached command #4" in s.texts()
    assert not s.ap.armed and s.ap.mode_label == "AUTO"  # the RTL item landed and disarmed
    s.send(C.MAVLink_mission_request_int_message(1, 1, 0, 0))  # item 0 downloads as home
    home = [m for m in s.msgs if m.get_type() == "MISSION_ITEM_INT"][-1]
    assert (home.seq, home.command) == (0, C.MAV_CMD_NAV_WAYPOINT)
    assert math.hypot(home.x * 1e-7 - s.ap.home_geo.lat, home.y * 1e-7 - s.ap.home_geo.lon) < 1e-6


def test_rtl_climbs_returns_loiters_and_lands():
    s = Stepped(params={"RTL_ALT": 2000, "RTL_LOIT_TIME": 3000})
    s.take_off(8.0)
    s.goto(40.0, 0.0, 8.0)
    s.step(20.0)
    assert s.cmd(C.MAV_CMD_NAV_RETURN_TO_LAUNCH) == (ACCEPTED, [])
    peak, landed_at = 0.0, None
    for k in range(120):
        s.step(1.0)
        peak = max(peak, s.local()[2])
        if not s.ap.armed:
            landed_at = k
            break
    assert 19.5 < peak < 21.0  # RTL_ALT 20 m
    assert landed_at is not None and np.linalg.norm(s.local()[:2]) < 2.0
    assert s.ap.mode_label == "RTL"


def test_parameters_cast_on_the_wire_with_arducopters_types():
    s = Stepped()
    out = s.send(C.MAVLink_param_request_read_message(1, 1, b"RTL_ALT", -1))
    v = [m for m in out if m.get_type() == "PARAM_VALUE"][0]
    assert v.param_type == C.MAV_PARAM_TYPE_INT16 and v.param_value == 1500.0  # a cast, cm
    out = s.send(C.MAVLink_param_request_read_message(1, 1, b"WPNAV_SPEED", -1))
    assert [m.param_type for m in out if m.get_type() == "PARAM_VALUE"] == [9]
    # a write is cast to the parameter's own type, whatever type the sender gave
    out = s.send(C.MAVLink_param_set_message(1, 1, b"RTL_ALT", 2599.7, 9))
    v = [m for m in out if m.get_type() == "PARAM_VALUE"][0]
    assert v.param_value == 2599.0 and v.param_type == C.MAV_PARAM_TYPE_INT16
    assert s.v.params.get("RTL_ALT") == 2599
    # a name ArduPilot does not have gets no answer at all
    assert s.send(C.MAVLink_param_request_read_message(1, 1, b"MPC_XY_CRUISE", -1)) == []
    assert s.send(C.MAVLink_param_set_message(1, 1, b"FS_BATT_ENABLE", 2, 2)) == []
    # the simulator's own SIM_* parameters are still checked
    out = s.send(C.MAVLink_param_set_message(1, 1, b"SIM_BAT_SOC", 3.0, 9))
    assert [m.get_type() for m in out] == ["STATUSTEXT", "PARAM_ERROR"]
    raw = struct.unpack("<f", struct.pack("<f", 1500.0))[0]
    assert raw == 1500.0


def test_field_log_param_file_boots_as_that_vehicle():
    values, renamed = modernise(read_param_file(FIELD_PARAMS))
    assert renamed["FS_BATT_ENABLE"] == "BATT_FS_LOW_ACT" and "FS_BATT_ENABLE" not in values
    s = Stepped(params=values, tuning={"limits.accel_h_mps2": 0.5})
    p = s.v.params
    assert p.get("WPNAV_SPEED") == 400 and p.get("WPNAV_ACCEL") == 100 and p.get("RTL_ALT") == 1500
    assert p.get("BATT_FS_LOW_ACT") == 2 and p.get("BATT_LOW_VOLT") == 10.5
    assert p.get("FS_GCS_ENABLE") == 1 and p.get("FENCE_TYPE") == 3
    assert p.get("RATE_RLL_P") == 0.15 and p.spec("RATE_RLL_P").mav_type == 9  # kept as REAL32
    assert len(p) >= len(values)
    assert s.body.vehicle_type.limits.accel_h_mps2 == 0.5  # the body flies the tuning given


def test_param_file_errors_name_the_line(tmp_path):
    f = tmp_path / "bad.param"
    f.write_text("WPNAV_SPEED 400\nRTL_ALT\n# a comment\nlower_case 3\nLAND_SPEED nan\n")
    with pytest.raises(ValidationError) as e:
        read_param_file(f)
    msg = str(e.value)
    assert "bad.param line 2" in msg and "line 4" in msg and "line 5" in msg
    assert "line 1" not in msg and "line 3" not in msg


def test_battery_failsafes_return_then_land_with_arducopters_texts():
    s = Stepped(
        params={
            "BATT_LOW_MAH": 1000,
            "BATT_FS_LOW_ACT": 2,
            "BATT_CRT_MAH": 400,
            "BATT_FS_CRT_ACT": 1,
        }
    )
    s.take_off(10.0)
    s.goto(0.0, 30.0, 10.0)
    s.step(12.0)
    s.v.params.set("SIM_BAT_SOC", 0.18)  # 4264 of 5200 mAh drawn
    s.step(1.0)
    assert s.ap.mode_label == "RTL" and s.texts()[-1].startswith("Battery 1 is low ")
    s.v.params.set("SIM_BAT_SOC", 0.06)
    s.step(1.0)
    assert s.ap.mode_label == "LAND" and s.texts()[-1].startswith("Battery 1 is critical ")
    hb = [m for m in s.msgs if m.get_type() == "HEARTBEAT"][-1]
    assert hb.system_status == C.MAV_STATE_CRITICAL
    assert s.cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == ACCEPTED  # already armed: fine
    s.step(40.0)
    assert not s.ap.armed
    # the pre-arm checks come first: the battery failsafe, then the mode
    assert s.cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 1) == (FAILED, ["Arm: Battery failsafe"])


def test_fence_breach_is_taken_by_the_autopilots_own_failsafe():
    s = Stepped(params={"FENCE_ENABLE": 1, "FENCE_TYPE": 2, "FENCE_RADIUS": 30, "FENCE_ACTION": 1})
    s.take_off(10.0)
    s.goto(0.0, 60.0, 10.0)
    far = 0.0
    for _ in range(60):
        s.step(1.0)
        far = max(far, float(np.linalg.norm(s.local()[:2])))
        if not s.ap.armed:
            break
    assert "Fence Breached: Circle" in s.texts()
    assert s.ap.mode_label == "RTL" and not s.ap.armed and np.linalg.norm(s.local()[:2]) < 2.0
    assert 30.0 < far < 42.0  # braked and came home; never reached the 60 m target


def test_gcs_loss_returns_once_a_gcs_was_heard():
    s = Stepped(params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5})
    s.take_off(10.0)
    s.goto(20.0, 0.0, 10.0)
    s.step(8.0)
    s.beating = False
    s.step(4.0)
    assert s.ap.mode_label == "GUIDED"
    s.step(3.0)
    assert s.ap.mode_label == "RTL" and "GCS Failsafe" in s.texts()
    s.beating = True
    s.step(2.0)
    assert "GCS Failsafe Cleared" in s.texts() and s.ap.mode_label == "RTL"
