"""Unit tests of the MAVLink vehicle's pure parts: PX4 modes, parameter encoding, the mission
protocol state machine, the speed-up clock, the autopilot on the real flight model."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as C

from couav.errors import ValidationError
from couav.geo import GeoPoint, LocalFrame
from sim.clock import SimClock
from sim.mavlink import mission as msn
from sim.mavlink.autopilot import ACCEPTED, DENIED, IN_AIR, ON_GROUND, Px4FlightLogic
from sim.mavlink.bodies import make_body, wind_spec
from sim.mavlink.params import (
    MAV_PARAM_TYPE_INT32,
    ParamStore,
    int_to_wire,
    param_value_frame,
    raw_param_int,
    wire_to_int,
)
from sim.mavlink.px4_modes import FlightMode, decode_custom_mode, from_main_sub

# --- PX4 modes ----------------------------------------------------------------------------


def test_px4_custom_mode_bytes():
    assert (
        FlightMode.HOLD.custom_mode == 0x03040000
    )  # main 4 (AUTO) in byte 2, sub 3 (LOITER) in byte 3
    assert FlightMode.MISSION.custom_mode == 0x04040000
    assert FlightMode.POSCTL.custom_mode == 0x00030000
    for mode in FlightMode:
        assert decode_custom_mode(mode.custom_mode) is mode
    assert from_main_sub(4, 5) is FlightMode.RTL
    assert from_main_sub(3, 99) is FlightMode.POSCTL  # a non-AUTO main mode ignores the sub mode
    assert from_main_sub(4, 99) is None and from_main_sub(42, 0) is None


# --- parameters ---------------------------------------------------------------------------


@given(st.integers(min_value=-(2**31), max_value=2**31 - 1))
def test_int32_bytewise_encoding_round_trips_on_the_wire(v):
    """Every int32, including those whose bytes are a signalling NaN a Python float would change."""
    mav = C.MAVLink(None, srcSystem=1, srcComponent=1)
    frame = param_value_frame(mav, "X_INT", v, True, MAV_PARAM_TYPE_INT32, 1, 0)
    got = C.MAVLink(None, 2, 2).parse_buffer(frame)[0]
    assert got.get_type() == "PARAM_VALUE" and got.param_id == "X_INT"
    assert raw_param_int(got) == v
    ps = C.MAVLink_param_set_message(1, 1, b"X_INT", 0.0, MAV_PARAM_TYPE_INT32)
    buf = bytearray(ps.pack(mav))
    assert raw_param_int(C.MAVLink(None, 2, 2).parse_buffer(bytes(buf))[0]) == 0


@given(st.integers(min_value=-4194304, max_value=2**31 - 2**23 - 1))
def test_int32_bytewise_float_helpers_round_trip_outside_signalling_nans(v):
    assert wire_to_int(int_to_wire(v)) == v


def test_bytewise_is_not_a_float_cast():
    assert int_to_wire(1) != 1.0 and int_to_wire(1) == struct.unpack("<f", b"\x01\x00\x00\x00")[0]
    p = ParamStore()
    value, t = p.wire_value("NAV_DLL_ACT")
    assert t == MAV_PARAM_TYPE_INT32 and wire_to_int(value) == 0
    assert ParamStore.from_wire(int_to_wire(3), MAV_PARAM_TYPE_INT32) == 3
    assert ParamStore.from_wire(2.5, 9) == 2.5


def test_param_validation_names_the_parameter_and_keeps_the_value():
    p = ParamStore()
    for name, bad in (
        ("MIS_TAKEOFF_ALT", -1.0),
        ("NAV_DLL_ACT", 1.5),
        ("SIM_BAT_SOC", 2.0),
        ("RTL_RETURN_ALT", math.nan),
    ):
        before = p.get(name)
        with pytest.raises(ValidationError) as e:
            p.set(name, bad)
        assert name in str(e.value) and e.value.path == name
        assert p.get(name) == before
    with pytest.raises(ValidationError, match="NOPE"):
        p.set("NOPE", 1.0)
    with pytest.raises(ValidationError, match="read-only"):
        p.set("MAV_SYS_ID", 3)


def test_param_hooks_run_on_set():
    p = ParamStore()
    seen = []
    p.on_set("SIM_BAT_SOC", lambda n, v: seen.append((n, v)))
    p.set("SIM_BAT_SOC", 0.25)
    assert seen == [("SIM_BAT_SOC", 0.25)]


# --- mission protocol ---------------------------------------------------------------------


def _item(seq, cmd=C.MAV_CMD_NAV_WAYPOINT, mt=0, frame=C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    m = C.MAVLink_mission_item_int_message(
        1, 1, seq, frame, cmd, 0, 1, 0.0, 1.0, 0.0, 0.0, 473977000 + seq, 85456000, 10.0, mt
    )
    m._header = C.MAVLink_header(m.id, srcSystem=245, srcComponent=190)
    return m


def _msg(cls, *args):
    m = cls(*args)
    m._header = C.MAVLink_header(m.id, srcSystem=245, srcComponent=190)
    return m


class _Server:
    def __init__(self):
        self.sent, self.changed = [], []
        self.s = msn.MissionServer(self.sent.append, self.changed.append)

    def upload(self, items, mt=0, wall=0.0):
        self.s.handle_count(_msg(C.MAVLink_mission_count_message, 1, 1, len(items), mt), wall)
        for it in items:
            self.s.handle_item(it, wall)
        return self.sent[-1]


def test_upload_requests_each_item_then_acks():
    srv = _Server()
    ack = srv.upload([_item(0), _item(1), _item(2)])
    reqs = [m for m in srv.sent if m.get_type() == "MISSION_REQUEST_INT"]
    assert [r.seq for r in reqs] == [0, 1, 2] and all(r.target_system == 245 for r in reqs)
    assert ack.get_type() == "MISSION_ACK" and ack.type == msn.ACCEPTED
    assert len(srv.s.plans[msn.MISSION]) == 3 and srv.changed == [msn.MISSION]


def test_refused_item_keeps_the_old_plan():
    srv = _Server()
    srv.upload([_item(0)])
    ack = srv.upload([_item(0), _item(1, C.MAV_CMD_DO_JUMP)])
    assert ack.type == msn.UNSUPPORTED and len(srv.s.plans[msn.MISSION]) == 1
    ack = srv.upload([_item(0, frame=C.MAV_FRAME_LOCAL_NED)])
    assert ack.type == msn.UNSUPPORTED_FRAME


def test_fence_items_go_to_their_own_plan_and_are_checked():
    srv = _Server()
    poly = C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    items = []
    for k in range(3):
        m = _item(k, poly, mt=msn.FENCE)
        m.param1 = 3.0
        items.append(m)
    assert srv.upload(items, mt=msn.FENCE).type == msn.ACCEPTED
    assert len(srv.s.plans[msn.FENCE]) == 3 and srv.s.plans[msn.MISSION] == []
    bad = _item(0, C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mt=msn.FENCE)
    bad.param1 = 0.0  # no radius
    assert srv.upload([bad], mt=msn.FENCE).type == 6  # MAV_MISSION_INVALID_PARAM1
    assert (
        srv.upload([_item(0, mt=msn.FENCE)], mt=msn.FENCE).type == msn.UNSUPPORTED
    )  # a waypoint is no fence item


def test_lost_request_is_repeated_then_given_up():
    srv = _Server()
    srv.s.handle_count(_msg(C.MAVLink_mission_count_message, 1, 1, 2, 0), 0.0)
    srv.s.poll(0.1)
    assert sum(m.get_type() == "MISSION_REQUEST_INT" for m in srv.sent) == 1
    for k in range(1, 8):
        srv.s.poll(0.6 * k)
    assert srv.sent[-1].get_type() == "MISSION_ACK" and srv.sent[-1].type == msn.ERROR


def test_download_and_clear():
    srv = _Server()
    srv.upload([_item(0), _item(1)])
    srv.s.handle_request_list(_msg(C.MAVLink_mission_request_list_message, 1, 1, 0))
    assert srv.sent[-1].get_type() == "MISSION_COUNT" and srv.sent[-1].count == 2
    srv.s.handle_request(_msg(C.MAVLink_mission_request_int_message, 1, 1, 1, 0))
    assert srv.sent[-1].get_type() == "MISSION_ITEM_INT" and srv.sent[-1].seq == 1
    srv.s.handle_request(_msg(C.MAVLink_mission_request_int_message, 1, 1, 5, 0))
    assert srv.sent[-1].get_type() == "MISSION_ACK" and srv.sent[-1].type == msn.INVALID_SEQUENCE
    srv.s.handle_clear_all(_msg(C.MAVLink_mission_clear_all_message, 1, 1, 0))
    assert srv.sent[-1].type == msn.ACCEPTED and srv.s.plans[msn.MISSION] == []


# --- clock --------------------------------------------------------------------------------


class _Wall:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_clock_runs_at_the_speedup_and_lets_excess_lag_slip():
    wall = _Wall()
    c = SimClock(speedup=10.0, dt=0.02, max_lag_s=0.25, wall=wall)
    wall.t += 0.02  # 0.2 s of vehicle time due: within the catch-up bound
    n = c.steps_due()
    assert n == 10 and c.slipped_s == 0.0
    c.advance(n)
    assert c.now == pytest.approx(0.2) and c.boot_ms() == 200
    wall.t += 5.0  # a 5 s stall of the process: only 0.25 s of vehicle time is caught up
    n = c.steps_due()
    assert n == pytest.approx(0.25 / 0.02, abs=1)
    assert c.slipped_s == pytest.approx(5.0 - 0.025, abs=0.01)
    c.advance(n)
    wall.t += 0.01  # back on time: the next steps are due at the speed-up again
    assert c.steps_due() == 5
    # at 1x the same bound is the same vehicle time
    c1 = SimClock(speedup=1.0, dt=0.02, max_lag_s=0.25, wall=wall)
    wall.t += 3.0
    assert c1.steps_due() == pytest.approx(0.25 / 0.02, abs=1)
    for bad in ({"speedup": 0}, {"speedup": -1}, {"dt": 0}, {"dt": 1.0}, {"max_lag_s": 0}):
        with pytest.raises(ValidationError):
            SimClock(**bad)


# --- the autopilot on the real flight model -------------------------------------------------


class _Cfg:
    vehicle_type = "quad-3s"
    home = GeoPoint(47.397742, 8.545594, 488.0)
    wind_enu = (0.0, 0.0)
    seed = 3


def _autopilot():
    body = make_body(_Cfg, 1, np.zeros(3))
    params = ParamStore(overrides=body.param_defaults())
    texts = []
    from sim.mavlink.autopilot import Events

    ap = Px4FlightLogic(
        body,
        LocalFrame(_Cfg.home),
        params,
        Events(text=lambda s, t: texts.append(t)),
        gcs_silence=lambda: 0.0,
    )
    return ap, texts


def _run(ap, seconds, dt=0.02):
    for _ in range(int(seconds / dt)):
        ap.step(dt)


def test_autopilot_takeoff_hold_land_and_auto_disarm():
    ap, texts = _autopilot()
    assert ap.takeoff()[0] == DENIED and "disarm" in texts[-1]
    assert ap.arm()[0] == ACCEPTED
    assert ap.takeoff()[0] == ACCEPTED
    _run(ap, 8.0)
    assert ap.landed_state == IN_AIR and ap.mode == FlightMode.HOLD
    assert abs(ap.pos[2] - ap.home_local[2] - ap.p("MIS_TAKEOFF_ALT")) < 0.3
    assert ap.arm()[0] == ACCEPTED  # already armed
    assert ap.disarm()[0] == DENIED  # in the air
    assert ap.land()[0] == ACCEPTED
    _run(ap, 15.0)
    assert ap.landed_state == ON_GROUND and not ap.armed  # COM_DISARM_LAND after touchdown


def test_autopilot_battery_failsafe_returns_when_asked_to():
    ap, texts = _autopilot()
    ap.params.set("COM_LOW_BAT_ACT", 1)
    ap.arm()
    ap.takeoff()
    _run(ap, 6.0)
    ap.body.set_soc(0.06)
    _run(ap, 0.2)
    assert ap.mode == FlightMode.RTL and any("critical" in t for t in texts)


def test_wind_spec_from_enu_vector():
    w = wind_spec((0.0, -5.0))  # air moving south: a north wind
    assert w.speed_mps == pytest.approx(5.0) and w.from_deg == pytest.approx(0.0)
    w = wind_spec((3.0, 0.0))  # air moving east: a west wind
    assert w.from_deg == pytest.approx(270.0)


def test_drain_factor_multiplies_the_charge_drawn():
    socs = []
    for factor in (1.0, 10.0):
        ap, _ = _autopilot()
        ap.body.set_drain_factor(factor)
        ap.arm()
        ap.takeoff()
        _run(ap, 2.0)
        s0 = ap.body.soc
        _run(ap, 10.0)
        socs.append(s0 - ap.body.soc)
    assert socs[0] > 0 and socs[1] == pytest.approx(10 * socs[0], rel=0.1)


def test_kill_in_flight_drops_the_vehicle():
    ap, _ = _autopilot()
    ap.arm()
    ap.takeoff()
    _run(ap, 6.0)
    assert ap.in_air
    assert ap.disarm(force=True)[0] == ACCEPTED and not ap.armed
    assert ap.arm()[0] == DENIED  # falling: cannot re-arm in the air
    _run(ap, 3.0)
    assert ap.landed_state == ON_GROUND and ap.body.on_ground


def test_vehicle_messages_for_a_hexa_on_6s():
    """Heartbeat type and battery cells follow the vehicle type; other systems' commands get no
    ACK."""
    from sim.mavlink.vehicle import MavlinkVehicle

    class HexaCfg(_Cfg):
        vehicle_type = "hexa-6s"

    sent = []
    body = make_body(HexaCfg, 3, np.zeros(3))
    clock = SimClock(speedup=1.0)
    v = MavlinkVehicle(
        3,
        body,
        LocalFrame(HexaCfg.home),
        clock,
        ("127.0.0.1", 9),
        lambda data, peer: sent.append(data),
        vehicle_type=body.mav_type,
    )
    parser = C.MAVLink(None, 250, 190)

    def decoded():
        out = [m for d in sent for m in (parser.parse_buffer(d) or [])]
        sent.clear()
        return out

    v.send_due(wall=1e9)
    msgs = {m.get_type(): m for m in decoded()}
    assert (
        msgs["HEARTBEAT"].type == C.MAV_TYPE_HEXAROTOR
        and msgs["HEARTBEAT"].autopilot == C.MAV_AUTOPILOT_PX4
    )
    bat = msgs["BATTERY_STATUS"]
    assert (
        sum(1 for c in bat.voltages if c != 65535) == 6
        and 24.0 < sum(c for c in bat.voltages if c != 65535) / 1000 < 25.3
    )
    gcs = C.MAVLink(None, 250, 190)
    arm_other = C.MAVLink_command_long_message(
        4, 1, C.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    ).pack(gcs)
    v.datagram(arm_other, ("127.0.0.1", 5000))
    assert not any(m.get_type() == "COMMAND_ACK" for m in decoded()) and not v.autopilot.armed
    arm_me = C.MAVLink_command_long_message(
        3, 1, C.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    ).pack(gcs)
    v.datagram(arm_me, ("127.0.0.1", 5000))
    acks = [m for m in decoded() if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 2 and all(a.result == C.MAV_RESULT_ACCEPTED for a in acks)  # to both peers
    assert v.autopilot.armed and ("127.0.0.1", 5000) in v.peers


def _mission_item(seq, cmd, frame, p1=0.0, p2=0.0, x=0, y=0, z=0.0):
    return msn.Item(
        seq,
        frame,
        cmd,
        0,
        1,
        p1,
        p2,
        -1.0 if cmd == C.MAV_CMD_DO_CHANGE_SPEED else 0.0,
        0.0,
        x,
        y,
        z,
    )


def test_mission_flies_each_leg_at_its_do_change_speed_and_reports_every_item():
    ap, _ = _autopilot()
    reached, current = [], []
    ap.events.item_reached = reached.append
    ap.events.mission_current = current.append
    frame = ap.frame
    pts = [frame.to_geodetic(60.0, 0.0, 0.0), frame.to_geodetic(0.0, 0.0, 0.0)]
    wp = [(int(round(lat * 1e7)), int(round(lon * 1e7))) for lat, lon, _ in pts]
    rel = C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [
        _mission_item(0, C.MAV_CMD_DO_CHANGE_SPEED, msn.FRAME_MISSION, 1.0, 2.0),
        _mission_item(1, C.MAV_CMD_NAV_WAYPOINT, rel, 0.0, 1.0, *wp[0], 8.0),
        _mission_item(2, C.MAV_CMD_DO_CHANGE_SPEED, msn.FRAME_MISSION, 1.0, 6.0),
        _mission_item(3, C.MAV_CMD_NAV_WAYPOINT, rel, 0.0, 1.0, *wp[1], 8.0),
        _mission_item(4, C.MAV_CMD_NAV_LAND, rel, 0.0, 0.0, *wp[1], 0.0),
    ]
    ap.mission_changed(msn.MISSION, items)
    ap.arm()
    assert ap.start_mission()[0] == ACCEPTED
    speeds = {1: [], 3: []}
    for _ in range(int(120 / 0.02)):
        ap.step(0.02)
        if ap.mission_current in speeds and ap.in_air and ap.pos[2] > 7.0:
            speeds[ap.mission_current].append(float(np.hypot(*ap.body.velocity[:2])))
        if ap.mission_finished and not ap.armed:
            break
    assert ap.mission_finished and not ap.armed and ap.landed_state == ON_GROUND
    assert reached == [0, 1, 2, 3, 4] and current[-1] == 4
    assert max(speeds[1]) == pytest.approx(2.0, abs=0.3)  # the first leg at 2 m/s
    assert max(speeds[3]) == pytest.approx(6.0, abs=0.6)  # the way back at 6 m/s


def test_offboard_takeoff_from_the_ground_and_setpoint_loss_holds():
    ap, texts = _autopilot()
    wall = [0.0]
    ap.wall = lambda: wall[0]
    assert ap.set_mode(FlightMode.OFFBOARD)[0] == DENIED  # no setpoint yet
    ap.set_offboard_setpoint("position", ap.home_local + np.array([3.0, 0.0, 5.0]))
    assert ap.set_mode(FlightMode.OFFBOARD)[0] == ACCEPTED
    assert ap.arm()[0] == ACCEPTED
    for _ in range(int(10 / 0.02)):
        wall[0] += 0.002  # setpoints keep coming (the wall clock barely moves at 10x)
        ap.set_offboard_setpoint("position", ap.home_local + np.array([3.0, 0.0, 5.0]))
        ap.step(0.02)
    assert ap.landed_state == IN_AIR and ap.mode == FlightMode.OFFBOARD
    assert np.linalg.norm(ap.pos - ap.home_local - np.array([3.0, 0.0, 5.0])) < 0.5
    for _ in range(60):  # the simulator runs on, but no setpoint comes for 1.2 s of wall time
        wall[0] += 0.02
        ap.step(0.02)
    assert ap.mode == FlightMode.HOLD and any("offboard" in t for t in texts)


def test_offboard_loss_needs_the_input_read_and_the_vehicle_clock():
    """Measured on the 20-UAV demo at 10x: 319 losses declared after 0.50-0.69 wall s while the
    vehicle clock had moved 0.12-2.2 s, the simulator busy stepping with setpoints in its socket."""
    ap, texts = _autopilot()
    wall = [0.0]
    ap.wall = lambda: wall[0]
    ap.set_offboard_setpoint("position", ap.home_local + np.array([0.0, 0.0, 5.0]))
    assert ap.set_mode(FlightMode.OFFBOARD)[0] == ACCEPTED and ap.arm()[0] == ACCEPTED
    ap.heard_at = wall[0]
    for _ in range(100):  # a second of wall, two vehicle s: stepping, the socket not read
        wall[0] += 0.01
        ap.step(0.02)
    assert ap.mode == FlightMode.OFFBOARD
    ap.set_offboard_setpoint("position", ap.home_local + np.array([0.0, 0.0, 5.0]))
    for _ in range(9):  # read, and silent for 1.35 wall s, but the vehicle clock moved 0.81 s
        wall[0] += 0.15
        ap.heard_at = wall[0]
        ap.step(0.09)
    assert ap.mode == FlightMode.OFFBOARD
    for _ in range(3):  # silent on both clocks
        wall[0] += 0.05
        ap.heard_at = wall[0]
        ap.step(0.1)
    assert ap.mode == FlightMode.HOLD and any("offboard lost" in t for t in texts)


def test_a_stalled_simulator_does_not_blame_the_setpoints_for_its_own_stall():
    ap, texts = _autopilot()
    wall = [0.0]
    ap.wall = lambda: wall[0]
    ap.set_offboard_setpoint("position", ap.home_local + np.array([0.0, 0.0, 5.0]))
    assert ap.set_mode(FlightMode.OFFBOARD)[0] == ACCEPTED and ap.arm()[0] == ACCEPTED
    ap.step(0.02)
    wall[0] += 1.0  # the simulator itself did not run for a second (a loaded machine)
    ap.step(0.02)
    assert ap.mode == FlightMode.OFFBOARD


def _waypoint_mission(frame, points, alt, speed):
    rel = C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [_mission_item(0, C.MAV_CMD_DO_CHANGE_SPEED, msn.FRAME_MISSION, 1.0, speed)]
    for e, n in points:
        lat, lon, _ = frame.to_geodetic(e, n, 0.0)
        ll = (int(round(lat * 1e7)), int(round(lon * 1e7)))
        items.append(_mission_item(len(items), C.MAV_CMD_NAV_WAYPOINT, rel, 0.0, 0.0, *ll, alt))
    lat, lon, _ = frame.to_geodetic(*points[-1], 0.0)
    ll = (int(round(lat * 1e7)), int(round(lon * 1e7)))
    items.append(_mission_item(len(items), C.MAV_CMD_NAV_LAND, rel, 0.0, 0.0, *ll, 0.0))
    return items


def test_mission_waypoints_are_flown_through_like_the_flight_model():
    """PX4 flies a waypoint without a hold through, at its corner speed; the flight model's
    navigator does the same, so the same mission takes them the same time."""
    from couav.energy.model import WaypointMission
    from couav.energy.model.fly import fly

    points = [(20.0, 0.0), (40.0, 0.0), (60.0, 0.0), (60.0, 40.0), (20.0, 40.0)]
    ap, _ = _autopilot()
    ap.mission_changed(msn.MISSION, _waypoint_mission(ap.frame, points, 8.0, 4.0))
    ap.arm()
    assert ap.start_mission()[0] == ACCEPTED
    t, speed_on_line, at_items = 0.0, [], {}
    while t < 150 and not (ap.mission_finished and not ap.armed):
        ap.step(0.02)
        t += 0.02
        p = ap.pos
        if 15 < p[0] < 45 and abs(p[1]) < 1 and p[2] > 7:
            speed_on_line.append(float(np.hypot(*ap.body.velocity[:2])))
        at_items.setdefault(ap.mission_current, t)
    assert ap.mission_finished and not ap.armed
    assert min(speed_on_line) > 3.8  # through the points on a straight line at cruise
    corner = at_items[5] - at_items[4]  # the 90 degree corner at (60, 0) is not a stop either
    assert corner < 40.0 / 4.0 + 4.0
    model = fly(
        [ap.body.vehicle_type],
        [WaypointMission([[e, n, 8.0] for e, n in points], speed_mps=4.0)],
        dt=0.02,
    )
    # through the waypoints, from the first to the last corner (the take-offs differ: PX4 climbs
    # to MIS_TAKEOFF_ALT first; and PX4 counts a stop as reached inside the radius at any speed)
    mission_time = at_items[5] - at_items[2]
    reached = {e.item: e.time_s for e in model.events[0] if e.kind == "reached"}
    model_time = reached[3] - reached[0]
    assert mission_time == pytest.approx(model_time, abs=0.5)


def test_offboard_moving_setpoint_is_tracked_with_its_velocity():
    """A stream of (position, velocity) setpoints along a line at 4 m/s, one per vehicle second (a
    10 Hz wall stream at 10x): flown on time, not metres behind as a position-only stream is."""
    lags = {}
    for with_velocity in (True, False):
        ap, _ = _autopilot()
        wall = [0.0]
        ap.wall = lambda wall=wall: wall[0]
        start = ap.home_local + np.array([0.0, 0.0, 8.0])
        ap.set_offboard_setpoint("position", start)
        ap.set_mode(FlightMode.OFFBOARD)
        ap.arm()
        _run(ap, 8.0)
        v = np.array([4.0, 0.0, 0.0])
        t, errors = 0.0, []
        while t < 30.0:
            if abs(t - round(t)) < 1e-6:  # a new setpoint each vehicle second
                ap.set_offboard_setpoint("position", start + v * t, v if with_velocity else None)
            wall[0] += 0.002
            ap.step(0.02)
            t = round(t + 0.02, 6)
            if t > 10.0:
                errors.append(float(start[0] + v[0] * t - ap.pos[0]))
        lags[with_velocity] = float(np.mean(errors))
        assert ap.mode == FlightMode.OFFBOARD
    assert abs(lags[True]) < 0.5  # on its timeline
    assert lags[False] > 5.0  # the square-root law's lag at 4 m/s


def _agent_on_the_offboard_rule(monkeypatch, ahead_max_s):
    """The agent's trajectory flight (couav.agent.flight) on this autopilot's Offboard rule, as
    the 20-UAV demo flies at 10x and without MAVLink: a look at the telemetry every half vehicle
    second, a position once a vehicle second, each setpoint taking effect 0.2 vehicle s after it
    was sent. Returns the lags the agent published and the true ones (the vehicle's own position
    at the same stamps, against the same references)."""
    import asyncio

    from couav.agent import flight as fl
    from couav.agent.autopilot import Telemetry
    from couav.agent.params import AgentParams
    from couav.agent.trajectory import TimedPath
    from couav.transport.actions import Trajectory
    from tests.agent.test_trajectory import PublishedLags

    monkeypatch.setattr(fl, "POLL_S", 0.0)  # the vehicle's clock moves per look
    monkeypatch.setattr(fl, "SETPOINT_AHEAD_MAX_S", ahead_max_s)
    ap, _ = _autopilot()
    wall = [0.0]
    ap.wall = lambda: wall[0]
    frame = LocalFrame(_Cfg.home)
    home = frame.point(*ap.home_local)
    up = ap.home_local + np.array([0.0, 0.0, 10.0])

    def step():
        wall[0] += 0.002  # MAVSDK's resend keeps the setpoint current on the wall clock
        ap.step(0.02)

    ap.set_offboard_setpoint("position", up)
    ap.set_mode(FlightMode.OFFBOARD)
    ap.arm()
    for _ in range(400):
        ap.set_offboard_setpoint("position", up)
        step()

    class Link:
        def __init__(self):
            self.sent, self.due, self.setpoint = None, None, (up, None)
            self.fix, self.next_fix, self.history = (ap.t, ap.pos.copy()), ap.t + 0.7, {}

        def telemetry(self):
            for _ in range(25):  # half a vehicle second
                if self.sent is not None and ap.t >= self.due - 1e-9:
                    self.setpoint, self.sent = self.sent, None
                ap.set_offboard_setpoint("position", *self.setpoint)
                step()
                if ap.t >= self.next_fix - 1e-9:
                    self.fix, self.next_fix = (round(ap.t, 6), ap.pos.copy()), self.next_fix + 1.0
                    self.history[self.fix[0]] = self.fix[1]
            stamp, pos = self.fix
            p = frame.point(*pos)
            return Telemetry(
                connected=True, vehicle_time_s=ap.t, stamp_s=stamp, lat=p.lat, lon=p.lon,
                alt=p.alt, rel_alt=float(pos[2] - ap.home_local[2]), armed=True, in_air=True,
                mode="OFFBOARD", gps_ok=True, home=home,
            )  # fmt: skip

        async def follow(self, point, velocity_enu):
            e, n, u = frame.to_enu(point.lat, point.lon, point.alt)
            self.sent = (np.array([e, n, u]), np.asarray(velocity_enu, float))
            self.due = ap.t + 0.2

        async def stop_following(self):
            pass

    link = Link()
    flight = fl.Flight(link, params=lambda: AgentParams())
    flight.timeline_sync = sync = PublishedLags()
    start = ap.home_local[:2]
    a = Trajectory(points=((0, *start), (40, start[0] + 160.0, start[1])), alt=10, lead_s=0.0)
    asyncio.run(asyncio.wait_for(flight._do_trajectory(a), 60))
    assert ap.mode == FlightMode.OFFBOARD
    path = TimedPath(a.points, a.alt + ap.home_local[2])
    published, true = [], []
    for lag, s, vt in sync.published:
        if 20.0 < s < 36.0 and vt in link.history:  # on the move, settled; one row per position
            published.append(lag)
            true.append(path.lag_s(s, link.history[vt]))
    assert len(true) >= 10
    return float(np.median(published)), float(np.median(true))


def test_the_agents_aim_and_the_offboard_carry_on_compensate_different_delays(monkeypatch):
    """The setpoint aimed ahead by its telemetry's age and this autopilot carrying a moving
    setpoint on from its arrival do not count one delay twice: flown so, the vehicle trails its
    timeline by about the setpoint's delivery (0.2 s), not ahead of it; aimed at the position's
    stamp instead, it trails by that age as well. And the agent reads its lag as it truly is (it
    read a position period ahead at 10x: -1.02 s published against +0.13 s true, 20-UAV demo)."""
    published, true = _agent_on_the_offboard_rule(monkeypatch, ahead_max_s=1.0)
    assert 0.0 <= true < 0.35, true
    assert published == pytest.approx(true, abs=0.1)
    _, unaimed = _agent_on_the_offboard_rule(monkeypatch, ahead_max_s=0.0)
    assert unaimed > true + 0.2, (unaimed, true)
