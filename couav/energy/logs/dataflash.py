"""ArduPilot DataFlash logs, text (``.log``) and binary (``.bin``), via pymavlink's DFReader.

Columns are looked up by name in each message's FMT definition, never by position, and
units come from FMTU/UNIT/MULT when the log has them. Logs older than FMTU (ArduCopter
3.3 and before) give no units, so a table of the legacy units keyed by (message,
column, format character) fills in: a format character says whether a number is a raw
scaled integer (``h``: centivolts) or a float in SI (``f``: volts), which is exactly
what changed between firmware versions.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from pymavlink import DFReader

from couav.errors import ValidationError
from couav.geo import GeoPoint, LocalFrame
from couav.records import RecordMeta

from .common import LogParts, Series, battery_meta, si_factor, warn

WANTED = [
    "CURR",
    "BAT",
    "BATT",
    "GPS",
    "NTUN",
    "PSCN",
    "PSCE",
    "PSCD",
    "CTUN",
    "ATT",
    "EV",
    "ARM",
    "MODE",
    "ORGN",
    "CMD",
    "PARM",
    "MSG",
]

# (message, column, format char) -> unit, for logs without FMTU. Values of format chars with
# their own multiplier (c, C, e, E, L) are already scaled by pymavlink to the column's base unit.
LEGACY_UNITS = {
    ("CURR", "Volt", "h"): "cV",
    ("CURR", "Curr", "h"): "cA",
    ("CURR", "Volt", "f"): "V",
    ("CURR", "Curr", "f"): "A",
    ("CURR", "CurrTot", "f"): "mAh",
    ("BAT", "Volt", "f"): "V",
    ("BAT", "Curr", "f"): "A",
    ("BATT", "Volt", "f"): "V",
    ("BATT", "Curr", "f"): "A",
    ("NTUN", "DPosX", "f"): "cm",
    ("NTUN", "DPosY", "f"): "cm",
    ("NTUN", "PosX", "f"): "cm",
    ("NTUN", "PosY", "f"): "cm",
    ("CTUN", "DAlt", "f"): "m",
    ("CTUN", "Alt", "f"): "m",
    ("CTUN", "DAlt", "e"): "m",
    ("CTUN", "Alt", "e"): "m",
    ("GPS", "Alt", "e"): "m",
    ("GPS", "Alt", "f"): "m",
    ("GPS", "Spd", "f"): "m/s",
    ("GPS", "VZ", "f"): "m/s",
    ("PSCN", "TPN", "f"): "m",
    ("PSCE", "TPE", "f"): "m",
    ("PSCD", "TPD", "f"): "m",
}
# ArduCopter event ids (AP_Logger LogEvent)
EV_ARMED, EV_DISARMED = 10, 11
DF_BINARY_MAGIC = b"\xa3\x95"


def is_dataflash_text(head: bytes) -> bool:
    return head.lstrip().startswith(b"FMT,") or head.lstrip().startswith(b"FMT ,")


def is_dataflash_binary(head: bytes) -> bool:
    return (
        head[:2] == DF_BINARY_MAGIC and len(head) > 2 and head[2] == 128
    )  # the FMT-of-FMT message


class _Units:
    def __init__(self, reader) -> None:
        self.reader = reader
        self.warned: set[str] = set()

    def factor(self, msg: str, col: str) -> float | None:
        # the text reader keys its formats by name, the binary one by message id
        fmt = self.reader.formats.get(msg)
        if fmt is None and msg in getattr(self.reader, "name_to_id", {}):
            fmt = self.reader.formats.get(self.reader.name_to_id[msg])
        if fmt is None or col not in fmt.colhash:
            return None
        unit = fmt.get_unit(col) if fmt.units else ""
        if not unit:
            unit = LEGACY_UNITS.get((msg, col, fmt.msg_fmts[fmt.colhash[col]]), "")
        if not unit:
            key = f"{msg}.{col}"
            if key not in self.warned:
                self.warned.add(key)
                warn(
                    f"{msg}.{col}: the log gives no unit and couav knows none for format "
                    f"{fmt.msg_fmts[fmt.colhash[col]]!r}: column left out"
                )
            return None
        return si_factor(unit, f"{msg}.{col}")


def _time_s(m) -> float:
    d = m._fieldnames
    if "TimeUS" in d:
        return m.TimeUS * 1e-6
    if "TimeMS" in d:
        return m.TimeMS * 1e-3
    return float("nan")


def read_dataflash(path: str | Path) -> tuple[LogParts, list[tuple[float, float]]]:
    """Parts of a DataFlash log, and its arming cycles as (t_armed, t_disarmed) in vehicle
    seconds."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(64)
    try:
        if is_dataflash_binary(head):
            reader = DFReader.DFReader_binary(str(path), zero_time_base=True)
        else:
            reader = DFReader.DFReader_text(str(path), zero_time_base=True)
    except Exception as e:  # pymavlink raises bare Exceptions on malformed files
        raise ValidationError(f"{path}: not a readable ArduPilot DataFlash log ({e})") from None
    units = _Units(reader)
    msgs: dict[str, list] = {k: [] for k in WANTED}
    try:
        while True:
            m = reader.recv_match(type=WANTED)
            if m is None:
                break
            msgs[m.get_type()].append(m)
    except Exception as e:  # a torn or corrupted tail: keep what was read
        warn(
            f"{path.name}: log unreadable after {sum(map(len, msgs.values()))} messages ({e}); "
            "the rest is left out"
        )
    if not any(msgs[k] for k in ("GPS", "CURR", "BAT", "BATT", "NTUN", "CTUN", "EV", "MODE")):
        raise ValidationError(
            f"{path}: no flight messages (GPS, CURR/BAT, NTUN, CTUN, EV, MODE): not a flight log"
        )

    params = {m.Name: m.Value for m in msgs["PARM"]}
    firmware = next(
        (
            m.Message
            for m in msgs["MSG"]
            if re.search(r"Copter|Plane|Rover|Sub|ArduPilot", m.Message)
        ),
        "",
    )
    frame_msg = next((m.Message for m in msgs["MSG"] if m.Message.startswith("Frame")), "")

    # --- position (GPS instance 0) ---------------------------------------------------
    gps = [m for m in msgs["GPS"] if getattr(m, "I", 0) == 0 and getattr(m, "Status", 3) >= 3]
    if gps:
        fa = units.factor("GPS", "Alt") or 1.0
        t = np.array([_time_s(m) for m in gps])
        spd = np.array([m.Spd for m in gps], float)
        crs = np.radians(np.array([m.GCrs for m in gps], float))
        vals = {
            "lat": np.array([m.Lat for m in gps], float),
            "lon": np.array([m.Lng for m in gps], float),
            "alt": np.array([m.Alt for m in gps], float) * fa,
            "vx": spd * np.sin(crs),
            "vy": spd * np.cos(crs),
        }
        if "VZ" in gps[0]._fieldnames:
            vals["vz"] = -np.array([m.VZ for m in gps], float)  # logged positive down
        position = _increasing(Series(t, vals))
    else:
        warn(f"{path.name}: no GPS messages with a fix")
        position = Series.empty()

    # --- battery -----------------------------------------------------------------------
    battery = Series.empty()
    for name in ("BAT", "BATT", "CURR"):
        rows = [m for m in msgs[name] if getattr(m, "Instance", getattr(m, "Inst", 0)) == 0]
        if not rows:
            continue
        fv, fc = units.factor(name, "Volt"), units.factor(name, "Curr")
        if fv is None:
            continue
        vals = {"voltage": np.array([m.Volt for m in rows], float) * fv}
        if fc is not None:
            vals["current"] = np.array([m.Curr for m in rows], float) * fc
        battery = _increasing(Series(np.array([_time_s(m) for m in rows]), vals))
        break

    # --- frames: EKF origin and home -------------------------------------------------------
    ekf_origins = [(_time_s(m), GeoPoint(m.Lat, m.Lng, m.Alt)) for m in msgs["ORGN"] if m.Type == 0]
    homes = [(_time_s(m), GeoPoint(m.Lat, m.Lng, m.Alt)) for m in msgs["ORGN"] if m.Type == 1]

    # --- arming cycles -------------------------------------------------------------------------
    cycles: list[tuple[float, float]] = []
    events = [(_time_s(m), m.Id) for m in msgs["EV"]]
    if msgs["ARM"]:
        events = [(_time_s(m), EV_ARMED if m.ArmState else EV_DISARMED) for m in msgs["ARM"]]
    t_arm = None
    for t, ev in events:
        if ev == EV_ARMED and t_arm is None:
            t_arm = t
        elif ev == EV_DISARMED and t_arm is not None:
            cycles.append((t_arm, t))
            t_arm = None
    if t_arm is not None:
        end = max(position.t[-1] if position else t_arm, battery.t[-1] if battery else t_arm)
        warn(
            f"{path.name}: armed at t={t_arm:.1f} s and never disarmed in the log (log cut short?)"
        )
        cycles.append((t_arm, end))
    if not cycles and position:
        warn(f"{path.name}: no arm/disarm events: the whole log is taken as one flight")
        cycles.append((float(position.t[0]), float(position.t[-1])))

    modes = [(_time_s(m), str(m.Mode)) for m in msgs["MODE"]]

    # --- commanded path: position controller targets, relative to the EKF origin -----------
    target = Series.empty()
    rel_alt = Series.empty()
    est: dict[str, np.ndarray] = {}
    if msgs["NTUN"] or msgs["PSCN"]:
        if msgs["NTUN"]:
            fx, fy = units.factor("NTUN", "DPosX"), units.factor("NTUN", "DPosY")
            tn = np.array([_time_s(m) for m in msgs["NTUN"]])
            north = np.array([m.DPosX for m in msgs["NTUN"]], float) * (fx or np.nan)
            east = np.array([m.DPosY for m in msgs["NTUN"]], float) * (fy or np.nan)
            # the vehicle's own position estimate: what the controller and the agent act on (GPS
            # lags it)
            px, py = units.factor("NTUN", "PosX"), units.factor("NTUN", "PosY")
            if px and py:
                est = {
                    "pn": np.array([m.PosX for m in msgs["NTUN"]], float) * px,
                    "pe": np.array([m.PosY for m in msgs["NTUN"]], float) * py,
                }
        else:
            fx, fy = units.factor("PSCN", "TPN"), units.factor("PSCE", "TPE")
            tn = np.array([_time_s(m) for m in msgs["PSCN"]])
            north = np.array([m.TPN for m in msgs["PSCN"]], float) * (fx or np.nan)
            te = np.array([_time_s(m) for m in msgs["PSCE"]])
            east = np.interp(
                tn, te, np.array([m.TPE for m in msgs["PSCE"]], float) * (fy or np.nan)
            )
        target = _increasing(Series(tn, {"n": north, "e": east} | est))
    if msgs["CTUN"]:
        fd, fa = units.factor("CTUN", "DAlt"), units.factor("CTUN", "Alt")
        tc = np.array([_time_s(m) for m in msgs["CTUN"]])
        ctun = {
            "z": np.array([m.Alt for m in msgs["CTUN"]], float) * (fa or np.nan),
            "tz": np.array([m.DAlt for m in msgs["CTUN"]], float) * (fd or np.nan),
        }
        # the throttle the attitude controller put out, 0-1 (3.x ThrOut in 0-1000, 4.x ThO)
        names = msgs["CTUN"][0]._fieldnames
        if "ThrOut" in names:
            ctun["thr"] = np.array([m.ThrOut for m in msgs["CTUN"]], float) / 1000.0
        elif "ThO" in names:
            ctun["thr"] = np.array([m.ThO for m in msgs["CTUN"]], float)
        rel_alt = _increasing(Series(tc, ctun))
    # attitude (degrees in every ArduPilot version): the wind a flight measures (logs/wind.py)
    attitude = Series.empty()
    if msgs["ATT"]:
        attitude = _increasing(
            Series(
                np.array([_time_s(m) for m in msgs["ATT"]]),
                {
                    k: np.radians(np.array([getattr(m, k) for m in msgs["ATT"]], float))
                    for k in ("Roll", "Pitch", "Yaw")
                },
            )
        )
    mission = [
        (float(m.Lat), float(m.Lng), float(m.Alt))
        for m in msgs["CMD"]
        if abs(m.Lat) > 1e-6 or abs(m.Lng) > 1e-6
    ]

    meta = RecordMeta(
        source="converted",
        uav_type=_uav_type(frame_msg, params),
        notes=f"converted from {path.name}" + (f" ({firmware})" if firmware else ""),
    )
    if battery and "voltage" in battery.values:
        meta.battery = battery_meta(battery.values["voltage"], params.get("BATT_CAPACITY"))
    meta.extra["autopilot"] = autopilot_meta(firmware, params)
    speed = params.get("WPNAV_SPEED")
    parts = LogParts(
        path.name,
        position,
        battery,
        modes=modes,
        armed_intervals=cycles,
        meta=meta,
        speed_mps=float(speed) / 100.0 if speed else None,
        mission_geo=mission,
        attitude=attitude,
    )
    parts.extra = {"ekf_origins": ekf_origins, "homes": homes, "target_ne": target, "ctun": rel_alt}  # type: ignore[attr-defined]
    return parts, cycles


