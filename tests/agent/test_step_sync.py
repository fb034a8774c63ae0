"""The decentralised barrier with real Zenoh sessions, one process per agent (no simulator).

A hub session in the test process listens on a free loopback port; every agent process
connects to it and gossip completes the mesh. The hub also plays the misbehaving peer:
duplicate, late and foreign announcements, a restarted agent's new incarnation.
"""

import json
import os
import signal
import time
from pathlib import Path

import pytest

from couav.supervise import Child
from couav.transport import keys
from couav.transport.bus import Bus
from couav.transport.config import BusConfig, free_port
from couav.transport.schemas import SyncArrival
from couav.transport.testing import config_json

AGENT = str(Path(__file__).with_name("barrier_agent.py"))


class Swarm:
    def __init__(self) -> None:
        self.port = free_port()
        self.hub = Bus(BusConfig.for_test(self.port))
        self.children: dict[str, Child] = {}

    def start(self, uav: str, incarnation: str | None = None) -> Child:
        conf = config_json(BusConfig.for_test(None, [self.port]))
        c = Child.python(AGENT, uav, incarnation or f"{uav}-{os.urandom(3).hex()}", conf)
        self.children[uav] = c
        return c

    def ready(self) -> None:
        for c in self.children.values():
            c.expect("ready", 20)

    def send(self, uav: str, **cmd) -> None:
        c = self.children[uav]
        c.proc.stdin.write(json.dumps(cmd) + "\n")
        c.proc.stdin.flush()

    def join(self, task, members, policy="abort", steps=None, grace=5.0, who=None):
        for u in who or members:
            self.send(
                u, op="join", task=task, members=members, policy=policy, steps=steps, grace=grace
            )
        for u in who or members:
            self.children[u].expect(f"joined {task}", 10)

    def arrive(self, uav, task, step):
        self.send(uav, op="arrive", task=task, step=step)

    def result(self, uav, task, step, timeout=15.0):
        return expect_any(
            self.children[uav],
            (f"released {task} {step} ", f"aborted {task} {step} ", f"timeout {task} {step}"),
            timeout,
        )

    def stop(self) -> None:
        for c in self.children.values():
            c.stop()
        self.hub.close()


