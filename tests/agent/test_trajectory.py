"""The agent's trajectory: its point and velocity, its lag, the fleet's reference clock."""

import numpy as np
import pytest

from couav.agent.trajectory import ReferenceClock, TimedPath
from couav.errors import ValidationError


def _fast_polls(monkeypatch):
    """The flight's wall-time polls shortened: these fakes' clocks move per look, not per second."""
    from couav.agent import flight

    monkeypatch.setattr(flight, "POLL_S", 0.005)


def test_point_velocity_and_lag_along_the_timeline():
    path = TimedPath([[0, 0, 0], [10, 40, 0], [10, 40, 0], [15, 40, 10]], alt=12)
    p, v = path.at(5.0)
    assert np.allclose(p, [20, 0, 12]) and np.allclose(v, [4, 0, 0])
    assert np.allclose(path.at(12.5)[0], [40, 5, 12]) and np.allclose(path.at(12.5)[1], [0, 2, 0])
    assert np.allclose(path.at(99)[0], [40, 10, 12]) and np.allclose(path.at(99)[1], 0)
    assert path.lag_s(5.0, [12, 1, 12]) == pytest.approx(2.0)  # 8 m behind at 4 m/s
    assert path.lag_s(5.0, [24, 0, 12]) == pytest.approx(-1.0)  # ahead
    assert path.lag_s(20.0, [0, 0, 12]) == 0.0  # at the end the timeline does not move
    with pytest.raises(ValidationError):
        TimedPath([[0, 0, 0]], alt=10)
    with pytest.raises(ValidationError):
        TimedPath([[0, 0, 0], [-1, 1, 1]], alt=10)


def test_the_reference_slows_for_the_worst_lag_and_catches_up():
    clock = ReferenceClock(tolerance_s=2.0)
    assert clock.advance(1.0, [0.5, 1.9]) == pytest.approx(1.0)  # within tolerance
    assert clock.advance(1.0, [3.0, 0.0]) == pytest.approx(1.5)  # 1 s over: half speed
    assert clock.advance(1.0, [4.5]) == pytest.approx(1.5)  # twice the tolerance: it waits
    assert clock.held_s == pytest.approx(1.5)
    # every member computes the same rate from the same lags (no coordinator)
    other = ReferenceClock(tolerance_s=2.0)
    assert other.rate_for([0.0, 3.0]) == clock.rate_for([3.0, 0.0]) == 0.5


class _Bus:
    """What TimelineSync uses of a bus, to test its rule alone (its messages are real)."""

    def __init__(self):
        self.put_msgs, self.callback = [], None

    def subscribe(self, key, msg_type, callback):
        self.callback = callback

        class _Handle:
            def close(self):
                pass

        return _Handle()

    def put(self, key, msg, block=True):
        self.put_msgs.append((key, msg))


def test_no_reference_runs_ahead_of_the_slowest_members():
    import time

    from couav.agent.step_sync import TimelineSync
    from couav.transport.schemas import TimelineLag

    bus = _Bus()
    sync = TimelineSync(bus, "t-1", 1, "a", ["a", "b", "c"])
    assert sync.bound(100.0) is None  # nobody heard: nothing bounds
    now = time.time()
    for uav, s, vt, lag in (("b", 10.0, 99.0, 0.2), ("c", 8.0, 99.5, 4.0), ("x", 0.0, 99.0, 9.0)):
        bus.callback("k", TimelineLag(task_id="t-1", step=1, id=uav, lag_s=lag, s=s, vt=vt, t=now))
    bus.callback("k", TimelineLag(task_id="t-2", step=1, id="b", lag_s=9, s=0.0, vt=99, t=now))
    # c's reference carried forward to now, plus the slack; x is no member, t-2 another task
    assert sync.bound(100.0) == pytest.approx(8.0 + 0.5 + sync.SLACK_S)
    assert sorted(sync.lags()) == [0.2, 4.0] and sync.worst_heard == 4.0
    sync.publish(1.5, 9.0, 100.0)
    key, msg = bus.put_msgs[-1]
    assert key == "couav/a/timeline" and (msg.lag_s, msg.s, msg.step) == (1.5, 9.0, 1)
    clock = ReferenceClock(tolerance_s=3.0)
    clock.advance(12.0, [0.0])
    clock.hold_to(sync.bound(100.0), 12.0)  # a is held at c's reference
    assert clock.s == pytest.approx(8.0 + 0.5 + sync.SLACK_S) and clock.held_s > 0
    # held, the reference moved 8.5 s + the slack of 12 s: the velocity fed forward slows alike
    held = 8.0 + 0.5 + sync.SLACK_S
    assert clock.rate == pytest.approx(held / 12.0)
    clock.advance(1.0, [0.0])
    clock.hold_to(clock.s - 5.0, 13.0)  # never back: held where it was, rate 0
    assert clock.s == pytest.approx(held) and clock.rate == 0.0
    # a task that keeps its fleet tighter keeps its references tighter: a third of its tolerance
    assert TimelineSync.slack_for(None) == TimelineSync.SLACK_S == 0.25
    assert TimelineSync.slack_for(6.0) == 0.25 and TimelineSync.slack_for(0.3) == pytest.approx(0.1)
    tight = TimelineSync(bus, "t-1", 1, "a", ["a", "c"], slack_s=0.1)
    bus.callback("k", TimelineLag(task_id="t-1", step=1, id="c", lag_s=0, s=8.0, vt=99.5, t=now))
    assert tight.bound(100.0) == pytest.approx(8.0 + 0.5 + 0.1)


