"""The agent against ``couav sim`` over real MAVSDK and Zenoh, each in its own process."""

from __future__ import annotations

import math
import signal
import time

import pytest

from couav.geo import GeoPoint, LocalFrame
from couav.records import read_record

from .conftest import FAST

pytestmark = pytest.mark.slow

# Tests of the agent's own logic (its record, its shutdown, its ping and sync messages, its fence
# look-ahead and breach, a lost autopilot link) fly PX4 only: the autopilot family changes none of
# it, and the suite's time budget pays for both families where the family matters (commands,
# modes, failsafes, missions).
AGENT_LOGIC_ONLY = pytest.mark.parametrize("autopilot", ["px4"])

STATUS_FIELDS = (
    "id",
    "t",
    "lat",
    "lon",
    "alt",
    "rel_alt",
    "vx",
    "vy",
    "vz",
    "heading",
    "armed",
    "mode",
    "in_air",
    "battery_v",
    "battery_a",
    "battery_pct",
    "gps_ok",
    "step",
    "vt",
)


def enu(status, home: GeoPoint):
    e, n, u = LocalFrame(home).to_enu(status.lat, status.lon, status.alt)
    return float(e), float(n), float(u)


def home_of(g) -> GeoPoint:
    s = g.last()
    return GeoPoint(s.home_lat, s.home_lon, s.home_alt)


def test_status_rate_and_fields(fly):
    f = fly(rate=5.0)
    g = f.ground
    time.sleep(3.0)
    with g.lock:
        window = [(t, s) for t, s in g.status if t >= g.status[-1][0] - 2.0]
    rate = (len(window) - 1) / (window[-1][0] - window[0][0])
    assert 4.5 <= rate <= 5.5, rate
    s = window[-1][1]
    for name in STATUS_FIELDS:
        assert hasattr(s, name)
    assert s.id == "u1" and s.gps_ok and not s.in_air and s.battery_v > 10 and s.step is None
    assert abs(s.t - time.time()) < 2.0
    # vehicle time runs at the simulator's speed-up
    (t0, s0), (t1, s1) = window[0], window[-1]
    assert (s1.vt - s0.vt) / (t1 - t0) == pytest.approx(f.speedup, rel=0.2)
    # a second agent under the same id refuses to start, with one line saying why
    twin = f.sup.couav(
        "twin",
        "agent",
        "--id",
        "u1",
        "--autopilot",
        "udpin://127.0.0.1:9",
        env={"COUAV_RENDEZVOUS": f.rendezvous},
    )
    twin.wait_for(r"an agent with id 'u1' is already running", 20)
    assert twin.proc.wait(10) == 1
    assert f.agent.alive() and g.last().t > time.time() - 1.0


def test_goto_queue_in_order_and_bad_input_rejected(fly):
    f = fly(
        params={
            "geofence": {
                "shape": "circle",
                "lat": 47.397742,
                "lon": 8.545594,
                "radius_m": 200,
                "ceiling_m": 60,
            }
        },
        speedup=FAST,
    )
    g = f.ground
    home = home_of(g)
    frame = LocalFrame(home)
    f.takeoff(10)
    targets = [(0, 25), (20, 25), (20, 0)]  # east, north
    ids = []
    for e, n in targets:
        p = frame.point(e, n, 0)
        ids.append(g.send("goto", lat=p.lat, lon=p.lon, alt=12))
    # bad input while the queue flies: each rejected with the reason, the queue goes on
    out = frame.point(0, 300, 0)
    bad = {
        "unknown kind": (g.send("teleport", x=1), "action.kind: must be one of arm, disarm"),
        "outside fence": (g.send("goto", lat=out.lat, lon=out.lon, alt=10), "outside the geofence"),
        "above ceiling": (g.send("goby", north=0, east=0, up=80), "above the geofence ceiling"),
    }
    g.send("goto", cmd_id="wrongtype", lat="north", lon=8.5)
    g.send("goto", cmd_id="nan", lat=math.nan, lon=8.5)
    bad["wrong type"] = ("wrongtype", "action.lat: must be a number, got string 'north'")
    bad["nan"] = ("nan", "action.lat: must be a finite number, got nan")
    for what, (cid, words) in bad.items():
        a = g.final(cid, 5)
        assert a.state == "rejected" and words in a.reason, (what, a)
    done_at = []
    for cid in ids:
        assert g.final(cid, 40).state == "done"
        with g.lock:
            done_at.append(next(a.t for a in g.acks if a.cmd_id == cid and a.state == "done"))
    assert done_at == sorted(done_at)
    time.sleep(0.5)  # the statuses after the last arrival
    # the track visited each target, in order
    with g.lock:
        track = [enu(s, home) for _, s in g.status]
    firsts = []
    for e, n in targets:
        close = [i for i, (x, y, _) in enumerate(track) if math.hypot(x - e, y - n) < 2.0]
        assert close, (e, n)
        firsts.append(close[0])
    assert firsts == sorted(firsts)


