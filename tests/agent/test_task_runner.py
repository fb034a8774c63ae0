"""The task runner's own logic, against a stand-in agent context (no autopilot) and a real bus.

What it must get right beyond the agent's actions: which agent actions a task action
becomes, time limits in vehicle time, events at each barrier, and an abort that stops the
action under way and holds.
"""

import asyncio

import pytest

from couav.agent import commands as c
from couav.agent.autopilot import Telemetry
from couav.agent.params import AgentParams
from couav.agent.step_sync import StepAborted
from couav.agent.task_runner import TaskRunner
from couav.errors import CouavTimeout
from couav.geo import GeoPoint, LocalFrame
from couav.transport import actions as act
from couav.transport.actions import task_action
from couav.transport.bus import Bus
from couav.transport.config import BusConfig
from couav.transport.schemas import TaskAssignment

HOME = GeoPoint(47.3977, 8.5456, 488.0)


class StandIn:
    """The agent as the runner sees it; ``perform`` takes ``action_s`` of vehicle time per
    action."""

    def __init__(self, uav_id="solo", action_s=1.0):
        self.uav_id, self.incarnation = uav_id, f"{uav_id}-1"
        self.params = AgentParams()
        self.home = HOME
        self.vt = 100.0
        self.action_s = action_s
        self.performed: list = []
        self.events: list[tuple[str, dict]] = []
        self.steps: list = []
        self.in_air = True

    def telemetry(self):
        return Telemetry(connected=True, vehicle_time_s=self.vt, in_air=self.in_air)

    def set_step(self, task_id, step):
        self.steps.append(step)

    def action_from_task(self, action, index):
        return c.action_from_task(action, index, self.params)

    async def perform(self, action):
        self.performed.append(action)
        if isinstance(action, act.Hold) and action.hold_s is None:
            return
        for _ in range(10):  # vehicle time passes while it flies
            await asyncio.sleep(0.005)
            self.vt += self.action_s / 10

    def emit_event(self, kind, severity, message, **data):
        self.events.append((kind, data))

    def alive_peers(self):
        return frozenset()


def assignment(actions, members=("solo",), policy="abort"):
    return TaskAssignment(
        task_id="t-run", uav_id="solo", members=members, policy=policy, actions=tuple(actions)
    )


def A(kind, step, sync=False, **kw):
    return task_action(kind, uav="solo", step=step, sync=sync, **kw)


def run(coro):
    async def main():
        with Bus(BusConfig.for_test()) as bus:
            return await coro(bus)

    return asyncio.run(main())


def test_task_actions_become_the_agents_actions_and_barriers_emit_events():
    ctx = StandIn()
    acts = [
        A("takeoff", 0, True, alt=10.0, hold_s=2.0),
        A("goto", 1, north=20.0, east=10.0, alt=12.0, speed=4.0),
        A("goby", 2, True, north=0.0, east=5.0),
        A("land", 3, north=0.0, east=0.0),
        A("rtl", 4, speed=3.0),
    ]
    run(lambda bus: TaskRunner(None, bus, ctx).run(assignment(acts)))
    kinds = [a.kind for a in ctx.performed]
    assert kinds == ["takeoff", "hold", "goto", "goby", "goto", "land", "set_speed", "rtl"]
    assert ctx.performed[1].hold_s == 2.0
    goto = ctx.performed[2]
    e, n, _ = LocalFrame(HOME).to_enu(goto.lat, goto.lon, HOME.alt)
    assert (round(float(e), 3), round(float(n), 3)) == (
        10.0,
        20.0,
    ) and goto.speed == 4.0  # north/east from home
    assert ctx.performed[6].speed == 3.0
    ev = [k for k, _ in ctx.events]
    assert ev == ["step_arrived", "step_released", "step_arrived", "step_released"]
    assert ctx.steps[0] == 0 and 1 in ctx.steps and ctx.steps[-1] is None


