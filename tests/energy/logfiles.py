"""Write real log files for tests: binary DataFlash (from the field text logs, or synthetic with
FMTU units), MAVLink telemetry logs and PX4 ULogs. Each is a file the real readers (pymavlink,
pyulog) parse, so the tests exercise the same paths a user's log takes."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from pymavlink.DFReader import FORMAT_TO_STRUCT

HEAD = b"\xa3\x95"
FMT_ID = 128
MODE_NUMBERS = {"Stabilize": 0, "Guided": 4, "Land": 9, "Loiter": 5, "Auto": 3, "RTL": 6}


class BinWriter:
    def __init__(self) -> None:
        self.buf = bytearray()
        self.fmts: dict[str, tuple[int, str, list[str]]] = {}
        self.fmt(FMT_ID, "FMT", "BBnNZ", ["Type", "Length", "Name", "Format", "Columns"])

    def fmt(self, mid: int, name: str, fmt: str, cols: list[str]) -> None:
        length = 3 + struct.calcsize("<" + "".join(FORMAT_TO_STRUCT[c][0] for c in fmt))
        self.fmts[name] = (mid, fmt, cols)
        if name != "FMT" or not self.buf:
            self.write("FMT", [mid, length, name, fmt, ",".join(cols)])

    def write(self, name: str, values: list) -> None:
        mid, fmt, cols = self.fmts[name]
        out = []
        for c, v in zip(fmt, values):
            s, mul, _ = FORMAT_TO_STRUCT[c]
            if c in "nNZ":
                out.append(str(v).encode()[: struct.calcsize(s)])
            elif c == "M":
                out.append(int(v))
            elif mul is not None:
                out.append(int(round(float(v) / mul)))
            elif s in "fd":
                out.append(float(v))
            else:
                out.append(int(float(v)))
        self.buf += (
            HEAD
            + bytes([mid])
            + struct.pack("<" + "".join(FORMAT_TO_STRUCT[c][0] for c in fmt), *out)
        )

    def save(self, path: Path) -> Path:
        path.write_bytes(bytes(self.buf))
        return path


def text_log_to_bin(
    text_path: Path,
    out: Path,
    keep=("PARM", "MSG", "GPS", "CURR", "NTUN", "CTUN", "EV", "ORGN", "MODE", "STRT"),
) -> Path:
    """The same log in binary form: FMT lines become FMT messages, data lines are packed by their
    FMT."""
    w = BinWriter()
    for line in Path(text_path).read_text(encoding="utf-8", errors="replace").splitlines():
        parts = [p.strip() for p in line.split(",")]
        if parts[0] == "FMT" and parts[3] in keep:
            w.fmt(int(parts[1]), parts[3], parts[4], parts[5:])
        elif parts[0] in w.fmts and parts[0] != "FMT":
            vals = parts[1:]
            mid, fmt, cols = w.fmts[parts[0]]
            if len(vals) != len(fmt):
                continue
            if parts[0] == "MODE":
                vals[cols.index("Mode")] = vals[cols.index("ModeNum")]
            w.write(parts[0], vals)
    return w.save(out)


def modern_bin(
    out: Path,
    *,
    with_battery: bool = True,
    current_mult_id: str = "B",
    mission: list[tuple[float, float]] = (),
) -> Path:
    """A small synthetic ArduCopter-4-style log with FMTU units: BAT columns in a new order, current
    in centiamps as a float (unit A, multiplier 0.01), a straight 100 m flight at 5 m/s drawing 200
    W."""
    w = BinWriter()
    w.fmt(177, "UNIT", "QbZ", ["TimeUS", "Id", "Label"])
    w.fmt(178, "MULT", "Qbd", ["TimeUS", "Id", "Mult"])
    w.fmt(179, "FMTU", "QBNN", ["TimeUS", "FmtType", "UnitIds", "MultIds"])
    w.fmt(130, "GPS", "QBBLLeff", ["TimeUS", "I", "Status", "Lat", "Lng", "Alt", "Spd", "GCrs"])
    w.fmt(147, "BAT", "QBfff", ["TimeUS", "Inst", "Curr", "Volt", "CurrTot"])
    w.fmt(13, "EV", "QB", ["TimeUS", "Id"])
    for _, (k, lbl) in enumerate(
        [
            ("s", "s"),
            ("A", "A"),
            ("v", "V"),
            ("m", "m"),
            ("n", "m/s"),
            ("-", ""),
            ("D", "deglatitude"),
            ("U", "deglongitude"),
            ("h", "degheading"),
            ("i", "Ah"),
        ]
    ):
        w.write("UNIT", [0, ord(k), lbl])
    for k, m in [("F", 1e-6), ("B", 1e-2), ("0", 1.0), ("-", 0.0), ("?", 1.0)]:
        w.write("MULT", [0, ord(k), m])
    w.write("FMTU", [0, 130, "s#-DUmnh", "F--GG0??"])
    w.write("FMTU", [0, 147, "s#Avi", "F-" + current_mult_id + "0?"])
    w.write("EV", [1_000_000, 10])
    lat0, lon0 = 47.0, 8.0
    # mission items (AUTO): (north m, up m) from the start, as CMD messages (Lat/Lng in 1e-7 deg)
    if mission:
        w.fmt(
            145,
            "CMD",
            "QHHHffffLLf",
            ["TimeUS", "CTot", "CNum", "CId", "Prm1", "Prm2", "Prm3", "Prm4", "Lat", "Lng", "Alt"],
        )
        for k, (north, up) in enumerate(mission):
            w.write(
                "CMD",
                [900_000, len(mission), k + 1, 16, 0, 0, 0, 0, lat0 + north / 111_195.0, lon0, up],
            )
    for k in range(0, 251):
        t = 1.0 + 0.1 * k
        north = max(0.0, min(100.0, (t - 2.0) * 5.0))
        lat = lat0 + north / 111_195.0
        if k % 2 == 0:
            w.write("GPS", [int(t * 1e6), 0, 3, lat, lon0, 500.0, 5.0, 0.0])
        if with_battery:
            volt, curr = 12.0, 200.0 / 12.0
            w.write(
                "BAT",
                [
                    int(t * 1e6) + 500,
                    0,
                    curr / (0.01 if current_mult_id == "B" else 1.0),
                    volt,
                    0.0,
                ],
            )
    w.write("EV", [26_000_000, 11])
    return w.save(out)


def tlog(out: Path, seconds: float = 30.0, gap: tuple[float, float] | None = None) -> Path:
    """A MAVLink 2 telemetry log of a 5 m/s flight east, with SYS_STATUS at 12 V x 15 A."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    t_wall = 1_700_000_000.0
    buf = bytearray()

    def put(t: float, msg) -> None:
        nonlocal buf
        buf += struct.pack(">Q", int((t_wall + t) * 1e6)) + msg.pack(link)

    for k in range(int(seconds * 5)):
        t = k * 0.2
        if gap and gap[0] <= t < gap[1]:
            continue
        armed = 0 < t < seconds - 1
        put(t, mav.MAVLink_heartbeat_message(2, 3, 1 | (128 if armed else 0), 4, 4, 3))
        east = 5.0 * max(0.0, t - 2.0)
        lon = 8.0 + east / (111_195.0 * np.cos(np.radians(47.0)))
        put(
            t,
            mav.MAVLink_global_position_int_message(
                int(t * 1000) + 5000, int(47.0e7), int(lon * 1e7), 510_000, 10_000, 0, 500, 0, 9000
            ),
        )
        put(t, mav.MAVLink_sys_status_message(0, 0, 0, 500, 12_000, 1500, 80, 0, 0, 0, 0, 0, 0))
        put(
            t,
            mav.MAVLink_position_target_global_int_message(
                int(t * 1000) + 5000,
                6,
                0,
                int(47.0e7),
                int((8.0 + 200 / (111_195.0 * np.cos(np.radians(47.0)))) * 1e7),
                10.0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            ),
        )
    out.write_bytes(bytes(buf))
    return out


