"""Deployment TOML -> BusConfig -> the Zenoh config; auth and TLS really enforced by Zenoh."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import zenoh

from couav.errors import TransportError, ValidationError
from couav.transport import (
    Bus,
    BusConfig,
    TlsConfig,
    bus_config_from_file,
    free_port,
    rendezvous_endpoint,
)


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "deploy.toml"
    p.write_text(text)
    return p


def test_defaults_are_safe_and_zero_config(monkeypatch):
    monkeypatch.delenv("COUAV_RENDEZVOUS", raising=False)
    c = bus_config_from_file(None)
    z = c.to_zenoh()
    assert c.rendezvous == "tcp/127.0.0.1:7447"
    assert (
        z["scouting"]["multicast"]["enabled"] is False
        and z["scouting"]["gossip"]["enabled"] is True
    )
    assert z["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert (
        z["transport"]["unicast"]["open_timeout"] == 2000
    )  # loopback handshakes: do not wait 10 s
    monkeypatch.setenv("COUAV_RENDEZVOUS", "17999")
    assert BusConfig.local().rendezvous == "tcp/127.0.0.1:17999"
    monkeypatch.setenv("COUAV_RENDEZVOUS", "tcp/127.0.0.1:18000")
    assert rendezvous_endpoint() == "tcp/127.0.0.1:18000"
    monkeypatch.setenv("COUAV_RENDEZVOUS", "nonsense")
    with pytest.raises(ValidationError, match="rendezvous"):
        BusConfig.local()


def test_field_deployment_file(tmp_path, monkeypatch):
    monkeypatch.delenv("COUAV_RENDEZVOUS", raising=False)
    path = write(
        tmp_path,
        """
[bus]
mode = "peer"
listen = ["tcp/192.168.10.5:7447"]
connect = ["tcp/192.168.10.1:7447", "tcp/192.168.10.2:7447"]
multicast = true
multicast_interface = "wlan0"
lease_ms = 3000
keep_alive = 3
user = "uav1"
password = "pw"
[bus.tls]
root_ca = "ca.pem"
[bus.zenoh]
"transport/link/tx/batch_size" = 8192
[agent]
ignored_here = 1
""",
    )
    c = bus_config_from_file(path)
    assert c.rendezvous is None  # explicit endpoints: no loopback rendezvous unless asked for
    assert c.tls == TlsConfig(root_ca=str(tmp_path / "ca.pem"))
    z = c.to_zenoh()
    assert z["listen"]["endpoints"] == ["tcp/192.168.10.5:7447"]
    assert z["scouting"]["multicast"] == {"enabled": True, "interface": "wlan0"}
    assert (
        z["transport"]["link"]["tx"]["lease"] == 3000
        and z["transport"]["link"]["tx"]["batch_size"] == 8192
    )
    assert z["transport"]["auth"]["usrpwd"] == {"user": "uav1", "password": "pw"}
    zenoh.Config.from_json5(c.to_json5())  # Zenoh itself accepts every key we generate


def test_every_problem_of_a_bad_file_is_named(tmp_path):
    path = write(
        tmp_path,
        """
[bus]
mode = "mesh"
listen = ["192.168.1.1:7447"]
lease_ms = 5
multicast = "yes"
user = "only-user"
colour = "blue"
""",
    )
    with pytest.raises(ValidationError) as e:
        bus_config_from_file(path)
    assert {p.path for p in e.value.problems} == {
        "bus.colour",
        "bus.mode",
        "bus.listen[0]",
        "bus.lease_ms",
        "bus.multicast",
        "bus.user",
    }
    with pytest.raises(ValidationError, match="not valid TOML"):
        bus_config_from_file(write(tmp_path, "[bus\nmode="))
    with pytest.raises(ValidationError, match="does not exist"):
        bus_config_from_file(tmp_path / "missing.toml")


def test_router_auth_is_enforced(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("uav1:pw1\n")
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with Bus(BusConfig(mode="router", listen=(ep,), auth_file=str(users))):
        with Bus(BusConfig.client(ep, user="uav1", password="pw1", connect_timeout_ms=3000)) as ok:
            assert ok.routers()
        with pytest.raises(TransportError, match="client"):
            Bus(BusConfig.client(ep, user="uav1", password="wrong", connect_timeout_ms=500))


@pytest.mark.skipif(
    shutil.which("openssl") is None, reason="needs openssl to make test certificates"
)
def test_tls_router_and_client(tmp_path):
    def ssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=tmp_path, check=True, capture_output=True)

    ssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "1",
        "-subj",
        "/CN=couav-test-ca",
    )
    ssl(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "srv.key",
        "-out",
        "srv.csr",
        "-subj",
        "/CN=localhost",
    )
    (tmp_path / "ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    ssl(
        "x509",
        "-req",
        "-in",
        "srv.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "srv.pem",
        "-days",
        "1",
        "-extfile",
        "ext",
    )
    port = free_port()
    router = BusConfig(
        mode="router",
        listen=(f"tls/127.0.0.1:{port}",),
        tls=TlsConfig(cert=str(tmp_path / "srv.pem"), key=str(tmp_path / "srv.key")),
    )
    with Bus(router):
        with Bus(
            BusConfig.client(
                f"tls/localhost:{port}", tls=TlsConfig(root_ca=str(tmp_path / "ca.pem"))
            )
        ) as c:
            assert c.routers()
        with pytest.raises(TransportError):  # a client that cannot verify the router is refused
            Bus(BusConfig.client(f"tls/localhost:{port}", connect_timeout_ms=500))


@pytest.mark.parametrize(
    "config",
    [
        BusConfig.local(17447),
        BusConfig.for_test(0, [1234]),
        BusConfig.client("tcp/127.0.0.1:1234"),
        BusConfig.router("tcp/127.0.0.1:1234"),
        BusConfig(multicast=True, multicast_interface="lo", lease_ms=500),
        BusConfig(
            user="u",
            password="p",
            auth_file="/tmp/users",
            tls=TlsConfig(root_ca="/tmp/ca.pem", cert="/tmp/c.pem", key="/tmp/c.key", mutual=True),
        ),
    ],
)
def test_zenoh_accepts_every_generated_config(config):
    zenoh.Config.from_json5(config.to_json5())
    zenoh.Config.from_json5(config.to_json5(("tcp/127.0.0.1:0",)))