def localise(parts: LogParts, t0: float) -> None:
    """Fix the home of one arming cycle and put its targets and heights in that home's ENU frame."""
    extra = parts.extra  # type: ignore[attr-defined]
    home = _latest(extra["homes"], t0)
    ekf = _latest(extra["ekf_origins"], t0)
    if home is None and parts.position_geo:
        p = parts.position_geo.window(t0, np.inf)
        if p:
            home = GeoPoint(
                float(p.values["lat"][0]), float(p.values["lon"][0]), float(p.values["alt"][0])
            )
    parts.home = home
    ekf = ekf or home
    if home is None or ekf is None:
        return
    off_e, off_n, _ = LocalFrame(home).to_enu(ekf.lat, ekf.lon, home.alt)
    off_u = ekf.alt - home.alt  # heights in CTUN/NTUN are relative to the EKF origin
    ctun: Series = extra["ctun"]
    if ctun:
        parts.rel_alt = Series(
            ctun.t,
            {"z": ctun.values["z"] + off_u}
            | ({"thr": ctun.values["thr"]} if "thr" in ctun.values else {}),
        )
    tgt: Series = extra["target_ne"]
    if tgt:
        tz = (
            np.interp(tgt.t, ctun.t, ctun.values["tz"] + off_u)
            if ctun
            else np.full(len(tgt.t), np.nan)
        )
        cols = {
            "tx": tgt.values["e"] + float(off_e),
            "ty": tgt.values["n"] + float(off_n),
            "tz": tz,
        }
        if "pe" in tgt.values:
            z = (
                np.interp(tgt.t, ctun.t, ctun.values["z"] + off_u)
                if ctun
                else np.full(len(tgt.t), np.nan)
            )
            cols |= {
                "ex": tgt.values["pe"] + float(off_e),
                "ey": tgt.values["pn"] + float(off_n),
                "ez": z,
            }
        parts.target_local = Series(tgt.t, cols)


