"""Whose card is whose: each application's panels come from the Zenoh session that owns it.

An application declares the liveliness token ``couav/monitor/gui/<app>/alive/<zid>`` naming its
own session. The first live token of a name owns the card; a second session declaring the same
name is logged and ignored while the owner lives. The monitor never takes panels from a put
(any process may put on any key, with any ``seq``): a put, a token appearing, and a timer every
:data:`REPAIR_S` seconds only make it *ask* the card's session for its spec, and it keeps the
answer whose replier (set by Zenoh, not by the replier's code) is the owner. Operator events
go to the owner's answer only. So an application started after the monitor appears, a lost
first publication is repaired, and no other process can replace or answer for a card.

This answers processes that play by Zenoh's rules; a deployment that must keep out hostile
code on the bus uses Zenoh's authentication and access control (``docs/deployment.md``).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable

from couav.errors import CouavError, ValidationError
from couav.monitor.gui_spec import parse_spec
from couav.monitor.state import MonitorState
from couav.transport import Bus, keys
from couav.transport.schemas import GuiEvent, GuiReply, GuiSpec, MonitorHello

log = logging.getLogger("couav.monitor.gui_cards")

REPAIR_S = 5.0  # every live card is asked again this often: a lost publication heals
SOON_S = (0.5, 1.5, 3.0)  # and sooner after it appears, while the application builds its panels
ASK_TIMEOUT_S = 1.0


class AppCards:
    """The monitor's side of the GUI APIs: card ownership, fetching specs, routing events."""

    def __init__(self, bus: Bus, state: MonitorState, to_local: Callable[[dict], dict]) -> None:
        self.bus, self.state, self.to_local = bus, state, to_local
        self._lock = threading.Lock()
        self._claims: dict[str, list[str]] = {}  # app -> session ids, the owner first
        self._seq: dict[str, int] = {}  # app -> seq shown
        self._warned: set[tuple[str, str]] = set()
        self._asks: queue.Queue[str | None] = queue.Queue()
        self._soon: list[tuple[float, str]] = []  # (monotonic time, app): asks due then
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="monitor-gui-cards", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._asks.put(None)
        if self._thread is not None:
            self._thread.join(3)

    def owner(self, app: str) -> str | None:
        with self._lock:
            claims = self._claims.get(app)
            return claims[0] if claims else None

    # ---- bus callbacks (Zenoh threads: hand over, never block) ------------------------------
    def on_alive(self, key: str, alive: bool) -> None:
        try:
            app, zid = keys.parse_gui_alive(key)
        except ValidationError:
            return
        with self._lock:
            claims = self._claims.setdefault(app, [])
            was_owner = claims[0] if claims else None
            if alive and zid not in claims:
                claims.append(zid)
            elif not alive and zid in claims:
                claims.remove(zid)
            owner = claims[0] if claims else None
            if owner != was_owner:
                self._seq.pop(app, None)
        if alive and owner != zid:
            self.state.log(
                app,
                "warning",
                "gui",
                f"another session ({zid[:8]}) also declares application {app}: ignored while "
                f"the owner ({owner[:8] if owner else '?'}) lives",
            )
        if owner != was_owner:
            if was_owner is not None:
                self.state.set_gui(app, None)
                self.state.log(
                    app, "info", "gui", f"application {app} went away; its panels are removed"
                )
            if owner is not None:
                self._asks.put(app)
                now = time.monotonic()
                with self._lock:
                    self._soon += [(now + dt, app) for dt in SOON_S]

    def changed(self, app: str) -> None:
        """A spec was put for ``app``: ask its owner (whoever put it)."""
        if self.owner(app) is not None:
            self._asks.put(app)

    # ---- asking -----------------------------------------------------------------------------
    def _run(self) -> None:
        repair_at = time.monotonic() + REPAIR_S
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                due = {a for t, a in self._soon if t <= now}
                self._soon = [(t, a) for t, a in self._soon if t > now]
                wake = min([t for t, _ in self._soon] + [repair_at])
            wanted: set[str | None] = set(due)
            if now >= repair_at:
                repair_at = now + REPAIR_S
                with self._lock:
                    wanted |= {a for a, c in self._claims.items() if c}
            if not wanted:
                try:
                    wanted = {self._asks.get(timeout=max(wake - now, 0.01))}
                except queue.Empty:
                    continue
                while True:  # a burst of changes is one question per application
                    try:
                        wanted.add(self._asks.get_nowait())
                    except queue.Empty:
                        break
            for app in sorted(a for a in wanted if a is not None):
                if self._stop.is_set():
                    return
                try:
                    self.fetch(app)
                except CouavError as e:
                    log.debug("asking %s for its panels: %s", app, e)

    def fetch(self, app: str) -> bool:
        """Ask ``app``'s owner for its spec and show it; True if shown (blocking)."""
        owner = self.owner(app)
        if owner is None:
            return False
        replies = self.bus.query_sync(
            keys.gui_spec(app), MonitorHello(), GuiSpec, timeout=ASK_TIMEOUT_S
        )
        mine = [r for r in replies if r.replier == owner]
        for r in replies:
            if r.replier != owner and (app, str(r.replier)) not in self._warned:
                self._warned.add((app, str(r.replier)))
                self.state.log(
                    app,
                    "warning",
                    "gui",
                    f"ignored panels for {app} from another session ({str(r.replier)[:8]})",
                )
        if not mine:
            return False
        msg = mine[-1].msg
        try:
            spec = parse_spec(
                {
                    "app": msg.app,
                    "seq": msg.seq,
                    "title": msg.title,
                    "panels": list(msg.panels),
                    "overlays": list(msg.overlays),
                },
                app,
            )
        except ValidationError as e:
            self.state.log(app, "warning", "gui", f"refused panels of {app}: {e}"[:1000])
            return False
        with self._lock:
            if (self._claims.get(app) or [None])[0] != owner:
                return False  # the owner went while we asked
            if spec["seq"] < self._seq.get(app, -1):
                return False  # an older answer arriving late
            self._seq[app] = spec["seq"]
        self.state.set_gui(app, self.to_local(spec))
        return True

    def event(self, event: GuiEvent, timeout: float) -> GuiReply:
        """Deliver an operator action to the card's owner; its callback's reply (blocking)."""
        owner = self.owner(event.app)
        if owner is None:
            raise CouavError(f"application {event.app!r} is not running")
        replies = self.bus.query_sync(keys.gui_event(event.app), event, GuiReply, timeout=timeout)
        mine = [r for r in replies if r.replier == owner]
        if not mine:
            raise CouavError(f"application {event.app!r} did not answer within {timeout:.0f} s")
        return mine[0].msg
