"""The monitor's ears and mouth on the bus: subscriptions into the view model, commands out.

The monitor must know *which* UAV sent garbage: the :class:`~couav.transport.Bus`
hands every rejected payload to ``on_reject`` with its key, the UAV id comes from
that key, and the UAV is marked instead of the payload vanishing. A message whose
``id`` disagrees with its key is garbage too (one UAV cannot speak for another).

Callbacks run on Zenoh's threads; each only hands over to
:class:`~couav.monitor.state.MonitorState`, which takes its own lock. The Bus
logs and counts a callback that raises; the subscription goes on.
"""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import msgspec

from couav.errors import CouavError, DecodeError, ValidationError
from couav.monitor.gui_cards import AppCards
from couav.monitor.plan_view import PlanView
from couav.monitor.state import MonitorState
from couav.transport import Bus, actions, keys
from couav.transport.replay import SendSequence, sender_name
from couav.transport.schemas import (
    Ack,
    Command,
    Event,
    GsHeartbeat,
    GuiEvent,
    GuiReply,
    GuiSpec,
    MonitorHello,
    MonitorPlan,
    Ping,
    Pong,
    Status,
    SyncArrival,
    TaskAssignment,
    TimelineLag,
)

log = logging.getLogger("couav.monitor.feed")

GUI_EVENT_TIMEOUT_S = 30.0  # an application's callback may plan; the operator sees it waiting
HEARTBEAT_PERIOD_S = 1.0
PING_PERIOD_S = 2.0
PING_TIMEOUT_S = 0.5
PING_WORKERS = 32  # a round of pings in one timeout up to this many UAVs


