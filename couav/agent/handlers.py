"""Application code beside the agent: its handler of the swarm's messages.

``couav agent --handler MODULE:FACTORY`` (or ``path/to/file.py:FACTORY``) loads an application's
code into the agent, next to its UAV: ``FACTORY(link)`` is called once the agent is on the bus and
returns the handler, an object with either or both of

- ``on_message(msg: SwarmMsg)``: a message for every agent (``couav/all/msg``, e.g.
  ``Fleet.broadcast``) or for this one (``couav/<id>/msg``: another UAV's handler, an
  application's ``Fleet.send_msg``); no reply;
- ``on_sync_msg(msg: SyncMsg) -> dict``: the reply to ``Fleet.send_sync_msg`` (the paper's
  ``sendSyncMsg``; without it the agent echoes the data).

Either may be a coroutine; both run on the agent's event loop, so they must not block. A handler
that raises is reported (an event ``handler_failed``, warning; the sync message's reply says
``ok: false`` with the reason) and the agent goes on. The :class:`AgentLink` is all a handler is
given: its UAV's id and latest telemetry, and messages to its peers.
"""

from __future__ import annotations

import importlib
import importlib.util
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from couav.agent.autopilot import Telemetry
from couav.errors import CouavError, ValidationError
from couav.transport import keys
from couav.transport.schemas import SwarmMsg, SyncMsg


class AgentLink:
    """What a handler may use of its agent."""

    def __init__(
        self,
        uav_id: str,
        telemetry: Callable[[], Telemetry],
        put: Callable[[str, SwarmMsg], None],
        event: Callable[..., None],
    ) -> None:
        self.uav_id = uav_id
        self._telemetry = telemetry
        self._put = put
        self._event = event

    def telemetry(self) -> Telemetry:
        """The UAV's latest telemetry snapshot."""
        return self._telemetry()

    def send(self, uav_id: str, info: dict) -> None:
        """Tell one other agent's handler ``info`` (one put on ``couav/<id>/msg``)."""
        self._put(keys.msg(uav_id), SwarmMsg(info=dict(info), sender=self.uav_id, t=time.time()))

    def broadcast(self, info: dict) -> None:
        """Tell every other agent's handler ``info`` (one put on ``couav/all/msg``)."""
        self._put(keys.all_msg(), SwarmMsg(info=dict(info), sender=self.uav_id, t=time.time()))

    def event(self, kind: str, message: str, severity: str = "info", **data: Any) -> None:
        """Publish an event of this UAV (``couav/<id>/event``), as the agent's own are."""
        self._event(kind, severity, message, **data)


class Handler(Protocol):
    """See the module docstring: both methods are optional."""

    def on_message(self, msg: SwarmMsg) -> Any: ...

    def on_sync_msg(self, msg: SyncMsg) -> Any: ...


HandlerFactory = Callable[[AgentLink], Any]


def load_factory(spec: str) -> HandlerFactory:
    """``MODULE:FACTORY`` or ``path/to/file.py:FACTORY`` -> the factory; ValidationError naming
    what is wrong (nothing is started)."""
    where, sep, name = spec.rpartition(":")
    if not sep or not where or not name.isidentifier():
        raise ValidationError(
            f"--handler {spec!r}: expected MODULE:FACTORY or FILE.py:FACTORY", "handler"
        )
    try:
        if where.endswith(".py"):
            path = Path(where)
            if not path.is_file():
                raise ValidationError(f"--handler {spec!r}: no file {where}", "handler")
            mod_spec = importlib.util.spec_from_file_location(f"couav_handler_{path.stem}", path)
            module = importlib.util.module_from_spec(mod_spec)
            mod_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except ValidationError:
        raise
    except Exception as e:  # an application's module that does not import
        raise ValidationError(
            f"--handler {spec!r}: {where} does not load: {type(e).__name__}: {e}", "handler"
        ) from None
    factory = getattr(module, name, None)
    if not callable(factory):
        raise ValidationError(f"--handler {spec!r}: {where} has no callable {name}", "handler")
    return factory


def make_handler(factory: HandlerFactory, link: AgentLink) -> Any:
    handler = factory(link)
    if not (hasattr(handler, "on_message") or hasattr(handler, "on_sync_msg")):
        raise CouavError(
            f"the handler factory {getattr(factory, '__name__', factory)!r} returned "
            f"{type(handler).__name__}, which has neither on_message nor on_sync_msg"
        )
    return handler