def test_high_priority_hold_preempts_queue(fly):
    f = fly()  # its bound is in vehicle s: at 20x the command's wall latency would weigh double
    g = f.ground
    home = home_of(g)
    f.takeoff(10)
    far = LocalFrame(home).point(0, 150, 10)
    g1 = g.send("goto", lat=far.lat, lon=far.lon, alt=10)
    g2 = g.send("goby", north=0, east=30)
    g.ack(g1, "accepted")
    held_from = g.status_where(lambda s: s.vy > 2.0, 20, "flying north").vt
    h = g.send("hold")
    assert g.final(h, 10).state == "done"
    a1, a2 = g.final(g1, 5), g.final(g2, 5)
    assert a1.state == "failed" and "pre-empted by hold" in a1.reason
    assert a2.state == "failed" and "pre-empted by hold" in a2.reason

    # at rest: every status over the last 2 s of vehicle time slower than 0.5 m/s. Counted in
    # vehicle time, since a loaded machine runs the simulator below its speed-up.
    def at_rest():
        recent = [s for _, s in g.status if s.vt >= g.status[-1][1].vt - 2.0]
        return (
            recent[-1].vt - recent[0].vt >= 1.8
            and recent[-1].activity == "hold"
            and all(math.hypot(s.vx, s.vy) < 0.5 for s in recent)
            and recent
        )

    rest = g.wait(at_rest, 30, "the vehicle at rest in HOLD")
    assert rest[0].vt - held_from < 15.0  # braked and settled, not crept to a stop
    _, n, _ = enu(rest[-1], home)
    assert n < 140


def test_critical_battery_lands(fly):
    f = fly(params={"battery_warn_pct": 30, "battery_crit_pct": 15, "battery_crit_action": "land"})
    g = f.ground
    home = home_of(g)
    f.takeoff(15)
    far = LocalFrame(home).point(100, 0, 15)
    cid = g.send("goto", lat=far.lat, lon=far.lon, alt=15)
    g.status_where(lambda s: s.vx > 1.0, 20, "flying east")
    p = g.send("set_autopilot_param", name="SIM_BAT_SOC", value=0.25)
    assert g.final(p, 10).state == "done"
    warn = g.event("battery_low", 15)
    assert warn.severity == "warning" and "at or below the warning 30%" in warn.message
    assert g.last().in_air and not any(e.kind == "battery_critical" for e in g.events)
    p = g.send("set_autopilot_param", name="SIM_BAT_SOC", value=0.10)
    assert g.final(p, 10).state == "done"
    ev = g.event("battery_critical", 15)
    assert ev.severity == "emergency" and "landing" in ev.message
    a = g.final(cid, 10)
    assert a.state == "failed" and "pre-empted by land" in a.reason
    g.status_where(lambda s: s.activity == "land", 10, "landing")
    s = g.status_where(lambda s: not s.in_air, 60, "landed")
    assert s.battery_pct <= 15
    # no new flight on a critical battery
    t = g.send("takeoff", alt=5)
    assert g.final(t, 5).state == "rejected" and "critical" in g.final(t, 5).reason
    # every exception is recorded beside the flight record, with its vehicle time
    import json

    lines = next(f.record_dir.glob("u1-*.events.jsonl")).read_text().splitlines()
    recorded = [json.loads(line) for line in lines]
    kinds = [r["kind"] for r in recorded]
    assert kinds.index("battery_low") < kinds.index("battery_critical")
    crit = recorded[kinds.index("battery_critical")]
    assert crit["severity"] == "emergency" and crit["vt"] > 0 and crit["data"]["battery_pct"] <= 15


