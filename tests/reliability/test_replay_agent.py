"""Replay protection's pieces without a simulator: the agent's acceptance order (scripted autopilot,
no bus), the senders' sequence, and Fleet.command_one's retry over a real bus against an
in-process stand-in agent that loses the first transmission."""

from __future__ import annotations

import asyncio
import contextlib
import time

import msgpack
import pytest

import couav
from couav.errors import CommandTimeout, DecodeError, ValidationError
from couav.transport import keys
from couav.transport.actions import parse as parse_action
from couav.transport.bus import Bus
from couav.transport.config import BusConfig, free_port
from couav.transport.replay import SendSequence, sender_name
from couav.transport.schemas import Ack, Command
from tests.agent.test_agent_logic import make_agent


def command(cid: str, seq: int, t: float | None = None, sender: str = "gs") -> Command:
    return Command(
        cmd_id=cid,
        action=parse_action("goby", {"north": 5.0, "east": 0.0}),
        seq=seq,
        t=time.time() if t is None else t,
        sender=sender,
    )


def test_the_agent_refuses_stale_future_and_replayed_commands_before_anything_else():
    agent, ap, acks = make_agent()
    agent._on_command("k", command("old", 5, t=time.time() - 30))
    agent._on_command("k", command("ahead", 6, t=time.time() + 30))
    agent._on_command("k", command("ok", 7))
    agent._on_command("k", command("again", 7))
    assert [(c, s) for c, s, _ in acks] == [
        ("old", "rejected"),
        ("ahead", "rejected"),
        ("ok", "accepted"),
        ("again", "rejected"),
    ]
    assert acks[0][2] == "stale: sent 30 s ago, window 10 s"
    assert acks[1][2].startswith("from the future: sent 30 s ahead")
    assert acks[3][2] == "replayed: seq 7 already seen from gs"
    assert len(agent.queue) == 1  # only "ok"
    assert agent.replay.accepted == 1 and agent.replay.rejected == {
        "stale": 1,
        "future": 1,
        "replayed": 1,
    }
    # refused commands leave no trace: the stale one's cmd_id is free for a fresh command
    agent._on_command("k", command("old", 8))
    assert acks[-1] == ("old", "accepted", "")


def test_a_retransmission_gets_the_latest_ack_and_is_not_queued_again():
    agent, ap, acks = make_agent()
    first = command("g1", 10)
    agent._on_command("k", first)
    assert acks == [("g1", "accepted", "")] and len(agent.queue) == 1
    agent._on_command("k", first)  # the ack was lost: the sender sends it again
    assert acks[-1] == ("g1", "accepted", "") and len(agent.queue) == 1
    agent._answer("g1", "done")  # what the queue reports when it ends
    agent._on_command("k", first)
    assert acks[-1] == ("g1", "done", "")
    # neither a duplicate cmd_id under a new seq nor an unreadable command with that id changes
    # what a retransmission is told
    agent._on_command("k", command("g1", 11))
    assert acks[-1][1] == "rejected" and "duplicate cmd_id" in acks[-1][2]
    agent._on_bad_command(
        "k", msgpack.packb({"_k": "command", "cmd_id": "g1", "kind": 5}), DecodeError("bad")
    )
    assert acks[-1][:2] == ("g1", "rejected")
    agent._on_command("k", first)
    assert acks[-1] == ("g1", "done", "")
    assert len(agent.queue) == 1


def test_a_bad_window_is_refused_in_the_config():
    from couav.agent.agent import AgentConfig

    with pytest.raises(ValidationError, match="replay_window_s: must be > 0 and <= 86400, got 0"):
        AgentConfig("u1", "udpin://127.0.0.1:9", replay_window_s=0.0)


def test_send_sequence_increases_and_starts_above_a_predecessor():
    now = [1_000.0]
    first = SendSequence(clock=lambda: now[0])
    seqs = [first.next() for _ in range(5)]
    assert seqs == [
        1_000_000,
        1_000_001,
        1_000_002,
        1_000_003,
        1_000_004,
    ]  # one millisecond, five commands
    now[0] += 0.5  # a restart half a second later starts above all of them
    assert SendSequence(clock=lambda: now[0]).next() == 1_000_500 > seqs[-1]
    now[0] -= 10.0  # the clock stepped back: still increasing
    assert first.next() == 1_000_005
    a, b = sender_name("fleet"), sender_name("fleet")
    assert a != b and a.startswith("fleet-") and len(sender_name("x" * 100)) <= 64


