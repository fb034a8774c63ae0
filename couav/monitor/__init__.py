"""The ground station's monitor: a web page over the fleet, and GUI APIs for applications.

``couav monitor`` runs :func:`run_monitor`; applications add panels with
:class:`couav.monitor.gui_api.GuiApp`. See ``docs/monitor.md`` and ``docs/gui.md``.
"""

from __future__ import annotations

from couav.monitor.service import MonitorService, run_monitor  # noqa: F401
