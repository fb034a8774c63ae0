"""Helpers for tests and benchmarks that run real Zenoh sessions in separate processes.

- :func:`free_port` and :meth:`BusConfig.for_test` give loopback endpoints on free ports,
  never the well-known 7447, with multicast off.
- :func:`test_pair` is a listening config and one that connects to it; :func:`config_json`
  hands a config to a child process (:class:`couav.supervise.Child`).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from typing import Any

from couav.transport.config import BusConfig, free_port, loopback

__all__ = ["free_port", "loopback", "test_pair", "config_json"]


def test_pair(**kw: Any) -> tuple[BusConfig, BusConfig]:
    """``(listener, connector)``: two peer configs on a fresh loopback port."""
    port = free_port()
    return BusConfig.for_test(port, **kw), BusConfig.for_test(None, [port], **kw)


test_pair.__test__ = False  # type: ignore[attr-defined]  # not a pytest test


def config_json(config: BusConfig) -> str:
    """A BusConfig as JSON (``BusConfig(**json.loads(text))`` rebuilds it in a child)."""
    d = asdict(config)
    if d.get("tls") is None:
        d.pop("tls", None)
    return json.dumps(d)
