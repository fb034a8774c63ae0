"""The agent's acceptance rules, with a scripted autopilot (no bus, no MAVLink: pure logic)."""

import asyncio
import time

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from couav.agent.agent import Agent, AgentConfig
from couav.agent.autopilot import Autopilot, LinkLost, MissionProgress, Telemetry
from couav.agent.params import AgentParams, apply_param_set
from couav.errors import DecodeError
from couav.geo import GeoPoint, LocalFrame
from couav.transport import codec
from couav.transport.actions import Hold
from couav.transport.replay import SendSequence
from couav.transport.schemas import Command, Geofence, ParamSet

HOME = GeoPoint(47.397742, 8.545594, 488.0)
F = LocalFrame(HOME)


class ScriptedAutopilot(Autopilot):
    """Reports whatever telemetry the test sets; records the commands it is given."""

    def __init__(self) -> None:
        p = F.point(0, 0, 10)
        self.tel = Telemetry(
            connected=True,
            vehicle_time_s=1.0,
            lat=p.lat,
            lon=p.lon,
            alt=p.alt,
            rel_alt=10.0,
            armed=True,
            in_air=True,
            mode="HOLD",
            activity="hold",
            battery_pct=80.0,
            gps_ok=True,
            home=HOME,
        )
        self.calls: list[tuple] = []
        self.epoch = 1

    async def connect(self, timeout_s=30.0): ...
    async def close(self): ...

    connected = property(lambda self: self.tel.connected)
    link_epoch = property(lambda self: self.epoch)

    async def link_changes(self):
        await asyncio.Event().wait()
        yield True

    def telemetry(self):
        return self.tel

    async def _record(self, *call):
        self.calls.append(call)

    async def arm(self):
        await self._record("arm")

    async def disarm(self):
        await self._record("disarm")

    async def takeoff(self, rel_alt):
        await self._record("takeoff", rel_alt)

    async def goto(self, lat, lon, alt, speed=None):
        await self._record("goto", lat, lon, alt, speed)

    async def set_speed(self, speed):
        await self._record("set_speed", speed)

    async def hold(self):
        await self._record("hold")

    async def land(self):
        await self._record("land")

    async def rtl(self):
        await self._record("rtl")

    async def upload_mission(self, items):
        await self._record("upload", items)

    async def start_mission(self):
        await self._record("start")

    def mission_progress(self):
        return MissionProgress(0, 0)

    async def get_param(self, name):
        return 0

    async def set_param(self, name, value):
        await self._record("param", name, value)


def make_agent(params=None):
    ap = ScriptedAutopilot()
    agent = Agent(AgentConfig("u1", "scripted://", params=params or AgentParams()), autopilot=ap)
    acks = []
    agent._ack = lambda cmd_id, state, reason="": acks.append((cmd_id, state, reason))
    return agent, ap, acks


_SEQ = SendSequence()


def send(agent, cid, kind, priority="normal", **args):
    """Deliver a command to ``agent`` as the bus does: the bytes a peer would put, decoded, then
    ``_on_command`` (or ``_on_bad_command`` for bytes that do not decode)."""
    body = {"_k": "command", "_v": codec.VERSION, "cmd_id": cid, "action": {**args, "kind": kind}}
    body.update(priority=priority, seq=_SEQ.next(), t=time.time(), sender="test")
    payload = msgpack.packb(body)
    try:
        command = codec.decode(Command, payload)
    except DecodeError as e:
        agent._on_bad_command("k", payload, e)
        return
    agent._on_command("k", command)


def fenced():
    return apply_param_set(
        AgentParams(),
        ParamSet(
            geofence=Geofence(
                shape="circle", lat=HOME.lat, lon=HOME.lon, radius_m=100.0, ceiling_m=50.0
            )
        ),
    )


def test_duplicate_cmd_id_never_runs_twice():
    agent, ap, acks = make_agent()
    send(agent, "a1", "goby", north=5, east=0)
    send(agent, "a1", "goby", north=5, east=0)
    assert acks[0] == ("a1", "accepted", "")
    assert acks[1][1] == "rejected" and "duplicate cmd_id" in acks[1][2]
    assert len(agent.queue) == 1