def test_each_setpoint_is_aimed_at_the_vehicles_now_not_at_the_positions_time(monkeypatch):
    """The telemetry a setpoint answers is already old when it is sent (its position's stamp lags
    the vehicle's clock): the point sent is the timeline's at the vehicle's now, so the vehicle
    does not trail its timeline by that age (at most SETPOINT_AHEAD_MAX_S of it)."""
    _fast_polls(monkeypatch)
    import asyncio

    from couav.agent.autopilot import Telemetry
    from couav.agent.flight import SETPOINT_AHEAD_MAX_S, Flight
    from couav.agent.params import AgentParams
    from couav.geo import GeoPoint, LocalFrame
    from couav.transport.actions import Trajectory

    home = GeoPoint(47.397742, 8.545594, 488.0)
    frame = LocalFrame(home)

    class Stale:
        """An autopilot's telemetry and follow only: moves the UAV onto each point it is sent and
        reports it ``age`` s late."""

        def __init__(self, age):
            self.age, self.now, self.sent, self.here = age, 100.0, [], (0.0, 0.0)
            self.start = None  # the stamp when the trajectory began (lead 0: its time 0)

        def telemetry(self):
            self.now += 0.25  # vehicle seconds per look
            if self.start is None:
                self.start = self.now - self.age
            p = frame.point(*self.here, 10.0)
            return Telemetry(
                connected=True, vehicle_time_s=self.now, stamp_s=self.now - self.age,
                lat=p.lat, lon=p.lon, alt=p.alt, rel_alt=10.0, armed=True, in_air=True,
                mode="OFFBOARD", gps_ok=True, home=home,
            )  # fmt: skip

        async def follow(self, point, velocity_enu):
            e, n, _ = frame.to_enu(point.lat, point.lon, point.alt)
            self.sent.append((self.now - self.age, float(e)))
            self.here = (float(e), float(n))

        async def stop_following(self):
            pass

    for age, ahead in ((0.5, 0.5), (3.0, SETPOINT_AHEAD_MAX_S)):
        ap = Stale(age)
        flight = Flight(ap, params=lambda: AgentParams())
        # east at 4 m/s for 8 s, starting at once
        a = Trajectory(points=((0, 0, 0), (8, 32, 0)), alt=10, lead_s=0.0)
        asyncio.run(asyncio.wait_for(flight._do_trajectory(a), 30))
        moving = [(t - ap.start, e) for t, e in ap.sent if 1.0 < t - ap.start < 6.0]
        assert moving
        for s, e in moving:  # the timeline's point `ahead` s past the position's stamp
            assert e == pytest.approx(4.0 * (s + ahead), abs=0.05), (age, s, e)


class PublishedLags:
    """A trajectory's soft sync alone (no other member: nothing bounds it) that keeps every
    (lag, reference, vehicle time) its member publishes."""

    skew_s = 0.0

    def __init__(self):
        self.published = []

    def bound(self, vt):
        return None

    def publish(self, lag_s, s, vt, rate=1.0):
        self.published.append((lag_s, s, round(vt, 6)))


