"""The field logs' commanded paths re-flown by the simulator's ArduPilot personality.

Each log is flown as the CoUAV platform flew it: ArduCopter with the log's own WPNAV_* and
position-controller parameters (a parameter file written from the log's PARM messages and given
to the simulator as ``--params`` is), GUIDED, armed, NAV_TAKEOFF to the first commanded point,
then one position target per commanded point, each sent once the vehicle has arrived at the one
before (within WPNAV_RADIUS and slower than 0.5 m/s, by its own estimate: the rule the logs'
holds were measured with) and held there for the log's hold, then LAND. The simulator steps as
fast as it can (no real-time pacing) and writes its flight records; their airborne time and
distance are compared with the real flight's, all measured by
``couav.energy.metrics.summarize_airborne``. The distance is the true track's, as the flight
model's re-simulation reports it: the simulator's GPS-measured track is also given, but its white
noise (0.3 m per axis at 5 Hz, ``sim.sensors.GpsSpec``) is rougher than the field receiver's and
adds about a metre per second of flight.

    .venv/bin/python -m bench.fidelity --ardupilot-only
"""

from __future__ import annotations

import asyncio
import tempfile
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as C

from couav.energy.calibration.resim import commanded_of, mission_from_commanded, start_of
from couav.energy.logs import read_flight
from couav.energy.metrics import summarize_airborne
from couav.geo import GeoPoint
from couav.records import read_record
from sim.fleet import FleetConfig, SimFleet

GCS = ("127.0.0.1", 9)  # where the vehicle's answers go: nobody listens, none are needed
ARRIVE_MPS = 0.5  # the flight model's nav.arrive_speed_mps, the logs' arrival rule


class _Driver:
    """A ground station inside the simulator's process: messages in, physics stepped by hand."""

    def __init__(self, fleet: SimFleet) -> None:
        self.fleet = fleet
        self.v = fleet.vehicles[0]
        self.ap = self.v.autopilot
        self.mav = C.MAVLink(None, 245, 190)

    def send(self, msg) -> None:
        self.v.datagram(msg.pack(self.mav), GCS)

    def command(self, command: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.send(C.MAVLink_command_long_message(1, 1, command, 0, *p))

    def target(self, enu) -> None:
        frame = self.fleet.frame
        lat, lon, alt = frame.to_geodetic(float(enu[0]), float(enu[1]), float(enu[2]))
        self.send(
            C.MAVLink_set_position_target_global_int_message(
                0, 1, 1, C.MAV_FRAME_GLOBAL_INT, 0b110111111000,
                int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), float(alt),
                0, 0, 0, 0, 0, 0, 0, 0,
            )
        )  # fmt: skip

    def fly_until(self, done, limit_s: float) -> None:
        clock = self.fleet.clock
        end = clock.now + limit_s
        while not done() and clock.now < end:
            self.fleet.step(1)
        if not done():
            raise RuntimeError(f"re-flight stuck at t={clock.now:.1f} s")

    def arrived(self, wp, radius: float) -> bool:
        est = self.ap.pos
        return (
            float(np.linalg.norm(est - wp)) < radius
            and float(np.linalg.norm(self.v.body.velocity)) <= ARRIVE_MPS
        )


async def _fly(config: FleetConfig, wps: np.ndarray, holds: list[float]) -> None:
    fleet = SimFleet(config)
    await fleet.open()
    try:
        d = _Driver(fleet)
        radius = d.v.params.get("WPNAV_RADIUS") / 100.0
        fleet.step(50)  # a second on the ground: a GPS fix, home
        d.command(C.MAV_CMD_DO_SET_MODE, C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)  # GUIDED
        d.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        d.command(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float(wps[0][2]))
        for k, (wp, hold) in enumerate(zip(wps, holds)):
            if k > 0:
                d.target(wp)
            d.fly_until(lambda wp=wp: d.arrived(wp, radius), 300.0)
            fleet.step(int(round(hold / fleet.clock.dt)))
        d.command(C.MAV_CMD_NAV_LAND)
        d.fly_until(lambda: not d.ap.armed, 300.0)
        fleet.step(25)  # a last record row on the ground
    finally:
        fleet.close()


def reflight(log: Path, seed: int = 1) -> dict:
    """One field log re-flown; its figures and the real flight's."""
    record = read_flight(log)
    real = summarize_airborne(record)
    mission, _ = mission_from_commanded(commanded_of(record), start_of(record))
    params = record.meta.extra["autopilot"]["params"]
    with tempfile.TemporaryDirectory(prefix="couav-reflight-") as tmp:
        param_file = Path(tmp) / f"{log.stem}.param"
        param_file.write_text("".join(f"{k} {v:g}\n" for k, v in sorted(params.items())))
        origin = record.meta.origin
        config = FleetConfig(
            uavs=1,
            home=GeoPoint(origin["lat"], origin["lon"], origin["alt"]),
            vehicle_type="quad-3s",
            autopilot="ardupilot",
            param_file=param_file,
            record_dir=Path(tmp) / "records",
            seed=seed,
        )
        asyncio.run(_fly(config, np.array(mission.waypoints, float), list(mission.hold_s)))
        sim = summarize_airborne(read_record(Path(tmp) / "records" / "uav1.truth.csv"))
        gps = summarize_airborne(read_record(Path(tmp) / "records" / "uav1.csv"))
    return {
        "flight": log.name,
        "wpnav_speed_cms": params.get("WPNAV_SPEED"),
        "time_real_s": real.time_s,
        "time_ardupilot_s": sim.time_s,
        "time_err_pct": 100.0 * (sim.time_s / real.time_s - 1.0),
        "distance_real_m": real.distance_m,
        "distance_ardupilot_m": sim.distance_m,
        "distance_err_pct": 100.0 * (sim.distance_m / real.distance_m - 1.0),
        "distance_ardupilot_gps_m": gps.distance_m,
        "energy_real_j": real.energy_j,
        "energy_ardupilot_j": sim.energy_j,
        "energy_err_pct": 100.0 * (sim.energy_j / real.energy_j - 1.0),
    }


def study(shared: Path, logs: list[str]) -> dict:
    rows = [reflight(shared / "data" / "couav-field" / f) for f in logs]
    return {
        "flights": rows,
        "time_err_pct": [round(r["time_err_pct"], 2) for r in rows],
        "distance_err_pct": [round(r["distance_err_pct"], 2) for r in rows],
        "mean_abs_time_err_pct": float(np.mean([abs(r["time_err_pct"]) for r in rows])),
        "mean_abs_distance_err_pct": float(np.mean([abs(r["distance_err_pct"]) for r in rows])),
    }


__all__ = ["reflight", "study"]
