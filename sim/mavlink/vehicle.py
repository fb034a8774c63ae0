"""One simulated vehicle on MAVLink: its system id, its UDP peer(s), its streams.

It answers what MAVSDK asks (commands with COMMAND_ACK, parameters, missions, message
requests and intervals, PING, TIMESYNC) the way its autopilot personality does (PX4 or
ArduPilot, ``sim/mavlink/personality.py``) and streams telemetry at
rates given in vehicle time. Rates are capped in wall time (``max_wall_hz``) so that a
high speed-up does not turn into thousands of packets per second, and the heartbeat is
kept at least at 1 Hz of wall time whatever the speed-up, because MAVSDK's connection
timeout (3 s) runs on the wall clock.

Messages addressed to another system, or to a component other than the autopilot, are
ignored.
"""

from __future__ import annotations

import logging
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as C

from couav.errors import ValidationError
from couav.geo import LocalFrame
from sim.clock import SimClock
from sim.mavlink.airframe import Airframe
from sim.mavlink.autopilot import ACCEPTED, DENIED, UNSUPPORTED, Events
from sim.mavlink.command import MavCommand, global_target
from sim.mavlink.mission import MISSION, Item, MissionServer
from sim.mavlink.params import ParamStore, param_value_frame, raw_param_int
from sim.mavlink.personality import Personality, personality

log = logging.getLogger(__name__)

AUTOPILOT_COMPONENT = C.MAV_COMP_ID_AUTOPILOT1

# Default stream rates in vehicle Hz, close to PX4's "normal" UDP profile.
DEFAULT_RATES_HZ: dict[int, float] = {
    C.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    C.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    C.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    C.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    C.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    C.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 5.0,
    C.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    C.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    C.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    C.MAVLINK_MSG_ID_ALTITUDE: 2.0,
    C.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    C.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    C.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}
# Messages that can be streamed or sent once on request.
STREAMABLE = frozenset(DEFAULT_RATES_HZ)
ONE_SHOT = frozenset({C.MAVLINK_MSG_ID_AUTOPILOT_VERSION, C.MAVLINK_MSG_ID_FLIGHT_INFORMATION})

SENSORS = (
    C.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | C.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | C.MAV_SYS_STATUS_SENSOR_3D_MAG
    | C.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | C.MAV_SYS_STATUS_SENSOR_GPS
    | C.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | C.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | C.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | C.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | C.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | C.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | C.MAV_SYS_STATUS_AHRS
    | C.MAV_SYS_STATUS_SENSOR_BATTERY
    | C.MAV_SYS_STATUS_PREARM_CHECK
)

Send = Callable[[bytes, tuple[str, int]], None]
MAX_PEERS = (
    8  # addresses a vehicle streams to: its configured one and the first others it hears from
)


@dataclass
class _Stream:
    interval_s: float  # vehicle seconds; <= 0 means off
    next_sim: float = 0.0
    last_wall: float = -math.inf


