"""Replay protection in a real agent process (``couav agent --replay-window 5`` on ``couav sim``):
a replayed, a stale and a future command are refused with the reason in the ack; the same
command sent again (a retransmission) is answered with its latest ack and not flown twice."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from couav.geo import GeoPoint, LocalFrame
from couav.transport import keys
from couav.transport.actions import parse as parse_action
from couav.transport.replay import SendSequence
from couav.transport.schemas import Command
from tests.agent.ground import Ground

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]


def north_of_home(g: Ground, since: float = 0.0) -> float:
    """North of home in the first status sent at or after ``since`` (unix time; statuses can
    arrive late on a loaded machine, and at 10x a late one is metres behind)."""
    st = g.status_where(lambda s: s.t >= since, 10, f"a status sent after {since:.2f}")
    home = GeoPoint(st.home_lat, st.home_lon, st.home_alt)
    return float(LocalFrame(home).to_enu(st.lat, st.lon, st.alt)[1])


def test_replayed_stale_and_future_commands_are_refused_and_a_retransmission_is_not_run_twice(
    flock,
):
    f = flock(("uav1",), agent_args=("--replay-window", "5", "--status-rate", "20"))
    g = Ground("uav1", f.rendezvous)
    try:
        g.start_heartbeat(0.2)
        g.wait(lambda: len(g.status) >= 3, 20, "first statuses")
        took_off = g.final(g.send("takeoff", alt=8.0), 60)
        assert took_off.state == "done", g.acks

        sender, seq = "replay-test", SendSequence().next()

        def put(
            cmd_id: str, kind: str, args: dict, seq: int, t: float, who: str = sender
        ) -> Command:
            cmd = Command(cmd_id=cmd_id, action=parse_action(kind, args), seq=seq, t=t, sender=who)
            g.bus.put(keys.cmd("uav1"), cmd)
            return cmd

        def acks_of(cmd_id: str) -> list[tuple[str, str]]:  # also called under g.lock, by g.wait
            return [(a.state, a.reason) for a in list(g.acks) if a.cmd_id == cmd_id]

        leg = {"north": 10.0, "east": 0.0, "speed": 5.0}
        north0 = north_of_home(g, took_off.t)
        original = put("r-leg", "goby", leg, seq, time.time())
        done = g.final("r-leg", 60)
        assert done.state == "done", acks_of("r-leg")
        north1 = north_of_home(g, done.t)
        assert 8.0 < north1 - north0 < 12.0

        # the sender did not hear the ack and sends the very same command again
        g.bus.put(keys.cmd("uav1"), original)
        g.wait(
            lambda: [s for s, _ in acks_of("r-leg")].count("done") == 2,
            10,
            "the retransmission's answer",
        )
        assert [s for s, _ in acks_of("r-leg")] == [
            "accepted",
            "done",
            "done",
        ]  # answered, not accepted again

        now = time.time()
        put("r-replayed", "goby", leg, seq, now)  # a new command under a seq already used
        put("r-older", "goby", leg, seq - 5, now)
        put("r-stale", "goby", leg, seq + 1, now - 60.0)
        put("r-future", "goby", leg, seq + 2, now + 60.0)
        for cid in ("r-replayed", "r-older", "r-stale", "r-future"):
            g.final(cid, 10)
        assert acks_of("r-replayed") == [
            ("rejected", f"replayed: seq {seq} already seen from {sender}")
        ]
        assert acks_of("r-older") == [
            (
                "rejected",
                f"replayed: seq {seq - 5} from {sender} is not after the last accepted {seq}",
            )
        ]
        assert acks_of("r-stale") == [("rejected", "stale: sent 60 s ago, window 5 s")]
        assert acks_of("r-future") == [
            ("rejected", "from the future: sent 60 s ahead of this clock, window 5 s")
        ]
        # the same cmd_id under a new seq is a different command: refused as a duplicate, not run
        put("r-leg", "goby", leg, seq + 3, time.time())
        g.wait(lambda: len(acks_of("r-leg")) == 4, 10, "the duplicate's answer")
        assert (
            acks_of("r-leg")[-1][0] == "rejected" and "duplicate cmd_id" in acks_of("r-leg")[-1][1]
        )

        # another sender's numbering is its own; the refusals left the guard as it was
        put("r-hold", "hold", {}, 1, time.time(), who="another-sender")
        assert g.final("r-hold", 20).state == "done", acks_of("r-hold")
        time.sleep(
            1.0
        )  # 10 s of simulated time: a goby run twice (or a refused one run) would show
        north2 = north_of_home(g, time.time())
        assert abs(north2 - north1) < 2.0, (north0, north1, north2)
        with g.lock:
            running = {s.cmd_id for _, s in g.status if s.cmd_id}
        assert not running & {"r-replayed", "r-older", "r-stale", "r-future"}
        assert "Traceback" not in f.agents["uav1"].log_path.read_text()
    finally:
        g.close()


@pytest.mark.parametrize("window", ["0", "nan"])
def test_a_bad_replay_window_is_one_line(window):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "couav.cli.main",
            "agent",
            "--id",
            "u1",
            "--autopilot",
            "udpin://127.0.0.1:9",
            "--replay-window",
            window,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "--replay-window: must be" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
