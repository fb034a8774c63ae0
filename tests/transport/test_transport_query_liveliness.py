"""Queries answered by every peer, and liveliness appearing, going away and dying (SIGKILL)."""

from __future__ import annotations

import asyncio
import signal
import time

from couav.transport import Bus, BusConfig, free_port, keys
from couav.transport import schemas as m


def test_query_gets_a_reply_from_every_peer(spawn):
    port = free_port()
    ids = ["uav1", "uav2", "uav3"]
    with Bus(BusConfig.for_test(port)) as bus:
        children = [spawn("responder", BusConfig.for_test(None, [port]), "--id", i) for i in ids]
        for c in children:
            c.expect("READY")
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and len(bus.alive(keys.all_alive())) < 3:
            time.sleep(0.05)

        async def ask():
            pongs = await bus.query("couav/*/ping", m.Ping(t=time.time(), seq=5), m.Pong, timeout=3)
            one = await bus.query(
                keys.sync_msg("uav2"), m.SyncMsg(info={"hello": [1, 2]}), m.SyncMsgReply, timeout=3
            )
            nobody = await bus.query(keys.ping("ghost"), m.Ping(t=time.time()), m.Pong, timeout=0.5)
            return pongs, one, nobody

        pongs, one, nobody = asyncio.run(ask())
    assert sorted(r.msg.id for r in pongs) == ids
    assert all(r.key == keys.ping(r.msg.id) and r.msg.seq == 5 for r in pongs)
    assert [(k, msg.id, msg.info) for k, msg in one] == [
        ("couav/uav2/syncmsg", "uav2", {"echo": {"hello": [1, 2]}, "from": "uav2"})
    ]
    assert nobody == []


def test_bad_query_payload_gets_no_reply_and_responder_survives():
    port = free_port()
    with Bus(BusConfig.for_test(port)) as server, Bus(BusConfig.for_test(None, [port])) as client:
        server.queryable(keys.ping("uav1"), m.Ping, lambda k, r: m.Pong(id="uav1", t=r.t))
        assert client.wait_for_peers(1)
        time.sleep(0.2)
        # a Pong where a Ping is expected: wrong kind -> error reply, skipped by the querier
        assert client.query_sync(keys.ping("uav1"), m.Pong(id="x", t=1.0), m.Pong, timeout=2) == []
        assert server.rejected[("couav/uav1/ping", "wrong_kind")] == 1
        assert [
            r.msg.id for r in client.query_sync(keys.ping("uav1"), m.Ping(t=2.0), m.Pong, timeout=2)
        ] == ["uav1"]


def test_liveliness_appears_goes_and_dies_with_sigkill(spawn):
    port = free_port()
    with Bus(BusConfig.for_test(port)) as bus:

        async def watch():
            changes = bus.liveliness_stream(keys.all_alive())
            a = spawn("alive", BusConfig.for_test(None, [port]), "--id", "uav-a")
            b = spawn("alive", BusConfig.for_test(None, [port]), "--id", "uav-b")
            ups = {await changes.get(10), await changes.get(10)}
            assert ups == {("couav/alive/uav-a", True), ("couav/alive/uav-b", True)}
            assert bus.alive(keys.all_alive()) == ["couav/alive/uav-a", "couav/alive/uav-b"]
            a.stop()  # clean exit: token undeclared
            assert await changes.get(10) == ("couav/alive/uav-a", False)
            t0 = time.monotonic()
            b.signal(signal.SIGKILL)
            assert await changes.get(10) == ("couav/alive/uav-b", False)
            killed_after = time.monotonic() - t0
            changes.close()
            return killed_after

        killed_after = asyncio.run(watch())
    assert killed_after < 2.0  # TCP reset, not the lease: far quicker than 10 s


def test_history_reports_tokens_alive_before_the_watch(spawn):
    port = free_port()
    child = spawn("alive", BusConfig.for_test(port), "--id", "early")
    child.expect("READY")
    with Bus(BusConfig.for_test(None, [port])) as bus:
        seen = []
        bus.watch_liveliness(keys.all_alive(), lambda k, alive: seen.append((k, alive)))
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not seen:
            time.sleep(0.02)
    assert seen == [("couav/alive/early", True)]


def test_sigstop_is_detected_by_the_lease(spawn):
    port = free_port()
    fast = dict(lease_ms=600, keep_alive=3)
    with Bus(BusConfig.for_test(port, **fast)) as bus:

        async def watch():
            changes = bus.liveliness_stream(keys.all_alive())
            child = spawn("alive", BusConfig.for_test(None, [port], **fast), "--id", "frozen")
            assert await changes.get(10) == ("couav/alive/frozen", True)
            t0 = time.monotonic()
            child.signal(signal.SIGSTOP)
            try:
                assert await changes.get(10) == ("couav/alive/frozen", False)
            finally:
                child.signal(signal.SIGCONT)
            changes.close()
            return time.monotonic() - t0

        hung_for = asyncio.run(watch())
    assert 0.2 < hung_for < 3.0


def test_wildcard_queryable_answers_with_a_concrete_key_or_not_at_all():
    port = free_port()
    with Bus(BusConfig.for_test(port)) as a, Bus(BusConfig.for_test(None, [port])) as b:
        arrived = {3}

        def answer(qkey: str, req: m.SyncArrival):
            if req.step not in arrived:
                return None  # nothing to say: no reply, not an error
            mine = m.SyncArrival(task_id="t1", step=req.step, id="u1", t=1.0, incarnation="i1")
            return keys.sync("t1", req.step, "u1"), mine

        a.queryable(keys.sync_member("t1", "u1"), m.SyncArrival, answer)
        assert b.wait_for_peers(1)
        time.sleep(0.2)

        def ask(step):
            return b.query_sync(
                keys.sync_step("t1", step),
                m.SyncArrival(task_id="t1", step=step, id="u2", t=1.0, incarnation="i2"),
                m.SyncArrival,
                timeout=2,
            )

        replies = ask(3)
        assert [(r.key, keys.parse_sync(r.key)) for r in replies] == [
            ("couav/sync/t1/3/u1", ("t1", 3, "u1"))
        ]
        assert ask(4) == []
        assert a.callback_errors == 0