class MavlinkVehicle:
    """The MAVLink face of one simulated vehicle. Fed datagrams, sends datagrams."""

    def __init__(
        self,
        system_id: int,
        body: Airframe,
        frame: LocalFrame,
        clock: SimClock,
        peer: tuple[str, int],
        send: Send,
        *,
        vehicle_type: int = C.MAV_TYPE_QUADROTOR,
        seed: int = 0,
        max_wall_hz: float = 50.0,
        param_overrides: dict[str, float] | None = None,
        unix_epoch: float | None = None,
        autopilot: Personality | str = "px4",
    ) -> None:
        if not 1 <= system_id <= 250:
            raise ValidationError(f"system id must be in 1..250, got {system_id}", "system_id")
        self.system_id = system_id
        self.body = body
        self.frame = frame
        self.clock = clock
        self.vehicle_type = vehicle_type
        self.peers: list[tuple[str, int]] = [peer]
        self._send_raw = send
        self._rng = random.Random(seed * 7919 + system_id)
        self.max_wall_hz = max_wall_hz
        self._unix_epoch = time.time() if unix_epoch is None else unix_epoch
        self._mav = C.MAVLink(None, srcSystem=system_id, srcComponent=AUTOPILOT_COMPONENT)
        self._mav.robust_parsing = True
        self._parser = C.MAVLink(None, srcSystem=system_id, srcComponent=AUTOPILOT_COMPONENT)
        self._parser.robust_parsing = True
        self.personality = (
            autopilot if isinstance(autopilot, Personality) else personality(autopilot)
        )
        self.params: ParamStore = self.personality.make_params(
            body, {self.personality.system_id_param: system_id, **(param_overrides or {})}
        )
        self.autopilot = self.personality.make_logic(
            body,
            frame,
            self.params,
            Events(
                text=self.send_text,
                mission_current=lambda seq: self._send_mission_current(),
                item_reached=self._send_item_reached,
                home_changed=lambda: self._queue_now(C.MAVLINK_MSG_ID_HOME_POSITION),
            ),
            gcs_silence=lambda: time.monotonic() - self._last_gcs_wall,
        )
        self._last_gcs_wall = time.monotonic()
        self.missions = MissionServer(
            self.send,
            self._mission_changed,
            self._home_item if self.personality.home_item else None,
        )
        self.origin_local = np.array(
            body.gps().position, float
        )  # the EKF origin LOCAL_POSITION_NED is relative to
        self._streams = {mid: _Stream(1.0 / hz) for mid, hz in DEFAULT_RATES_HZ.items()}
        self._link_off_until = -math.inf
        self._pending_link_off = 0.0
        self._takeoff_time_unix_us = 0
        self._arming_time_unix_us = 0
        self.packets_in = self.packets_out = 0
        self._after_ack: list[int] = []
        self._last_reached = -1
        self._geo_cache: tuple | None = None
        self._wire_params()

    # --- parameters with side effects ------------------------------------------------
    def _wire_params(self) -> None:
        p = self.params
        p.on_set("SIM_BAT_SOC", lambda n, v: v >= 0 and self.body.set_soc(v))
        p.on_set("SIM_BAT_DRAIN", lambda n, v: self.body.set_drain_factor(v))
        p.on_set("SIM_GPS_FAIL", lambda n, v: self.body.set_gps_failed(bool(v)))
        p.on_set("SIM_LINK_OFF_S", lambda n, v: setattr(self, "_pending_link_off", v))

    @property
    def link_up(self) -> bool:
        return self.clock.now >= self._link_off_until

    # --- sending -----------------------------------------------------------------------
    def send(self, msg) -> None:
        if self.link_up:
            self.send_frame(msg.pack(self._mav))

    def send_frame(self, data: bytes) -> None:
        if not self.link_up:
            return
        for peer in self.peers:
            if self.params.get("SIM_LINK_LOSS") > 0 and self._rng.random() < self.params.get(
                "SIM_LINK_LOSS"
            ):
                continue
            self._send_raw(data, peer)
            self.packets_out += 1

    def send_text(self, severity: int, text: str) -> None:
        log.debug("uav%d: %s", self.system_id, text)
        self.send(C.MAVLink_statustext_message(severity, text[:50].encode()))

    # --- receiving ---------------------------------------------------------------------
    def datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """One UDP datagram from ``addr``: parse and handle every message in it."""
        if not self.link_up:
            return
        loss = self.params.get("SIM_LINK_LOSS")
        if loss > 0 and self._rng.random() < loss:
            return
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception as e:  # a malformed packet must never stop the vehicle
            log.debug("uav%d: bad packet from %s: %s", self.system_id, addr, e)
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA" or m.get_srcSystem() == self.system_id:
                continue
            tgt_sys = getattr(m, "target_system", 0)
            tgt_comp = getattr(m, "target_component", 0)
            if tgt_sys not in (0, self.system_id) or tgt_comp not in (0, AUTOPILOT_COMPONENT):
                continue
            if addr not in self.peers and len(self.peers) < MAX_PEERS:
                self.peers.append(addr)
            self.packets_in += 1
            handler = self._HANDLERS.get(m.get_type())
            if handler is not None:
                try:
                    handler(self, m)
                except Exception:  # a bug in one handler must not take the vehicle down
                    log.exception("uav%d: handling %s failed", self.system_id, m.get_type())
        if self._pending_link_off > 0:
            self._link_off_until = self.clock.now + self._pending_link_off
            self._pending_link_off = 0.0

    def _on_heartbeat(self, m) -> None:
        if m.type == C.MAV_TYPE_GCS or m.autopilot == C.MAV_AUTOPILOT_INVALID:
            self._last_gcs_wall = time.monotonic()
            self.autopilot.gcs_heartbeat()

    def _on_command(self, m) -> None:
        cmd = MavCommand.from_msg(m)
        log.debug("uav%d: command %d %s", self.system_id, cmd.command, cmd.params)
        before = self.autopilot.state_key
        result, _ = self._execute(cmd)
        if self.autopilot.state_key != before:
            # State a GCS shows: send it now rather than at the next 1 Hz heartbeat.
            self._queue_now(C.MAVLINK_MSG_ID_HEARTBEAT)
            self._queue_now(C.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
        self.send(
            C.MAVLink_command_ack_message(
                cmd.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            )
        )
        # Requested messages go after the ACK, as PX4 sends them.
        for mid in self._after_ack:
            self._send_message(mid, m.get_srcSystem(), m.get_srcComponent())
        self._after_ack = []

    def _execute(self, cmd: MavCommand) -> tuple[int, str]:
        """The flight logic's answer to a flight command, else the MAVLink side's own."""
        flight = self.autopilot.command(cmd)
        if flight is not None:
            return flight
        p = cmd.params
        c = cmd.command
        if c == C.MAV_CMD_DO_SET_HOME:
            return self._set_home(cmd)
        if c == C.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(int(p[0]), p[1])
        if c == C.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            if mid not in self._streams:
                return DENIED, "not a stream"
            s = self._streams[mid]
            self.send(
                C.MAVLink_message_interval_message(
                    mid, int(s.interval_s * 1e6) if s.interval_s > 0 else -1
                )
            )
            return ACCEPTED, ""
        if c == C.MAV_CMD_REQUEST_MESSAGE:
            return self._request(int(p[0]))
        if c == C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return self._request(C.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        if c == C.MAV_CMD_REQUEST_FLIGHT_INFORMATION:
            return self._request(C.MAVLINK_MSG_ID_FLIGHT_INFORMATION)
        return UNSUPPORTED, ""

    def _set_home(self, cmd: MavCommand) -> tuple[int, str]:
        ap = self.autopilot
        if cmd.params[0] >= 0.5:
            ap.home_local = np.array(ap.pos, float)
        else:
            ap.home_local = global_target(cmd, self.frame, ap.home_geo, ap.pos)
        self._queue_now(C.MAVLINK_MSG_ID_HOME_POSITION)
        return ACCEPTED, ""

    def _set_interval(self, mid: int, interval_us: float) -> tuple[int, str]:
        if mid not in self._streams:
            return DENIED, f"message {mid} is not streamed by this vehicle"
        s = self._streams[mid]
        if interval_us == 0:
            hz = DEFAULT_RATES_HZ[mid]
            s.interval_s = 1.0 / hz
        elif interval_us < 0:
            if mid == C.MAVLINK_MSG_ID_HEARTBEAT:
                return DENIED, "the heartbeat cannot be stopped"
            s.interval_s = 0.0
        else:
            s.interval_s = interval_us * 1e-6
        s.next_sim = self.clock.now
        return ACCEPTED, ""

    def _request(self, mid: int) -> tuple[int, str]:
        if mid in STREAMABLE or mid in ONE_SHOT:
            self._after_ack = self._after_ack + [mid]
            return ACCEPTED, ""
        return UNSUPPORTED, f"message {mid} is not provided"

    # --- parameters --------------------------------------------------------------------
    def _param_value(self, name: str, index: int | None = None) -> None:
        spec = self.params.spec(name)
        self.send_frame(
            param_value_frame(
                self._mav,
                name,
                self.params.get(name),
                spec.is_int,
                spec.mav_type,
                len(self.params),
                self.params.index(name) if index is None else index,
                bytewise=self.params.bytewise,
            )
        )

    def _on_param_request_list(self, m) -> None:
        for name in self.params.names():
            self._param_value(name)

    def _on_param_request_read(self, m) -> None:
        name = self.params.name_at(m.param_index) if m.param_index >= 0 else _param_name(m.param_id)
        if name is not None and name in self.params:
            self._param_value(name)
        elif self.params.errors:  # ArduPilot answers a name it does not have with nothing
            self._param_error(
                m, _param_name(m.param_id), m.param_index, C.MAV_PARAM_ERROR_DOES_NOT_EXIST
            )

    def _on_param_set(self, m) -> None:
        name = _param_name(m.param_id)
        if name not in self.params:
            if self.params.errors:
                self._param_error(m, name, -1, C.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        spec = self.params.spec(name)
        if not self.params.bytewise:  # ArduPilot: the value cast to the parameter's own type
            self._set_param(m, name, float(m.param_value), index=-1)
            return
        if m.param_type != spec.mav_type:
            self.send_text(C.MAV_SEVERITY_ERROR, f"{name}: wrong type {m.param_type}")
            self._param_error(
                m, name, self.params.index(name), 6
            )  # MAV_PARAM_ERROR_TYPE_UNSUPPORTED
            return
        raw = raw_param_int(m) if m.param_type == C.MAV_PARAM_TYPE_INT32 else None
        value = raw if raw is not None else ParamStore.from_wire(m.param_value, m.param_type)
        self._set_param(m, name, value)

    def _set_param(self, m, name: str, value: float, index: int | None = None) -> None:
        """Store and answer with the stored value; a value refused is a STATUSTEXT and a
        PARAM_ERROR (only this simulator's checked parameters, SIM_* among them, refuse)."""
        try:
            self.params.set(name, value)
        except ValidationError as e:
            self.send_text(C.MAV_SEVERITY_ERROR, str(e))
            code = (
                C.MAV_PARAM_ERROR_READ_ONLY
                if "read-only" in str(e)
                else C.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
            )
            self._param_error(m, name, self.params.index(name), code)
            return
        self._param_value(name, index)

    def _param_error(self, m, name: str, index: int, error: int) -> None:
        """PARAM_ERROR (MAVLink's answer to a failed read or write; MAVSDK 4 understands it)."""
        self.send(
            C.MAVLink_param_error_message(
                m.get_srcSystem(), m.get_srcComponent(), name.encode()[:16], index, error
            )
        )

    # --- missions ----------------------------------------------------------------------
    def _mission_changed(self, mission_type: int) -> None:
        if mission_type == MISSION:
            self._last_reached = -1
        self.autopilot.mission_changed(mission_type, self.missions.plans[mission_type])

    def _on_mission_count(self, m) -> None:
        self.missions.handle_count(m, time.monotonic())

    def _on_mission_item(self, m) -> None:
        self.missions.handle_item(m, time.monotonic())

    def _on_mission_request_list(self, m) -> None:
        self.missions.handle_request_list(m)

    def _on_mission_request(self, m) -> None:
        self.missions.handle_request(m)

    def _on_mission_clear_all(self, m) -> None:
        self.missions.handle_clear_all(m)

    def _home_item(self) -> Item:
        """Item 0 of an ArduPilot mission: where home is now."""
        h = self.autopilot.home_geo
        return Item(0, 0, C.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, _i7(h.lat), _i7(h.lon), h.alt)

    def _on_mission_set_current(self, m) -> None:
        result, _ = self.autopilot.set_mission_current(m.seq)
        self._send_mission_current()

    def _send_mission_current(self) -> None:
        self.send(C.MAVLink_mission_current_message(*self.autopilot.mission_status(False)))

    def _send_item_reached(self, seq: int) -> None:
        log.debug("uav%d: mission item %d reached", self.system_id, seq)
        self._last_reached = seq
        self.send(C.MAVLink_mission_item_reached_message(seq))

    # --- PING, TIMESYNC, legacy SET_MODE ----------------------------------------------------
    def _on_ping(self, m) -> None:
        if m.target_system == 0 and m.target_component == 0:
            self.send(
                C.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent())
            )

    def _on_timesync(self, m) -> None:
        if m.tc1 == 0:
            self.send(C.MAVLink_timesync_message(self.clock.boot_us() * 1000, m.ts1))

    def _on_position_target_local(self, m) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED frame, from the EKF origin): position, velocity,
        or both (a moving setpoint)."""
        if m.coordinate_frame not in (C.MAV_FRAME_LOCAL_NED, C.MAV_FRAME_LOCAL_OFFSET_NED):
            return
        self._position_target(
            m.type_mask,
            (m.y, m.x, -m.z),
            (m.vy, m.vx, -m.vz),
            self.origin_local
            if m.coordinate_frame == C.MAV_FRAME_LOCAL_NED
            else self.autopilot.pos,
        )

    def _on_position_target_global(self, m) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: lat/lon in 1e-7 degrees, altitude AMSL or above home."""
        base = None
        pos = None
        if not m.type_mask & 0b111:
            relative = m.coordinate_frame in (
                C.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            )
            amsl = m.alt + (self.autopilot.home_geo.alt if relative else 0.0)
            e, n, u = self.frame.to_enu(m.lat_int * 1e-7, m.lon_int * 1e-7, amsl)
            pos, base = (float(e), float(n), float(u)), np.zeros(3)
        self._position_target(m.type_mask, pos, (m.vy, m.vx, -m.vz), base)

    def _position_target(self, mask: int, pos_enu, vel_enu, base) -> None:
        if not mask & 0b111 and pos_enu is not None:  # x, y, z used
            # with vx, vy, vz too: a point of a trajectory, its velocity fed forward (PX4)
            velocity = None if mask & 0b111000 else np.asarray(vel_enu, float)
            self.autopilot.position_target(
                "position", np.asarray(base, float) + np.asarray(pos_enu, float), velocity
            )
        elif not mask & 0b111000:  # vx, vy, vz used
            self.autopilot.position_target("velocity", np.asarray(vel_enu, float))
        # acceleration, attitude and rate setpoints are not simulated: ignored

    def _on_set_mode(self, m) -> None:
        self.autopilot.set_mode_message(m.base_mode, m.custom_mode)

    _HANDLERS: dict[str, Callable] = {
        "HEARTBEAT": _on_heartbeat,
        "COMMAND_LONG": _on_command,
        "COMMAND_INT": _on_command,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "MISSION_COUNT": _on_mission_count,
        "MISSION_ITEM_INT": _on_mission_item,
        "MISSION_ITEM": _on_mission_item,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "MISSION_REQUEST_INT": _on_mission_request,
        "MISSION_REQUEST": _on_mission_request,
        "MISSION_CLEAR_ALL": _on_mission_clear_all,
        "MISSION_SET_CURRENT": _on_mission_set_current,
        "PING": _on_ping,
        "TIMESYNC": _on_timesync,
        "SET_MODE": _on_set_mode,
        "SET_POSITION_TARGET_LOCAL_NED": _on_position_target_local,
        "SET_POSITION_TARGET_GLOBAL_INT": _on_position_target_global,
    }

    # --- time ----------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        """One physics step of ``dt`` vehicle seconds (the fleet calls it)."""
        was_armed, was_air = self.autopilot.armed, self.autopilot.in_air
        self.autopilot.step(dt)
        now_us = self.unix_us()
        if self.autopilot.armed and not was_armed:
            self._arming_time_unix_us = now_us
        if self.autopilot.in_air and not was_air:
            self._takeoff_time_unix_us = now_us
        if self._link_off_until != -math.inf and self.link_up:
            self._link_off_until = -math.inf
            self.params.set("SIM_LINK_OFF_S", 0.0)

    def unix_us(self) -> int:
        return int((self._unix_epoch + self.clock.now) * 1e6)

    def _queue_now(self, mid: int) -> None:
        s = self._streams.get(mid)
        if s is not None:
            s.next_sim = self.clock.now
            s.last_wall = -math.inf

    def send_due(self, wall: float) -> None:
        """Send every stream that is due in vehicle time and allowed by the wall-time cap."""
        if not self.link_up:
            return
        now = self.clock.now
        min_wall = 1.0 / self.max_wall_hz
        for mid, s in self._streams.items():
            heartbeat_overdue = mid == C.MAVLINK_MSG_ID_HEARTBEAT and wall - s.last_wall >= 1.0
            if not heartbeat_overdue:
                if s.interval_s <= 0 or now < s.next_sim or wall - s.last_wall < min_wall:
                    continue
            self._send_message(mid)
            s.last_wall = wall
            s.next_sim = max(s.next_sim + s.interval_s, now) if s.interval_s > 0 else now + 1.0
        self.missions.poll(wall)

    # --- message builders ------------------------------------------------------------------
    def _send_message(self, mid: int, target_system: int = 0, target_component: int = 0) -> None:
        build = self._BUILDERS.get(mid)
        if build is not None:
            self.send(build(self))

    def _heartbeat(self):
        base, custom, status = self.autopilot.heartbeat()
        return C.MAVLink_heartbeat_message(
            self.vehicle_type, self.personality.autopilot, base, custom, status, 3
        )

    def _geo(self, enu) -> tuple[float, float, float]:
        lat, lon, alt = self.frame.to_geodetic(float(enu[0]), float(enu[1]), float(enu[2]))
        return float(lat), float(lon), float(alt)

    def set_geodetic(
        self, estimate: tuple[float, float, float], raw: tuple[float, float, float]
    ) -> None:
        """This step's estimate and raw fix in WGS-84, converted by the fleet for all vehicles at
        once."""
        self._geo_cache = (self.clock.steps, estimate, raw)

    def _geo_fix(self, raw: bool = False) -> tuple[float, float, float]:
        c = self._geo_cache
        if c is not None and c[0] == self.clock.steps:
            return c[2] if raw else c[1]
        fix = self._fix()
        return self._geo(fix.raw if raw and fix.raw is not None else fix.position)

    def _fix(self):
        return self.body.gps()

    def _global_position_int(self):
        fix = self._fix()
        lat, lon, alt = self._geo_fix()
        home_alt = self.autopilot.home_geo.alt
        v = fix.velocity
        yaw_ned = self.body.attitude[2] % (2 * math.pi)
        return C.MAVLink_global_position_int_message(
            self.clock.boot_ms(),
            _i7(lat),
            _i7(lon),
            int(alt * 1000),
            int((alt - home_alt) * 1000),
            _cm(v[1]),
            _cm(v[0]),
            _cm(-v[2]),
            int(math.degrees(yaw_ned) * 100) % 36000,
        )

    def _local_position_ned(self):
        fix = self._fix()
        d = fix.position - self.origin_local
        v = fix.velocity
        return C.MAVLink_local_position_ned_message(
            self.clock.boot_ms(), d[1], d[0], -d[2], v[1], v[0], -v[2]
        )

    def _attitude(self):
        roll, pitch, yaw = self.body.attitude
        return C.MAVLink_attitude_message(
            self.clock.boot_ms(), roll, pitch, _wrap(yaw), 0.0, 0.0, 0.0
        )

    def _attitude_quaternion(self):
        roll, pitch, yaw = self.body.attitude
        q = _quat(roll, pitch, yaw)
        return C.MAVLink_attitude_quaternion_message(self.clock.boot_ms(), *q, 0.0, 0.0, 0.0)

    def _gps_raw_int(self):
        fix = self._fix()
        lat, lon, alt = self._geo_fix(raw=True)
        v = fix.velocity
        speed = float(np.hypot(v[0], v[1]))
        cog = int(math.degrees(math.atan2(v[0], v[1])) * 100) % 36000 if speed > 0.2 else 65535
        if not fix.ok:
            return C.MAVLink_gps_raw_int_message(
                self.clock.boot_us(), C.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 0, 65535, 0
            )
        return C.MAVLink_gps_raw_int_message(
            self.clock.boot_us(),
            C.GPS_FIX_TYPE_3D_FIX,
            _i7(lat),
            _i7(lon),
            int(alt * 1000),
            int(fix.eph_m * 100),
            int(fix.epv_m * 100),
            int(speed * 100),
            cog,
            fix.satellites,
            int(alt * 1000),
            int(fix.eph_m * 1000),
            int(fix.epv_m * 1000),
            300,
            0,
            0,
        )

    def _sys_status(self):
        ap = self.autopilot
        health = SENSORS
        if not self._fix().ok:
            health &= ~C.MAV_SYS_STATUS_SENSOR_GPS
        if not self.autopilot.armable:
            health &= ~C.MAV_SYS_STATUS_PREARM_CHECK
        if ap.battery_level >= 2:
            health &= ~C.MAV_SYS_STATUS_SENSOR_BATTERY
        return C.MAVLink_sys_status_message(
            SENSORS,
            SENSORS,
            health,
            250,
            int(self.body.voltage * 1000),
            int(self.body.current * 100),
            self.autopilot.battery_remaining_pct,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _battery_status(self):
        b = self.body
        cells = max(1, int(b.cells))
        per_cell = int(b.voltage / cells * 1000)
        voltages = [per_cell] * min(cells, 10) + [65535] * (10 - min(cells, 10))
        ext = [per_cell if i < cells - 10 else 0 for i in range(4)]
        consumed = int((1.0 - b.soc) * b.capacity_mah)
        charge = {
            0: C.MAV_BATTERY_CHARGE_STATE_OK,
            1: C.MAV_BATTERY_CHARGE_STATE_LOW,
            2: C.MAV_BATTERY_CHARGE_STATE_CRITICAL,
            3: C.MAV_BATTERY_CHARGE_STATE_EMERGENCY,
        }[self.autopilot.battery_level]
        return C.MAVLink_battery_status_message(
            0,
            C.MAV_BATTERY_FUNCTION_ALL,
            C.MAV_BATTERY_TYPE_LIPO,
            32767,
            voltages,
            int(b.current * 100),
            consumed,
            -1,
            self.autopilot.battery_remaining_pct,
            0,
            charge,
            ext,
            0,
            0,
        )

    def _extended_sys_state(self):
        return C.MAVLink_extended_sys_state_message(
            C.MAV_VTOL_STATE_UNDEFINED, self.autopilot.landed_state
        )

    def _home_position(self):
        ap = self.autopilot
        h = ap.home_local
        lat, lon, alt = self._geo(h)
        d = h - self.origin_local
        return C.MAVLink_home_position_message(
            _i7(lat),
            _i7(lon),
            int(alt * 1000),
            d[1],
            d[0],
            -d[2],
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self.clock.boot_us(),
        )

    def _altitude(self):
        fix = self._fix()
        amsl = self.frame.origin.alt + float(fix.position[2])
        home_alt = self.autopilot.home_geo.alt
        local = float(fix.position[2] - self.origin_local[2])
        return C.MAVLink_altitude_message(
            self.clock.boot_us(),
            amsl,
            amsl,
            local,
            amsl - home_alt,
            math.nan,
            max(0.0, amsl - home_alt),
        )

    def _vfr_hud(self):
        v = self.body.velocity
        air = v - self.body.wind
        yaw_ned = self.body.attitude[2] % (2 * math.pi)
        throttle = (
            int(min(100, max(0, 50 * self.body.power_w / max(1.0, self._hover_power()))))
            if self.autopilot.armed
            else 0
        )
        fix = self._fix()
        return C.MAVLink_vfr_hud_message(
            float(np.linalg.norm(air[:2])),
            float(np.hypot(v[0], v[1])),
            int(math.degrees(yaw_ned)) % 360,
            throttle,
            self.frame.origin.alt + float(fix.position[2]),
            float(v[2]),
        )

    def _hover_power(self) -> float:
        return getattr(self.body, "hover_power_w", 150.0)

    def _system_time(self):
        return C.MAVLink_system_time_message(self.unix_us(), self.clock.boot_ms())

    def _mission_current(self):
        # Unlike PX4, the last MISSION_ITEM_REACHED is repeated with every periodic MISSION_CURRENT:
        # a GCS that lost it (a dropped packet, a reconnection resets MAVSDK's progress) still
        # learns that the mission finished.
        ap = self.autopilot
        if 0 <= self._last_reached <= ap.mission_current:  # not one from before a restart
            self.send(C.MAVLink_mission_item_reached_message(self._last_reached))
        return C.MAVLink_mission_current_message(*ap.mission_status(True))

    def _autopilot_version(self):
        major, minor, patch = self.personality.version
        sw = (major << 24) | (minor << 16) | (patch << 8) | 0xFF
        uid = 0x434F554156000000 | self.system_id  # "COUAV" + system id
        return C.MAVLink_autopilot_version_message(
            self.personality.capabilities,
            sw,
            0,
            0,
            0,
            list(b"couavsim"),
            [0] * 8,
            [0] * 8,
            0,
            0,
            uid,
            [0] * 18,
        )

    def _flight_information(self):
        return C.MAVLink_flight_information_message(
            self.clock.boot_ms(),
            self._arming_time_unix_us,
            self._takeoff_time_unix_us,
            self.system_id,
        )

    _BUILDERS: dict[int, Callable] = {
        C.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
        C.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
        C.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
        C.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
        C.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position_ned,
        C.MAVLINK_MSG_ID_ATTITUDE: _attitude,
        C.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_quaternion,
        C.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw_int,
        C.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
        C.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
        C.MAVLINK_MSG_ID_ALTITUDE: _altitude,
        C.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
        C.MAVLINK_MSG_ID_SYSTEM_TIME: _system_time,
        C.MAVLINK_MSG_ID_MISSION_CURRENT: _mission_current,
        C.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _autopilot_version,
        C.MAVLINK_MSG_ID_FLIGHT_INFORMATION: _flight_information,
    }


def _param_name(pid) -> str:
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.split("\x00", 1)[0]


def _i7(deg: float) -> int:
    return int(round(deg * 1e7))


def _cm(v: float) -> int:
    return int(round(v * 100))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