def test_queued_gobys_are_checked_from_where_the_queue_leaves_the_uav():
    agent, ap, acks = make_agent(fenced())
    for i in range(3):
        send(agent, f"g{i}", "goby", north=40, east=0)
    states = [(cid, st) for cid, st, _ in acks]
    assert states == [("g0", "accepted"), ("g1", "accepted"), ("g2", "rejected")]
    assert "outside the geofence" in acks[2][2]  # the third would end 120 m north
    # a hold does not inherit the plan: it is checked from where the UAV is
    send(agent, "h", "hold")
    assert acks[-1] == ("h", "accepted", "")


def test_no_flight_on_a_critical_battery_and_nothing_while_the_link_is_down():
    agent, ap, acks = make_agent()
    ap.tel = ap.tel.with_(battery_pct=10.0)
    agent.monitor.check(ap.tel, 0.0)
    send(agent, "t", "takeoff", alt=5)
    send(agent, "l", "land")
    assert acks[0][1] == "rejected" and "critical" in acks[0][2]
    assert acks[1] == ("l", "accepted", "")
    ap.tel = ap.tel.with_(connected=False)
    send(agent, "h", "hold")
    assert acks[2][1] == "rejected" and "link is down" in acks[2][2]


def test_a_command_from_before_a_reconnection_is_not_flown():
    agent, ap, acks = make_agent()

    async def main():
        with pytest.raises(LinkLost, match="not executed on the new link"):
            await agent._run_command(Hold(), 0)  # accepted on epoch 0, the link is now on epoch 1
        await agent._run_command(Hold(), 1)

    asyncio.run(main())
    assert ap.calls == [("hold",)]


def test_a_task_whose_runner_cannot_start_is_refused_with_the_reason(monkeypatch):
    from couav.agent import agent as agent_module
    from couav.transport.actions import TaskTakeoff
    from couav.transport.schemas import TaskAssignment

    class Broken:
        def __init__(self, autopilot, bus, ctx):
            raise RuntimeError("barrier unavailable")

    agent, ap, acks = make_agent()
    events = []
    agent.emit_event = lambda kind, severity, message, **data: events.append((kind, message))
    monkeypatch.setattr(agent_module, "TaskRunner", Broken)
    task = TaskAssignment(
        task_id="t1",
        uav_id="u1",
        members=("u1",),
        policy="abort",
        actions=(TaskTakeoff(uav="u1", step=0, sync=True, alt=10.0),),
    )
    agent._on_task("k", task)
    assert events == [("task_rejected", "task t1 not started: barrier unavailable")]
    assert len(agent.queue) == 0
    other = TaskAssignment(task_id="t2", uav_id="u2", members=("u2",), policy="abort", actions=())
    agent._on_task("k", other)
    assert events[-1][0] == "task_rejected" and "addressed to 'u2'" in events[-1][1]


_arg = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(-1e5, 1e5, allow_nan=False),
    st.text(max_size=5),
    st.lists(
        st.dictionaries(
            st.sampled_from(["lat", "lon", "alt"]), st.floats(-100, 100, allow_nan=False)
        ),
        max_size=3,
    ),
)


@settings(max_examples=200, deadline=None)
@given(
    kind=st.sampled_from(
        [
            "arm",
            "disarm",
            "takeoff",
            "goto",
            "goby",
            "set_speed",
            "hold",
            "land",
            "rtl",
            "mission",
            "set_autopilot_param",
            "jump",
            "x_y",
        ]
    ),
    args=st.dictionaries(
        st.sampled_from(
            [
                "lat",
                "lon",
                "alt",
                "north",
                "east",
                "up",
                "speed",
                "hold_s",
                "items",
                "name",
                "value",
                "yaw",
            ]
        ),
        _arg,
        max_size=4,
    ),
    priority=st.sampled_from(["normal", "high"]),
)
def test_every_command_gets_exactly_one_first_ack(kind, args, priority):
    agent, ap, acks = make_agent(fenced())

    async def main():  # what the bus would deliver: decoded, or refused with its cmd_id
        send(agent, "f1", kind, priority, **args)

    asyncio.run(main())
    firsts = [a for a in acks if a[0] == "f1"]
    assert len(firsts) == 1 and firsts[0][1] in ("accepted", "rejected")
    if firsts[0][1] == "rejected":
        assert firsts[0][2] and len(agent.queue) == 0


