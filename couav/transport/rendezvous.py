"""Zero-configuration rendezvous on one machine.

Every couav process connects to the rendezvous endpoint (``tcp/127.0.0.1:7447`` by
default) and listens on it when it is free; otherwise it listens on an ephemeral
loopback port. Zenoh gossip scouting then tells every peer about every other, so
they form a full mesh, and the mesh survives the holder's exit: the peers keep
their direct links and keep retrying the rendezvous, so the next process to start
takes it over and everyone reconnects to it.

Two pitfalls handled here: a port in TIME_WAIT looks busy to a plain ``bind`` but
is free for a listener that sets SO_REUSEADDR (as Zenoh's does), so the probe sets
it too; and two processes may both see the port free at once: the loser's listen
fails inside ``zenoh.open`` and it falls back to an ephemeral port instead of failing.
"""

from __future__ import annotations

import logging
import re
import socket

import zenoh

from couav.errors import TransportError
from couav.transport.config import BusConfig

log = logging.getLogger(__name__)


def _host_port(endpoint: str) -> tuple[str, int]:
    m = re.fullmatch(r"tcp/(.+):(\d+)", endpoint)
    if not m:
        raise TransportError(f"rendezvous {endpoint!r} is not a tcp/<host>:<port> endpoint")
    return m.group(1).strip("[]"), int(m.group(2))


def port_is_free(host: str, port: int) -> bool:
    """Can a listener bind ``host:port`` now? (SO_REUSEADDR, so TIME_WAIT counts as free.)"""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
        return True


def _open(config: BusConfig, listen: tuple[str, ...]) -> zenoh.Session:
    conf = zenoh.Config.from_json5(config.to_json5(listen))
    return zenoh.open(conf)


def open_session(config: BusConfig) -> tuple[zenoh.Session, bool]:
    """Open the Zenoh session for ``config``; returns ``(session, holds_rendezvous)``."""
    try:
        if not config.rendezvous or config.mode == "client":
            return _open(config, config.listen), False
        host, port = _host_port(config.rendezvous)
        ephemeral = (f"tcp/{host}:0",) if not config.listen else ()
        if port_is_free(host, port):
            try:
                session = _open(config, config.listen + (config.rendezvous,))
                log.info("holding the rendezvous %s", config.rendezvous)
                return session, True
            except zenoh.ZError as e:  # lost the race to another process: fall back
                log.info(
                    "rendezvous %s taken meanwhile (%s); listening on an ephemeral port",
                    config.rendezvous,
                    e,
                )
        return _open(config, config.listen + ephemeral), False
    except zenoh.ZError as e:
        raise TransportError(f"cannot open the Zenoh session ({config.mode}): {e}") from None
