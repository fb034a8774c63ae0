"""Who reaches whom: a gossip mesh of peers with no router, clients through `couav router`,
and the zero-config rendezvous (simultaneous start, holder exit, takeover)."""

from __future__ import annotations

import signal
import sys
import time

from couav.supervise import Child
from couav.transport import BusConfig, free_port

LOCAL = '{"local": true}'


def _seen(child: Child, ids: set[str], timeout: float = 15.0) -> set[str]:
    """Wait until ``child`` printed ``SEEN <id>`` for every id in ``ids``; return what it saw."""
    deadline = time.monotonic() + timeout
    got = {line.split()[1] for line in child.seen if line.startswith("SEEN")}
    while not ids <= got and time.monotonic() < deadline:
        try:
            got.add(child.expect("SEEN", timeout=max(0.05, deadline - time.monotonic())).split()[1])
        except TimeoutError:
            break
    return got


def _heard(child: Child, want: set[str], gone: set[str] = frozenset(), tries: int = 10) -> set[str]:
    """Ask ``child`` which ids it heard in the last second until that is ``want`` (a loaded machine
    can leave a peer a second without a status from another); none of ``gone`` may ever be heard."""
    heard: set[str] = set()
    for _ in range(tries):
        child.send("report")
        heard = set(filter(None, child.expect("HEARD").split(" ", 1)[-1].strip().split(",")))
        assert not heard & gone, f"heard {heard & gone}, which went away"
        if heard == want:
            break
        time.sleep(0.3)
    return heard


def test_peers_mesh_by_gossip_without_router_and_survive_the_first_peer(spawn):
    port = free_port()
    first = spawn("mesh", BusConfig.for_test(port), "--id", "first")
    first.expect("READY")
    others = {
        i: spawn("mesh", BusConfig.for_test(None, [port]), "--id", i) for i in ("p1", "p2", "p3")
    }
    everyone = {"first", *others}
    for i, c in others.items():
        assert _seen(c, everyone) >= everyone, f"{i} saw {c.seen}"
    first.signal(signal.SIGKILL)  # the only listener anyone was told about
    time.sleep(1.2)  # statuses heard in the last second are all from after the kill
    for i, c in others.items():
        heard = _heard(c, set(others), gone={"first"})
        assert heard == set(others), f"{i} heard {heard} after the first peer died"
    lonely = spawn(
        "mesh", BusConfig.for_test(None, []), "--id", "lonely"
    )  # no endpoint, no multicast
    lonely.expect("READY")
    time.sleep(1.0)
    lonely.send("report")
    assert (
        lonely.expect("HEARD").split()[1] == "lonely"
    )  # reaches nobody: nothing leaks off loopback config


def test_client_router_client_through_couav_router(spawn):
    port = free_port()
    router = Child(
        [
            sys.executable,
            "-m",
            "couav.cli.main",
            "router",
            "--no-rendezvous",
            "--listen",
            f"tcp/127.0.0.1:{port}",
        ]
    )
    try:
        assert "listening on tcp/127.0.0.1:" in router.expect("couav router", timeout=15)
        client = BusConfig.client(f"tcp/127.0.0.1:{port}")
        listener = spawn("listen", client)
        listener.expect("READY")
        talker = spawn("status", client, "--id", "uav7", "--count", "5")
        talker.expect("SENT", timeout=15)
        lines = [listener.expect("STATUS", timeout=10) for _ in range(5)]
        assert lines == [f"STATUS uav7 {i}" for i in range(5)]
    finally:
        router.signal(signal.SIGTERM)
        try:
            router.proc.wait(5)
        finally:
            router.stop()
    assert router.proc.returncode == 0


def test_client_without_router_fails_with_a_clear_error():
    port = free_port()
    from couav.errors import TransportError
    from couav.transport import Bus

    try:
        Bus(BusConfig.client(f"tcp/127.0.0.1:{port}", connect_timeout_ms=500))
    except TransportError as e:
        assert "client" in str(e)
    else:  # pragma: no cover
        raise AssertionError("a client with no router must not open")