def test_the_trajectory_after_a_barrier_is_expected_by_the_action_before_and_readied_at_it():
    """The action before a barrier learns of the trajectory after it (a take-off readies it as it
    climbs), and the agent is told to ready it before the barrier is waited for."""

    class Readying(StandIn):
        def __init__(self):
            super().__init__()
            self.said: list = []

        def expect(self, action):
            self.said.append(("expect", action.kind, len(self.performed)))

        async def ready(self, action):
            self.said.append(("ready", action.kind, len(self.performed)))

        def fly_trajectories_with(self, sync):
            return None

    ctx = Readying()
    acts = [
        A("takeoff", 0, True, alt=10.0),
        A("trajectory", 1, alt=10.0, points=((0.0, 0.0, 0.0), (4.0, 8.0, 0.0))),
        A("land", 1),
    ]
    run(lambda bus: TaskRunner(None, bus, ctx).run(assignment(acts)))
    # expected before the take-off is performed, readied after it, before the trajectory; the
    # land right after the trajectory expected before the trajectory (it lands out of it)
    assert ctx.said == [
        ("expect", "trajectory", 0),
        ("ready", "trajectory", 1),
        ("expect", "land", 1),
    ]
    assert [a.kind for a in ctx.performed] == ["takeoff", "trajectory", "land"]
    # a barrier after the trajectory, a land elsewhere, another action: it ends as before
    cases = [(True, A("land", 2)), (False, A("land", 2, north=5.0, east=0.0))]
    cases.append((False, A("hold", 2, hold_s=1.0)))
    for sync, last in cases:
        ctx = Readying()
        acts = [
            A("takeoff", 0, True, alt=10.0),
            A("trajectory", 1, sync, alt=10.0, points=((0.0, 0.0, 0.0), (4.0, 8.0, 0.0))),
            last,
        ]
        run(lambda bus, ctx=ctx, acts=acts: TaskRunner(None, bus, ctx).run(assignment(acts)))
        assert ctx.said == [("expect", "trajectory", 0), ("ready", "trajectory", 1)], last


def test_a_time_limit_is_vehicle_time():
    ctx = StandIn(
        action_s=10.0
    )  # each action takes 10 s on the vehicle's clock, 50 ms of wall time
    acts = [
        A("takeoff", 0, alt=5.0),
        A("goby", 1, north=50.0, east=0.0, time_limit_s=4.0),
        A("land", 2),
    ]
    with pytest.raises(
        CouavTimeout, match=r"actions\[1\] \(goby\) took longer than its time limit 4 s"
    ):
        run(lambda bus: TaskRunner(None, bus, ctx).run(assignment(acts)))
    assert [a.kind for a in ctx.performed] == ["takeoff", "goby"]


def test_abort_stops_the_action_under_way_and_holds():
    ctx = StandIn(action_s=1.0)
    slow = ctx.perform

    async def perform(action):  # the goby takes long in wall time: the abort comes meanwhile
        if isinstance(action, act.Goby):
            await asyncio.sleep(5.0)
        await slow(action)

    ctx.perform = perform
    acts = [A("takeoff", 0, alt=5.0), A("goby", 1, True, north=50.0, east=0.0), A("land", 2)]
    with pytest.raises(StepAborted, match="other never came alive"):
        run(
            lambda bus: TaskRunner(None, bus, ctx, join_grace_s=0.3).run(
                assignment(acts, members=("solo", "other"))
            )
        )
    assert [a.kind for a in ctx.performed] == [
        "takeoff",
        "hold",
    ]  # the goby never finished; held instead
    assert "task_aborted" in [k for k, _ in ctx.events]


def test_continue_goes_on_without_a_member_that_never_came():
    ctx = StandIn()
    acts = [A("takeoff", 0, True, alt=5.0), A("land", 1)]
    run(
        lambda bus: TaskRunner(None, bus, ctx, join_grace_s=0.2).run(
            assignment(acts, members=("solo", "other"), policy="continue")
        )
    )
    assert [a.kind for a in ctx.performed] == ["takeoff", "land"]
    lost = [d for k, d in ctx.events if k == "member_lost"]
    assert lost and lost[0]["uav"] == "other"


def test_a_paused_action_does_not_run_out_of_its_time_limit_and_a_hold_resumes_for_what_was_left():
    ctx = StandIn(action_s=1.0)
    slow = ctx.perform
    gate = {"goby_calls": 0}

    async def perform(action):
        if isinstance(action, act.Goby):  # the leg takes 3 s of vehicle time, 150 ms of wall time
            gate["goby_calls"] += 1
            for _ in range(30):
                await asyncio.sleep(0.005)
                ctx.vt += 0.1
            return
        await slow(action)

    ctx.perform = perform
    acts = [
        A("takeoff", 0, alt=5.0),
        A("goby", 1, north=20.0, east=0.0, time_limit_s=5.0),
        A("land", 2),
    ]

    async def scenario(bus):
        runner = TaskRunner(None, bus, ctx)
        job = asyncio.ensure_future(runner.run(assignment(acts)))
        while gate["goby_calls"] == 0:
            await asyncio.sleep(0.005)
        await asyncio.sleep(0.05)
        await runner.pause()
        assert runner.paused and isinstance(ctx.performed[-1], act.Hold)
        for _ in range(40):  # 20 s of vehicle time pass while paused: far over the 5 s limit
            ctx.vt += 0.5
            await asyncio.sleep(0.005)
        assert not job.done()
        assert await runner.resume()
        await asyncio.wait_for(job, 10)
        return runner

    runner = run(scenario)
    assert gate["goby_calls"] == 2  # the leg was issued again after the pause
    assert runner.paused_vt() == pytest.approx(20.0, abs=1.0)
    kinds = [k for k, _ in ctx.events]
    assert kinds.index("task_paused") < kinds.index("task_resumed")
