"""Packet loss and delay between the ground and an agent: status keeps flowing, commands are
acknowledged or retried (the same cmd_id and seq), none is executed twice.

netem is the tool for this, but this container's kernel has no sch_netem (``tc qdisc add dev lo
root netem ...`` in a ``unshare -rn`` namespace: "Specified qdisc kind is unknown"; namespaces and
veth pairs themselves work). The equivalent used here: Zenoh over ``udp/`` endpoints (no
retransmission in Zenoh: a datagram lost is a message lost) through bench/netem.py's
:class:`LossyUdpRelay`, the only path between the Fleet and the agent. Nothing is created in the
system: no namespace or qdisc to remove.
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

import couav
from bench.netem import LossyUdpRelay
from couav.transport.config import BusConfig, free_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

LOSS = 0.2  # each way, every datagram
DELAY_S = 0.05
LEG_M = 10.0
LEGS = 5
LAST_LEG_M = 30.0  # long enough (~1 s here) for its done to fall inside a blackout for sure


def test_under_loss_and_delay_status_flows_commands_are_retried_and_none_runs_twice(
    flock, tmp_path
):
    pa = free_port()
    agent_bus = (
        tmp_path / "agent.toml"
    )  # the agent listens on UDP only, tells no one about other paths
    agent_bus.write_text(
        f'[bus]\nlisten = ["udp/127.0.0.1:{pa}"]\nrendezvous = "off"\ngossip = false\n'
    )
    flock(("uav1",), agent_args=("--config", str(agent_bus), "--status-rate", "10"))
    # no loss while the session opens (a lost handshake is retried only after Zenoh's open timeout)
    with LossyUdpRelay(pa, loss=0.0, delay_s=DELAY_S) as relay:
        ground = BusConfig(
            mode="peer", connect=(f"udp/127.0.0.1:{relay.port}",), rendezvous=None, gossip=False
        )

        async def go():
            async with couav.Fleet(ground, name="lossy", command_retries=6, retry_s=0.5) as fleet:
                await fleet.wait_for_uavs(["uav1"], 40)
                await fleet.command_one("uav1", "takeoff", {"alt": 8.0}, wait="done", timeout=60)
                start = fleet.position("uav1")
                relay.loss = LOSS
                arrivals: list[float] = []
                running: list[str | None] = []
                loop = asyncio.get_running_loop()
                fleet.on_status(
                    lambda st: (arrivals.append(loop.time()), running.append(st.cmd_id))
                )
                await asyncio.sleep(4.0)
                statuses_4s = len(arrivals)

                done_ids = []
                for i in range(LEGS - 1):
                    if i == 1:
                        relay.blackout(
                            "up", 0.3
                        )  # this command's first transmission is lost for sure
                    if i == 2:
                        relay.blackout(
                            "down", 1.0
                        )  # and this one's acks (and statuses) for a second
                    ack = await fleet.command_one(
                        "uav1",
                        "goby",
                        {"north": LEG_M, "east": 0.0, "speed": 5.0},
                        wait="done",
                        timeout=40,
                    )
                    done_ids.append(ack.cmd_id)
                    assert ack.state == "done"
                # the last leg's done is lost for sure: no random loss until the agent has it, then
                # nothing comes back for 2.5 s (the leg takes ~1 s here); a poll fetches the done
                relay.loss, polls, lossy_arrivals = 0.0, fleet.ack_polls, list(arrivals)
                leg = asyncio.ensure_future(
                    fleet.command_one(
                        "uav1",
                        "goby",
                        {"north": LAST_LEG_M, "east": 0.0, "speed": 5.0},
                        wait="done",
                        timeout=40,
                    )
                )
                for _ in range(200):  # the agent runs it: a status names a command not done before
                    if running and running[-1] is not None and running[-1] not in done_ids:
                        break
                    await asyncio.sleep(0.01)
                relay.blackout("down", 2.5)
                relay.loss = LOSS
                ack = await leg
                assert ack.state == "done" and fleet.ack_polls > polls, (
                    ack,
                    fleet.ack_polls,
                    polls,
                )
                done_ids.append(ack.cmd_id)
                n_done = len(running)
                await asyncio.sleep(1.5)  # 15 s of simulated time: a goby run again would show
                gaps = np.diff(
                    lossy_arrivals
                )  # the statuses under random loss and the short blackouts
                return (
                    start,
                    fleet.position("uav1"),
                    statuses_4s,
                    float(gaps.max()),
                    done_ids,
                    running,
                    n_done,
                    fleet.retransmissions,
                )

        start, end, statuses_4s, max_gap, done_ids, running, n_done, retransmissions = asyncio.run(
            go()
        )

    print(
        f"statuses in 4 s: {statuses_4s}, longest gap {max_gap:.2f} s, dropped {relay.dropped}, "
        f"sent {relay.sent}, retransmissions {retransmissions}, north {end[1] - start[1]:.1f} m"
    )
    # status flows: 10 Hz less the loss, no long silence (the 1 s blackout is the longest gap)
    assert statuses_4s >= 0.5 * 40 * (1 - LOSS), statuses_4s
    assert max_gap < 2.0, max_gap
    assert relay.dropped["up"] > 0 and relay.dropped["down"] > 0, relay.dropped
    # every command was acknowledged, the ones whose datagrams were lost after a retry
    assert retransmissions >= 2, retransmissions
    # none executed twice: the UAV went LEGS legs north, not more, and no command ran after its done
    north, flown = float(end[1] - start[1]), (LEGS - 1) * LEG_M + LAST_LEG_M
    assert flown - LEGS * 1.0 <= north <= flown + LEGS * 1.0, north
    for k, cid in enumerate(done_ids):
        assert cid not in running[n_done:], (cid, "running again after the last leg")
        later = [c for c in done_ids[k + 1 :]]
        if later:  # once the next leg ran, this one never showed again
            first_next = next((j for j, c in enumerate(running) if c == later[0]), None)
            assert first_next is None or cid not in running[first_next:], cid
