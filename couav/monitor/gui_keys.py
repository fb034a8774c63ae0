"""Keys of the monitor and its GUI APIs.

TO MOVE into ``couav/transport/keys.py`` (requested from the transport owner):
until then this module is the one place that spells them. ``monitor`` is a
reserved word of the key scheme, so none of these can collide with a UAV's keys.

- ``couav/monitor/plan``: the plan the page draws (JSON :class:`PlanView`), put by
  an application or ``couav demo``.
- ``couav/monitor/gui/<app>/spec``: an application's panels and map overlays (JSON,
  see ``gui_spec.py``); put on every change and answered as a queryable, so a
  monitor that starts later fetches it.
- ``couav/monitor/gui/<app>/event``: queryable of the application; the monitor
  sends each operator action (click, change) as a query and shows the reply.
- ``couav/monitor/gui/<app>/alive``: the application's liveliness token; when it
  goes, its panels go.
"""

from __future__ import annotations

from couav.transport.keys import validate_task_id

PREFIX = "couav/monitor"


def validate_app(app: object) -> str:
    """Application names follow the id rules (lower-case, no wildcards or slashes)."""
    return validate_task_id(app)


def plan() -> str:
    return f"{PREFIX}/plan"


def gui_spec(app: str) -> str:
    return f"{PREFIX}/gui/{validate_app(app)}/spec"


def gui_event(app: str) -> str:
    return f"{PREFIX}/gui/{validate_app(app)}/event"


def gui_alive(app: str) -> str:
    return f"{PREFIX}/gui/{validate_app(app)}/alive"


def all_gui_specs() -> str:
    return f"{PREFIX}/gui/*/spec"


def all_gui_alive() -> str:
    return f"{PREFIX}/gui/*/alive"


def parse_app(key: str) -> str:
    """The application name in a ``couav/monitor/gui/<app>/...`` key (validated)."""
    parts = str(key).split("/")
    if len(parts) != 5 or "/".join(parts[:3]) != f"{PREFIX}/gui":
        from couav.errors import ValidationError

        raise ValidationError(f"key {key!r} is not a couav GUI key", path="key")
    return validate_app(parts[3])


def all_sync() -> str:
    """``couav/sync/*/*/*``: every step arrival of every task (the monitor watches them all).

    TO MOVE into ``couav/transport/keys.py`` next to ``sync_task``.
    """
    return "couav/sync/*/*/*"