# ---- pause and resume of a running task -------------------------------------------------------


def test_pause_holds_a_running_task_and_resume_reissues_the_same_target():
    from couav.transport.actions import TaskGoby
    from couav.transport.bus import Bus
    from couav.transport.config import BusConfig
    from couav.transport.schemas import TaskAssignment

    agent, ap, acks = make_agent()

    def state(cid):
        return [s for c, s, _ in acks if c == cid]

    async def until(pred, what, timeout=5.0):
        for _ in range(int(timeout / 0.01)):
            if pred():
                return
            await asyncio.sleep(0.01)
        raise AssertionError(f"not within {timeout} s: {what}; acks {acks}, calls {ap.calls}")

    async def main():
        with Bus(BusConfig.for_test()) as bus:
            agent.bus = bus
            q = asyncio.create_task(agent.queue.run())
            try:
                send(agent, "p0", "pause")  # nothing to pause yet
                assert acks[-1][:2] == ("p0", "rejected") and "no task is running" in acks[-1][2]
                acts = (TaskGoby(uav="u1", step=0, sync=True, north=30.0, east=0.0, speed=4.0),)
                agent._on_task(
                    "k",
                    TaskAssignment(
                        task_id="t1", uav_id="u1", members=("u1",), policy="abort", actions=acts
                    ),
                )
                await until(lambda: any(c[0] == "goto" for c in ap.calls), "the goby under way")
                first = next(c for c in ap.calls if c[0] == "goto")
                send(agent, "r0", "resume")  # not paused
                assert acks[-1][:2] == ("r0", "rejected") and "not paused" in acks[-1][2]
                send(agent, "p1", "pause", task="other")  # not the task that runs
                assert acks[-1][:2] == ("p1", "rejected") and "'t1'" in acks[-1][2]
                send(agent, "p2", "pause", task="t1", by="Bad By")
                assert acks[-1][:2] == ("p2", "rejected") and "action.by" in acks[-1][2]
                send(agent, "p3", "pause", task="t1")
                await until(lambda: "done" in state("p3"), "pause done")
                assert state("p3") == ["accepted", "done"] and ap.calls[-1] == ("hold",)
                assert (
                    agent.queue.current is not None and agent.queue.current.data == "task"
                )  # the task lives on
                f = agent._target_fields()
                assert f["paused"] is True
                e, n, _ = F.to_enu(f["target_lat"], f["target_lon"], f["target_alt"])
                assert (round(float(e), 2), round(float(n), 2)) == (
                    0.0,
                    30.0,
                )  # where it resumes to, not the hold
                send(agent, "p4", "pause", by="connectivity")  # a second pauser
                await until(lambda: "done" in state("p4"), "second pause done")
                send(agent, "r1", "resume")
                await until(lambda: "done" in state("r1"), "resume by the operator")
                assert "still paused by connectivity" in acks[-1][2]
                assert (
                    sum(c[0] == "goto" for c in ap.calls) == 1
                )  # not re-issued while someone holds it
                send(agent, "r2", "resume", by="connectivity")
                await until(lambda: "done" in state("r2"), "resume by the service")
                await until(
                    lambda: sum(c[0] == "goto" for c in ap.calls) == 2, "the goby re-issued"
                )
                again = [c for c in ap.calls if c[0] == "goto"][-1]
                assert (
                    again[1:4] == pytest.approx(first[1:4], abs=1e-7) and again[4] == 4.0
                )  # the same target
                assert agent._target_fields()["paused"] is False
                p = F.point(0, 30, 10)  # it arrives: the task completes
                ap.tel = ap.tel.__class__(
                    **{**ap.tel.__dict__, "lat": p.lat, "lon": p.lon, "alt": p.alt}
                )
                await until(lambda: agent.queue.current is None, "the task complete")
            finally:
                q.cancel()
                await asyncio.gather(q, return_exceptions=True)

    asyncio.run(main())