def test_a_uav_on_its_timeline_reads_no_lag_when_positions_come_a_second_apart(monkeypatch):
    """At 10x a position comes once a vehicle second: each is measured against the reference at its
    own stamp. Measured against the previous stamp's, every UAV of the 20-UAV demo read a second
    ahead (median -1.02 s published, +0.13 s by the simulator's own positions)."""
    _fast_polls(monkeypatch)
    import asyncio

    from couav.agent.autopilot import Telemetry
    from couav.agent.flight import Flight
    from couav.agent.params import AgentParams
    from couav.geo import GeoPoint, LocalFrame
    from couav.transport.actions import Trajectory

    home = GeoPoint(47.397742, 8.545594, 488.0)
    frame = LocalFrame(home)

    class OnTime:
        """Exactly on the timeline (east at 4 m/s from its first stamp), reported once a vehicle
        second and looked at every 0.25 vehicle s."""

        def __init__(self):
            self.now, self.t0 = 100.0, None

        def telemetry(self):
            self.now += 0.25
            stamp = float(np.floor(self.now))
            self.t0 = stamp if self.t0 is None else self.t0
            p = frame.point(min(4.0 * (stamp - self.t0), 32.0), 0.0, 10.0)
            return Telemetry(
                connected=True, vehicle_time_s=self.now, stamp_s=stamp, lat=p.lat, lon=p.lon,
                alt=p.alt, rel_alt=10.0, armed=True, in_air=True, mode="OFFBOARD", gps_ok=True,
                home=home,
            )  # fmt: skip

        async def follow(self, point, velocity_enu):
            pass

        async def stop_following(self):
            pass

    flight = Flight(OnTime(), params=lambda: AgentParams())
    flight.timeline_sync = sync = PublishedLags()
    a = Trajectory(points=((0, 0, 0), (8, 32, 0)), alt=10, lead_s=0.0)
    asyncio.run(asyncio.wait_for(flight._do_trajectory(a), 30))
    assert len(sync.published) > 10
    assert max(abs(lag) for lag, _, _ in sync.published) < 0.05, sync.published
    assert flight.last_trajectory["timeline_error_s_max"] < 0.05


class _Climbing:
    """An autopilot that takes off at 2.5 m/s (0.25 vehicle s per look) and follows setpoints:
    records what it was told, and when."""

    def __init__(self):
        from couav.geo import GeoPoint, LocalFrame

        self.home = GeoPoint(47.397742, 8.545594, 488.0)
        self.frame = LocalFrame(self.home)
        self.now, self.z, self.climb, self.armed, self.top = 50.0, 0.0, 0.0, False, 0.0
        self.xy = (0.0, 0.0)
        self.calls = []
        self.activity = "offboard"

    def telemetry(self):
        from couav.agent.autopilot import Telemetry

        self.now += 0.25
        self.z = min(self.z + self.climb * 0.25, self.top)
        p = self.frame.point(*self.xy, self.z)
        return Telemetry(
            connected=True, vehicle_time_s=self.now, stamp_s=self.now, lat=p.lat, lon=p.lon,
            alt=p.alt, rel_alt=self.z, armed=self.armed, in_air=self.z > 0.2, mode="OFFBOARD",
            activity=self.activity, gps_ok=True, home=self.home,
        )  # fmt: skip

    async def arm(self):
        self.armed = True

    async def takeoff(self, rel_alt):
        self.calls.append(("takeoff", self.z))
        self.climb, self.top = 2.5, rel_alt

    async def follow(self, point, velocity_enu):
        e, n, u = self.frame.to_enu(point.lat, point.lon, point.alt)
        self.calls.append(("follow", self.z, self.now, float(e)))
        self.climb, self.top = 2.5, u
        self.xy = (float(e), float(n))

    async def stop_following(self):
        self.calls.append(("stop", self.z))

    async def hold(self):
        self.calls.append(("hold", self.z))
        self.activity = "hold"

    async def land(self):
        self.calls.append(("land", self.z))
        self.climb, self.top = 0.0, 0.0

    async def land_from_following(self):
        self.calls.append(("land_from_following", self.z))
        self.climb, self.top = 0.0, 0.0


