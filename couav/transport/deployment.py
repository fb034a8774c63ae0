"""The deployment file: the one TOML every couav process reads, and who may do what.

:func:`bus_config_from_file` reads it (``--config FILE`` on every command) into a
:class:`~couav.transport.config.BusConfig`: its ``[bus]`` table, or, for a secured deployment,
the identity's authenticated config below.

A secured couav deployment is one router (the ground station's) that every other process
reaches as a Zenoh *client* over mutual TLS, authenticating twice: by its certificate
(common name = identity name, signed by the deployment's CA) and by Zenoh user/password.
The router enforces the access-control list generated here, default deny:

- ``ground`` and ``app`` identities may do anything on ``couav/**`` (command, parameters,
  tasks, monitor);
- a ``uav`` identity ``X`` may *put* only ``couav/X/{status,ack,event}`` and its own sync
  arrivals ``couav/sync/*/*/X``, hold only the liveliness token ``couav/alive/X``, answer
  only its own ``ping``/``syncmsg``/sync queryables, and may subscribe and query anywhere
  under ``couav/`` (peers' sync arrivals, liveliness). So a UAV that is taken over cannot
  command, re-parameterise or re-task another UAV, nor impersonate its status.

A subject is matched on certificate common name AND user name, so a stolen password
without the key (or the reverse) gets a session that matches no policy: everything it
sends is dropped. Clients never talk to each other directly (gossip and multicast off):
every message crosses the router, where the rules apply. The price, stated in
``docs/deployment.md``: in a secured deployment the router is a single point of failure.

The file format is in ``docs/deployment.md``; :class:`Deployment` is its typed form and
:meth:`Deployment.bus_config` gives one identity's :class:`BusConfig`.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from couav.errors import Problem, ValidationError, number_or_problem
from couav.transport import keys
from couav.transport.config import (
    ENDPOINT,
    LOCAL_OPEN_TIMEOUT_MS,
    SESSION_TIMING,
    BusConfig,
    TlsConfig,
    rendezvous_endpoint,
)

Role = Literal["router", "ground", "app", "uav"]
ROLES = ("router", "ground", "app", "uav")
IDENTITY_ENV = "COUAV_IDENTITY"
"""Environment variable naming this process's identity when it reads the whole deployment file."""

ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)
READ_MESSAGES = ("declare_subscriber", "query", "liveliness_query", "declare_liveliness_subscriber")
COMMAND_KINDS = ("cmd", "param", "task")
"""Per-UAV keys only ground and app identities may put on."""
OWN_PUT_KINDS = ("status", "ack", "event")
OWN_QUERYABLE_KINDS = ("ping", "syncmsg")

_DEPLOYMENT_KEYS = {
    "name",
    "router",
    "ca",
    "lease_ms",
    "keep_alive",
    "open_timeout_ms",
    "connect_timeout_ms",
}
_IDENTITY_KEYS = {"name", "role", "cert", "key", "password", "password_file"}


@dataclass(frozen=True)
class Identity:
    """One process of the deployment: its name (certificate CN and user name), role and secrets."""

    name: str
    role: Role
    cert: str
    key: str
    password: str