def test_rendezvous_zero_config_race_exit_and_takeover(spawn):
    env = {"COUAV_RENDEZVOUS": str(free_port())}
    ids = ["ra", "rb", "rc"]
    kids = {i: spawn("mesh", LOCAL, "--id", i, env=env) for i in ids}  # all at the same moment
    roles = {i: c.expect("READY", timeout=15).split()[2] for i, c in kids.items()}
    assert sorted(roles.values()) == ["HOLDER", "JOINER", "JOINER"], roles
    for i, c in kids.items():
        assert _seen(c, set(ids)) >= set(ids), f"{i} saw {c.seen}"
    holder = next(i for i, r in roles.items() if r == "HOLDER")
    kids[holder].stop()  # the holder exits
    survivors = [i for i in ids if i != holder]
    time.sleep(1.2)
    for i in survivors:  # the mesh outlives the holder
        assert _heard(kids[i], set(survivors), gone={holder}) == set(survivors)
    new = spawn("mesh", LOCAL, "--id", "rd", env=env)
    assert new.expect("READY", timeout=15).split()[2] == "HOLDER"  # takes the rendezvous over
    assert _seen(new, {"rd", *survivors}) >= {"rd", *survivors}
    for i in survivors:  # the others reconnected to the new holder and see the newcomer
        assert "rd" in _seen(kids[i], {"rd"}), f"{i} saw {kids[i].seen}"


def test_a_plain_zenoh_peer_on_the_rendezvous_hears_couav(spawn):
    """The recipe of docs/protocol.md: no couav code on the listening side, only zenoh + msgpack."""
    import json

    import msgpack
    import zenoh

    port = free_port()
    env = {"COUAV_RENDEZVOUS": str(port)}
    talker = spawn("mesh", LOCAL, "--id", "talker", env=env)
    assert talker.expect("READY", timeout=15).split()[2] == "HOLDER"
    conf = zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "peer",
                "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                "listen": {"endpoints": ["tcp/127.0.0.1:0"]},
                "scouting": {"multicast": {"enabled": False}},
            }
        )
    )
    got: list[tuple[str, dict]] = []
    alive: list[str] = []
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(
            "couav/*/status",
            lambda s: got.append((str(s.key_expr), msgpack.unpackb(s.payload.to_bytes()))),
        )
        tokens = session.liveliness().declare_subscriber(
            "couav/alive/*", lambda s: alive.append(str(s.key_expr)), history=True
        )
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not (got and alive):
            time.sleep(0.05)
        sub.undeclare()
        tokens.undeclare()
    assert got and got[0][0] == "couav/talker/status"
    body = got[0][1]
    assert (
        body["_k"] == "status"
        and body["_v"] == 2  # the wire version, couav.transport.codec.VERSION
        and body["id"] == "talker"
        and -90 <= body["lat"] <= 90
    )
    assert alive == ["couav/alive/talker"]


def test_a_foreign_program_on_the_rendezvous_port_is_reported(caplog, monkeypatch):
    import logging
    import socket

    from couav.transport import Bus
    from couav.transport import bus as bus_module

    monkeypatch.setattr(bus_module, "RENDEZVOUS_CHECK_S", 0.3)
    with socket.socket() as squatter:  # not Zenoh: accepts nothing, answers nothing
        squatter.bind(("127.0.0.1", 0))
        squatter.listen()
        port = squatter.getsockname()[1]
        with caplog.at_level(logging.WARNING, logger="couav.transport.bus"):
            t0 = time.monotonic()
            with Bus(BusConfig.local(port)) as bus:
                opened_in = time.monotonic() - t0
                assert not bus.holds_rendezvous
                time.sleep(1.0)
    assert opened_in < 5.0  # the handshake with the squatter times out after 2 s, not Zenoh's 10
    assert any(
        "no Zenoh peer answers" in r.message and "COUAV_RENDEZVOUS" in r.message
        for r in caplog.records
    )
