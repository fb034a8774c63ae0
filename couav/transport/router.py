"""The ground station's Zenoh router: a Zenoh session in router mode (no zenohd binary).

Peers work with or without it (agents reach each other peer to peer); clients, and
peers on other machines that cannot reach each other directly, route through it.
"""

from __future__ import annotations

import logging
import threading

from couav.transport.bus import Bus
from couav.transport.config import BusConfig, TlsConfig
from couav.transport.deployment import bus_config_from_file

log = logging.getLogger(__name__)


def router_config(
    deployment: str | None = None,
    listen: list[str] | None = None,
    auth_file: str | None = None,
    tls: TlsConfig | None = None,
    rendezvous: bool = True,
) -> BusConfig:
    """The router's BusConfig: the deployment's bus settings in router mode, plus flags.

    By default the router joins the local rendezvous like every couav process (it holds
    ``tcp/127.0.0.1:7447`` when free); ``--listen`` endpoints are added to that.
    """
    base = bus_config_from_file(deployment)
    changes: dict = {"mode": "router"}
    if listen:
        changes["listen"] = tuple(base.listen) + tuple(listen)
    if auth_file:
        changes["auth_file"] = auth_file
    if tls is not None:
        changes["tls"] = tls
    if not rendezvous:
        changes["rendezvous"] = None
        if not listen and not base.listen:
            changes["listen"] = ("tcp/127.0.0.1:7447",)
    return base.replace(**changes)


def serve(config: BusConfig, stop: threading.Event, on_ready=None) -> None:
    """Run the router until ``stop`` is set; ``on_ready(bus)`` is called once it is up."""
    with Bus(config) as bus:
        log.info(
            "router %s up (%s)",
            bus.zid,
            "holding the rendezvous" if bus.holds_rendezvous else "listening",
        )
        if on_ready is not None:
            on_ready(bus)
        stop.wait()