@AGENT_LOGIC_ONLY
def test_geofence_breach_holds_and_returns_inside(fly):
    f = fly(speedup=FAST)
    g = f.ground
    home = home_of(g)
    f.takeoff(10)
    cid = g.send("goby", north=60, east=0)
    assert g.final(cid, 40).state == "done"
    g.set_params(
        geofence={
            "shape": "circle",
            "lat": home.lat,
            "lon": home.lon,
            "radius_m": 40.0,
            "ceiling_m": 50,
        }
    )
    ev = g.event("geofence_breach", 10)
    assert (
        ev.severity == "critical"
        and "left the geofence at" in ev.message
        and "outside the edge" in ev.message
    )
    assert ev.data["margin_m"] < 0 and "return_to" in ev.data
    g.event("geofence_inside", 40)
    s = g.status_where(lambda s: math.hypot(s.vx, s.vy) < 0.3, 20, "stopped inside")
    e, n, _ = enu(s, home)
    assert math.hypot(e, n) < 40.0
    # and it holds there: the emergency action finished
    assert not any(ev.kind == "emergency_action_failed" for ev in g.events)
    # the autopilot got the fence too, as a second line of defence
    assert any(
        "geofence uploaded to the autopilot (circle r=40 m" in line for line in f.agent.lines()
    )


def test_ground_heartbeat_loss_holds_then_rtl(fly):
    f = fly(params={"link_loss_timeout_s": 1.5, "link_loss_rtl_s": 2.0})
    g = f.ground
    f.takeoff(10)
    cid = g.send(
        "goby", north=200, east=0
    )  # 40 s of vehicle time: still flying when the link times out
    g.status_where(lambda s: s.vy > 1.0, 20, "flying north")
    g.stop_heartbeat()
    t_stop = time.monotonic()
    ev = g.event("link_lost", 10)
    assert "holding" in ev.message and ev.severity == "warning"
    g.status_where(lambda s: s.activity == "hold", 5, "hold after link loss")
    assert g.final(cid, 5).state == "failed"
    ev2 = g.event("link_lost_rtl", 10)
    assert time.monotonic() - t_stop >= 3.0 and ev2.severity == "critical"
    g.status_where(lambda s: s.activity == "rtl", 5, "returning to launch")


@AGENT_LOGIC_ONLY
def test_sigkill_record_valid_to_last_second(fly):
    f = fly(speedup=FAST)
    g = f.ground
    f.takeoff(10)
    g.send("goby", north=50, east=0)
    time.sleep(3.0)
    last_vt = g.last().vt
    f.agent.signal(signal.SIGKILL)
    f.agent.proc.wait(5)
    csvs = list(f.record_dir.glob("u1-*.csv"))
    assert len(csvs) == 1
    rec = read_record(csvs[0])
    t0 = rec.meta.extra["vehicle_time_t0_s"]
    assert rec.meta.source == "sim" and rec.meta.uav_id == "u1" and rec.meta.origin is not None
    assert len(rec) > 20
    lost_vehicle_s = last_vt - (t0 + rec.t[-1])
    assert lost_vehicle_s <= 1.0 * f.speedup + 0.5, lost_vehicle_s  # at most the last wall second
    assert rec["z"].max() > 8.0 and "tx" in rec and "cmd_speed" in rec


