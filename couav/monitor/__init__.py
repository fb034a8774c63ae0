"""The ground station's monitor: a web page over the fleet, and GUI APIs for applications.

``couav monitor`` runs :func:`run_monitor`; applications add panels with
:class:`couav.monitor.gui_api.GuiApp`. See ``docs/monitor.md`` and ``docs/gui.md``.
"""

from __future__ import annotations


def __getattr__(name: str):
    # the service pulls in Zenoh, aiohttp and scipy: only when asked for
    if name in ("MonitorService", "run_monitor"):
        from couav.monitor import service

        return getattr(service, name)
    raise AttributeError(f"module 'couav.monitor' has no attribute {name!r}")
