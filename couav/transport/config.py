"""Bus configuration: one typed :class:`BusConfig` and the one function that turns it into a
Zenoh JSON5 config (the deployment file that fills it is read by
:mod:`couav.transport.deployment`).

Safe defaults: multicast scouting off, loopback only. Zero configuration on one machine
comes from the local rendezvous endpoint (``tcp/127.0.0.1:7447``, see
:mod:`couav.transport.rendezvous`); a field deployment names its interfaces, endpoints
or multicast explicitly in the deployment file (``docs/protocol.md``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import socket
from dataclasses import dataclass, field
from typing import Any, Literal

from couav.errors import Problem, ValidationError, number_or_problem

DEFAULT_RENDEZVOUS_PORT = 7447
LOCAL_OPEN_TIMEOUT_MS = 2000
RENDEZVOUS_ENV = "COUAV_RENDEZVOUS"
"""Environment variable overriding the rendezvous: a port (``17447``) or an endpoint
(``tcp/127.0.0.1:17447``). Tests set it to a free port so they never touch 7447."""

ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/.+$")
Mode = Literal["peer", "client", "router"]


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free now on ``host`` (bind port 0). Racy by nature: use it at once."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def loopback(port: int) -> str:
    return f"tcp/127.0.0.1:{int(port)}"


def rendezvous_endpoint(value: str | int | None = None) -> str:
    """The rendezvous endpoint from ``value``, else ``$COUAV_RENDEZVOUS``, else 127.0.0.1:7447."""
    if value is None:
        value = os.environ.get(RENDEZVOUS_ENV) or DEFAULT_RENDEZVOUS_PORT
    text = str(value).strip()
    if text.isdigit():
        port = int(text)
        if not 0 < port < 65536:
            raise ValidationError(f"rendezvous port {port} is outside 1..65535", path="rendezvous")
        return loopback(port)
    if not re.fullmatch(r"tcp/[^/:]+:\d{1,5}", text):
        raise ValidationError(
            f"rendezvous {text!r} is neither a port nor an endpoint like tcp/127.0.0.1:7447",
            path="rendezvous",
        )
    return text


@dataclass(frozen=True)
class TlsConfig:
    """TLS files (PEM). ``root_ca`` verifies the other side; ``cert``/``key`` identify this one."""

    root_ca: str | None = None
    cert: str | None = None
    key: str | None = None
    mutual: bool = False
    verify_name: bool = True


SESSION_TIMING: dict[str, tuple[int, int]] = {
    "lease_ms": (100, 3_600_000),
    "keep_alive": (1, 100),
    "connect_timeout_ms": (0, 600_000),
    "open_timeout_ms": (100, 600_000),
}
"""The session's timing fields, whole numbers in these ranges: BusConfig's and a deployment
file's."""


