"""The flight recorder and the vehicle clock, without an autopilot."""

import json
from dataclasses import replace

import pytest

from couav.agent.autopilot import Telemetry
from couav.agent.mavsdk_autopilot import VehicleClock
from couav.agent.recorder import FlightRecorder
from couav.geo import GeoPoint, LocalFrame
from couav.records import read_record

HOME = GeoPoint(47.397742, 8.545594, 488.0)
F = LocalFrame(HOME)


def tel(vt, e=0.0, n=0.0, u=0.0, home=HOME):
    p = F.point(e, n, u)
    return Telemetry(
        connected=True,
        vehicle_time_s=vt,
        lat=p.lat,
        lon=p.lon,
        alt=p.alt,
        rel_alt=u,
        armed=True,
        in_air=u > 0,
        mode="HOLD",
        battery_v=12.1,
        battery_a=9.5,
        battery_pct=90.0,
        gps_ok=True,
        home=home,
    )


def test_record_rows_targets_and_events(tmp_path):
    r = FlightRecorder(tmp_path, "u1", flush_s=0.0)
    r.write(tel(5.0, home=None))  # no home yet: nothing recorded
    assert not list(tmp_path.glob("*.csv"))
    r.command(F.point(0, 10, 10), 4.0)  # commanded before the record starts: kept
    r.write(tel(100.0))
    r.write(tel(100.0))  # same vehicle time: one row
    r.write(tel(101.0, 0, 5, 10))
    r.command(F.point(20, 10, 10), None)
    r.write(tel(102.5, 0, 10, 10))
    r.event({"kind": "geofence_breach", "severity": "critical"})
    r.close()
    rec = read_record(r.path)
    assert list(rec.t) == [0.0, 1.0, 2.5]
    assert rec["y"][1] == pytest.approx(5.0, abs=1e-6) and rec["z"][2] == pytest.approx(
        10.0, abs=1e-6
    )
    assert rec["ty"][0] == pytest.approx(10.0, abs=1e-6) and rec["tx"][2] == pytest.approx(
        20.0, abs=1e-6
    )
    assert list(rec["cmd_speed"]) == [4.0, 4.0, 4.0]
    assert rec.meta.origin == HOME.as_dict() and rec.meta.extra["vehicle_time_t0_s"] == 100.0
    assert len(rec.meta.commanded.waypoints) == 2
    events = [
        json.loads(line) for line in (tmp_path / f"{r.name}.events.jsonl").read_text().splitlines()
    ]
    assert events == [{"kind": "geofence_breach", "severity": "critical"}]


def test_a_row_is_the_position_at_its_own_time(tmp_path):
    """A status tick before the next position message repeats the last position: the record
    keeps it once, at the time the autopilot stamped it, not at the tick's time."""
    r = FlightRecorder(tmp_path, "u1", flush_s=0.0)
    r.write(replace(tel(10.0, 0, 0, 10), stamp_s=10.0))
    r.write(replace(tel(10.9, 0, 0, 10), stamp_s=10.0))  # no new position yet
    r.write(replace(tel(11.3, 0, 6, 10), stamp_s=11.0))  # 6 m/s north, stamped at 11.0
    r.write(replace(tel(11.4, 0, 6, 10)))  # no stamp (no GLOBAL_POSITION_INT time): the clock's
    r.close()
    rec = read_record(r.path)
    assert list(rec.t) == pytest.approx([0.0, 1.0, 1.4])
    assert list(rec["y"]) == pytest.approx([0.0, 6.0, 6.0], abs=1e-6)


def test_a_row_carries_what_was_commanded_at_its_own_time(tmp_path):
    """A new target sent after the last position message, at a tick whose clock is ahead of that
    position, is not written on the older position's row: the row's tx is what was commanded when
    the UAV was there (a barrier's release looked early in the record otherwise)."""
    r = FlightRecorder(tmp_path, "u1", flush_s=0.0)
    r.command(F.point(10, 0, 10), 3.0)  # before the record starts: in effect from its first row
    r.write(replace(tel(20.0, 0, 0, 10), stamp_s=19.9))
    r.write(replace(tel(20.3, 1, 0, 10), stamp_s=20.2))
    r.command(F.point(50, 0, 10), None)  # at vehicle time 20.3 (the last tick's clock)
    r.speed(5.0)
    r.write(replace(tel(20.5, 2, 0, 10), stamp_s=20.25))  # a position from before the command
    r.write(replace(tel(20.6, 3, 0, 10), stamp_s=20.3))
    r.write(replace(tel(20.9, 4, 0, 10), stamp_s=20.8))
    r.close()
    rec = read_record(r.path)
    assert list(rec.t) == pytest.approx([0.0, 0.3, 0.35, 0.4, 0.9])
    assert list(rec["tx"]) == pytest.approx([10, 10, 10, 50, 50], abs=1e-6)
    assert list(rec["cmd_speed"]) == [3.0, 3.0, 3.0, 5.0, 5.0]


def test_vehicle_clock_rate_and_reboot():
    c = VehicleClock()
    assert c.now(0.0) is None
    for i in range(31):  # 10x speed-up: 1 vehicle second every 0.1 wall second
        c.observe(100.0 + i, 0.1 * i, "GLOBAL_POSITION_INT")
    assert c.rate == pytest.approx(10.0)
    assert c.now(3.05) == pytest.approx(130.5)  # extrapolated between messages
    assert c.now(10.0) == pytest.approx(130.0 + c.MAX_AHEAD_S)  # stale: stops advancing
    c.observe(1.0, 3.2, "GLOBAL_POSITION_INT")  # autopilot rebooted
    assert c.now(3.2) == pytest.approx(1.0)


def test_a_restarted_agent_never_overwrites_a_record(tmp_path):
    a = FlightRecorder(tmp_path, "u1")
    a.write(tel(1.0))
    a.close()
    b = FlightRecorder(tmp_path, "u1")
    b.write(tel(2.0))
    b.close()
    assert a.path != b.path and a.path.exists() and b.path.exists()
