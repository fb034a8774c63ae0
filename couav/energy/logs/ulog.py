"""PX4 ULog files (``.ulg``), via pyulog."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from couav.errors import ValidationError
from couav.records import RecordMeta

from .common import LogParts, Series, battery_meta, warn

ARMING_STATE_ARMED = 2


def _topic(ulog, name: str):
    for d in ulog.data_list:
        if d.name == name and d.multi_id == 0:
            return d.data
    return None


def _col(data, *names):
    for n in names:
        if n in data:
            return np.asarray(data[n], float)
    return None


def read_ulog(path: str | Path) -> tuple[LogParts, list[tuple[float, float]]]:
    from pyulog import ULog

    path = Path(path)
    try:
        ulog = ULog(
            str(path),
            [
                "vehicle_gps_position",
                "sensor_gps",
                "battery_status",
                "vehicle_status",
                "vehicle_local_position",
                "vehicle_local_position_setpoint",
                "vehicle_global_position",
            ],
        )
    except Exception as e:
        raise ValidationError(f"{path}: not a readable PX4 ULog ({e})") from None
    if ulog.dropouts:
        warn(
            f"{path.name}: {len(ulog.dropouts)} dropout(s) in the log (total "
            f"{sum(d.duration for d in ulog.dropouts)} ms)"
        )
    gps = _topic(ulog, "vehicle_gps_position") or _topic(ulog, "sensor_gps")
    position = Series.empty()
    if gps is not None:
        t = gps["timestamp"] * 1e-6
        lat = _col(gps, "latitude_deg")
        if lat is None:
            lat, lon, alt = gps["lat"] * 1e-7, gps["lon"] * 1e-7, gps["alt"] * 1e-3
        else:
            lon, alt = _col(gps, "longitude_deg"), _col(gps, "altitude_msl_m")
        vals = {
            "lat": np.asarray(lat, float),
            "lon": np.asarray(lon, float),
            "alt": np.asarray(alt, float),
        }
        if "vel_e_m_s" in gps:
            vals.update(
                vx=_col(gps, "vel_e_m_s"), vy=_col(gps, "vel_n_m_s"), vz=-_col(gps, "vel_d_m_s")
            )
        keep = np.concatenate([[True], np.diff(t) > 0])
        position = Series(t[keep], {k: v[keep] for k, v in vals.items()})
    else:
        warn(f"{path.name}: no GPS topic (vehicle_gps_position / sensor_gps)")
    battery = Series.empty()
    b = _topic(ulog, "battery_status")
    if b is not None:
        v = _col(b, "voltage_v", "voltage_filtered_v")
        c = _col(b, "current_a", "current_filtered_a")
        if v is not None:
            vals = {"voltage": v}
            if c is not None:
                vals["current"] = np.where(c >= 0, c, np.nan)
            battery = Series(b["timestamp"] * 1e-6, vals)
    cycles = []
    s = _topic(ulog, "vehicle_status")
    if s is not None:
        t_arm = None
        for t, a in zip(s["timestamp"] * 1e-6, s["arming_state"]):
            if a == ARMING_STATE_ARMED and t_arm is None:
                t_arm = t
            elif a != ARMING_STATE_ARMED and t_arm is not None:
                cycles.append((t_arm, t))
                t_arm = None
        if t_arm is not None:
            warn(f"{path.name}: armed at t={t_arm:.1f} s and never disarmed in the log")
            cycles.append((t_arm, float(position.t[-1]) if position else t_arm))
    if not cycles and position:
        warn(f"{path.name}: no vehicle_status arming states: the whole log is taken as one flight")
        cycles = [(float(position.t[0]), float(position.t[-1]))]
    if not position and not battery:
        raise ValidationError(
            f"{path}: a ULog without GPS or battery topics: not a flight log couav can use"
        )
    meta = RecordMeta(source="converted", notes=f"converted from {path.name}")
    if battery:
        meta.battery = battery_meta(battery.values["voltage"], None)
    parts = LogParts(path.name, position, battery, armed_intervals=cycles, meta=meta)
    lp = _topic(ulog, "vehicle_local_position")
    sp = _topic(ulog, "vehicle_local_position_setpoint")
    if lp is not None and position:
        from couav.geo import GeoPoint

        ref = GeoPoint(float(lp["ref_lat"][-1]), float(lp["ref_lon"][-1]), float(lp["ref_alt"][-1]))
        parts.home = ref
        parts.rel_alt = Series(lp["timestamp"] * 1e-6, {"z": -np.asarray(lp["z"], float)})
        if sp is not None:
            parts.target_local = Series(
                sp["timestamp"] * 1e-6,
                {
                    "tx": np.asarray(sp["y"], float),
                    "ty": np.asarray(sp["x"], float),
                    "tz": -np.asarray(sp["z"], float),
                },
            )
    return parts, cycles