def test_a_take_off_readies_the_trajectory_after_it_while_it_climbs(monkeypatch):
    """The trajectory after a take-off is followed from READY_ABOVE_M on, so that its mode switch
    is behind every UAV when the barrier releases them; it then starts READY_LEAD_S after its
    action begins and never leaves the setpoints in between."""
    _fast_polls(monkeypatch)
    import asyncio

    from couav.agent.flight import READY_ABOVE_M, READY_LEAD_S, TRAJECTORY_LEAD_S, Flight
    from couav.agent.params import AgentParams
    from couav.transport.actions import Takeoff, Trajectory

    async def fly():
        ap = _Climbing()
        flight = Flight(ap, params=lambda: AgentParams())
        a = Trajectory(points=((0, 0, 0), (4, 16, 0)), alt=10)
        flight.expect(a)
        await flight.perform(Takeoff(alt=10))
        first = next(c for c in ap.calls if c[0] == "follow")
        assert READY_ABOVE_M <= first[1] < 10.0 - 0.5  # readied while still climbing
        assert flight.following
        ready_calls = sum(c[0] == "follow" for c in ap.calls)
        await asyncio.sleep(0.2)  # at the barrier: the first point is streamed meanwhile
        assert sum(c[0] == "follow" for c in ap.calls) > ready_calls
        begun = ap.now
        await flight.perform(a)
        moving = [c for c in ap.calls if c[0] == "follow" and c[3] > 0.0]
        assert [c[0] for c in ap.calls].count("stop") == 1  # only at the trajectory's end
        # a take-off with nothing expected readies nothing; its trajectory starts a mode
        # switch's lead later (TRAJECTORY_LEAD_S against READY_LEAD_S)
        ap2 = _Climbing()
        flight2 = Flight(ap2, params=lambda: AgentParams())
        await flight2.perform(Takeoff(alt=10))
        assert [c[0] for c in ap2.calls] == ["takeoff"]
        begun2 = ap2.now
        await flight2.perform(a)
        moving2 = [c for c in ap2.calls if c[0] == "follow" and c[3] > 0.0]
        late = (moving2[0][2] - begun2) - (moving[0][2] - begun)
        assert late == pytest.approx(TRAJECTORY_LEAD_S - READY_LEAD_S, abs=0.26)

    asyncio.run(asyncio.wait_for(fly(), 30))


def test_a_readied_trajectory_is_checked_once_before_its_start(monkeypatch):
    """The fence check of a trajectory's rows (tens of ms, vehicle seconds at 10x) is done when
    it is readied, not again at its start, where it would come out of the start's lead; a
    trajectory readied under other fences than those in force at its start is checked again."""
    _fast_polls(monkeypatch)
    import asyncio

    from couav.agent import commands
    from couav.agent import flight as flight_mod
    from couav.agent.fence import Fence
    from couav.agent.params import AgentParams
    from couav.transport.actions import Takeoff, Trajectory
    from couav.transport.schemas import Geofence

    checked = []
    real = commands.check_target

    def counting(action, *args, **kw):
        checked.append(action.kind)
        return real(action, *args, **kw)

    monkeypatch.setattr(flight_mod.c, "check_target", counting)

    async def fly(fences_change: bool):
        ap = _Climbing()
        fences = [[]]
        flight = flight_mod.Flight(ap, params=lambda: AgentParams(), fences=lambda: fences[0])
        a = Trajectory(points=((0, 0, 0), (4, 16, 0)), alt=10)
        flight.expect(a)
        await flight.perform(Takeoff(alt=10))
        if fences_change:  # a fence set meanwhile (a 20 m circle: the trajectory stays inside)
            spec = Geofence(shape="circle", lat=ap.home.lat, lon=ap.home.lon, radius_m=20,
                            ceiling_m=30)  # fmt: skip
            fences[0] = [Fence.from_spec(spec)]
        checked.clear()
        await flight.perform(Trajectory(points=((0, 0, 0), (4, 16, 0)), alt=10))
        return list(checked)

    assert asyncio.run(asyncio.wait_for(fly(False), 30)) == []
    assert asyncio.run(asyncio.wait_for(fly(True), 30)) == ["trajectory"]


def test_a_readied_trajectory_that_does_not_come_is_undone_by_the_next_action(monkeypatch):
    _fast_polls(monkeypatch)
    import asyncio

    from couav.agent.flight import Flight
    from couav.agent.params import AgentParams
    from couav.transport.actions import Hold, Takeoff, Trajectory

    async def fly():
        ap = _Climbing()
        flight = Flight(ap, params=lambda: AgentParams())
        flight.expect(Trajectory(points=((0, 0, 0), (4, 16, 0)), alt=10))
        await flight.perform(Takeoff(alt=10))
        assert flight.following
        await flight.perform(Hold(hold_s=0.5))  # e.g. the task aborted at the barrier
        assert not flight.following
        kinds = [c[0] for c in ap.calls]
        assert kinds.index("stop") < kinds.index("hold")
        n = kinds.count("follow")
        await asyncio.sleep(0.2)
        assert [c[0] for c in ap.calls].count("follow") == n  # no longer streamed

    asyncio.run(asyncio.wait_for(fly(), 30))


