"""GUI APIs: an application adds its own panels, controls and map overlays to the monitor's page.

The application runs in its own process and talks to the monitor over the bus
(keys in :mod:`couav.transport.keys`, "the monitor and its GUI APIs")::

    with GuiApp("search", title="Emergency search") as app:
        p = app.panel("setup", "Search set-up")
        p.number("uavs", "UAVs", value=4, min=1, max=20, step=1)
        p.select("planner", "Planner", ["best", "psa"])

        @p.button("plan", "Plan", style="primary")
        def plan(values):                   # runs in the application when the operator clicks
            app.points("targets", make_targets(int(values["uavs"])))
            return "planned"                # shown to the operator

        app.wait()                          # until Ctrl-C (or use your own loop)

Every change (a new widget, :meth:`GuiApp.update`, an overlay) re-publishes the
application's whole spec with a higher ``seq``; the monitor validates it and
redraws. A callback receives the values of every input of the application, as
the operator sees them, already checked against their widgets (numbers are
floats within their bounds, selects one of their options). Its return value
(a string, or None) is shown to the operator; an exception is shown as an error.
Callbacks run on a Zenoh thread and should finish within a few seconds
(the monitor waits 30 s); longer work belongs in the application's own thread.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

from couav.errors import CouavError, ValidationError
from couav.monitor.gui_spec import parse_spec
from couav.monitor.plan_view import PlanView
from couav.transport import Bus, BusConfig, keys
from couav.transport.schemas import GuiEvent, GuiReply, GuiSpec, MonitorHello, MonitorPlan

log = logging.getLogger("couav.monitor.gui_api")

Values = dict[str, Any]
Callback = Callable[[Values], "str | None"]


class Panel:
    """A titled box of widgets on the page. Made by :meth:`GuiApp.panel`."""

    def __init__(self, app: GuiApp, panel_id: str, title: str) -> None:
        self.app, self.id, self.title = app, panel_id, title
        self.widgets: list[dict] = []

    def _add(self, w: dict, callback: Callback | None) -> dict:
        with self.app._change():
            self.app._register(w["id"], callback)
            self.widgets.append(w)
        return w

    def button(
        self,
        widget_id: str,
        label: str,
        on_click: Callback | None = None,
        *,
        style: str = "normal",
        confirm: str = "",
    ) -> Callable[[Callback], Callback] | dict:
        """A button; ``confirm`` is a question the page asks before calling back.

        Use as a decorator (``@panel.button("go", "Go")``) or pass ``on_click``.
        """
        w = {"type": "button", "id": widget_id, "label": label, "style": style, "confirm": confirm}
        if on_click is not None:
            return self._add(w, on_click)

        def decorate(fn: Callback) -> Callback:
            self._add(w, fn)
            return fn

        return decorate

    def text(
        self,
        widget_id: str,
        label: str,
        value: str = "",
        *,
        placeholder: str = "",
        on_change: Callback | None = None,
    ) -> dict:
        return self._add(
            {
                "type": "text",
                "id": widget_id,
                "label": label,
                "value": value,
                "placeholder": placeholder,
            },
            on_change,
        )

    def number(
        self,
        widget_id: str,
        label: str,
        value: float = 0.0,
        *,
        min: float | None = None,
        max: float | None = None,
        step: float | None = None,
        on_change: Callback | None = None,
    ) -> dict:
        return self._add(
            {
                "type": "number",
                "id": widget_id,
                "label": label,
                "value": value,
                "min": min,
                "max": max,
                "step": step,
            },
            on_change,
        )

    def select(
        self,
        widget_id: str,
        label: str,
        options: Sequence[str],
        value: str | None = None,
        *,
        on_change: Callback | None = None,
    ) -> dict:
        opts = list(options)
        return self._add(
            {
                "type": "select",
                "id": widget_id,
                "label": label,
                "options": opts,
                "value": value if value is not None else (opts[0] if opts else ""),
            },
            on_change,
        )

    def label(self, widget_id: str, text: str, *, level: str = "info") -> dict:
        """A text panel (``level``: info, ok, warning, critical); change it with
        :meth:`GuiApp.update`."""
        return self._add(
            {"type": "label", "id": widget_id, "label": "", "text": text, "level": level}, None
        )

    def table(
        self,
        widget_id: str,
        columns: Sequence[str],
        rows: Iterable[Sequence[Any]] = (),
        *,
        label: str = "",
    ) -> dict:
        return self._add(
            {
                "type": "table",
                "id": widget_id,
                "label": label,
                "columns": list(columns),
                "rows": [list(r) for r in rows],
            },
            None,
        )

    def plot(
        self,
        widget_id: str,
        series: Sequence[dict] = (),
        *,
        label: str = "",
        xlabel: str = "",
        ylabel: str = "",
    ) -> dict:
        """A line plot; each series is ``{"name", "x": [...], "y": [...], "color": "#rrggbb"}``."""
        return self._add(
            {
                "type": "plot",
                "id": widget_id,
                "label": label,
                "xlabel": xlabel,
                "ylabel": ylabel,
                "series": [dict(s) for s in series],
            },
            None,
        )


class GuiApp:
    """One application's presence on the monitor's page: its panels, overlays and callbacks."""

    def __init__(
        self,
        name: str,
        title: str = "",
        *,
        bus: Bus | None = None,
        bus_config: BusConfig | None = None,
    ) -> None:
        self.name = keys.validate_app(name)
        self.title = title or name
        self._own_bus = bus is None
        self.bus = bus if bus is not None else Bus(bus_config)
        self.panels: list[Panel] = []
        self.overlays: dict[str, dict] = {}
        self.values: Values = {}  # the latest input values the operator sent
        self._callbacks: dict[str, Callback] = {}
        self._lock = threading.RLock()
        self._seq = 0
        self._batch = 0
        self._plan: MonitorPlan | None = None
        self._closed = False
        self._handles: list[Any] = []
        try:
            self._handles += [
                self.bus.queryable(
                    keys.gui_event(self.name), GuiEvent, self._on_event, handler_timeout=35.0
                ),
                self.bus.queryable(
                    keys.gui_spec(self.name), MonitorHello, lambda k, m: self._spec()
                ),
                # the token names this session: the monitor takes the card from it alone
                self.bus.declare_liveliness(keys.gui_alive(self.name, self.bus.zid)),
            ]
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------ building
    def panel(self, panel_id: str, title: str = "") -> Panel:
        p = Panel(self, panel_id, title or panel_id)
        with self._change():
            self.panels.append(p)
        return p

    def _register(self, widget_id: str, callback: Callback | None) -> None:
        with self._lock:
            for p in self.panels:
                if any(w["id"] == widget_id for w in p.widgets):
                    raise ValidationError(f"widget id {widget_id!r} is used twice", path=widget_id)
            if callback is not None:
                self._callbacks[widget_id] = callback

    def batch(self) -> contextlib.AbstractContextManager[None]:
        """``with app.batch(): ...``: many changes, one publication; a refused one undoes all."""
        return self._change()

    @contextlib.contextmanager
    def _change(self) -> Iterator[None]:
        """One change of the spec, whole or not at all: checked as the monitor will check it,
        and on any problem the application's panels and overlays are what they were before
        (so the next valid change still goes through). Nested changes publish once."""
        with self._lock:
            outer = self._batch == 0
            saved = self._snapshot() if outer else None
            self._batch += 1
        try:
            yield
        except BaseException:
            with self._lock:
                self._batch -= 1
                if saved is not None:
                    self._restore(saved)
            raise
        with self._lock:
            self._batch -= 1
            if not outer or self._closed:
                return
            try:
                spec = self._checked_spec()
            except BaseException:
                self._restore(saved)
                raise
        self.bus.put(keys.gui_spec(self.name), spec)

    def _snapshot(self) -> tuple:
        return (
            [(p, copy.deepcopy(p.widgets)) for p in self.panels],
            copy.deepcopy(self.overlays),
            dict(self._callbacks),
            self.title,
        )

    def _restore(self, saved: tuple) -> None:
        panels, overlays, callbacks, title = saved
        for p, widgets in panels:
            p.widgets = widgets
        self.panels = [p for p, _ in panels]
        self.overlays, self._callbacks, self.title = overlays, callbacks, title

    def update(self, widget_id: str, **fields: Any) -> None:
        """Change a widget (``text=`` of a label, ``rows=`` of a table, ``series=`` of a plot,
        ``value=``...)."""
        with self._change():
            for p in self.panels:
                for w in p.widgets:
                    if w["id"] == widget_id:
                        w.update(fields)
                        break
                else:
                    continue
                break
            else:
                raise ValidationError(f"no widget {widget_id!r}", path=widget_id)

    # ------------------------------------------------------------------ map overlays
    def points(
        self,
        overlay_id: str,
        points: Iterable[Sequence[float]],
        *,
        color: str = "#ffd166",
        label: str = "",
        geo: bool = False,
    ) -> None:
        """Markers at ``[east, north]`` metres (``geo=True``: ``[lat, lon]`` degrees)."""
        self._overlay("points", overlay_id, points, color, label, geo)

    def line(
        self,
        overlay_id: str,
        points: Iterable[Sequence[float]],
        *,
        color: str = "#4cc9f0",
        label: str = "",
        geo: bool = False,
    ) -> None:
        self._overlay("line", overlay_id, points, color, label, geo)

    def polygon(
        self,
        overlay_id: str,
        points: Iterable[Sequence[float]],
        *,
        color: str = "#f72585",
        label: str = "",
        geo: bool = False,
    ) -> None:
        self._overlay("polygon", overlay_id, points, color, label, geo)

    def remove_overlay(self, overlay_id: str) -> None:
        with self._change():
            self.overlays.pop(overlay_id, None)

    def _overlay(
        self,
        kind: str,
        overlay_id: str,
        points: Iterable[Sequence[float]],
        color: str,
        label: str,
        geo: bool,
    ) -> None:
        try:
            pts = [[float(p[0]), float(p[1])] for p in points]
        except (TypeError, ValueError, IndexError) as e:
            raise ValidationError(
                f"points must be pairs of numbers: {e}", path=overlay_id
            ) from None
        with self._change():
            self.overlays[overlay_id] = {
                "type": kind,
                "id": overlay_id,
                "points": pts,
                "color": color,
                "label": label,
                "geo": geo,
            }

    def show_plan(self, plan: PlanView, started: bool = False) -> None:
        """Draw a plan with the monitor's own plan layer (routes, targets visited or not,
        geofence)."""
        msg = MonitorPlan(plan=plan.to_json(), started=started, t=time.time())
        with self._lock:
            first = self._plan is None
            self._plan = msg
        if first:
            self._handles.append(
                self.bus.queryable(keys.monitor_plan(), MonitorHello, lambda k, m: self._plan)
            )
        self.bus.put(keys.monitor_plan(), msg)

    # ------------------------------------------------------------------ publication
    def _spec(self, seq: int | None = None) -> GuiSpec:
        with self._lock:
            panels = [
                {"id": p.id, "title": p.title, "widgets": [dict(w) for w in p.widgets]}
                for p in self.panels
            ]
            return GuiSpec(
                app=self.name,
                seq=self._seq if seq is None else seq,
                title=self.title,
                panels=tuple(panels),
                overlays=tuple(dict(o) for o in self.overlays.values()),
                t=time.time(),
            )

    def _checked_spec(self) -> GuiSpec:
        """The next spec, checked with the monitor's own rules (the mistake raises here, where it
        is made, not on the page); ``seq`` moves only for a good one."""
        spec = self._spec(self._seq + 1)
        parse_spec(
            {
                "app": spec.app,
                "seq": spec.seq,
                "title": spec.title,
                "panels": list(spec.panels),
                "overlays": list(spec.overlays),
            },
            self.name,
        )
        self._seq += 1
        return spec

    def publish(self) -> None:
        """Send the whole spec (done by every change; call it after editing widgets by hand)."""
        with self._lock:
            if self._batch or self._closed:
                return
            spec = self._checked_spec()
        self.bus.put(keys.gui_spec(self.name), spec)

    # ------------------------------------------------------------------ callbacks
    def _on_event(self, key: str, ev: GuiEvent) -> GuiReply:
        with self._lock:
            self.values.update(ev.values)
            if ev.kind == "change" and ev.value is not None:
                self.values[ev.widget] = ev.value
            values = dict(self.values)
            fn = self._callbacks.get(ev.widget)
            stale = [  # inputs show what the operator set, on every page that is open
                w
                for p in self.panels
                for w in p.widgets
                if w["type"] in ("text", "number", "select")
                and w["id"] in values
                and w["value"] != values[w["id"]]
            ]
        if stale:
            try:
                with self._change():
                    for w in stale:
                        w["value"] = values[w["id"]]
            except ValidationError as e:
                log.warning("operator values not shown: %s", e)
        if fn is None:
            return GuiReply(ok=True, message="", t=time.time())
        try:
            result = fn(values)
        except CouavError as e:
            return GuiReply(ok=False, message=str(e)[:2000], t=time.time())
        except Exception as e:
            log.exception("callback of %s failed", ev.widget)
            return GuiReply(ok=False, message=f"{type(e).__name__}: {e}"[:2000], t=time.time())
        return GuiReply(
            ok=True, message=str(result)[:2000] if result is not None else "", t=time.time()
        )

    # ------------------------------------------------------------------ lifecycle
    def wait(self, timeout: float | None = None) -> None:
        """Block until SIGINT/SIGTERM (or ``timeout``), serving callbacks meanwhile."""
        done = threading.Event()
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: done.set())
        done.wait(timeout)

    def close(self) -> None:
        """Remove the panels from the page (the liveliness token goes) and close an own bus."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for h in reversed(self._handles):
            h.close()
        if self._own_bus and self.bus is not None:
            self.bus.close()

    def __enter__(self) -> GuiApp:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
