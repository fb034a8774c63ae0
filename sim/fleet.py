"""N simulated MAVLink vehicles in one process: one asyncio loop, fixed physics steps.

Vehicle i (1-based) has MAVLink system id i and its own UDP socket on 127.0.0.1; it
sends to 127.0.0.1:(base_port + i), where an agent listens with
``udpin://127.0.0.1:<base_port + i>``, and answers whatever address packets come from.
Physics steps at a fixed ``dt`` of vehicle time for every vehicle together, paced by
:class:`sim.clock.SimClock`; telemetry goes out between steps.
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from couav.errors import ValidationError, check_number
from couav.geo import GeoPoint, LocalFrame, grid_positions
from couav.records import Battery, RecordMeta, RecordWriter
from sim.clock import SimClock
from sim.mavlink.personality import personality
from sim.mavlink.vehicle import MavlinkVehicle

log = logging.getLogger(__name__)

DEFAULT_HOME = GeoPoint(47.397742, 8.545594, 488.0)  # PX4 SITL's default home (Zurich)
DEFAULT_BASE_PORT = 14540


@dataclass(frozen=True)
class FleetConfig:
    uavs: int = 1
    base_port: int = DEFAULT_BASE_PORT
    home: GeoPoint = DEFAULT_HOME
    spacing_m: float = 5.0
    vehicle_type: str = "quad-3s"
    wind_enu: tuple[float, float] = (0.0, 0.0)  # m/s, the direction the air moves toward
    speedup: float = 1.0
    seed: int = 0
    record_dir: Path | None = None
    record_hz: float = 5.0  # the GPS rate: one row per fix, as the offline mode writes
    dt: float = 0.02
    max_wall_hz: float = 50.0
    host: str = "127.0.0.1"
    only: tuple[int, ...] = ()
    """System ids (of 1..uavs) to simulate here, the others elsewhere: one vehicle per companion
    computer, each at its own place in the fleet's grid (empty: all of them)."""
    autopilot: str = "px4"  # the personality: px4 or ardupilot (sim/mavlink/personality.py)
    param_file: Path | None = None  # parameters every vehicle boots with (ArduPilot's format)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "uavs", check_number(self.uavs, "uavs", lo=1, hi=250, integer=True)
        )  # 4.0 is 4
        object.__setattr__(self, "only", tuple(self.only))
        for k in self.only:
            check_number(k, "only", lo=1, hi=self.uavs, integer=True)
        if len(set(self.only)) != len(self.only):
            raise ValidationError(f"a system id is given twice in {list(self.only)}", "only")
        personality(self.autopilot)  # an unknown name is refused here, before anything opens
        if not 0 <= self.base_port <= 65535 - self.uavs:
            raise ValidationError(
                f"base port {self.base_port} + {self.uavs} vehicles leaves 1..65535", "base_port"
            )
        check_number(self.spacing_m, "spacing", lo=0)  # m
        if not all(math.isfinite(w) for w in self.wind_enu) or math.hypot(*self.wind_enu) > 40:
            raise ValidationError(
                f"wind must be finite and at most 40 m/s, got {self.wind_enu!r}", "wind"
            )
        check_number(self.record_hz, "record_hz", lo=0, lo_open=True, hi=1 / self.dt)  # Hz

    def address(self, system_id: int) -> str:
        """The URL an agent gives MAVSDK to reach vehicle ``system_id``."""
        return f"udpin://{self.host}:{self.base_port + system_id}"


RECORD_COLUMNS = [
    "t",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "voltage",
    "current",
    "power",
    "payload_kg",
    "mode",
    "armed",
    "tx",
    "ty",
    "tz",
    "cmd_speed",
]
TRUTH_COLUMNS = ["airspeed", "wind_x", "wind_y"]

BodyFactory = Callable[..., object]  # (config, system id, position, overrides) -> body


def _default_body(config: FleetConfig, system_id: int, position: np.ndarray, overrides=None):
    from sim.mavlink.bodies import make_body

    return make_body(config, system_id, position, overrides)


