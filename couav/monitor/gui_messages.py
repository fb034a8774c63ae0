"""Typed messages between applications and the monitor (msgpack, like every couav message).

TO MOVE into ``couav/transport/messages.py`` (requested from the transport owner),
next to the keys that moved to :mod:`couav.transport.keys`. They are registered with the same
:func:`~couav.transport.messages.message` decorator, so the :class:`Bus` encodes,
decodes and rejects them like any other message.

The panel and overlay documents inside :class:`GuiSpec` are free-form msgpack data
here and are validated by :func:`couav.monitor.gui_spec.parse_spec` on the monitor
(one place knows the widget rules).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from couav.transport.messages import Record, fld, message


@message
@dataclass(frozen=True)
class MonitorPlan(Record):
    """A plan for the page to draw, on ``couav/monitor/plan`` (see :class:`~couav.monitor.plan_view.PlanView`)."""

    KIND: ClassVar[str] = "monitor_plan"
    VERSION: ClassVar[int] = 1

    plan: dict[str, Any] = fld(max_len=64, doc="PlanView.to_json()")
    started: bool = fld(False, doc="the routes' clock starts now (the fleet took off)")
    t: float = fld(0.0, lo=0.0)


@message
@dataclass(frozen=True)
class GuiSpec(Record):
    """An application's panels and map overlays, on ``couav/monitor/gui/<app>/spec``."""

    KIND: ClassVar[str] = "gui_spec"
    VERSION: ClassVar[int] = 1

    app: str = fld(uav_id=True, doc="the application's name (id rules)")
    seq: int = fld(lo=0, doc="increases with every change; the monitor drops older ones")
    title: str = fld("", max_len=200)
    panels: tuple[dict[str, Any], ...] = fld((), max_len=20)
    overlays: tuple[dict[str, Any], ...] = fld((), max_len=100)
    t: float = fld(0.0, lo=0.0)


@message
@dataclass(frozen=True)
class GuiEvent(Record):
    """An operator action (query payload on ``couav/monitor/gui/<app>/event``)."""

    KIND: ClassVar[str] = "gui_event"
    VERSION: ClassVar[int] = 1

    app: str = fld(uav_id=True)
    widget: str = fld(pattern=r"^[A-Za-z][A-Za-z0-9_-]{0,63}$")
    kind: str = fld(pattern=r"^(click|change)$")
    value: Any = fld(None, doc="the widget's new value (change)")
    values: dict[str, Any] = fld(None, max_len=200, doc="every input of the application, by widget id")
    t: float = fld(0.0, lo=0.0)

    def __post_init__(self) -> None:
        if self.values is None:
            object.__setattr__(self, "values", {})
        super().__post_init__()


@message
@dataclass(frozen=True)
class GuiReply(Record):
    """The application's answer to a :class:`GuiEvent`: shown to the operator."""

    KIND: ClassVar[str] = "gui_reply"
    VERSION: ClassVar[int] = 1

    ok: bool = fld(True)
    message: str = fld("", max_len=2000)
    t: float = fld(0.0, lo=0.0)


@message
@dataclass(frozen=True)
class MonitorHello(Record):
    """A monitor's query for the specs and plan that were published before it started."""

    KIND: ClassVar[str] = "monitor_hello"
    VERSION: ClassVar[int] = 1

    t: float = fld(0.0, lo=0.0)
