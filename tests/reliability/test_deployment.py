"""Who may do what: a secured deployment (mutual TLS, user/password, ACL) with real processes.

The worked example of docs/deployment.md, certificates from scripts/make-certs.sh, the router
``couav router --config`` on a free port, every other identity in its own process.
"""

from __future__ import annotations

import time

import pytest

from couav.errors import ValidationError
from couav.transport.deployment import Deployment, bus_config_from_dict, bus_config_from_file
from tests.reliability.conftest import example_deployment

pytestmark = pytest.mark.timeout(120)


def ident(deployment, name: str, **override) -> dict:
    conf = {"deployment": str(deployment), "identity": name}
    if override:
        conf["override"] = override
    return conf


def quiet(child, prefix: str, seconds: float) -> list[str]:
    """Lines starting with ``prefix`` that ``child`` prints within ``seconds``."""
    got: list[str] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            got.append(child.expect(prefix, timeout=max(0.05, deadline - time.monotonic())))
        except TimeoutError:
            break
    return got


# ---- the generated configuration --------------------------------------------------------------


def test_generated_acl_is_default_deny_with_one_policy_per_identity(deployment):
    dep = Deployment.from_file(deployment)
    acl = dep.access_control()
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["uav1-put"]["key_exprs"] == [
        "couav/uav1/status",
        "couav/uav1/ack",
        "couav/uav1/event",
        "couav/sync/*/*/uav1",
    ]
    assert all(r["permission"] == "allow" for r in acl["rules"])
    # no UAV rule allows a put on a command, parameter or task key
    for r in acl["rules"]:
        if r["id"].startswith("uav") and "put" in r["messages"] and "ingress" in r["flows"]:
            assert not any(
                k.endswith(("/cmd", "/param", "/task")) or k.endswith("**") for k in r["key_exprs"]
            ), r
    ground = next(p for p in acl["policies"] if p["id"] == "ground")
    assert set(ground["subjects"]) == {"gs", "mission"}
    subj = {s["id"]: s for s in acl["subjects"]}
    assert subj["uav2"] == {"id": "uav2", "cert_common_names": ["uav2"], "usernames": ["uav2"]}
    router = dep.bus_config("router")
    assert router.mode == "router" and router.listen == (dep.router,) and router.tls.mutual
    assert open(router.auth_file).read().splitlines() == [
        f"{n}:{n}-Secret-1" for n in ("gs", "mission", "uav1", "uav2", "uav3")
    ]
    uav = dep.bus_config("uav1")
    assert (
        uav.mode == "client"
        and uav.connect == (dep.router,)
        and not uav.gossip
        and not uav.multicast
    )
    assert uav.to_zenoh()["transport"]["auth"]["usrpwd"] == {
        "user": "uav1",
        "password": "uav1-Secret-1",
    }
    assert "access_control" not in uav.to_zenoh()


def test_bus_config_from_file_takes_the_identity(deployment, tmp_path, monkeypatch):
    per_process = tmp_path / "uav2.toml"
    per_process.write_text(f'[bus]\ndeployment = "{deployment}"\nidentity = "uav2"\n')
    assert bus_config_from_file(per_process).user == "uav2"
    monkeypatch.setenv("COUAV_IDENTITY", "uav3")
    assert bus_config_from_file(deployment).user == "uav3"
    monkeypatch.delenv("COUAV_IDENTITY")
    with pytest.raises(ValidationError, match="identity"):
        bus_config_from_file(deployment)
    bad = tmp_path / "bad.toml"
    bad.write_text(f'[bus]\ndeployment = "{deployment}"\nidentity = "uav2"\nuser = "x"\n')
    with pytest.raises(ValidationError, match="bus.user"):
        bus_config_from_file(bad)


