"""MAVLink telemetry logs (``.tlog``: each message behind an 8-byte microsecond time stamp), via
pymavlink."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pymavlink import mavutil

from couav.errors import ValidationError
from couav.records import RecordMeta

from .common import LogParts, Series, battery_meta, warn

MAV_MODE_FLAG_SAFETY_ARMED = 128


def is_tlog(head: bytes) -> bool:
    """A tlog starts with an 8-byte big-endian time stamp, then a MAVLink v1 (0xFE) or v2 (0xFD)
    frame."""
    if len(head) < 10 or head[8] not in (0xFE, 0xFD):
        return False
    ts = int.from_bytes(head[:8], "big")
    return 946684800 * 10**6 < ts < 4102444800 * 10**6  # between 2000 and 2100


def read_tlog(path: str | Path) -> tuple[LogParts, list[tuple[float, float]]]:
    path = Path(path)
    try:
        conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    except Exception as e:
        raise ValidationError(f"{path}: not a readable MAVLink telemetry log ({e})") from None
    pos, bat, tgt, hb, mission = [], [], [], [], {}
    boot_offset = None  # vehicle time - log time, from messages that carry time_boot_ms
    try:
        while True:
            m = conn.recv_match(
                type=[
                    "GLOBAL_POSITION_INT",
                    "SYS_STATUS",
                    "BATTERY_STATUS",
                    "HEARTBEAT",
                    "POSITION_TARGET_GLOBAL_INT",
                    "MISSION_ITEM_INT",
                ]
            )
            if m is None:
                break
            typ = m.get_type()
            tlog_t = getattr(m, "_timestamp", 0.0)
            if hasattr(m, "time_boot_ms"):
                boot_offset = m.time_boot_ms * 1e-3 - tlog_t
            t = tlog_t + boot_offset if boot_offset is not None else None
            if typ == "GLOBAL_POSITION_INT":
                pos.append(
                    (
                        m.time_boot_ms * 1e-3,
                        m.lat * 1e-7,
                        m.lon * 1e-7,
                        m.alt * 1e-3,
                        m.relative_alt * 1e-3,
                        m.vy * 1e-2,
                        m.vx * 1e-2,
                        -m.vz * 1e-2,
                    )
                )
            elif t is None:
                continue
            elif typ == "SYS_STATUS" and m.voltage_battery not in (0, 65535):
                bat.append(
                    (
                        t,
                        m.voltage_battery * 1e-3,
                        m.current_battery * 1e-2 if m.current_battery >= 0 else np.nan,
                    )
                )
            elif typ == "HEARTBEAT" and m.type not in (6,):  # 6: a ground station's heartbeat
                hb.append(
                    (t, bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED), mavutil.mode_string_v10(m))
                )
            elif typ == "POSITION_TARGET_GLOBAL_INT":
                tgt.append((m.time_boot_ms * 1e-3, m.lat_int * 1e-7, m.lon_int * 1e-7, m.alt))
            elif typ == "MISSION_ITEM_INT" and m.command == 16:  # NAV_WAYPOINT
                mission[m.seq] = (m.x * 1e-7, m.y * 1e-7, m.z)
    except Exception as e:
        warn(
            f"{path.name}: telemetry log unreadable after some messages ({e}); the rest is left out"
        )
    if not (pos or bat or hb):
        raise ValidationError(
            f"{path}: no GLOBAL_POSITION_INT, SYS_STATUS or HEARTBEAT messages: not a flight log"
        )
    position = Series.empty()
    rel = Series.empty()
    if pos:
        a = np.array(pos)
        a = a[np.concatenate([[True], np.diff(a[:, 0]) > 0])]
        position = Series(
            a[:, 0],
            {
                "lat": a[:, 1],
                "lon": a[:, 2],
                "alt": a[:, 3],
                "vx": a[:, 5],
                "vy": a[:, 6],
                "vz": a[:, 7],
            },
        )
        rel = Series(a[:, 0], {"z": a[:, 4]})
    else:
        warn(f"{path.name}: no GLOBAL_POSITION_INT messages")
    battery = Series.empty()
    if bat:
        b = np.array(bat)
        b = b[np.concatenate([[True], np.diff(b[:, 0]) > 0])]
        battery = Series(b[:, 0], {"voltage": b[:, 1], "current": b[:, 2]})
    cycles, modes = [], []
    t_arm = None
    for t, armed, mode in hb:
        if not modes or modes[-1][1] != mode:
            modes.append((t, mode))
        if armed and t_arm is None:
            t_arm = t
        elif not armed and t_arm is not None:
            cycles.append((t_arm, t))
            t_arm = None
    if t_arm is not None:
        cycles.append((t_arm, float(position.t[-1]) if position else t_arm))
        warn(f"{path.name}: armed at t={t_arm:.1f} s and never disarmed in the log")
    if not cycles and position:
        warn(f"{path.name}: no armed heartbeats: the whole log is taken as one flight")
        cycles = [(float(position.t[0]), float(position.t[-1]))]
    meta = RecordMeta(source="converted", notes=f"converted from {path.name}")
    if battery:
        meta.battery = battery_meta(battery.values["voltage"], None)
    parts = LogParts(
        path.name,
        position,
        battery,
        rel_alt=rel,
        modes=modes,
        armed_intervals=cycles,
        meta=meta,
        mission_geo=[mission[k] for k in sorted(mission)],
    )
    if tgt and position:
        from couav.geo import GeoPoint, LocalFrame

        g = np.array(tgt)
        g = g[np.concatenate([[True], np.diff(g[:, 0]) > 0])]
        home = GeoPoint(
            float(position.values["lat"][0]),
            float(position.values["lon"][0]),
            float(position.values["alt"][0] - rel.values["z"][0]),
        )
        parts.home = home
        e, n, _ = LocalFrame(home).to_enu(g[:, 1], g[:, 2], home.alt)
        parts.target_local = Series(
            g[:, 0], {"tx": np.asarray(e), "ty": np.asarray(n), "tz": g[:, 3]}
        )
    elif position:
        from couav.geo import GeoPoint

        parts.home = GeoPoint(
            float(position.values["lat"][0]),
            float(position.values["lon"][0]),
            float(position.values["alt"][0] - rel.values["z"][0]),
        )
    return parts, cycles
