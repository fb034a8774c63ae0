"""The exception monitor's rules, driven with telemetry snapshots."""

import dataclasses

import pytest

from couav.agent.autopilot import Telemetry
from couav.agent.monitor import ExceptionMonitor
from couav.agent.params import AgentParams, apply_param_set
from couav.agent.queue import CRITICAL, OPERATOR, SAFETY
from couav.geo import GeoPoint, LocalFrame
from couav.transport.schemas import Geofence, ParamSet

HOME = GeoPoint(47.397742, 8.545594, 488.0)
F = LocalFrame(HOME)


def flying(e=0.0, n=0.0, u=20.0, **kw):
    p = F.point(e, n, u)
    base = dict(
        connected=True,
        vehicle_time_s=1.0,
        lat=p.lat,
        lon=p.lon,
        alt=p.alt,
        rel_alt=u,
        armed=True,
        in_air=True,
        mode="HOLD",
        battery_v=11.5,
        battery_a=10.0,
        battery_pct=80.0,
        gps_ok=True,
        home=HOME,
    )
    base.update(kw)
    return Telemetry(**base)


def fenced(**kw):
    return apply_param_set(
        AgentParams(**kw),
        ParamSet(
            geofence=Geofence(
                shape="circle", lat=HOME.lat, lon=HOME.lon, radius_m=100.0, ceiling_m=50.0
            )
        ),
    )


def kinds(findings):
    return [f.kind for f in findings]


def test_battery_warning_once_then_critical_action():
    m = ExceptionMonitor(
        AgentParams(battery_warn_pct=30, battery_crit_pct=15, battery_crit_action="land"), 0.0
    )
    m.note_ground_heartbeat(0.0)
    assert m.check(flying(battery_pct=50), 0.1) == []
    f = m.check(flying(battery_pct=29), 0.2)
    assert kinds(f) == ["battery_low"] and f[0].severity == "warning" and f[0].action is None
    assert m.check(flying(battery_pct=28), 0.3) == []  # latched
    f = m.check(flying(battery_pct=14), 0.4)
    assert kinds(f) == ["battery_critical"] and f[0].action == "land" and f[0].rank == CRITICAL
    assert "14%" in f[0].message and "landing" in f[0].message
    assert m.check(flying(battery_pct=13), 0.5) == []


def test_battery_critical_on_ground_has_no_action():
    m = ExceptionMonitor(AgentParams(), 0.0)
    f = m.check(flying(battery_pct=5, in_air=False), 0.1)
    assert kinds(f) == ["battery_critical"] and f[0].action is None and m.battery_critical


def test_geofence_breach_returns_inside_and_says_where():
    m = ExceptionMonitor(fenced(), 0.0)
    m.note_ground_heartbeat(0.0)
    f = m.check(flying(n=120.0), 0.1)
    assert kinds(f) == ["geofence_breach"]
    b = f[0]
    assert b.action == "return_inside" and b.rank == SAFETY and "20.0 m outside" in b.message
    lat, lon, alt = b.target
    e, n, _ = F.to_enu(lat, lon, HOME.alt)
    assert n == pytest.approx(100.0 - m.params.fence_margin_m, abs=0.2) and alt == 20.0
    assert m.check(flying(n=110.0), 0.2) == []  # same breach, not re-reported
    assert kinds(m.check(flying(n=90.0), 0.3)) == ["geofence_inside"]


def test_geofence_ceiling_breach():
    m = ExceptionMonitor(fenced(), 0.0)
    m.note_ground_heartbeat(0.0)
    f = m.check(flying(u=55.0), 0.1)
    assert kinds(f) == ["geofence_breach"] and "above the ceiling 50 m" in f[0].message
    assert f[0].target[2] == pytest.approx(47.0)


def test_geofence_predicted_breach_holds():
    m = ExceptionMonitor(fenced(), 0.0)
    m.note_ground_heartbeat(0.0)
    assert m.check(flying(n=90.0, vy=5.0), 0.1) == []  # 95 m in 1 s: still inside
    f = m.check(flying(n=96.0, vy=8.0), 0.2)
    assert kinds(f) == ["geofence_predicted"] and f[0].action == "hold"


def test_link_loss_hold_then_rtl_then_restored():
    p = AgentParams(link_loss_timeout_s=2.0, link_loss_rtl_s=3.0)
    m = ExceptionMonitor(p, 0.0)
    m.note_ground_heartbeat(1.0)
    assert m.check(flying(), 2.9) == []
    f = m.check(flying(), 3.1)
    assert kinds(f) == ["link_lost"] and f[0].action == "hold" and f[0].rank == OPERATOR
    assert m.check(flying(), 5.9) == []
    f = m.check(flying(), 6.1)
    assert kinds(f) == ["link_lost_rtl"] and f[0].action == "rtl"
    m.note_ground_heartbeat(7.0)
    assert kinds(m.check(flying(), 7.1)) == ["link_restored"]


def test_a_peer_keeps_the_link_alive():
    m = ExceptionMonitor(AgentParams(link_loss_timeout_s=2.0), 0.0)
    for t in (1.0, 2.0, 3.0, 4.0):
        m.note_peers(1, t)
        assert m.check(flying(), t) == []
    m.note_peers(0, 5.0)
    assert m.check(flying(), 5.9) == [] and kinds(m.check(flying(), 6.1)) == ["link_lost"]


def test_gps_lost_holds_and_autopilot_link():
    m = ExceptionMonitor(AgentParams(), 0.0)
    m.note_ground_heartbeat(0.0)
    m.check(flying(), 0.1)
    f = m.check(flying(gps_ok=False), 0.2)
    assert kinds(f) == ["gps_lost"] and f[0].action == "hold"
    assert kinds(m.check(flying(), 0.3)) == ["gps_restored"]
    f = m.check(dataclasses.replace(flying(), connected=False), 0.4)
    assert kinds(f) == ["autopilot_link_lost"] and f[0].action == "drop"
    f = m.check(flying(), 0.5)
    assert kinds(f) == ["autopilot_link_restored"] and f[0].action == "hold"


def test_stopping_at_a_target_near_the_edge_is_not_heading_out():
    m = ExceptionMonitor(fenced(), 0.0)
    m.note_ground_heartbeat(0.0)
    near_edge = F.point(0, 97, 20)
    assert (
        m.check(flying(n=94.0, vy=4.0), 0.1, target=near_edge) == []
    )  # 3 m to go at 4 m/s: it stops there
    far_out = F.point(0, 150, 20)
    f = m.check(flying(n=94.0, vy=8.0), 0.2, target=far_out)
    assert kinds(f) == ["geofence_predicted"]


def test_look_ahead_covers_the_time_until_the_next_look():
    m = ExceptionMonitor(fenced(), 0.0)
    m.note_ground_heartbeat(0.0)
    assert m.check(flying(n=80.0, vy=6.0, vehicle_time_s=10.0), 0.1) == []
    # one vehicle second between looks (10 Hz status at 10x): it must see 2 s ahead,
    # 80 + 2 * 6 > 100 - 8
    f = m.check(flying(n=89.0, vy=6.0, vehicle_time_s=11.0), 0.2)
    assert m.lookahead_s == pytest.approx(2.0) and kinds(f) == ["geofence_predicted"]
    assert "within 2.0 s" in f[0].message