@AGENT_LOGIC_ONLY
def test_autopilot_link_loss_drops_stale_commands_and_holds_after(fly):
    f = fly()
    g = f.ground
    home = home_of(g)
    f.takeoff(10)
    far = LocalFrame(home).point(0, 200, 10)
    g1 = g.send("goto", lat=far.lat, lon=far.lon, alt=10)
    g2 = g.send("goby", north=0, east=20)
    g.status_where(lambda s: s.vy > 1.0, 20, "flying north")
    p = g.send(
        "set_autopilot_param", name="SIM_LINK_OFF_S", value=130.0
    )  # 13 s of wall time at 10x
    g.final(p, 10)
    ev = g.event("autopilot_link_lost", 15)
    assert ev.severity == "critical"
    for cid in (g1, g2):
        a = g.final(cid, 5)
        assert a.state == "failed" and "autopilot link lost" in a.reason, a
    g.status_where(lambda s: not s.autopilot_ok, 5, "status says the autopilot is gone")
    during = g.send("goby", north=5, east=0)
    a = g.final(during, 5)
    assert a.state == "rejected" and "link is down" in a.reason
    g.event("autopilot_link_restored", 30)
    # down long enough for the agent to re-open its MAVLink connection once, and recover through it
    assert any("re-opened" in line for line in f.agent.lines()), f.agent.lines()[-5:]
    g.status_where(
        lambda s: s.autopilot_ok and s.activity == "hold", 10, "holding after the link returned"
    )
    # nothing stale was flown after the reconnection: neither the goto nor the goby resumed
    time.sleep(1.0)
    assert math.hypot(g.last().vx, g.last().vy) < 0.5
    after = g.send("goby", north=-10, east=0)
    assert g.final(after, 30).state == "done"


@AGENT_LOGIC_ONLY
def test_sigterm_leaves_uav_holding_and_ping_syncmsg(fly):
    from couav.transport import keys
    from couav.transport.schemas import Ping, Pong, SyncMsg, SyncMsgReply

    f = fly(speedup=FAST)
    g = f.ground
    replies = g.bus.query_sync(keys.ping("u1"), Ping(t=time.time(), seq=7), Pong, timeout=2.0)
    assert len(replies) == 1 and replies[0].msg.seq == 7 and replies[0].msg.id == "u1"
    r = g.bus.query_sync(
        keys.sync_msg("u1"), SyncMsg(info={"hello": [1, 2]}, t=time.time()), SyncMsgReply, 2.0
    )
    assert r[0].msg.ok and r[0].msg.info == {"hello": [1, 2]}
    f.takeoff(10)
    running = g.send("goby", north=200, east=0)
    queued = g.send("goby", north=0, east=10)
    g.status_where(lambda s: s.vy > 1.0, 20, "flying north")
    assert f.agent.stop(15) == 0
    for cid in (running, queued):  # every command got its final word
        a = g.final(cid, 5)
        assert a.state == "failed" and "agent is stopping" in a.reason, a
    ev = g.event("agent_stopping", 5)
    assert "told to hold" in ev.message
    csv = next(f.record_dir.glob("u1-*.csv"))
    assert read_record(csv)["z"].max() > 8.0  # closed cleanly, with the flight in it
    # a new agent on the same vehicle finds it hovering where the first one left it
    home = home_of(g)
    _, n_stop, _ = enu(g.last(), home)
    second = f.sup.couav(
        "agent2",
        "agent",
        "--id",
        "u1",
        "--autopilot",
        f.agent.argv[f.agent.argv.index("--autopilot") + 1],
        env={"COUAV_RENDEZVOUS": f.rendezvous},
    )
    t_second = time.time()
    second.wait_for(r"couav agent u1 connected", 30)
    s = g.status_where(lambda s: s.t > t_second + 1.0, 15, "status from the second agent")
    _, n, _ = enu(s, home)
    assert s.in_air and math.hypot(s.vx, s.vy) < 0.5 and n < n_stop + 15.0, (s, n_stop)