@dataclass(frozen=True)
class Deployment:
    """A validated deployment file: the router endpoint, the CA and every identity."""

    name: str
    router: str
    ca: str
    identities: tuple[Identity, ...]
    lease_ms: int = 10_000
    keep_alive: int = 4
    open_timeout_ms: int | None = None
    connect_timeout_ms: int = 5000
    source: str = ""

    # ---- reading -----------------------------------------------------------------------------

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> Deployment:
        return cls.from_dict(
            load_deployment(path), base=Path(path).resolve().parent, source=str(path)
        )

    @classmethod
    def from_dict(
        cls, doc: dict[str, Any], base: Path | None = None, source: str = ""
    ) -> Deployment:
        """Validate the ``[deployment]`` table and ``[[identity]]`` array (every problem
        reported)."""
        problems: list[Problem] = []
        dep = doc.get("deployment")
        if not isinstance(dep, dict):
            raise ValidationError("a deployment file needs a [deployment] table", path="deployment")
        for k in dep:
            if k not in _DEPLOYMENT_KEYS:
                problems.append(
                    Problem(
                        f"deployment.{k}",
                        f"unknown key (known: {', '.join(sorted(_DEPLOYMENT_KEYS))})",
                    )
                )
        name = dep.get("name", "couav")
        if not isinstance(name, str):
            problems.append(Problem("deployment.name", "must be a string"))
        router = dep.get("router")
        if (
            not isinstance(router, str)
            or not ENDPOINT.match(router)
            or not router.startswith("tls/")
        ):
            problems.append(
                Problem(
                    "deployment.router", f"{router!r} is not a TLS endpoint like tls/127.0.0.1:7450"
                )
            )
        ca = _file(dep.get("ca"), base, "deployment.ca", problems)
        ints = {}
        for k, (lo, hi) in SESSION_TIMING.items():
            v = dep.get(k, getattr(BusConfig, k))  # BusConfig's default where the file says nothing
            if v is not None:
                v = number_or_problem(v, f"deployment.{k}", problems, lo=lo, hi=hi, integer=True)
            ints[k] = v
        raw = doc.get("identity", [])
        if not isinstance(raw, list) or not raw:
            problems.append(Problem("identity", "needs an [[identity]] entry per process"))
            raw = []
        identities: list[Identity] = []
        seen: set[str] = set()
        for i, ent in enumerate(raw):
            path = f"identity[{i}]"
            if not isinstance(ent, dict):
                problems.append(Problem(path, "must be a table"))
                continue
            for k in ent:
                if k not in _IDENTITY_KEYS:
                    problems.append(
                        Problem(
                            f"{path}.{k}",
                            f"unknown key (known: {', '.join(sorted(_IDENTITY_KEYS))})",
                        )
                    )
            ident = _identity(ent, path, base, problems)
            if ident is None:
                continue
            if ident.name in seen:
                problems.append(Problem(f"{path}.name", f"identity {ident.name!r} appears twice"))
            seen.add(ident.name)
            identities.append(ident)
        routers = [x for x in identities if x.role == "router"]
        if raw and len(routers) != 1:
            problems.append(
                Problem(
                    "identity",
                    f"needs exactly one identity with role 'router', found {len(routers)}",
                )
            )
        if problems:
            raise ValidationError(problems)
        return cls(
            name=name, router=router, ca=ca, identities=tuple(identities), source=source, **ints
        )

    # ---- lookups -----------------------------------------------------------------------------

    def identity(self, name: str) -> Identity:
        for x in self.identities:
            if x.name == name:
                return x
        known = ", ".join(x.name for x in self.identities)
        raise ValidationError(
            f"identity {name!r} is not in the deployment (known: {known})", path="identity"
        )

    @property
    def router_identity(self) -> Identity:
        return next(x for x in self.identities if x.role == "router")

    def names(self, *roles: str) -> list[str]:
        return [x.name for x in self.identities if x.role in roles]

    # ---- generated Zenoh configuration ---------------------------------------------------------

    def bus_config(self, name: str) -> BusConfig:
        """The BusConfig of identity ``name``: the router listens and enforces the ACL, every
        other identity is a client of it. Both sides use mutual TLS and user/password."""
        me = self.identity(name)
        tls = TlsConfig(root_ca=self.ca, cert=me.cert, key=me.key, mutual=True, verify_name=True)
        common: dict[str, Any] = dict(
            tls=tls,
            user=me.name,
            password=me.password,
            rendezvous=None,
            multicast=False,
            gossip=False,
            lease_ms=self.lease_ms,
            keep_alive=self.keep_alive,
            open_timeout_ms=self.open_timeout_ms,
        )
        if me.role == "router":
            return BusConfig(
                mode="router",
                listen=(self.router,),
                auth_file=self.users_file(),
                extra={"access_control": self.access_control()},
                **common,
            )
        return BusConfig(
            mode="client",
            connect=(self.router,),
            connect_timeout_ms=self.connect_timeout_ms,
            **common,
        )

    def users(self) -> str:
        """The router's user/password dictionary (``user:password`` lines), every non-router
        identity."""
        return "".join(f"{x.name}:{x.password}\n" for x in self.identities if x.role != "router")

    def users_file(self) -> str:
        """Write :meth:`users` to a private file (mode 600, named by its content) and return its
        path.

        Zenoh reads the dictionary from a file only; the file lives in a per-user directory of the
        temp dir, so the secrets are never written next to the (shareable) deployment file.
        """
        text = self.users()
        folder = Path(tempfile.gettempdir()) / f"couav-{os.getuid()}"
        folder.mkdir(mode=0o700, exist_ok=True)
        os.chmod(folder, 0o700)
        path = folder / f"users-{hashlib.sha256(text.encode()).hexdigest()[:16]}.txt"
        if not path.exists() or path.read_text() != text:
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write(text)
            os.replace(tmp, path)
        return str(path)

    def access_control(self) -> dict[str, Any]:
        """The router's Zenoh ``access_control`` section (Zenoh 1.x: rules, subjects, policies)."""
        rules: list[dict[str, Any]] = []
        subjects: list[dict[str, Any]] = []
        policies: list[dict[str, Any]] = []

        def rule(
            rid: str, messages: tuple[str, ...], flows: list[str], key_exprs: list[str]
        ) -> str:
            rules.append(
                {
                    "id": rid,
                    "messages": list(messages),
                    "flows": flows,
                    "permission": "allow",
                    "key_exprs": key_exprs,
                }
            )
            return rid

        everything = rule("ground-all", ALL_MESSAGES, ["ingress", "egress"], [f"{keys.PREFIX}/**"])
        read = rule("uav-read", READ_MESSAGES, ["ingress"], [f"{keys.PREFIX}/**"])
        deliver = rule("uav-deliver", ALL_MESSAGES, ["egress"], [f"{keys.PREFIX}/**"])
        ground = self.names("ground", "app")
        for g in ground:
            subjects.append(_subject(g))
        if ground:
            policies.append({"id": "ground", "rules": [everything], "subjects": ground})
        for uav in self.names("uav"):
            own_put = [f"{keys.PREFIX}/{uav}/{k}" for k in OWN_PUT_KINDS] + [
                f"{keys.PREFIX}/sync/*/*/{uav}"
            ]
            own_serve = [f"{keys.PREFIX}/{uav}/{k}" for k in OWN_QUERYABLE_KINDS] + [
                f"{keys.PREFIX}/sync/*/*/{uav}"
            ]
            r_put = rule(f"{uav}-put", ("put",), ["ingress"], own_put)
            r_serve = rule(f"{uav}-serve", ("declare_queryable", "reply"), ["ingress"], own_serve)
            r_alive = rule(f"{uav}-alive", ("liveliness_token",), ["ingress"], [keys.alive(uav)])
            subjects.append(_subject(uav))
            policies.append(
                {
                    "id": f"uav-{uav}",
                    "rules": [r_put, r_serve, r_alive, read, deliver],
                    "subjects": [uav],
                }
            )
        return {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        }