class _Endpoint(asyncio.DatagramProtocol):
    def __init__(self, vehicle_ref: list) -> None:
        self._ref = vehicle_ref

    def datagram_received(self, data: bytes, addr) -> None:
        if self._ref:
            self._ref[0].datagram(data, addr)

    def error_received(self, exc) -> None:  # ICMP port unreachable while no agent listens: normal
        pass


class SimFleet:
    """The vehicles, their sockets and their records. ``run`` until ``stop`` is set."""

    def __init__(self, config: FleetConfig, body_factory: BodyFactory = _default_body) -> None:
        self.config = config
        self.frame = LocalFrame(config.home)
        self.clock = SimClock(speedup=config.speedup, dt=config.dt)
        self.vehicles: list[MavlinkVehicle] = []
        self._transports: list[asyncio.DatagramTransport] = []
        self._writers: list[tuple[RecordWriter, RecordWriter]] = []
        self._body_factory = body_factory
        self._next_record = 0.0
        self._unix_epoch = time.time()
        self.personality = personality(config.autopilot)
        self.param_values: dict[str, float] = {}
        self.param_renames: dict[str, str] = {}  # 3.x names of the file read as their new ones
        if config.param_file is not None:
            self.param_values, self.param_renames = self.personality.load_params(config.param_file)

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        positions = grid_positions(self.config.uavs, self.config.spacing_m)
        ids = self.config.only or tuple(range(1, self.config.uavs + 1))
        tuning = self.personality.body_overrides(self.param_values)
        bodies = [self._body_factory(self.config, k, positions[k - 1], tuning) for k in ids]
        try:
            for sysid, body in zip(ids, bodies):
                ref: list = []
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.bind((self.config.host, 0))
                transport, _ = await loop.create_datagram_endpoint(
                    lambda r=ref: _Endpoint(r), sock=sock
                )
                self._transports.append(transport)
                vehicle = MavlinkVehicle(
                    sysid,
                    body,
                    self.frame,
                    self.clock,
                    (self.config.host, self.config.base_port + sysid),
                    transport.sendto,
                    vehicle_type=getattr(body, "mav_type", 2),
                    seed=self.config.seed,
                    max_wall_hz=self.config.max_wall_hz,
                    unix_epoch=self._unix_epoch,
                    autopilot=self.personality,
                    param_overrides=self.param_values,
                )
                ref.append(vehicle)
                self.vehicles.append(vehicle)
            if self.config.record_dir is not None:
                try:
                    for v in self.vehicles:
                        self._writers.append(self._open_records(v))
                except OSError as e:
                    raise ValidationError(
                        f"cannot write flight records in {self.config.record_dir}: {e.strerror}",
                        "record",
                    ) from None
        except BaseException:
            self.close()
            raise

    def _open_records(self, v: MavlinkVehicle) -> tuple[RecordWriter, RecordWriter]:
        """``uavI.csv`` (GPS-measured, as a field log) and ``uavI.truth.csv``, as the offline mode
        writes them."""
        b = v.body
        vt = getattr(b, "vehicle_type", None)
        common = dict(
            uav_id=f"uav{v.system_id}",
            uav_type=getattr(vt, "name", self.config.vehicle_type),
            source="sim",
            mass_kg=getattr(b, "mass_kg", None),
            payload_kg=getattr(b, "payload_kg", 0.0),
            battery=Battery(int(b.cells), float(b.capacity_mah)),
            origin=self.config.home.as_dict(),
        )
        extra = {
            "seed": self.config.seed,
            "speedup": self.config.speedup,
            "system_id": v.system_id,
            "wind_enu": list(self.config.wind_enu),
            "autopilot": self.config.autopilot,
        }
        d = Path(self.config.record_dir)
        measured = RecordWriter(
            d / f"uav{v.system_id}.csv",
            RECORD_COLUMNS,
            RecordMeta(
                **common,
                notes="couav sim (MAVLink mode): GPS-measured position",
                extra={**extra, "position": "gps"},
            ),
        )
        true = RecordWriter(
            d / f"uav{v.system_id}.truth.csv",
            RECORD_COLUMNS + TRUTH_COLUMNS,
            RecordMeta(
                **common,
                notes="couav sim (MAVLink mode): true position",
                extra={**extra, "position": "true"},
            ),
        )
        return measured, true

    def _record(self) -> None:
        t = self.clock.now
        for v, (measured, true) in zip(self.vehicles, self._writers):
            b, ap = v.body, v.autopilot
            tgt = ap.target
            fix = b.gps()
            raw = fix.raw if fix.raw is not None else fix.position
            row = {
                "t": t,
                "voltage": b.voltage,
                "current": b.current,
                "power": b.power_w,
                "payload_kg": getattr(b, "payload_kg", 0.0),
                "mode": ap.mode_label,
                "armed": ap.armed,
                "tx": None if tgt is None else tgt[0],
                "ty": None if tgt is None else tgt[1],
                "tz": None if tgt is None else max(0.0, tgt[2]),
                "cmd_speed": ap.cruise_speed,
            }
            if fix.ok:
                measured.write_row(
                    {
                        **row,
                        "x": raw[0],
                        "y": raw[1],
                        "z": raw[2],
                        "vx": fix.velocity[0],
                        "vy": fix.velocity[1],
                        "vz": fix.velocity[2],
                    }
                )
            p, vel, w = b.position, b.velocity, b.wind
            true.write_row(
                {
                    **row,
                    "x": p[0],
                    "y": p[1],
                    "z": p[2],
                    "vx": vel[0],
                    "vy": vel[1],
                    "vz": vel[2],
                    "airspeed": float(np.linalg.norm(vel - w)),
                    "wind_x": w[0],
                    "wind_y": w[1],
                }
            )

    def step(self, n: int = 1) -> None:
        """Advance every vehicle by ``n`` physics steps (recording as due)."""
        dt = self.clock.dt
        for _ in range(n):
            for v in self.vehicles:
                v.step(dt)
            self.clock.advance()
            if self._writers and self.clock.now + 1e-9 >= self._next_record:
                self._record()
                self._next_record += 1.0 / self.config.record_hz

    async def run(self, stop: asyncio.Event) -> None:
        """Step and stream in real time (times the speed-up) until ``stop`` is set."""
        max_catch_up = max(1, int(0.1 * self.config.speedup / self.clock.dt))
        while not stop.is_set():
            # the loop has just delivered every datagram that waited: input is read up to now
            # (the steps below read none, and at 10x a catch-up of twenty vehicles under load
            # takes longer than the offboard timeout)
            heard = time.monotonic()
            for v in self.vehicles:
                v.autopilot.heard_at = heard
            n = min(self.clock.steps_due(), max_catch_up)
            if n:
                self.step(n)
            self._convert_positions()
            wall = time.monotonic()
            for v in self.vehicles:
                v.send_due(wall)
            await asyncio.sleep(min(0.01, max(0.001, self.clock.wall_until_next_step())))

    def _convert_positions(self) -> None:
        """Every vehicle's estimate and raw GPS fix to WGS-84 in one pymap3d call (it is costly per
        call)."""
        fixes = [v.body.gps() for v in self.vehicles]
        pts = np.array(
            [f.position for f in fixes] + [f.position if f.raw is None else f.raw for f in fixes],
            float,
        )
        lat, lon, alt = self.frame.to_geodetic(pts[:, 0], pts[:, 1], pts[:, 2])
        n = len(fixes)
        for i, v in enumerate(self.vehicles):
            v.set_geodetic(
                (float(lat[i]), float(lon[i]), float(alt[i])),
                (float(lat[n + i]), float(lon[n + i]), float(alt[n + i])),
            )

    def close(self) -> None:
        for measured, true in self._writers:
            measured.close()
            true.close()
        self._writers.clear()
        for t in self._transports:
            t.close()
        self._transports.clear()


async def run_fleet(
    config: FleetConfig,
    stop: asyncio.Event,
    on_ready: Callable[[SimFleet], None] | None = None,
    body_factory: BodyFactory = _default_body,
) -> None:
    """Open the fleet, call ``on_ready``, fly until ``stop``; always closes sockets and records."""
    fleet = SimFleet(config, body_factory)
    await fleet.open()
    try:
        if on_ready is not None:
            on_ready(fleet)
        await fleet.run(stop)
    finally:
        fleet.close()