def test_gps_loss_event_and_hold(fly):
    f = fly()
    g = f.ground
    f.takeoff(10)
    cid = g.send("goby", north=200, east=0)
    g.status_where(lambda s: s.vy > 1.0, 20, "flying north")
    p = g.send("set_autopilot_param", name="SIM_GPS_FAIL", value=1)
    assert g.final(p, 10).state == "done"
    ev = g.event("gps_lost", 10)
    assert ev.severity == "critical" and "holding" in ev.message and "lat" in ev.data
    a = g.final(cid, 10)
    assert a.state == "failed" and "pre-empted by hold" in a.reason
    g.status_where(lambda s: not s.gps_ok, 5, "status reports the GPS loss")


# How close a mission flown through its corners passes each waypoint: PX4 turns inside its
# acceptance radius; ArduCopter ends a "fast" waypoint when its leash target reaches it, so the
# vehicle, a leash behind at 5 m/s, cuts the corner by more (2.9 m measured).
CORNER_PASS_M = {"px4": 2.5, "ardupilot": 4.0}


def test_an_exported_plan_flies_through_the_agent_as_its_mission(fly, autopilot):
    """``couav plan --qgc``'s file (checked against QGC's format) goes to an agent as a mission
    action, which uploads it to the autopilot through MAVSDK and flies every waypoint."""
    from couav.plan import PlanningProblem, plan
    from couav.plan.export import qgc_plan, qgc_waypoints
    from tests.plan.qgc_format import check_plan

    f = fly(speedup=FAST)
    g = f.ground
    home = home_of(g)
    frame = LocalFrame(home)
    f.takeoff(10)
    problem = PlanningProblem([[0.0, 40.0], [40.0, 40.0], [40.0, 0.0]], 1, 100.0, speed=5.0)
    doc = qgc_plan(plan(problem, "greedy"), problem, 0, frame, altitude_m=12.0)
    assert check_plan(doc) == []
    items = qgc_waypoints(doc)
    pts = [frame.to_enu(w["lat"], w["lon"], home.alt)[:2] for w in items]
    assert len(pts) >= 3 and all(w["speed"] == 5.0 and w["alt"] == 12.0 for w in items)
    cid = g.send("mission", items=items)
    assert g.final(cid, 60).state == "done", g.acks[-3:]
    time.sleep(0.5)
    with g.lock:
        track = [enu(s, home) for _, s in g.status]
        fastest = max(math.hypot(s.vx, s.vy) for _, s in g.status)
    for e, n in pts:
        assert min(math.hypot(x - e, y - n) for x, y, _ in track) < CORNER_PASS_M[autopilot], (e, n)
    assert fastest > 4.0  # the plan's speed, not the agent's default
    bad = [{"lat": items[0]["lat"], "lon": items[0]["lon"], "alt": "high"}]
    g.send("mission", cmd_id="badmission", items=bad)
    a = g.final("badmission", 5)
    assert a.state == "rejected" and "action.items[0].alt" in a.reason