def test_a_trajectory_is_done_once_its_setpoint_is_the_end_not_its_reference(monkeypatch):
    """Setpoints are aimed ahead of the position's stamp (by its age): the UAV is at the end that
    much before the reference is, and waiting for the reference would hover it there."""
    _fast_polls(monkeypatch)
    import asyncio

    from couav.agent.flight import Flight
    from couav.agent.params import AgentParams
    from couav.transport.actions import Trajectory

    ap = _Climbing()
    ap.z = ap.top = 10.0
    age = 0.75

    def stale():  # the position is `age` s old by the vehicle's clock
        tel = _Climbing.telemetry(ap)
        return type(tel)(**{**tel.__dict__, "stamp_s": tel.vehicle_time_s - age})

    ap.telemetry = stale
    flight = Flight(ap, params=lambda: AgentParams())
    a = Trajectory(points=((0, 0, 0), (8, 16, 0)), alt=10, lead_s=0.0)
    t0 = ap.now
    asyncio.run(asyncio.wait_for(flight._do_trajectory(a), 30))
    took = ap.now - t0
    assert took < 8.0 + age  # the reference would reach the end only at 8 s past the stamp
    assert took >= 8.0 - 0.5


def test_a_wait_on_the_vehicle_clock_ends_on_time_at_a_speed_up():
    """At 10x a poll of POLL_S wall s is half a vehicle second: the wait's end is found at the
    clock's rate, not a poll late (the demo's lower layers took off 0.5-0.9 s after their waits)."""
    import asyncio
    import time

    from couav.agent.autopilot import Telemetry
    from couav.agent.flight import Flight
    from couav.agent.params import AgentParams

    class TenX:
        def __init__(self):
            self.wall0 = time.monotonic()

        def telemetry(self):
            return Telemetry(connected=True, vehicle_time_s=10.0 * (time.monotonic() - self.wall0))

    ap = TenX()
    flight = Flight(ap, params=lambda: AgentParams())
    over = []
    for seconds in (3.6, 1.2):
        t0 = ap.telemetry().vehicle_time_s
        asyncio.run(flight.sleep_vehicle(seconds))
        over.append(ap.telemetry().vehicle_time_s - t0 - seconds)
    assert all(0.0 <= o < 0.15 for o in over), over


def test_a_trajectory_with_a_land_after_it_lands_straight_out_of_it(monkeypatch):
    """Expected to land after it, a trajectory ends still following its end and the land leaves
    it (no stop and Hold between: their round trip hovered each UAV at its end); without a
    land expected, or with something else after it, the trajectory's end stops following."""
    _fast_polls(monkeypatch)
    import asyncio

    from couav.agent.flight import Flight
    from couav.agent.params import AgentParams
    from couav.transport.actions import Hold, Land, Trajectory

    async def fly(expected, then):
        ap = _Climbing()
        ap.z = ap.top = 10.0
        flight = Flight(ap, params=lambda: AgentParams())
        flight.expect(expected)
        await flight.perform(Trajectory(points=((0, 0, 0), (4, 8, 0)), alt=10, lead_s=0.0))
        ends = len(ap.calls)
        await flight.perform(then)
        return [c[0] for c in ap.calls[ends - 1 :] if c[0] != "follow"]

    def run(expected, then):
        return asyncio.run(asyncio.wait_for(fly(expected, then), 30))

    assert run(Land(), Land()) == ["land_from_following"]
    assert run(None, Land()) == ["stop", "land"]
    assert run(Land(), Hold()) == ["stop", "hold"]  # a hold came instead: following stopped first
    assert run(Land(north=5.0, east=0.0), Land()) == ["stop", "land"]  # a land elsewhere: a leg