def _subject(name: str) -> dict[str, Any]:
    # Both lists: Zenoh ANDs across lists, so the certificate and the password must both be this
    # identity's.
    return {"id": name, "cert_common_names": [name], "usernames": [name]}


def _file(value: Any, base: Path | None, path: str, problems: list[Problem]) -> str:
    if not isinstance(value, str) or not value:
        problems.append(Problem(path, "must be a file path"))
        return ""
    p = Path(value) if os.path.isabs(value) or base is None else base / value
    if not p.is_file():
        problems.append(Problem(path, f"file {p} does not exist"))
    return str(p.resolve())


def _identity(
    ent: dict[str, Any], path: str, base: Path | None, problems: list[Problem]
) -> Identity | None:
    before = len(problems)
    name, role = ent.get("name"), ent.get("role")
    if role not in ROLES:
        problems.append(Problem(f"{path}.role", f"{role!r} is not one of {', '.join(ROLES)}"))
    if role == "uav":
        try:
            keys.validate_uav_id(name)
        except ValidationError as e:
            problems.append(Problem(f"{path}.name", e.problems[0].message))
    elif not isinstance(name, str) or not keys.ID_PATTERN.fullmatch(name):
        problems.append(Problem(f"{path}.name", f"{name!r} must match {keys.ID_PATTERN.pattern}"))
    cert = _file(ent.get("cert"), base, f"{path}.cert", problems)
    key = _file(ent.get("key"), base, f"{path}.key", problems)
    password = ent.get("password")
    if "password_file" in ent:
        if password is not None:
            problems.append(Problem(f"{path}.password", "give password or password_file, not both"))
        pf = _file(ent.get("password_file"), base, f"{path}.password_file", problems)
        if pf and os.path.isfile(pf):
            lines = Path(pf).read_text().splitlines()
            password = lines[0].strip() if lines else ""
    if not isinstance(password, str) or not password:
        problems.append(
            Problem(f"{path}.password", "needs a non-empty password (or password_file)")
        )
    elif ":" in password or any(ch.isspace() for ch in password):
        problems.append(
            Problem(
                f"{path}.password",
                "must not contain ':' or white space (Zenoh's dictionary format)",
            )
        )
    if len(problems) > before:
        return None
    return Identity(name=name, role=role, cert=cert, key=key, password=password)