def test_an_autopilot_that_takes_over_fails_the_move_and_is_reported_once():
    """A go-to under way; the autopilot switches to RTL by itself (an ArduCopter fence failsafe,
    in its own mode name): the go-to fails at once with the autopilot's text, the agent reports
    the take-over once, and the status says "leg" while the go-to ran, "rtl" after. An RTL the
    agent was told to fly is no take-over."""
    from dataclasses import replace

    agent, ap, acks = make_agent()
    events = []
    agent.emit_event = lambda kind, severity, message, **data: events.append(
        (kind, severity, message, data)
    )
    ap.recent_text = lambda within_s=1.5: "Fence Breached: Circle"

    async def until(pred, what, timeout=5.0):
        for _ in range(int(timeout / 0.01)):
            if pred():
                return
            await asyncio.sleep(0.01)
        raise AssertionError(f"not within {timeout} s: {what}; acks {acks}, calls {ap.calls}")

    async def main():
        q = asyncio.create_task(agent.queue.run())
        try:
            ap.tel = replace(ap.tel, mode="GUIDED", activity="hold")
            send(agent, "g1", "goby", north=50.0, east=0.0)
            await until(lambda: any(c[0] == "goto" for c in ap.calls), "the go-to sent")
            assert agent._activity(ap.tel) == "leg"
            before = ap.tel
            ap.tel = replace(ap.tel, mode="RTL", activity="rtl")
            agent._note_takeover(before, ap.tel)
            agent._note_takeover(ap.tel, ap.tel)  # still RTL: said once
            await until(lambda: any(c == "g1" and s == "failed" for c, s, _ in acks), "g1 failed")
            reason = next(r for c, s, r in acks if c == "g1" and s == "failed")
            assert "the autopilot took over (RTL: Fence Breached: Circle)" in reason
            assert [(k, s) for k, s, _, _ in events] == [("autopilot_takeover", "critical")]
            assert events[0][3]["mode"] == "RTL" and "by itself" in events[0][2]
            assert agent._activity(ap.tel) == "rtl"
            # told to return: no take-over
            events.clear()
            ap.tel = replace(ap.tel, mode="GUIDED", activity="hold")
            agent.flight.returning += 1
            agent._note_takeover(ap.tel, replace(ap.tel, mode="RTL", activity="rtl"))
            agent.flight.returning -= 1
            assert events == []
            agent.flight.following = True  # a trajectory flown in GUIDED
            assert agent._activity(ap.tel) == "offboard"
        finally:
            q.cancel()

    asyncio.run(main())


def test_a_failsafe_the_queue_refuses_is_a_warning_and_its_event_does_not_claim_it():
    """During a critical-battery return (rank 3) the geofence's hold (rank 2) is not taken: the
    finding's event says so instead of "holding", and a failsafe_refused warning names it."""
    from couav.agent.monitor import Finding
    from couav.agent.queue import CRITICAL, SAFETY, Job

    agent, _ap, _acks = make_agent()
    said = []
    agent.emit_event = lambda kind, sev, msg, **data: said.append((kind, sev, msg, data))

    async def go():
        runner = asyncio.create_task(agent.queue.run())
        returning = asyncio.Event()

        async def rtl():
            returning.set()
            await asyncio.sleep(30)

        agent.queue.submit(Job("monitor-battery", "rtl", rtl, rank=CRITICAL, data="battery"))
        await returning.wait()
        agent._react(
            Finding(
                "geofence_predicted",
                "warning",
                "heading out of the geofence within 1 s: holding",
                {},
                action="hold",
                rank=SAFETY,
                reaction="holding",
            )
        )
        runner.cancel()
        await asyncio.gather(runner, return_exceptions=True)

    asyncio.run(go())
    (finding,) = [s for s in said if s[0] == "geofence_predicted"]
    assert "holding" not in finding[2].split("(")[0] and "hold not taken" in finding[2], finding
    assert finding[3]["taken"] is False
    (refused,) = [s for s in said if s[0] == "failsafe_refused"]
    assert refused[1] == "warning" and "outranks hold" in refused[2], refused