@contextlib.contextmanager
def stand_in_agent(uav: str, answer):
    """An in-process stand-in agent: ``answer(times)`` is the ack state it sends for the
    ``times``-th transmission of a command (1 for the first), or None for none. Yields its port
    and every command it received."""
    port = free_port()
    agent = Bus(BusConfig.for_test(port))
    received: list[Command] = []

    def on_cmd(key: str, cmd: Command) -> None:
        received.append(cmd)
        state = answer(sum(1 for c in received if c.cmd_id == cmd.cmd_id))
        if state is not None:
            agent.put(keys.ack(uav), Ack(cmd_id=cmd.cmd_id, state=state, t=time.time(), id=uav))

    agent.subscribe(keys.cmd(uav), Command, on_cmd)
    agent.declare_liveliness(keys.alive(uav))
    try:
        yield port, received
    finally:
        agent.close()


@pytest.fixture
def lossy_agent():
    """Drops the first transmission of each command and acks every later one."""
    with stand_in_agent("mute", lambda times: "accepted" if times > 1 else None) as got:
        yield got


def test_fleet_retries_the_same_command_until_acknowledged(lossy_agent):
    port, received = lossy_agent

    async def go():
        async with couav.Fleet(
            BusConfig.for_test(None, [port]), heartbeat_s=None, retry_s=0.2
        ) as fleet:
            await fleet.wait_for_uavs(["mute"], timeout=10, with_status=False)
            ack = await fleet.command_one("mute", "hold", timeout=5.0)
            retried = fleet.retransmissions
            async with couav.Fleet(
                BusConfig.for_test(None, [port]), heartbeat_s=None, command_retries=0
            ) as once:
                await once.wait_for_uavs(["mute"], timeout=10, with_status=False)
                with pytest.raises(CommandTimeout):
                    await once.command_one("mute", "hold", timeout=1.0)
            return ack, retried

    ack, retried = asyncio.run(go())
    assert ack.state == "accepted" and retried >= 1
    sent = [c for c in received if c.cmd_id == ack.cmd_id]
    assert len(sent) == retried + 1
    assert (
        len({(c.cmd_id, c.seq, c.t, c.sender) for c in sent}) == 1
    )  # each time the very same command
    assert len(received) == len(sent) + 1  # and the Fleet without retries sent its command once


@pytest.fixture
def done_lost_agent():
    """Every command finishes at once, but its first ``done`` is lost: the first transmission
    gets ``accepted`` only, a retransmission the latest ack, ``done``."""
    with stand_in_agent("slow", lambda times: "done" if times > 1 else "accepted") as got:
        yield got


def test_fleet_polls_an_acknowledged_command_for_its_lost_done(done_lost_agent):
    port, received = done_lost_agent

    async def go():
        cfg = BusConfig.for_test(None, [port])
        async with couav.Fleet(cfg, heartbeat_s=None, ack_poll_s=0.2) as fleet:
            await fleet.wait_for_uavs(["slow"], timeout=10, with_status=False)
            t0 = time.monotonic()
            ack = await fleet.command_one("slow", "hold", wait="done", timeout=5.0)
            took, polls, retried = time.monotonic() - t0, fleet.ack_polls, fleet.retransmissions
        async with couav.Fleet(
            cfg, heartbeat_s=None, ack_poll_s=None
        ) as patient:  # no polls: it waits
            await patient.wait_for_uavs(["slow"], timeout=10, with_status=False)
            with pytest.raises(CommandTimeout):
                await patient.command_one("slow", "hold", wait="done", timeout=1.5)
            unpolled = patient.ack_polls
        return ack, took, polls, retried, unpolled

    ack, took, polls, retried, unpolled = asyncio.run(go())
    assert ack.state == "done" and polls == 1 and retried == 0, (ack, polls, retried)
    assert took < 1.0  # one poll period, not the retry back-off or the timeout
    assert unpolled == 0 and len(received) == 2 + 1  # the polled command twice, the unpolled once


@pytest.mark.parametrize(
    "kw",
    [
        {"command_retries": -1},
        {"command_retries": 1.5},
        {"retry_s": 0.0},
        {"retry_s": float("nan")},
        {"retry_s": True},
        {"ack_poll_s": 0.0},
        {"ack_poll_s": "2"},
    ],
)
def test_bad_retry_settings_are_refused(kw):
    with pytest.raises(ValidationError) as e:
        couav.Fleet(**kw)
    assert e.value.path == next(iter(kw))