@pytest.mark.parametrize(
    "edit, path",
    [
        (lambda t: t.replace('name = "uav3"', 'name = "uav1"'), "identity[5].name"),
        (lambda t: t.replace("certs/uav2.key", "certs/nope.key"), "identity[4].key"),
        (lambda t: t.replace('"uav3-Secret-1"', '"a:b"'), "identity[5].password"),
        (lambda t: t.replace('role = "router"', 'role = "ground"'), "identity"),
        (lambda t: t.replace('name = "uav2"', 'name = "Uav 2"'), "identity[4].name"),
        (lambda t: t.replace('role = "app"', 'role = "boss"'), "identity[2].role"),
        (lambda t: t.replace("tls/127.0.0.1", "tcp/127.0.0.1"), "deployment.router"),
        (lambda t: t.replace("lease_ms = 10000", 'lease_ms = "x"'), "deployment.lease_ms"),
        (lambda t: t + '\n[[identity]]\nname = "uav4"\nrole = "uav"\n', "identity[6].cert"),
    ],
)
def test_bad_deployment_names_the_field(deployment, edit, path):
    import tomllib

    doc = tomllib.loads(edit(deployment.read_text()))
    with pytest.raises(ValidationError) as e:
        bus_config_from_dict(
            {**doc}, base=deployment.parent
        ) if "identity" not in doc else Deployment.from_dict(doc, base=deployment.parent)
    assert path in [p.path for p in e.value.problems], e.value


def test_doc_example_lists_a_router_a_ground_station_and_three_uavs():
    import tomllib

    doc = tomllib.loads(example_deployment())
    roles = [i["role"] for i in doc["identity"]]
    assert roles.count("router") == 1 and roles.count("uav") == 3 and "ground" in roles


# ---- real processes -------------------------------------------------------------------------


def test_sessions_without_valid_credentials_cannot_open(deployment, secured_router, peers):
    dep = Deployment.from_file(deployment)
    forged = [
        ident(deployment, "uav1", password="wrong-password"),
        ident(deployment, "uav1", user=None, password=None),
        ident(deployment, "uav1", tls={"root_ca": dep.ca, "mutual": True}),  # no client certificate
        ident(
            deployment, "uav1", tls=None, connect=(dep.router.replace("tls/", "tcp/"),)
        ),  # plain TCP
    ]
    children = [peers({**f}, "put") for f in forged]
    for conf, child in zip(forged, children):
        line = child.expect("", timeout=30)
        assert line.startswith("REFUSED"), (conf.get("override"), line)


def test_uav_cannot_command_another_uav_but_ground_station_can(deployment, secured_router, peers):
    targets = ["couav/uav2/cmd", "couav/uav2/param", "couav/uav2/task", "couav/uav2/status"]
    agent_side = peers(ident(deployment, "uav2"), "listen", *targets)
    gs_side = peers(ident(deployment, "gs"), "listen", "couav/uav1/status")
    intruder = peers(ident(deployment, "uav1"), "put")
    mixed = peers(
        ident(deployment, "uav1", user="gs", password="gs-Secret-1"), "put"
    )  # uav1's cert, gs's password
    gs = peers(ident(deployment, "gs"), "put")
    app = peers(ident(deployment, "mission"), "put")
    for c in (agent_side, gs_side, intruder, mixed, gs, app):
        c.expect("READY", timeout=30)
    time.sleep(1.0)  # subscriptions propagated through the router
    for i, key in enumerate(targets):
        intruder.send(f"{key} evil-{i}")
        mixed.send(f"{key} mixed-{i}")
    intruder.send("couav/uav1/status own-7")
    for c in (intruder, mixed):
        for _ in range(len(targets)):
            c.expect("SENT", timeout=10)
    gs.send("couav/uav2/cmd good-1")
    gs.send("couav/uav2/param good-2")
    app.send("couav/uav2/task good-3")
    got = quiet(agent_side, "GOT", 4.0)
    assert sorted(got) == sorted(
        ["GOT couav/uav2/cmd good-1", "GOT couav/uav2/param 2", "GOT couav/uav2/task 3"]
    ), got
    assert not any("evil" in line or "mixed" in line for line in agent_side.seen)
    assert gs_side.expect("GOT couav/uav1/status", timeout=5) == "GOT couav/uav1/status 7"


def test_router_cli_refuses_a_bad_deployment_in_one_line(tmp_path, deployment):
    import subprocess
    import sys

    missing = subprocess.run(
        [
            sys.executable,
            "-m",
            "couav.cli.main",
            "router",
            "--config",
            str(tmp_path / "nope.toml"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert missing.returncode == 1 and "does not exist" in missing.stderr
    assert len(missing.stderr.strip().splitlines()) == 1 and "Traceback" not in missing.stderr
    both = subprocess.run(
        [
            sys.executable,
            "-m",
            "couav.cli.main",
            "router",
            "--config",
            str(deployment),
            "--listen",
            "tcp/127.0.0.1:1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (
        both.returncode == 1
        and "a secured deployment gives the router's whole configuration" in both.stderr
    )