@dataclass(frozen=True)
class BusConfig:
    """How one process joins the couav Zenoh network.

    ``rendezvous``: an endpoint this process always connects to and listens on when it
    is free (else it listens on an ephemeral loopback port); gossip scouting then
    completes the mesh. ``listen``/``connect`` are explicit endpoints on top of that.
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    rendezvous: str | None = None
    multicast: bool = False
    multicast_interface: str | None = None
    gossip: bool = True
    lease_ms: int = 10_000
    keep_alive: int = 4
    connect_timeout_ms: int = 5000
    """How long a client waits for its router at open (peers never wait: they retry in the
    background)."""
    open_timeout_ms: int | None = None
    """Zenoh handshake timeout (``transport/unicast/open_timeout``; None: Zenoh's 10 s). The local
    rendezvous uses 2 s, so a port held by something that is not Zenoh (or a frozen holder) delays
    a starting process by 2 s, not 10."""
    user: str | None = None
    password: str | None = None
    auth_file: str | None = None
    tls: TlsConfig | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    """Raw Zenoh config overrides, ``{"path/in/config": value}``, applied last."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "listen", tuple(self.listen))
        object.__setattr__(self, "connect", tuple(self.connect))
        if isinstance(self.tls, dict):  # from JSON/TOML
            object.__setattr__(self, "tls", TlsConfig(**self.tls))
        problems = []
        for name in ("multicast", "gossip"):
            if not isinstance(getattr(self, name), bool):
                problems.append(Problem(name, f"{getattr(self, name)!r} is not true or false"))
        for name in ("user", "password", "auth_file", "multicast_interface"):
            if getattr(self, name) is not None and not isinstance(getattr(self, name), str):
                problems.append(Problem(name, "must be a string"))
        if self.mode not in ("peer", "client", "router"):
            problems.append(Problem("mode", f"{self.mode!r} is not one of peer, client, router"))
        for name in ("listen", "connect"):
            for i, ep in enumerate(getattr(self, name)):
                if not isinstance(ep, str) or not ENDPOINT.match(ep):
                    problems.append(
                        Problem(
                            f"{name}[{i}]", f"{ep!r} is not an endpoint like tcp/127.0.0.1:7447"
                        )
                    )
        if self.rendezvous is not None:
            try:
                object.__setattr__(self, "rendezvous", rendezvous_endpoint(self.rendezvous))
            except ValidationError as e:
                problems.extend(e.problems)
        for name, (lo, hi) in SESSION_TIMING.items():
            v = getattr(self, name)
            if v is None and name == "open_timeout_ms":
                continue  # Zenoh's default
            if (
                got := number_or_problem(v, name, problems, lo=lo, hi=hi, integer=True)
            ) is not None:
                object.__setattr__(self, name, got)
        if (self.user is None) != (self.password is None):
            problems.append(Problem("user", "user and password go together"))
        if self.mode == "client" and not (self.connect or self.rendezvous):
            problems.append(Problem("connect", "a client needs at least one router endpoint"))
        if problems:
            raise ValidationError(problems)

    # ---- constructors --------------------------------------------------------------------

    @classmethod
    def local(cls, port: int | str | None = None, **kw: Any) -> BusConfig:
        """Zero-config peer on this machine: the rendezvous at ``port``, ``$COUAV_RENDEZVOUS`` or
        7447."""
        kw.setdefault("open_timeout_ms", LOCAL_OPEN_TIMEOUT_MS)
        return cls(mode=kw.pop("mode", "peer"), rendezvous=rendezvous_endpoint(port), **kw)

    @classmethod
    def for_test(
        cls,
        listen_port: int | None = None,
        connect_ports: tuple[int, ...] | list[int] = (),
        **kw: Any,
    ) -> BusConfig:
        """Explicit loopback endpoints, no rendezvous, no multicast: what tests use.

        ``listen_port=None`` listens on an ephemeral loopback port; pass ``mode="client"``
        with the router's port in ``connect_ports`` for a client.
        """
        mode = kw.pop("mode", "peer")
        listen = (
            () if mode == "client" else (loopback(listen_port if listen_port is not None else 0),)
        )
        return cls(
            mode=mode, listen=listen, connect=tuple(loopback(p) for p in connect_ports), **kw
        )

    @classmethod
    def client(cls, *routers: str, **kw: Any) -> BusConfig:
        return cls(mode="client", connect=tuple(routers), **kw)

    @classmethod
    def router(cls, *listen: str, **kw: Any) -> BusConfig:
        return cls(
            mode="router", listen=tuple(listen) or (loopback(DEFAULT_RENDEZVOUS_PORT),), **kw
        )

    def replace(self, **changes: Any) -> BusConfig:
        return dataclasses.replace(self, **changes)

    # ---- Zenoh config --------------------------------------------------------------------

    def to_zenoh(self, listen: tuple[str, ...] | None = None) -> dict[str, Any]:
        """The Zenoh config as a dict; ``listen`` overrides the endpoints actually listened on
        (the rendezvous logic decides them at open time)."""
        listen_eps = list(self.listen if listen is None else listen)
        connect_eps = list(self.connect)
        if (
            self.rendezvous
            and self.rendezvous not in listen_eps
            and self.rendezvous not in connect_eps
        ):
            connect_eps.append(self.rendezvous)
        conf: dict[str, Any] = {
            "mode": self.mode,
            "connect": {
                "endpoints": connect_eps,
                # keep retrying (rendezvous takeover: the new holder is reached again)
                "exit_on_failure": self.mode == "client",
                "timeout_ms": 0 if self.mode != "client" else self.connect_timeout_ms,
                "retry": {
                    "period_init_ms": 100,
                    "period_max_ms": 1000,
                    "period_increase_factor": 2,
                },
            },
            "listen": {"endpoints": listen_eps, "exit_on_failure": True},
            "scouting": {
                "multicast": {"enabled": bool(self.multicast)},
                "gossip": {"enabled": bool(self.gossip)},
            },
            "transport": {"link": {"tx": {"lease": self.lease_ms, "keep_alive": self.keep_alive}}},
        }
        if self.open_timeout_ms is not None:
            conf["transport"]["unicast"] = {"open_timeout": self.open_timeout_ms}
        if self.multicast and self.multicast_interface:
            conf["scouting"]["multicast"]["interface"] = self.multicast_interface
        auth: dict[str, Any] = {}
        if self.user is not None:
            auth["user"] = self.user
            auth["password"] = self.password
        if self.auth_file:
            auth["dictionary_file"] = self.auth_file
        if auth:
            conf["transport"]["auth"] = {"usrpwd": auth}
        if self.tls is not None:
            tls: dict[str, Any] = {}
            if self.tls.root_ca:
                tls["root_ca_certificate"] = self.tls.root_ca
            if self.tls.cert:
                tls["listen_certificate"] = self.tls.cert
                tls["connect_certificate"] = self.tls.cert
            if self.tls.key:
                tls["listen_private_key"] = self.tls.key
                tls["connect_private_key"] = self.tls.key
            tls["enable_mtls"] = bool(self.tls.mutual)
            tls["verify_name_on_connect"] = bool(self.tls.verify_name)
            conf["transport"]["link"]["tls"] = tls
        for path, value in self.extra.items():
            node = conf
            parts = path.strip("/").split("/")
            for p in parts[:-1]:
                node = node.setdefault(p, {})
            node[parts[-1]] = value
        return conf

    def to_json5(self, listen: tuple[str, ...] | None = None) -> str:
        return json.dumps(self.to_zenoh(listen))