def ulog(out: Path, seconds: float = 30.0) -> Path:
    """A PX4 ULog (format version 1, written by the spec) of a 5 m/s flight north at 12 V x 15 A."""
    topics = {
        "vehicle_gps_position": (
            "Q ddd fff",
            [
                "uint64_t timestamp",
                "double latitude_deg",
                "double longitude_deg",
                "double altitude_msl_m",
                "float vel_n_m_s",
                "float vel_e_m_s",
                "float vel_d_m_s",
            ],
        ),
        "battery_status": ("Q ff", ["uint64_t timestamp", "float voltage_v", "float current_a"]),
        "vehicle_status": ("Q B", ["uint64_t timestamp", "uint8_t arming_state"]),
        "vehicle_local_position": (
            "Q fff ddf",
            [
                "uint64_t timestamp",
                "float x",
                "float y",
                "float z",
                "double ref_lat",
                "double ref_lon",
                "float ref_alt",
            ],
        ),
        "vehicle_local_position_setpoint": (
            "Q fff",
            ["uint64_t timestamp", "float x", "float y", "float z"],
        ),
    }
    buf = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))

    def msg(kind: bytes, payload: bytes) -> None:
        buf.extend(struct.pack("<HB", len(payload), kind[0]) + payload)

    msg(b"B", bytes(16) + struct.pack("<QQQ", 0, 0, 0))
    for name, (_, fields) in topics.items():
        msg(b"F", (name + ":" + "".join(f + ";" for f in fields)).encode())
    ids = {}
    for i, name in enumerate(topics):
        ids[name] = i
        msg(b"A", struct.pack("<BH", 0, i) + name.encode())
    lat0, lon0 = 47.0, 8.0
    for k in range(int(seconds * 5)):
        t = int(k * 0.2 * 1e6) + 1_000_000
        north = 5.0 * max(0.0, k * 0.2 - 2.0)

        def data(name, *vals, t=t):
            msg(
                b"D",
                struct.pack("<H", ids[name])
                + struct.pack("<" + topics[name][0].replace(" ", ""), t, *vals),
            )

        data("vehicle_gps_position", lat0 + north / 111_195.0, lon0, 500.0, 5.0, 0.0, 0.0)
        data("battery_status", 12.0, 15.0)
        data("vehicle_status", 2 if 0 < k < seconds * 5 - 3 else 1)
        data("vehicle_local_position", north, 0.0, -10.0, lat0, lon0, 490.0)
        data("vehicle_local_position_setpoint", 150.0, 0.0, -10.0)
    out.write_bytes(bytes(buf))
    return out