def test_hosted_agents_are_agents_on_the_bus(tmp_path, autopilot):
    """Three agents hosted in one process (one MAVSDK, one Zenoh session) and no ground station:
    each takes its own commands and acks them, the peers keep each other's link alive; one stopped
    alone takes its liveliness token with it and nobody else's; the last one left, with neither
    ground nor peer, holds after the link-loss timeout (as separate processes do)."""
    import json
    import sys
    from pathlib import Path

    from couav.supervise import Supervisor, free_udp_block
    from couav.transport import keys
    from couav.transport.bus import Bus, BusConfig
    from couav.transport.config import free_port

    from .conftest import SPEEDUP
    from .ground import Ground

    ids = ("u1", "u2", "u3")
    base, rendezvous = free_udp_block(len(ids)), free_port()
    env = {"COUAV_RENDEZVOUS": str(rendezvous)}
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"link_loss_timeout_s": 1.5, "link_loss_rtl_s": 30}))
    control = tmp_path / "control"
    control.mkdir()
    driver = Path(__file__).with_name("hosted_driver.py")
    with Supervisor(tmp_path / "logs") as sup:
        sim = sup.couav(
            "sim",
            "sim",
            "--uavs",
            "3",
            "--base-port",
            str(base),
            "--speedup",
            str(SPEEDUP),
            "--autopilot",
            autopilot,
            env=env,
        )
        sim.wait_for(r"uav3 system_id=3", 30)
        grounds = {u: Ground(u, rendezvous) for u in ids}  # listeners only: no heartbeat
        watcher = Bus(BusConfig.local(rendezvous))
        try:
            host = sup.start(
                "host",
                [sys.executable, str(driver), str(control), str(base), ",".join(ids), str(params)],
                env=env,
            )
            zids = {host.wait_for(rf"hosted {u} connected \(bus (\w+)\)", 60).group(1) for u in ids}
            assert len(zids) == 1, zids  # one session for the three

            def tokens() -> set[str]:
                return {keys.parse_uav_id(k, "alive") for k in watcher.alive(keys.all_alive())}

            grounds["u1"].wait(lambda: tokens() >= set(ids), 15, "every hosted agent's token")
            for g in grounds.values():
                g.wait(lambda g=g: len(g.status) >= 3, 15, f"{g.uav_id} status")
            c1 = grounds["u1"].send("takeoff", alt=10)
            assert grounds["u1"].final(c1, 30).state == "done", grounds["u1"].acks
            # the command was u1's alone: no other agent acked it, no other UAV took off
            for u in ("u2", "u3"):
                assert not any(a.cmd_id == c1 for a in grounds[u].acks)
                assert not grounds[u].last().in_air
            c2 = grounds["u2"].send("takeoff", alt=12)
            assert grounds["u2"].final(c2, 30).state == "done", grounds["u2"].acks
            time.sleep(3.0)  # twice the timeout with no ground station: peers are enough
            for g in grounds.values():
                assert not any(e.kind == "link_lost" for e in g.events) and g.last().link_ok

            (control / "stop-u2").touch()  # u2 alone stops, as one process would on SIGTERM
            ev = grounds["u2"].event("agent_stopping", 15)
            assert "told to hold" in ev.message, ev
            grounds["u1"].wait(lambda: "u2" not in tokens(), 10, "u2's token gone")
            assert tokens() >= {"u1", "u3"}  # ... and only u2's
            n1, n3 = len(grounds["u1"].status), len(grounds["u3"].status)
            time.sleep(1.0)
            assert len(grounds["u1"].status) > n1 and len(grounds["u3"].status) > n3
            assert not any(e.kind == "link_lost" for e in grounds["u1"].events)  # u3 is a peer

            (control / "stop-u3").touch()
            ev = grounds["u1"].event("link_lost", 15)
            assert "no peer" in ev.message
            grounds["u1"].status_where(
                lambda s: s.activity == "hold" and not s.link_ok, 5, "u1 holding, link not ok"
            )
            assert host.stop(15) == 0, host.lines()[-10:]
        finally:
            watcher.close()
            for g in grounds.values():
                g.close()