def _latest(items: list[tuple[float, GeoPoint]], t0: float) -> GeoPoint | None:
    before = [g for t, g in items if t <= t0]
    if before:
        return before[-1]
    return items[0][1] if items else None


def _increasing(s: Series) -> Series:
    """Drop repeated or backwards time stamps (a log restarting its clock, duplicated rows)."""
    if len(s.t) < 2:
        return s
    keep = np.concatenate([[True], np.diff(s.t) > 0])
    keep &= np.isfinite(s.t)
    mono = np.maximum.accumulate(np.where(np.isfinite(s.t), s.t, -np.inf))
    keep &= s.t >= mono
    return Series(s.t[keep], {k: v[keep] for k, v in s.values.items()})


NAV_PARAMS = (
    "WPNAV_SPEED",
    "WPNAV_ACCEL",
    "WPNAV_ACCEL_Z",
    "WPNAV_RADIUS",
    "WPNAV_SPEED_UP",
    "WPNAV_SPEED_DN",
    "LAND_SPEED",
    "POS_XY_P",
    "VEL_XY_P",
    "VEL_XY_I",
)


def autopilot_meta(firmware: str, params: dict) -> dict:
    """Firmware, how it navigates between waypoints, and its navigation parameters as logged (PARM).

    ArduCopter up to 4.0 moves a target along each leg on a leash (AC_WPNav); 4.1 and later use
    S-curves, which couav does not model (re-simulated with the direct navigator)."""
    m = re.search(r"Copter V(\d+)\.(\d+)", firmware)
    nav = "leash" if m and (int(m.group(1)), int(m.group(2))) <= (4, 0) else "direct"
    return {
        "firmware": firmware,
        "navigation": nav,
        "params": {k: float(params[k]) for k in NAV_PARAMS if k in params},
    }


def _uav_type(frame_msg: str, params: dict) -> str | None:
    m = re.search(r"Frame:\s*(\w+)", frame_msg)
    if m:
        return m.group(1).lower()
    return None