def expect_any(child: Child, prefixes, timeout):
    """The next line starting with one of ``prefixes`` (others are skipped)."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(
                f"none of {prefixes}; seen {child.seen[-6:]}; stderr {child.stderr_lines[-6:]}"
            )
        line = child.expect("", left)
        if line.startswith(tuple(prefixes)):
            return line


@pytest.fixture
def swarm():
    s = Swarm()
    try:
        yield s
    finally:
        s.stop()


def _released(line):
    parts = line.split()
    assert parts[0] == "released", line
    return float(parts[3]), float(parts[4])


def test_nobody_is_released_before_the_last_arrival_and_two_tasks_run_at_once(swarm):
    members = ["a", "b", "c"]
    for u in members:
        swarm.start(u)
    swarm.ready()
    swarm.join("one", members)
    swarm.join("two", ["a", "b"], who=["a", "b"])
    for step in range(3):
        # a and b arrive at once at task one; c is late. Task two (a, b) completes meanwhile.
        swarm.arrive("a", "one", step)
        swarm.arrive("b", "one", step)
        swarm.arrive("a", "two", step)
        swarm.arrive("b", "two", step)
        two = [_released(swarm.result(u, "two", step)) for u in ("a", "b")]
        assert all(rel >= max(arr for arr, _ in two) for _, rel in two)
        time.sleep(0.3)
        assert not any(
            line.startswith(f"released one {step}")
            for u in ("a", "b")
            for line in swarm.children[u].seen
        )
        swarm.arrive("c", "one", step)
        got = {u: _released(swarm.result(u, "one", step)) for u in members}
        last_arrival = max(arr for arr, _ in got.values())
        assert last_arrival - min(arr for arr, _ in got.values()) >= 0.25  # c really was late
        for u, (_, rel) in got.items():
            assert rel >= last_arrival, f"{u} released before the last arrival"
            assert rel - last_arrival < 2.0


def test_a_dead_member_aborts_the_task_for_everyone(swarm):
    members = ["a", "b", "c"]
    for u in members:
        swarm.start(u)
    swarm.ready()
    swarm.join("t", members, policy="abort")
    for u in members:
        swarm.arrive(u, "t", 0)
    for u in members:
        _released(swarm.result(u, "t", 0))
    swarm.arrive("a", "t", 1)
    swarm.arrive("b", "t", 1)
    swarm.children["c"].signal(signal.SIGKILL)
    for u in ("a", "b"):
        line = swarm.result(u, "t", 1)
        assert line.startswith("aborted t 1 ") and "c died" in line, line


def test_continue_drops_the_dead_member_and_a_restarted_one_cannot_rejoin(swarm):
    members = ["a", "b", "c"]
    for u in members:
        swarm.start(u, incarnation=f"{u}-first")
    swarm.ready()
    swarm.join("t", members, policy="continue")
    for u in members:
        swarm.arrive(u, "t", 0)
    for u in members:
        _released(swarm.result(u, "t", 0))
    swarm.children["c"].signal(signal.SIGKILL)
    swarm.arrive("a", "t", 1)
    swarm.arrive("b", "t", 1)
    for u in ("a", "b"):
        assert (
            expect_any(swarm.children[u], ["lost t c "], 15).split()[3] == "1"
        )  # c was lost in step 1
        _released(swarm.result(u, "t", 1))
    # c comes back with a new incarnation and claims step 2: it must not stand in for b.
    swarm.children["c"].stop()
    swarm.start("c", incarnation="c-second").expect("ready", 20)
    swarm.join("t", members, policy="continue", who=["c"])
    swarm.hub.put(
        keys.sync("t", 2, "c"),
        SyncArrival(task_id="t", step=2, id="c", t=time.time(), incarnation="c-second"),
    )
    swarm.arrive("a", "t", 2)
    time.sleep(0.6)
    assert not any(line.startswith("released t 2") for line in swarm.children["a"].seen)
    swarm.arrive("b", "t", 2)
    for u in ("a", "b"):
        _released(swarm.result(u, "t", 2))


def test_duplicate_late_foreign_and_restarted_announcements(swarm):
    members = ["a", "b"]
    for u in members:
        swarm.start(u, incarnation=f"{u}-1")
    swarm.ready()
    swarm.join("t", members, policy="abort")
    hub = swarm.hub
    # A stranger and another task's arrivals do not count; neither do duplicates of a's own.
    swarm.arrive("a", "t", 0)
    hub.put(
        keys.sync("t", 0, "zed"),
        SyncArrival(task_id="t", step=0, id="zed", t=time.time(), incarnation="z"),
    )
    hub.put(
        keys.sync("other", 0, "b"),
        SyncArrival(task_id="other", step=0, id="b", t=time.time(), incarnation="b-1"),
    )
    time.sleep(0.5)
    assert not any(line.startswith("released t 0") for line in swarm.children["a"].seen)
    swarm.arrive("b", "t", 0)
    for u in members:
        _released(swarm.result(u, "t", 0))
    # Late duplicates of step 0 change nothing in step 1.
    for _ in range(3):
        hub.put(
            keys.sync("t", 0, "b"),
            SyncArrival(task_id="t", step=0, id="b", t=time.time(), incarnation="b-1"),
        )
    swarm.arrive("a", "t", 1)
    time.sleep(0.5)
    assert not any(line.startswith("released t 1") for line in swarm.children["a"].seen)
    # b's id arriving with another incarnation means b restarted: with abort, the task stops.
    hub.put(
        keys.sync("t", 1, "b"),
        SyncArrival(task_id="t", step=1, id="b", t=time.time(), incarnation="b-2"),
    )
    line = swarm.result("a", "t", 1)
    assert line.startswith("aborted t 1") and "b restarted" in line


def test_a_late_joiner_is_released_within_a_round_trip_and_a_finished_member_may_leave(swarm):
    for u in ("a", "b", "c"):
        swarm.start(u)
    swarm.ready()
    swarm.join("t", ["a", "b", "c"], steps=1, who=["a", "b"])
    swarm.arrive("a", "t", 0)
    swarm.arrive("b", "t", 0)
    time.sleep(0.3)
    # c's task starts only now: a's and b's arrivals went out before it listened. It asks for
    # them as it arrives, so it is released a round trip after the others (who hear c's own
    # arrival), not at its first periodic resync (resync_s, 0.25 s: the demo's 2.5 vehicle s).
    swarm.join("t", ["a", "b", "c"], steps=1, who=["c"])
    swarm.arrive("c", "t", 0)
    got = {u: _released(swarm.result(u, "t", 0)) for u in ("a", "b", "c")}
    c_arrived, c_released = got["c"]
    assert c_arrived - max(got["a"][0], got["b"][0]) >= 0.3  # c really was late
    releases = [rel for _, rel in got.values()]
    # 0.1 s: a few round trips' slack on a loaded 2-core machine (measured 3-8 ms), well under
    # the resync's 0.25 s that a release found only by the periodic query cannot beat
    assert c_released - c_arrived < 0.1, f"c waited {c_released - c_arrived:.3f} s"
    assert max(releases) - min(releases) < 0.1, (
        f"releases {max(releases) - min(releases):.3f} s apart"
    )
    # c finishes its whole task and exits: that is not a death for a and b.
    swarm.send("c", op="finish", task="t")
    swarm.children["c"].expect("finished t", 5)
    time.sleep(0.3)
    swarm.children["c"].stop()
    time.sleep(0.5)
    assert not any(
        line.startswith(("aborted", "lost")) for u in ("a", "b") for line in swarm.children[u].seen
    )


def test_a_member_whose_run_failed_is_lost_while_its_agent_lives(swarm):
    from couav.transport.schemas import Event

    for u in ("a", "b"):
        swarm.start(u)
    swarm.ready()
    swarm.join("t", ["a", "b"], policy="abort")
    swarm.arrive("a", "t", 0)
    time.sleep(0.3)
    # b's agent is alive, but its task ended (say an action timed out): a must not wait forever
    swarm.hub.put(
        keys.event("b"),
        Event(
            id="b",
            t=time.time(),
            severity="warning",
            kind="task_failed",
            message="goby not done within 42 s",
            data={"task": "t"},
        ),
    )
    line = swarm.result("a", "t", 0)
    assert line.startswith("aborted t 0") and "b's run of the task ended: goby not done" in line
