"""A ground station on one :class:`~sim.mavlink.vehicle.MavlinkVehicle` in the test's own process:
MAVLink messages in, physics stepped by hand, what the vehicle sent back decoded. No sockets, no
real time: a minute of flight takes a few seconds of CPU."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as C

from couav.geo import GeoPoint, LocalFrame
from sim.clock import SimClock
from sim.mavlink.bodies import make_body
from sim.mavlink.vehicle import MavlinkVehicle

HOME = GeoPoint(31.887, 118.814, 10.0)  # the field logs' site
GCS = ("127.0.0.1", 14550)


class Cfg:
    vehicle_type = "quad-3s"
    home = HOME
    wind_enu = (0.0, 0.0)
    seed = 3


class Stepped:
    """One vehicle and a GCS (system 245) that beats at 1 Hz of its own (simulated) wall clock."""

    def __init__(self, autopilot="ardupilot", params=None, tuning=None, cfg=Cfg) -> None:
        self.sent: list[bytes] = []
        self.body = make_body(cfg, 1, np.zeros(3), tuning)
        self.clock = SimClock(speedup=1.0)
        self.frame = LocalFrame(cfg.home)
        self.v = MavlinkVehicle(
            1,
            self.body,
            self.frame,
            self.clock,
            GCS,
            lambda data, peer: self.sent.append(data) if peer == GCS else None,
            vehicle_type=self.body.mav_type,
            autopilot=autopilot,
            param_overrides=params,
        )
        self.wall = 0.0
        self.v.autopilot.gcs_silence = lambda: self.wall - self.last_beat
        self.v.autopilot.wall = lambda: self.wall
        self.last_beat = 0.0
        self.beating = True
        self._gcs = C.MAVLink(None, 245, 190)
        self._parser = C.MAVLink(None, 250, 191)
        self.msgs: list = []

    @property
    def ap(self):
        return self.v.autopilot

    def send(self, msg) -> list:
        self.v.datagram(msg.pack(self._gcs), GCS)
        return self.drain()

    def drain(self) -> list:
        out = [m for d in self.sent for m in (self._parser.parse_buffer(d) or [])]
        self.sent.clear()
        self.msgs += out
        return out

    def cmd(self, command: int, *params: float, frame: int | None = None) -> tuple[int, list[str]]:
        """COMMAND_LONG (or COMMAND_INT in ``frame``, params 5, 6 in degrees): its result and
        the texts sent with it."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        if frame is None:
            out = self.send(C.MAVLink_command_long_message(1, 1, command, 0, *p))
        else:
            out = self.send(
                C.MAVLink_command_int_message(
                    1, 1, frame, command, 0, 0, *p[:4], int(p[4] * 1e7), int(p[5] * 1e7), p[6]
                )
            )
        acks = [m.result for m in out if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1, out
        return acks[0], [m.text for m in out if m.get_type() == "STATUSTEXT"]

    def mode(self, number: int) -> tuple[int, list[str]]:
        return self.cmd(C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)

    def step(self, seconds: float) -> list:
        """Fly ``seconds``; a GCS heartbeat every simulated wall second while ``beating``.
        Returns every message the vehicle sent meanwhile."""
        first = len(self.msgs)
        for k in range(int(round(seconds / self.clock.dt))):
            self.v.step(self.clock.dt)
            self.clock.advance()
            if k % 50 == 49:
                self.wall += 1.0
                if self.beating:
                    self.last_beat = self.wall
                    self.send(
                        C.MAVLink_heartbeat_message(
                            C.MAV_TYPE_GCS, C.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                        )
                    )
                self.v.send_due(self.wall)
        self.drain()
        return self.msgs[first:]

    def texts(self) -> list[str]:
        return [m.text for m in self.msgs if m.get_type() == "STATUSTEXT"]

    def local(self) -> np.ndarray:
        """Where the vehicle reports it is: ENU from the frame's origin (where it stood), the
        height above home."""
        p = np.array(self.ap.pos, float)
        p[2] -= self.ap.home_local[2]
        return p

    def goto(self, east: float, north: float, up: float) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT, position only, ``up`` above home."""
        lat, lon, _ = self.frame.to_geodetic(east, north, 0.0)
        self.send(
            C.MAVLink_set_position_target_global_int_message(
                0,
                1,
                1,
                C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                0b110111111000,
                int(lat * 1e7),
                int(lon * 1e7),
                up,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    def upload(self, items: list) -> int:
        """A mission (MISSION_ITEM_INT messages, seq in order); the MISSION_ACK's result."""
        self.send(C.MAVLink_mission_count_message(1, 1, len(items), 0))
        out = []
        for it in items:
            out = self.send(it)
        return [m for m in out if m.get_type() == "MISSION_ACK"][-1].type

    def item(self, seq, command, east=0.0, north=0.0, alt=10.0, p1=0.0, p2=0.0, at=True):
        """A MISSION_ITEM_INT, relative altitude; ``at=False``: no position (0, 0)."""
        lat, lon, _ = self.frame.to_geodetic(east, north, 0.0)
        x, y = (int(lat * 1e7), int(lon * 1e7)) if at else (0, 0)
        frame = C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if command != 178 else C.MAV_FRAME_MISSION
        return C.MAVLink_mission_item_int_message(
            1, 1, seq, frame, command, 0, 1, p1, p2, 0, 0, x, y, alt, 0
        )

    def take_off(self, alt: float = 10.0) -> None:
        """GUIDED, arm, NAV_TAKEOFF, and hover at ``alt``."""
        self.step(1.0)
        assert self.mode(4)[0] == C.MAV_RESULT_ACCEPTED
        assert self.cmd(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == C.MAV_RESULT_ACCEPTED
        assert self.cmd(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt)[0] == C.MAV_RESULT_ACCEPTED
        self.step(alt / 0.8 + 4.0)
        assert abs(self.local()[2] - alt) < 0.6, self.local()