@AGENT_LOGIC_ONLY
def test_heading_out_of_the_fence_holds_before_it_leaves(fly):
    f = fly()
    g = f.ground
    home = home_of(g)
    f.takeoff(10)
    assert g.final(g.send("set_speed", speed=3.0), 5).state == "done"
    cid = g.send("goby", north=80, east=0)
    s = g.status_where(lambda s: s.vy > 2.8 and enu(s, home)[1] > 15, 30, "cruising north at 3 m/s")
    _, n, _ = enu(s, home)
    # a fence whose edge is ~18 m ahead: inside now, out within the fence service's look-ahead
    # at this speed (FenceKeeping.stopping_point: 2.5 vehicle s of reaction at 10 Hz and 10x, the
    # speed it may gain in it, then braked: ~26 m at 3 m/s), and far enough that the hold can act
    # before the edge (at 8 m ahead the fence's own way over the bus, a vehicle second or two at
    # 10x, left too little: the vehicle crossed it on half of the runs, also before 2026-12-21)
    radius = n + 18.0
    g.set_params(
        geofence={
            "shape": "circle",
            "lat": home.lat,
            "lon": home.lon,
            "radius_m": radius,
            "ceiling_m": 50,
        }
    )
    # the agent's geofence service holds it inside: the command is held, then refused (its way
    # leads outside)
    ev = g.event("geofence_hold", 10)
    assert ev.severity == "warning" and "holding inside" in ev.message
    a = g.final(cid, 20)
    assert a.state == "refused" and "its command leads outside" in a.reason, a
    assert (cid, "held") in g.ack_rx
    s = g.status_where(lambda s: math.hypot(s.vx, s.vy) < 0.3, 20, "stopped")
    time.sleep(2.0)  # if it slid out while braking, the breach rule brings it back
    s = g.status_where(lambda s: math.hypot(s.vx, s.vy) < 0.3, 20, "stopped")
    e, n2, _ = enu(s, home)
    assert math.hypot(e, n2) <= radius


@pytest.mark.extended  # failed twice in a row inside the full suite (quiet machine), passes alone
@pytest.mark.parametrize("autopilot", ["ardupilot"])
def test_arducopter_takeoff_parameters_and_its_own_fence_failsafe(fly):
    """ArduCopter boots in STABILIZE, where it refuses a take-off: the agent switches to GUIDED
    first. Its parameters are read and written by their ArduPilot names and types. A fence the
    autopilot enforces itself (FENCE_*, no geofence of the agent's) makes it return on its own: the
    agent fails the go-to it cut short and reports the take-over with ArduPilot's text."""
    f = fly(speedup=FAST)
    g = f.ground
    assert g.last().mode == "STABILIZE" and g.last().activity == "idle"
    for name, value, said in (
        ("WPNAV_SPEED", 350.0, "WPNAV_SPEED = 350.0 (read back)"),
        ("RTL_ALT", 1200, "RTL_ALT = 1200 (read back)"),  # an INT16 on ArduPilot, in cm
        ("FENCE_TYPE", 2, "FENCE_TYPE = 2 (read back)"),  # the circle around home only
        ("FENCE_RADIUS", 30.0, "FENCE_RADIUS = 30.0 (read back)"),
        ("FENCE_ENABLE", 1, "FENCE_ENABLE = 1 (read back)"),
    ):
        a = g.final(g.send("set_autopilot_param", name=name, value=value), 15)
        assert (a.state, a.reason) == ("done", said), a
    a = g.final(g.send("set_autopilot_param", name="MPC_XY_CRUISE", value=5.0), 20)
    assert a.state == "failed" and "MPC_XY_CRUISE" in a.reason  # a PX4 name: no answer
    f.takeoff(10)
    assert g.last().mode == "GUIDED"  # switched before NAV_TAKEOFF, and holding there
    home = home_of(g)
    far = LocalFrame(home).point(0, 60, 10)
    cid = g.send("goto", lat=far.lat, lon=far.lon, alt=10)
    g.status_where(lambda s: s.activity == "leg" and s.vy > 1.0, 20, "a leg north in GUIDED")
    ev = g.event("autopilot_takeover", 30)
    assert ev.severity == "critical" and ev.data["mode"] == "RTL"
    assert "Fence Breached: Circle" in ev.message
    a = g.final(cid, 10)
    assert (
        a.state == "failed" and "the autopilot took over (RTL: Fence Breached: Circle)" in a.reason
    )
    s = g.status_where(lambda s: not s.armed, 90, "RTL landed and disarmed")
    e, n, _ = enu(s, home)
    assert math.hypot(e, n) < 3.0 and s.mode == "RTL" and s.activity == "idle"