class MonitorFeed:
    """Subscribes a :class:`MonitorState` to the fleet and sends the operator's commands."""

    def __init__(self, bus: Bus, state: MonitorState, sender: str = "monitor") -> None:
        self.bus, self.state = bus, state
        self.sender = sender_name(
            f"{sender}-{os.getpid()}"
        )  # unique per monitor (commands' replay guard)
        self._seq = itertools.count(1)
        self._cmd_seq = (
            SendSequence()
        )  # replay protection: increasing, and above a restarted monitor's
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._heartbeat: threading.Thread | None = None
        self._pinger: threading.Thread | None = None
        self._task_watched: set[str] = set()
        self.apps = AppCards(bus, state, self._to_local)

    # ------------------------------------------------------------------ set-up
    def start(self, heartbeat: bool = True) -> MonitorFeed:
        b = self.bus
        b.subscribe(keys.all_status(), Status, self._on_status, on_reject=self._on_reject("status"))
        b.subscribe(keys.all_events(), Event, self._on_event, on_reject=self._on_reject("event"))
        b.subscribe(keys.all_acks(), Ack, self._on_ack, on_reject=self._on_reject("ack"))
        b.subscribe(keys.all_sync(), SyncArrival, self._on_sync)
        b.subscribe(keys.all_timelines(), TimelineLag, self._on_timeline)
        b.subscribe(keys.monitor_plan(), MonitorPlan, self._on_plan, on_reject=self._on_bad_plan)
        self.apps.start()
        b.subscribe(keys.all_gui_specs(), GuiSpec, self._on_gui_spec, on_reject=self._on_bad_spec)
        b.watch_liveliness(keys.all_alive(), self._on_alive)
        # every application that appears (or was there before the monitor) is asked for its panels
        b.watch_liveliness(keys.all_gui_alive(), self.apps.on_alive)
        b.declare_liveliness(keys.gs_alive())
        # a plan published before the monitor started: ask for it
        for reply in b.query_sync(keys.monitor_plan(), MonitorHello(), MonitorPlan, timeout=0.5):
            self._on_plan(reply.key, reply.msg)
        if heartbeat:
            self._heartbeat = threading.Thread(
                target=self._beat, name="monitor-heartbeat", daemon=True
            )
            self._heartbeat.start()
            self._pinger = threading.Thread(
                target=self._ping_loop, name="monitor-ping", daemon=True
            )
            self._pinger.start()
        return self

    def _ping_loop(self) -> None:
        """The ground link's round trip to every live UAV (the agents answer ``ping`` queries),
        all of a round at once: twenty UAVs that do not answer cost one timeout, not twenty, so
        each is still pinged every period."""
        seq = itertools.count(1)
        with ThreadPoolExecutor(PING_WORKERS, thread_name_prefix="monitor-ping") as pool:
            while not self._stop.wait(PING_PERIOD_S):
                ids = [u.id for u in list(self.state.uavs.values()) if u.alive]
                for _ in pool.map(lambda u: self._ping(u, next(seq)), ids):
                    pass

    def _ping(self, uav_id: str, seq: int) -> None:
        if self._stop.is_set():
            return
        t0 = time.monotonic()
        try:
            replies = self.bus.query_sync(
                keys.ping(uav_id), Ping(t=time.time(), seq=seq), Pong, timeout=PING_TIMEOUT_S
            )
        except CouavError:
            replies = []
        ok = any(r.msg.seq == seq and r.msg.id == uav_id for r in replies)
        self.state.on_ping(uav_id, (time.monotonic() - t0) * 1000.0 if ok else None)

    def close(self) -> None:
        self._stop.set()
        self.apps.close()
        for t in (self._heartbeat, self._pinger):
            if t is not None:
                t.join(3)

    def _beat(self) -> None:
        """The ground station's heartbeat: agents judge their link to the ground by it."""
        seq = 0
        while not self._stop.wait(HEARTBEAT_PERIOD_S if seq else 0):
            seq += 1
            try:
                self.bus.put(
                    keys.gs_heartbeat(), GsHeartbeat(t=time.time(), seq=seq, sender=self.sender)
                )
            except CouavError as e:
                log.debug("heartbeat: %s", e)

    # ------------------------------------------------------------------ fleet in
    def _on_reject(self, kind: str):
        def on_reject(key: str, payload: bytes, err: DecodeError) -> None:
            try:
                uav_id = keys.parse_uav_id(key, kind)
            except ValidationError:
                return  # not a couav key shape: nothing to attribute it to
            self.state.on_garbage(uav_id, key, str(err))

        return on_reject

    def _own(self, key: str, kind: str, msg: object) -> bool:
        """Does ``msg`` come from the UAV whose key it is on? If not, it is garbage from that
        UAV."""
        try:
            uav_id = keys.parse_uav_id(key, kind)
        except ValidationError:
            return False
        claimed = getattr(msg, "id", None)
        if claimed is not None and claimed != uav_id:
            self.state.on_garbage(uav_id, key, f"{kind} claims id {claimed!r} on {uav_id}'s key")
            return False
        return True

    def _on_status(self, key: str, msg: Status) -> None:
        if self._own(key, "status", msg):
            self._watch_tasks(msg.id)
            self.state.on_status(msg)

    def _watch_tasks(self, uav_id: str) -> None:
        """Each UAV's task assignments (members, steps) from the first time it is heard of."""
        with self._lock:
            if uav_id in self._task_watched:
                return
            self._task_watched.add(uav_id)
        self.bus.subscribe(keys.task(uav_id), TaskAssignment, self._on_task)

    def _on_task(self, key: str, msg: TaskAssignment) -> None:
        if keys.parse_uav_id(key, "task") != msg.uav_id:
            self.state.on_garbage(msg.uav_id, key, "task assignment for another UAV on this key")
            return
        # every step ends with an arrival (the last one too, when the fleet has landed)
        steps = len({a.step for a in msg.actions})
        self.state.set_task(msg.task_id, set(msg.members), steps)

    def _on_event(self, key: str, msg: Event) -> None:
        if self._own(key, "event", msg):
            self.state.on_event(msg)

    def _on_ack(self, key: str, msg: Ack) -> None:
        if self._own(key, "ack", msg):
            if msg.id is None:
                msg = msgspec.structs.replace(msg, id=keys.parse_uav_id(key, "ack"))
            self.state.on_ack(msg)

    def _on_timeline(self, key: str, msg: TimelineLag) -> None:
        if self._own(key, "timeline", msg):
            self.state.on_timeline(msg)

    def _on_sync(self, key: str, msg: SyncArrival) -> None:
        try:
            task, step, uav_id = keys.parse_sync(key)
        except ValidationError:
            return
        if (msg.task_id, msg.step, msg.id) != (task, step, uav_id):
            log.warning("sync arrival on %s disagrees with its key", key)
            return
        self.state.on_sync(task, step, uav_id)

    def _on_alive(self, key: str, alive: bool) -> None:
        try:
            uav_id = keys.parse_uav_id(key, "alive")
        except ValidationError:
            return
        if alive:
            self._watch_tasks(uav_id)
        self.state.on_alive(uav_id, alive)

    # ------------------------------------------------------------------ plan and GUI apps in
    def _on_plan(self, key: str, msg: MonitorPlan) -> None:
        try:
            plan = PlanView.from_json(msg.plan)
        except ValidationError as e:
            self.state.log("monitor", "warning", "plan", f"refused a plan: {e}"[:1000])
            return
        self.state.set_plan(plan, started=msg.started)
        self.state.log(
            "monitor",
            "info",
            "plan",
            f"plan {plan.name!r}: {len(plan.routes)} routes, {len(plan.targets)} targets",
        )

    def _on_bad_plan(self, key: str, payload: bytes, err: DecodeError) -> None:
        self.state.log("monitor", "warning", "plan", f"refused a plan: {err}"[:1000])

    def _on_bad_spec(self, key: str, payload: bytes, err: DecodeError) -> None:
        self._on_gui_spec(key, None)  # whoever sent it: what counts is what the owner answers

    def _on_gui_spec(self, key: str, msg: GuiSpec | None) -> None:
        """A spec put on the bus says only that the application changed: anyone can put on that
        key, so the panels themselves are asked from the session that owns the card."""
        try:
            self.apps.changed(keys.parse_app(key))
        except ValidationError:
            return

    def _to_local(self, spec: dict) -> dict:
        """Overlays given in lat/lon are drawn in the monitor's local frame."""
        frame = self.state.frame
        for o in spec["overlays"]:
            if o["geo"] and frame is not None:
                pts = []
                for lat, lon in o["points"]:
                    e, n, _ = frame.to_enu(lat, lon, frame.origin.alt)
                    pts.append([round(float(e), 2), round(float(n), 2)])
                o["points"], o["geo"] = pts, False
        return spec

    # ------------------------------------------------------------------ out
    def send_command(self, uav_id: str, action: actions.Action, high: bool = False) -> str:
        """Publish one Command of a checked ``action`` (:func:`couav.monitor.controls.outgoing`);
        returns its ``cmd_id`` (the ack comes back through the state)."""
        cmd_id = f"{self.sender}.{next(self._seq)}"
        kind = action.kind
        msg = Command(
            cmd_id=cmd_id,
            action=action,
            priority="high" if high else "normal",
            seq=self._cmd_seq.next(),
            t=time.time(),
            sender=self.sender,
        )
        self.bus.put(keys.cmd(uav_id), msg)
        self.state.log(uav_id, "info", "command", f"sent {kind} ({cmd_id})")
        return cmd_id

    def gui_event(self, event: GuiEvent, timeout: float = GUI_EVENT_TIMEOUT_S) -> GuiReply:
        """Deliver an operator action to its application; the callback's reply (blocking)."""
        return self.apps.event(event, timeout)
