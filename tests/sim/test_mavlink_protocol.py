"""The simulator's MAVLink as bytes on the wire (pymavlink, no MAVSDK): addressing, ACK results,
PING/TIMESYNC, message intervals and requests, mission protocol refusals."""

from __future__ import annotations

import socket
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as C

from .mavsdk_harness import start_sim

pytestmark = pytest.mark.slow
SPEEDUP = 10.0


class Gcs:
    """A bare ground station: listens where vehicle ``sysid`` sends, answers to where it came
    from."""

    def __init__(self, port: int, sysid: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.target = sysid
        self.mav = C.MAVLink(None, srcSystem=245, srcComponent=190)
        self.mav.robust_parsing = True
        self.peer = None
        self.backlog: list = []

    def close(self) -> None:
        self.sock.close()

    def recv(self, seconds: float):
        """Every message received within ``seconds`` of wall time (from now on)."""
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            self.peer = addr
            out.extend(m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA")
        return out

    def wait(self, mtype: str, seconds: float = 2.0, pred=lambda m: True):
        """The first matching message, looking first at what earlier waits received and skipped."""
        end = time.monotonic() + seconds
        while True:
            for i, m in enumerate(self.backlog):
                if m.get_type() == mtype and pred(m):
                    del self.backlog[: i + 1]
                    return m
            self.backlog.clear()
            if time.monotonic() >= end:
                return None
            self.backlog.extend(self.recv(0.05))

    def send(self, msg) -> None:
        if self.peer is None:
            self.recv(1.0)
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def command(self, cmd: int, *params: float, target: int | None = None):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(
            C.MAVLink_command_long_message(self.target if target is None else target, 1, cmd, 0, *p)
        )
        return self.wait("COMMAND_ACK", 1.0, lambda m: m.command == cmd)


@pytest.fixture(scope="module")
def sim():
    with start_sim(uavs=2, speedup=SPEEDUP) as s:
        yield s


@pytest.fixture()
def gcs(sim):
    g = Gcs(sim.base_port + 2, 2)
    try:
        assert g.wait("HEARTBEAT", 5.0) is not None
        yield g
    finally:
        g.close()


def test_heartbeat_is_px4_quadrotor_and_beats_in_wall_time(gcs):
    msgs = gcs.recv(1.0)
    hbs = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert all(m.get_srcSystem() == 2 and m.get_srcComponent() == 1 for m in msgs)
    assert hbs[0].autopilot == C.MAV_AUTOPILOT_PX4 and hbs[0].type == C.MAV_TYPE_QUADROTOR
    assert hbs[0].base_mode & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hbs[0].base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED
    assert hbs[0].custom_mode == (4 << 16) | (3 << 24)  # AUTO / LOITER: MAVSDK's "Hold"
    times = [m.time_boot_ms for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    span_s = (times[-1] - times[0]) / 1000.0
    # ~10 vehicle seconds per wall second (less when the shared machine is loaded: the clock slips)
    assert 4.0 <= span_s <= 12.5
    assert (
        abs(len(hbs) - span_s) <= 3.0
    )  # 1 Hz of vehicle time however fast it runs (window edges: +-1 each)


def test_ignores_messages_for_another_system(gcs):
    assert (
        gcs.command(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target=99)
        is None
    )
    ack = gcs.command(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack is not None and ack.result == C.MAV_RESULT_ACCEPTED
    assert ack.target_system == 245 and ack.target_component == 190


def test_autopilot_version_on_request(gcs):
    gcs.command(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    v = gcs.wait("AUTOPILOT_VERSION", 1.0)
    assert v is not None
    assert v.capabilities & C.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert v.capabilities & C.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert v.flight_sw_version >> 24 == 1
    ack = gcs.command(C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)  # the legacy request
    assert ack.result == C.MAV_RESULT_ACCEPTED and gcs.wait("AUTOPILOT_VERSION", 1.0) is not None


def test_unknown_command_is_unsupported_and_bad_ones_denied(gcs):
    assert gcs.command(C.MAV_CMD_USER_1).result == C.MAV_RESULT_UNSUPPORTED
    assert gcs.command(C.MAV_CMD_REQUEST_MESSAGE, 9999).result == C.MAV_RESULT_UNSUPPORTED
    assert gcs.command(C.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5).result == C.MAV_RESULT_DENIED
    assert gcs.command(C.MAV_CMD_NAV_TAKEOFF).result == C.MAV_RESULT_DENIED  # disarmed
    assert (
        gcs.command(C.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == C.MAV_RESULT_DENIED
    )  # offboard, no setpoints
    assert gcs.command(C.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == C.MAV_RESULT_ACCEPTED


def test_message_interval_is_honoured_in_vehicle_time(gcs):
    gpi = C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert (
        gcs.command(C.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 1e6).result == C.MAV_RESULT_ACCEPTED
    )  # 1 Hz
    gcs.recv(0.3)
    got = [m.time_boot_ms for m in gcs.recv(2.0) if m.get_type() == "GLOBAL_POSITION_INT"]
    assert (
        len(got) >= 8 and abs(len(got) - 1 - (got[-1] - got[0]) / 1000.0) <= 1.5
    )  # 1 Hz of vehicle time
    assert (
        gcs.command(C.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, -1).result == C.MAV_RESULT_ACCEPTED
    )  # off
    gcs.recv(0.3)
    assert not any(m.get_type() == "GLOBAL_POSITION_INT" for m in gcs.recv(1.0))
    assert (
        gcs.command(C.MAV_CMD_SET_MESSAGE_INTERVAL, gpi, 0).result == C.MAV_RESULT_ACCEPTED
    )  # default
    gcs.recv(0.3)
    got = [m.time_boot_ms for m in gcs.recv(1.0) if m.get_type() == "GLOBAL_POSITION_INT"]
    span_s = (got[-1] - got[0]) / 1000.0
    assert len(got) <= 55  # 10 Hz of vehicle time would be ~100 per wall second: capped at 50
    assert (
        len(got) < 10 * span_s - 5 or span_s < 5
    )  # fewer than the vehicle-time rate asks, i.e. capped
    assert (
        gcs.command(C.MAV_CMD_SET_MESSAGE_INTERVAL, C.MAVLINK_MSG_ID_HEARTBEAT, -1).result
        == C.MAV_RESULT_DENIED
    )


def test_ping_and_timesync_are_answered(gcs):
    gcs.send(C.MAVLink_ping_message(123456, 7, 0, 0))
    pong = gcs.wait("PING", 1.0, lambda m: m.seq == 7)
    assert pong is not None and pong.time_usec == 123456 and pong.target_system == 245
    gcs.send(C.MAVLink_timesync_message(0, 987654321))
    ts = gcs.wait("TIMESYNC", 1.0, lambda m: m.ts1 == 987654321)
    assert ts is not None and ts.tc1 > 0


def test_parameter_protocol_bytewise_and_errors(gcs):
    gcs.send(C.MAVLink_param_request_read_message(2, 1, b"CAL_ACC0_ID", -1))
    pv = gcs.wait("PARAM_VALUE", 1.0, lambda m: m.param_id == "CAL_ACC0_ID")
    assert pv.param_type == C.MAV_PARAM_TYPE_INT32
    assert (
        struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 1310988
    )  # bytes, not a float cast
    gcs.send(C.MAVLink_param_request_read_message(2, 1, b"", 0))  # by index
    first = gcs.wait("PARAM_VALUE", 1.0, lambda m: m.param_index == 0)
    assert first is not None and first.param_count > 20
    gcs.send(C.MAVLink_param_request_read_message(2, 1, b"NOPE", -1))
    err = gcs.wait("PARAM_ERROR", 1.0)
    assert err is not None and err.error == C.MAV_PARAM_ERROR_DOES_NOT_EXIST
    gcs.send(
        C.MAVLink_param_set_message(
            2,
            1,
            b"MAV_SYS_ID",
            struct.unpack("<f", struct.pack("<i", 7))[0],
            C.MAV_PARAM_TYPE_INT32,
        )
    )
    err = gcs.wait("PARAM_ERROR", 1.0)
    assert err is not None and err.error == C.MAV_PARAM_ERROR_READ_ONLY


def test_mission_upload_refused_item_keeps_old_plan(gcs):
    def item(seq, cmd, lat=47.3978, lon=8.5456, frame=C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        return C.MAVLink_mission_item_int_message(
            2, 1, seq, frame, cmd, 0, 1, 0, 1, 0, 0, int(lat * 1e7), int(lon * 1e7), 10.0, 0
        )

    def upload(items):
        gcs.send(C.MAVLink_mission_count_message(2, 1, len(items), 0))
        for it in items:
            req = gcs.wait("MISSION_REQUEST_INT", 1.0)
            if req is None:
                break
            assert req.seq == it.seq
            gcs.send(it)
        return gcs.wait("MISSION_ACK", 1.0)

    ack = upload([item(0, C.MAV_CMD_NAV_WAYPOINT), item(1, C.MAV_CMD_NAV_WAYPOINT)])
    assert ack.type == C.MAV_MISSION_ACCEPTED
    ack = upload([item(0, C.MAV_CMD_NAV_WAYPOINT), item(1, C.MAV_CMD_DO_JUMP)])
    assert ack.type == C.MAV_MISSION_UNSUPPORTED
    ack = upload([item(0, C.MAV_CMD_NAV_WAYPOINT, frame=C.MAV_FRAME_LOCAL_NED)])
    assert ack.type == C.MAV_MISSION_UNSUPPORTED_FRAME
    gcs.send(C.MAVLink_mission_request_list_message(2, 1, 0))
    count = gcs.wait("MISSION_COUNT", 1.0)
    assert count.count == 2  # the refused uploads left the accepted plan in place
    gcs.send(C.MAVLink_mission_ack_message(2, 1, 0, 0))  # end the download
    assert gcs.command(C.MAV_CMD_MISSION_START, 0, 1).result == C.MAV_RESULT_ACCEPTED
    hb = gcs.wait("HEARTBEAT", 1.0, lambda m: m.custom_mode == (4 << 16) | (4 << 24))
    assert hb is not None  # AUTO / MISSION
    assert gcs.command(C.MAV_CMD_DO_SET_MISSION_CURRENT, 1).result == C.MAV_RESULT_ACCEPTED
    assert gcs.wait("MISSION_CURRENT", 1.0, lambda m: m.seq == 1) is not None
    assert gcs.command(C.MAV_CMD_DO_SET_MISSION_CURRENT, 5).result == C.MAV_RESULT_DENIED
    assert (
        gcs.command(C.MAV_CMD_DO_SET_MODE, 1, 4, 3).result == C.MAV_RESULT_ACCEPTED
    )  # back to Hold
    gcs.send(C.MAVLink_mission_clear_all_message(2, 1, 0))
    assert gcs.wait("MISSION_ACK", 1.0).type == C.MAV_MISSION_ACCEPTED
    gcs.send(C.MAVLink_mission_request_list_message(2, 1, 0))
    assert gcs.wait("MISSION_COUNT", 1.0).count == 0
    assert (
        gcs.command(C.MAV_CMD_MISSION_START, 0, 0).result == C.MAV_RESULT_DENIED
    )  # nothing to fly