def bus_config_for(path: str | os.PathLike, identity: str | None = None) -> BusConfig:
    """The BusConfig of ``identity`` (else ``$COUAV_IDENTITY``) in the deployment file ``path``."""
    name = identity or os.environ.get(IDENTITY_ENV)
    if not name:
        raise ValidationError(
            f"{path} is a deployment file: say which identity this process is "
            f"(bus.identity, or ${IDENTITY_ENV})",
            path="identity",
        )
    return Deployment.from_file(path).bus_config(name)


def is_secured(path: str | os.PathLike) -> bool:
    """``path`` is a secured deployment (it has a ``[deployment]`` table and its identities)."""
    return "deployment" in load_deployment(path)


def router_bus_config(path: str | os.PathLike) -> BusConfig:
    """The router's BusConfig in the secured deployment file ``path`` (``couav router
    --config``)."""
    dep = Deployment.from_file(path)
    return dep.bus_config(dep.router_identity.name)


# ---- deployment file --------------------------------------------------------------------------

_SCALAR_KEYS = (
    "mode",
    "rendezvous",
    "multicast",
    "multicast_interface",
    "gossip",
    "lease_ms",
    "keep_alive",
    "connect_timeout_ms",
    "open_timeout_ms",
    "user",
    "password",
    "auth_file",
)
"""``[bus]`` keys that are BusConfig fields as they are."""
_BUS_KEYS = {*_SCALAR_KEYS, "listen", "connect", "tls", "zenoh", "deployment", "identity"}
_TLS_KEYS = {"root_ca", "cert", "key", "mutual", "verify_name"}