def test_a_setpoint_sent_after_the_start_for_a_position_from_before_it_is_aimed_past_the_start(
    monkeypatch,
):
    """The reference starts at the trajectory's start on the vehicle's clock: a position stamped
    before the start but answered after it gets the point the reference has run to by the
    vehicle's now, not the start point (held there, the UAV set off a setpoint period late)."""
    _fast_polls(monkeypatch)
    import asyncio

    from couav.agent.autopilot import Telemetry
    from couav.agent.flight import Flight
    from couav.agent.params import AgentParams
    from couav.geo import GeoPoint, LocalFrame
    from couav.transport.actions import Trajectory

    home = GeoPoint(47.397742, 8.545594, 488.0)
    frame = LocalFrame(home)
    age, lead = 0.75, 2.0

    class Stale:
        def __init__(self):
            self.now, self.sent, self.here, self.start = 100.0, [], (0.0, 0.0), None

        def telemetry(self):
            self.now += 0.25
            if self.start is None:  # the trajectory's first look: it starts `lead` past its stamp
                self.start = self.now - age + lead
            p = frame.point(*self.here, 10.0)
            return Telemetry(
                connected=True, vehicle_time_s=self.now, stamp_s=self.now - age,
                lat=p.lat, lon=p.lon, alt=p.alt, rel_alt=10.0, armed=True, in_air=True,
                mode="OFFBOARD", gps_ok=True, home=home,
            )  # fmt: skip

        async def follow(self, point, velocity_enu):
            e, n, _ = frame.to_enu(point.lat, point.lon, point.alt)
            self.sent.append((self.now, self.now - age, float(e)))
            self.here = (float(e), float(n))

        async def stop_following(self):
            pass

    ap = Stale()
    flight = Flight(ap, params=lambda: AgentParams())
    a = Trajectory(points=((0, 0, 0), (8, 32, 0)), alt=10, lead_s=lead)  # east at 4 m/s
    asyncio.run(asyncio.wait_for(flight._do_trajectory(a), 30))
    straddling = [(now, e) for now, stamp, e in ap.sent if stamp < ap.start <= now]
    assert straddling  # looks whose position is from before the start, sent after it
    for now, e in straddling:
        assert e == pytest.approx(4.0 * (now - ap.start), abs=0.05), (now - ap.start, e)
    before = [e for now, _, e in ap.sent if now < ap.start]
    assert before and max(abs(e) for e in before) < 1e-6  # before the start: its first point


def test_a_setpoint_run_on_until_the_next_stops_at_the_stand_not_past_it(monkeypatch):
    """The autopilot runs a moving setpoint on at its velocity until the next one comes (the
    simulator does; PX4 feeds the velocity forward): the velocity sent is the timeline's mean over
    the gap between setpoints, so a target carried on into a stand stops there. With the instant's
    velocity, 20 agents hosted at 10x (setpoints 2-7 vehicle s apart) ran their targets metres past
    their stands and the vehicles 10-19 m past them (the 20-UAV demo, seed 4)."""
    _fast_polls(monkeypatch)
    import asyncio

    from couav.agent.autopilot import Telemetry
    from couav.agent.flight import Flight
    from couav.agent.params import AgentParams
    from couav.geo import GeoPoint, LocalFrame
    from couav.transport.actions import Trajectory

    home = GeoPoint(47.397742, 8.545594, 488.0)
    frame = LocalFrame(home)
    gap = 1.5  # vehicle s between looks (and so between setpoints)

    class Sparse:
        """Looked at (and sent a setpoint) every ``gap`` vehicle s; the UAV is where it was sent."""

        def __init__(self):
            self.now, self.sent, self.here = 100.0, [], (0.0, 0.0)

        def telemetry(self):
            self.now += gap
            p = frame.point(*self.here, 10.0)
            return Telemetry(
                connected=True, vehicle_time_s=self.now, stamp_s=self.now,
                lat=p.lat, lon=p.lon, alt=p.alt, rel_alt=10.0, armed=True, in_air=True,
                mode="OFFBOARD", gps_ok=True, home=home,
            )  # fmt: skip

        async def follow(self, point, velocity_enu):
            e, n, _ = frame.to_enu(point.lat, point.lon, point.alt)
            self.sent.append((float(e), float(velocity_enu[0])))
            self.here = (float(e), float(n))

        async def stop_following(self):
            pass

    ap = Sparse()
    flight = Flight(ap, params=lambda: AgentParams())
    # east at 4 m/s to a stand at 16 m (t = 4 s), held there 6 s
    a = Trajectory(points=((0, 0, 0), (4, 16, 0), (10, 16, 0)), alt=10, lead_s=0.0)
    asyncio.run(asyncio.wait_for(flight._do_trajectory(a), 30))
    assert len(ap.sent) >= 4
    run_on = [e + v * gap for e, v in ap.sent]  # where each target is when the next comes
    assert max(run_on) <= 16.0 + 0.05, ap.sent  # the instant's velocity: 12 + 4 x 1.5 = 18 m
    assert ap.sent[0][1] == pytest.approx(4.0)  # no gap seen yet: the timeline's own speed
    assert ap.sent[1][1] == pytest.approx(4.0 / gap)  # 12 m at 3 s: 4 m to the stand in 1.5 s