def bus_config_from_dict(
    doc: dict[str, Any], base: Path | None = None, identity: str | None = None
) -> BusConfig:
    """The ``[bus]`` table of a deployment file -> :class:`BusConfig` (every problem reported).

    ``identity``: in a secured deployment, whose session this is (agents hosted in one process
    each open their own as themselves); otherwise ignored."""
    problems: list[Problem] = []
    bus = doc.get("bus", {})
    if not isinstance(bus, dict):
        raise ValidationError("bus must be a table", path="bus")
    if "deployment" in doc or "deployment" in bus:
        return _secured_bus_config(doc, {**bus, "identity": identity} if identity else bus, base)
    for k in bus:
        if k not in _BUS_KEYS:
            problems.append(
                Problem(f"bus.{k}", f"unknown key (known: {', '.join(sorted(_BUS_KEYS))})")
            )
    kw: dict[str, Any] = {k: bus[k] for k in _SCALAR_KEYS if k in bus}
    for k in ("listen", "connect"):
        if k in bus:
            if not isinstance(bus[k], list):
                problems.append(Problem(f"bus.{k}", "must be a list of endpoints"))
            else:
                kw[k] = tuple(bus[k])
    if "rendezvous" in bus and bus["rendezvous"] in (False, "off", "none"):
        kw["rendezvous"] = None
    elif "rendezvous" not in bus and not bus.get("listen") and not bus.get("connect"):
        kw["rendezvous"] = rendezvous_endpoint(None)  # zero-config default
        kw.setdefault("open_timeout_ms", LOCAL_OPEN_TIMEOUT_MS)
    if "tls" in bus:
        t = bus["tls"]
        if not isinstance(t, dict):
            problems.append(Problem("bus.tls", "must be a table"))
        else:
            for k in t:
                if k not in _TLS_KEYS:
                    problems.append(Problem(f"bus.tls.{k}", "unknown key"))
            files = {k: _resolve(t[k], base) for k in ("root_ca", "cert", "key") if k in t}
            kw["tls"] = TlsConfig(
                **files,
                mutual=bool(t.get("mutual", False)),
                verify_name=bool(t.get("verify_name", True)),
            )
    if "auth_file" in kw and isinstance(kw["auth_file"], str):
        kw["auth_file"] = _resolve(kw["auth_file"], base)
    if "zenoh" in bus:
        if not isinstance(bus["zenoh"], dict):
            problems.append(Problem("bus.zenoh", "must be a table of raw Zenoh config paths"))
        else:
            kw["extra"] = dict(bus["zenoh"])
    try:
        config = BusConfig(**kw)
    except ValidationError as e:
        problems.extend(Problem(f"bus.{p.path}", p.message) for p in e.problems)
    except TypeError as e:
        problems.append(Problem("bus", f"bad value: {e}"))
    if problems:
        raise ValidationError(problems)
    return config


def _secured_bus_config(doc: dict[str, Any], bus: dict[str, Any], base: Path | None) -> BusConfig:
    """A secured deployment (``couav.transport.deployment``): either this file is the deployment
    (``[deployment]`` + ``[[identity]]``) or its ``[bus]`` names one (``deployment = "file"``) and
    ``identity``. The identity may also come from ``$COUAV_IDENTITY``."""
    extra = sorted(set(bus) - {"deployment", "identity"})
    if extra:
        raise ValidationError(
            [
                Problem(f"bus.{k}", "set by the deployment file in a secured deployment")
                for k in extra
            ]
        )
    identity = bus.get("identity") or os.environ.get(IDENTITY_ENV)
    if not isinstance(identity, str) or not identity:
        raise ValidationError(
            f"a secured deployment needs this process's identity (bus.identity or ${IDENTITY_ENV})",
            path="bus.identity",
        )
    if "deployment" in bus:
        ref = bus["deployment"]
        if not isinstance(ref, str):
            raise ValidationError("must be the path of a deployment file", path="bus.deployment")
        path = Path(_resolve(ref, base))
        return Deployment.from_file(path).bus_config(identity)
    return Deployment.from_dict(doc, base=base).bus_config(identity)


def _resolve(value: Any, base: Path | None) -> Any:
    if isinstance(value, str) and base is not None and not os.path.isabs(value):
        return str((base / value).resolve())
    return value


def load_deployment(path: str | os.PathLike) -> dict[str, Any]:
    """Parse a deployment TOML file (every couav process reads the same one)."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ValidationError(f"deployment file {p} does not exist", path=str(p)) from None
    except tomllib.TOMLDecodeError as e:
        raise ValidationError(f"{p}: not valid TOML: {e}", path=str(p)) from None


def bus_config_from_file(path: str | os.PathLike | None, identity: str | None = None) -> BusConfig:
    """The BusConfig of a deployment file, or the zero-config default when ``path`` is None."""
    if path is None:
        return BusConfig.local()
    return bus_config_from_dict(load_deployment(path), Path(path).resolve().parent, identity)
