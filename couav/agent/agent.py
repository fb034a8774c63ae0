"""The UAV agent: the middleware between one autopilot and the rest of the fleet.

One process, one :class:`~couav.transport.bus.Bus` (Zenoh session), one
:class:`~couav.agent.autopilot.Autopilot`. The agent

- publishes :class:`Status` on ``couav/<id>/status`` at the status rate and holds
  the liveliness token ``couav/alive/<id>`` while it runs;
- takes :class:`Command`\\ s on ``couav/<id>/cmd``: first through the replay guard
  (:mod:`couav.transport.replay`: stale, from the future or a ``seq`` already used by its
  sender is refused; a retransmission — same sender, ``cmd_id`` and ``seq`` — is answered
  with the command's latest ack and not run again), then validated (:mod:`couav.agent.commands`),
  acknowledged on ``couav/<id>/ack`` (accepted, then done or failed; or rejected,
  always with the reason), run from a FIFO queue, hold/land/rtl pre-empting it;
  ``pause``/``resume`` act at once on the running task without ending it;
- takes :class:`ParamSet`\\ s on ``couav/<id>/param``, validated as a whole;
- takes :class:`TaskAssignment`\\ s on ``couav/<id>/task`` and hands them to a task
  runner (:mod:`couav.agent.task_runner`);
- answers ``ping`` and ``syncmsg`` queries (the paper's ``ping(ID)`` and
  ``sendSyncMsg``; the application's sync-message handler is a hook, echo by default);
- runs the exception monitor on every status and acts on what it finds;
- protects its own UAV from its peers' statuses (``couav/*/status``), whatever commanded it:
  collision avoidance, connectivity maintenance, the geofences in flight, divergence
  (:mod:`couav.agent.services`, configured by the deployment file's ``[services]`` table);
- records the flight (:mod:`couav.agent.recorder`).

On stop (SIGINT/SIGTERM in ``couav agent``) it leaves the UAV safe: flying and not
already landing or returning, it is told to hold; then the record and the session
are closed.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
import secrets
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from couav.agent import commands as c
from couav.agent.autopilot import Autopilot, LinkLost, Telemetry
from couav.agent.fence import Fence
from couav.agent.flight import POLL_S, TAKEOVER, Flight
from couav.agent.handlers import AgentLink, HandlerFactory, load_factory, make_handler
from couav.agent.monitor import ExceptionMonitor, Finding
from couav.agent.params import AgentParams, apply_param_set
from couav.agent.queue import NORMAL, OPERATOR, SAFETY, CommandQueue, Job, QueueRefused
from couav.agent.recorder import FlightRecorder
from couav.agent.services.config import ServicesConfig
from couav.agent.services.guard import Guard, GuardedAutopilot, Refused
from couav.agent.services.peers import PeerTable, subscribe_peers
from couav.agent.task_runner import TaskRunner
from couav.errors import CouavError, DecodeError, ValidationError, is_number
from couav.geo import GeoPoint
from couav.transport import actions as act
from couav.transport import codec, keys
from couav.transport.bus import Bus, BusConfig, Handle
from couav.transport.codec import peek
from couav.transport.replay import ReplayGuard
from couav.transport.schemas import (
    Ack,
    Command,
    Event,
    GsHeartbeat,
    ParamSet,
    Ping,
    Pong,
    Status,
    SwarmMsg,
    SyncMsg,
    SyncMsgReply,
    TaskAssignment,
)

log = logging.getLogger(__name__)

SyncMsgHandler = Callable[[SyncMsg], "dict | Awaitable[dict]"]
RECENT_CMD_IDS = (
    4096  # a cmd_id seen among the last this many is a duplicate (never executed twice)
)
PEER_WAIT_S = 3.0  # how long a starting agent looks for peers before it takes its id as free


@dataclass(frozen=True)
class AgentConfig:
    uav_id: str
    autopilot_url: str
    bus: BusConfig | None = None  # None: the local rendezvous (BusConfig.local())
    record_dir: Path | None = None
    params: AgentParams = field(default_factory=AgentParams)
    connect_timeout_s: float = 30.0
    record_source: str = "field"
    replay_window_s: float = (
        10.0  # a command sent longer ago (or ahead) than this is refused as stale
    )
    services: ServicesConfig = field(default_factory=ServicesConfig)
    handler: str | None = None  # MODULE:FACTORY of the application's handler (agent/handlers.py)

    def __post_init__(self) -> None:
        keys.validate_uav_id(self.uav_id)
        try:  # a bad window is a ValidationError here, not at the first command
            ReplayGuard(self.replay_window_s)
        except ValidationError as e:  # the guard's window_s is this config's replay_window_s
            raise ValidationError(e.problems[0].message, "replay_window_s") from None


@dataclass
class _Received:
    """A command taken past the replay guard: who sent it and the latest ack it was given."""

    sender: str
    seq: int
    state: str = ""
    reason: str = ""


def _finite(v: float) -> float | None:
    """A telemetry reading, or None where the autopilot gave none (NaN)."""
    return v if is_number(v) else None


class Agent:
    """One UAV's agent. ``await agent.run(stop)`` until ``stop`` is set."""

    def __init__(
        self,
        config: AgentConfig,
        autopilot: Autopilot | None = None,
        sync_msg_handler: SyncMsgHandler | None = None,
        *,
        bus: Bus | None = None,
        peers: PeerTable | None = None,
        handler: HandlerFactory | None = None,
    ) -> None:
        """``bus`` and ``peers``: a session and the table of every UAV's latest status, shared
        with other agents of the same process (:mod:`couav.agent.host`), which feeds the table;
        by default the agent opens its own session and feeds a table of its own."""
        self.config = config
        self._shared_bus = bus
        self._own_peers = peers is None
        self._handles: list[Handle] = []  # what this agent declared (undeclared when it stops)
        self.uav_id = config.uav_id
        self.incarnation = secrets.token_hex(8)
        self._params = config.params
        if autopilot is None:
            from couav.agent.mavsdk_autopilot import MavsdkAutopilot

            autopilot = MavsdkAutopilot(config.autopilot_url)
        self.autopilot = autopilot
        self.bus: Bus | None = None
        self._sync_msg_handler = sync_msg_handler or (lambda msg: dict(msg.info))
        # the application's handler (couav agent --handler): loaded now, so that a bad one stops
        # the agent before it starts; made once the agent is on the bus
        self._handler_factory = handler or (
            load_factory(config.handler) if config.handler is not None else None
        )
        self.handler: Any = None
        self.queue = CommandQueue(self._on_job_end)
        self._task_fence: Fence | None = None  # the running task's geofence
        self._task_comm_range: float | None = None  # ... and its communication range
        self.guard = Guard(
            self.uav_id,
            autopilot,
            config.services,
            self.fences,
            self.emit_event,
            on_hold=self._on_guard_hold,
            on_fence_action=self._on_fence_action,
            waited_for=self._waited_for,
            comm_range=self.comm_range,
            range_of_task=lambda: self._task_comm_range is not None,
            peers=peers,
        )
        self.flight = Flight(
            GuardedAutopilot(autopilot, self.guard),
            lambda: self._params,
            self._on_commanded,
            self._on_speed,
            self._next_telemetry,
            fences=self.fences,
            held_s=self.guard.held_s,
            failure=lambda: self.guard.failure,
        )
        self.monitor = ExceptionMonitor(self._params, time.monotonic())
        self.monitor.predict_fence = not config.services.geofence.enabled
        self.monitor.fences = self.fences
        self.recorder = (
            FlightRecorder(config.record_dir, self.uav_id, config.record_source)
            if config.record_dir is not None
            else None
        )
        self._peers: set[str] = set()
        self._recent_cmds: collections.OrderedDict[str, _Received] = collections.OrderedDict()
        self.replay = ReplayGuard(config.replay_window_s)
        self._task_id: str | None = None
        self._step: int | None = None
        self._monitor_seq = 0
        self._last_tel = Telemetry()
        self._target: GeoPoint | None = None  # where the UAV is commanded to now
        self._target_speed: float | None = None
        self._resume_target: tuple[GeoPoint | None, float | None] | None = (
            None  # while paused: where it goes on
        )
        self._task_runners: dict[Job, Any] = {}  # task job -> its runner (for pause/resume)
        self._last_status: Status | None = None
        self.status_count = 0
        self._immediate: set[asyncio.Future] = set()
        self._tick_waiters: list[asyncio.Future[Telemetry]] = []
        self._status_key = keys.status(self.uav_id)
        self._ticking = False  # the status loop runs (and so wakes the flight's waits)

    # ---- AgentContext (for the task runner) --------------------------------------------------
    @property
    def params(self) -> AgentParams:
        return self._params

    @property
    def home(self) -> GeoPoint | None:
        return self.autopilot.telemetry().home

    def telemetry(self) -> Telemetry:
        return self.autopilot.telemetry()

    def set_step(self, task_id: str | None, step: int | None) -> None:
        self._task_id, self._step = task_id, step
        self.guard.set_task(task_id, step)

    def fences(self) -> list[Fence]:
        """The geofences in force: the agent's parameter and the running task's."""
        return [f for f in (self._params.geofence, self._task_fence) if f is not None]

    def comm_range(self) -> float | None:
        """The fleet's communication range in force: the running task's, else the agent's."""
        return self._task_comm_range or self._params.comm_range_m

    def action_from_task(self, action: Any, index: int) -> act.Action:
        return c.action_from_task(action, index, self._params)

    async def perform(self, action: act.Action) -> None:
        await self.flight.perform(action)

    def alive_peers(self) -> frozenset[str]:
        return frozenset(self._peers)

    def fly_trajectories_with(self, sync: Any) -> dict | None:
        self.flight.timeline_sync = sync
        return self.flight.last_trajectory

    def expect(self, action: act.Action | None) -> None:
        self.flight.expect(action)

    async def ready(self, action: act.Action) -> None:
        await self.flight.ready(action)

    def emit_event(self, kind: str, severity: str, message: str, **data: Any) -> None:
        t = time.time()
        data = codec.plain(data, otherwise=str)  # msgpack-able, finite (NaN: null)
        level = {"info": logging.INFO, "warning": logging.WARNING}.get(severity, logging.ERROR)
        log.log(level, "%s [%s] %s: %s", self.uav_id, severity, kind, message)
        if self.recorder is not None:
            tel = self._last_tel
            self.recorder.event(
                {
                    "t": t,
                    "vt": tel.vehicle_time_s,
                    "severity": severity,
                    "kind": kind,
                    "message": message,
                    "data": data,
                }
            )
        if self.bus is not None and not self.bus.closed:
            try:
                self.bus.put(
                    keys.event(self.uav_id),
                    Event(
                        id=self.uav_id,
                        t=t,
                        severity=severity,
                        kind=kind,
                        message=message[:1024],
                        data=data,
                    ),
                )
            except (CouavError, ValueError) as e:
                log.error("event %s not published: %s", kind, e)

    # ---- lifecycle -------------------------------------------------------------------------
    async def run(
        self, stop: asyncio.Event, on_ready: Callable[[Agent], None] | None = None
    ) -> None:
        loop = asyncio.get_running_loop()
        self.bus = self._shared_bus if self._shared_bus is not None else Bus(self.config.bus)
        tasks: list[asyncio.Task] = []
        try:
            if self._shared_bus is None:  # a host checks the ids of all its agents at once
                await refuse_taken_ids(self.bus, [self.uav_id])
            self.autopilot.use_rate(self._params.status_rate_hz)
            await self.autopilot.connect(self.config.connect_timeout_s)
            self._declare(loop)
            if self._handler_factory is not None:
                link = AgentLink(
                    self.uav_id, self.autopilot.telemetry, self.bus.put, self.emit_event
                )
                self.handler = make_handler(self._handler_factory, link)
            tasks = [
                asyncio.create_task(self.queue.run(), name="queue"),
                asyncio.create_task(self._status_loop(), name="status"),
                asyncio.create_task(self._watch_link(), name="link"),
            ]
            if self._params.geofence is not None:  # from --params
                self._spawn(self._upload_fence())
            if on_ready is not None:
                on_ready(self)
            stopper = asyncio.create_task(stop.wait())
            done, _ = await asyncio.wait([stopper, *tasks], return_when=asyncio.FIRST_COMPLETED)
            stopper.cancel()
            for t in done:
                if t is not stopper and t.exception() is not None:
                    raise t.exception()
        finally:
            await self._shutdown(tasks)

    def _declare(self, loop: asyncio.AbstractEventLoop) -> None:
        bus, uid = self.bus, self.uav_id
        self._handles += [
            bus.subscribe(
                keys.cmd(uid), Command, self._on_command, loop=loop, on_reject=self._on_bad_command
            ),
            bus.subscribe(
                keys.param(uid), ParamSet, self._on_param, loop=loop, on_reject=self._on_bad_param
            ),
            bus.subscribe(
                keys.task(uid),
                TaskAssignment,
                self._on_task,
                loop=loop,
                on_reject=self._on_bad_task,
            ),
            # on Zenoh's thread: a heartbeat only stamps the time, it need not wake the loop
            bus.subscribe(keys.gs_heartbeat(), GsHeartbeat, self._on_heartbeat),
            bus.watch_liveliness(keys.all_alive(), self._on_alive, loop=loop),
            bus.queryable(keys.ping(uid), Ping, self._on_ping),
            bus.queryable(keys.sync_msg(uid), SyncMsg, self._on_sync_msg, loop=loop),
            bus.subscribe(keys.all_msg(), SwarmMsg, self._on_swarm_msg, loop=loop),
            bus.subscribe(keys.msg(uid), SwarmMsg, self._on_swarm_msg, loop=loop),
            bus.declare_liveliness(keys.alive(uid)),
        ]
        if self._own_peers:
            # statuses go straight into the services' table on Zenoh's thread: no loop wake-up
            # per status (a host feeds the table it shares, once for all its agents)
            self._handles.append(subscribe_peers(bus, self.guard.peers))

    async def _shutdown(self, tasks: list[asyncio.Task]) -> None:
        self.queue.close("the agent is stopping")  # every queued command gets its final ack
        await asyncio.sleep(0)  # let the queue report the running job
        tasks = tasks + list(self._immediate)
        for t in tasks:
            t.cancel()
        for t in tasks:
            try:
                await t
            except (asyncio.CancelledError, Exception):
                pass
        tel = self.autopilot.telemetry()
        # HOLD is not enough to skip: PX4 flies a go-to (reposition) in HOLD mode too.
        if tel.connected and tel.in_air and tel.activity not in ("land", "rtl"):
            try:
                await asyncio.wait_for(self.autopilot.hold(), 5.0)
                self.emit_event(
                    "agent_stopping",
                    "warning",
                    "agent stopping: UAV told to hold",
                    **self._where(tel),
                )
            except (TimeoutError, CouavError) as e:
                self.emit_event("agent_stopping", "critical", f"agent stopping: hold failed ({e})")
        elif tel.in_air:
            self.emit_event("agent_stopping", "warning", f"agent stopping: UAV left in {tel.mode}")
        else:  # said always, so that the token going next reads as an orderly stop, not a loss
            self.emit_event("agent_stopping", "info", "agent stopping in order: UAV on the ground")
        await self.guard.close()
        if self.recorder is not None:
            self.recorder.close()
        if self._shared_bus is None:
            self.bus.close()
        else:  # the session goes on for the other agents: take back what this one declared
            for h in reversed(self._handles):  # the liveliness token first
                h.close()
        self._handles.clear()
        await self.autopilot.close()

    # ---- status and monitor ----------------------------------------------------------------
    async def _status_loop(self) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        failures = 0
        self._ticking = True
        try:
            while True:
                try:
                    self._tick()
                    failures = 0
                except (CouavError, ValueError) as e:  # one bad snapshot must not stop the status
                    failures += 1
                    if failures in (1, 10, 100) or failures % 1000 == 0:
                        log.error(
                            "%s: status tick failed (%d in a row): %s", self.uav_id, failures, e
                        )
                self._wake_waiters()
                next_t += 1.0 / self._params.status_rate_hz
                delay = next_t - loop.time()
                if delay < -0.5:
                    next_t, delay = loop.time(), 0.0
                await asyncio.sleep(max(delay, 0.0))
        finally:
            self._ticking = False
            self._wake_waiters()

    def _wake_waiters(self) -> None:
        waiters, self._tick_waiters = self._tick_waiters, []
        for w in waiters:
            if not w.done():
                w.set_result(self._last_tel)

    def _tick(self) -> None:
        tel = self.autopilot.telemetry()
        now = time.monotonic()
        self.monitor.note_peers(len(self._peers), now)
        for f in self.monitor.check(tel, now, self._target):
            self._react(f)
        self._note_takeover(self._last_tel, tel)
        self._last_tel = tel
        self.guard.tick(tel)
        status = self._status(tel, now)
        if status is not None:
            self.bus.put(self._status_key, status)
            self._last_status = status
            self.status_count += 1
        if self.recorder is not None:
            self.recorder.write(tel)

    def _note_takeover(self, before: Telemetry, tel: Telemetry) -> None:
        """An autopilot that starts returning or landing by itself (its battery, fence or link
        failsafe) is reported, with what it said; the command it cut short fails (flight.py)."""
        if tel.activity not in TAKEOVER or before.activity == tel.activity:
            return
        if self.flight.returning:
            return  # it was told to (a command, a task's step, the monitor's reaction)
        text = self.autopilot.recent_text(10.0)
        self.emit_event(
            "autopilot_takeover",
            "critical",
            f"the autopilot switched to {tel.mode} by itself" + (f": {text}" if text else ""),
            mode=tel.mode,
            activity=tel.activity,
            text=text,
        )

    def _activity(self, tel: Telemetry) -> str:
        """The autopilot's activity, with the agent's own knowledge: a go-to it is flying is a
        leg, a trajectory is offboard, not the hold mode the autopilot flies them in."""
        if tel.activity == "hold" and self.flight.leg:
            return "leg"
        if tel.activity == "hold" and self.flight.following:
            return "offboard"  # PX4 says OFFBOARD; ArduPilot follows setpoints in GUIDED
        return tel.activity

    async def _next_telemetry(self) -> Telemetry:
        """The snapshot of the next status tick (flight waits share the status loop's wake-ups)."""
        if not self._ticking:  # no status loop (an agent driven by hand, in a test): poll
            await asyncio.sleep(POLL_S)
            return self.autopilot.telemetry()
        fut = asyncio.get_running_loop().create_future()
        self._tick_waiters.append(fut)
        return await fut

    def _status(self, tel: Telemetry, now: float) -> Status | None:
        if not tel.has_position:
            return None
        cur = self.queue.current
        home = tel.home
        return Status(
            id=self.uav_id,
            t=time.time(),
            vt=max(tel.vehicle_time_s or 0.0, 0.0),
            lat=tel.lat,
            lon=tel.lon,
            alt=tel.alt,
            rel_alt=tel.rel_alt if math.isfinite(tel.rel_alt) else 0.0,
            vx=tel.vx,
            vy=tel.vy,
            vz=tel.vz,
            heading=tel.heading % 360.0,
            armed=tel.armed,
            mode=tel.mode,
            activity=self._activity(tel),
            in_air=tel.in_air,
            battery_v=_finite(tel.battery_v),
            battery_a=_finite(tel.battery_a),
            battery_pct=min(max(tel.battery_pct, 0.0), 100.0)
            if math.isfinite(tel.battery_pct)
            else None,
            gps_ok=tel.gps_ok,
            step=self._step,
            task=self._task_id,
            queue_len=len(self.queue),
            cmd_id=cur.job_id[:64] if cur is not None and cur.data == "command" else None,
            link_ok=self.monitor.link_ok(now),
            autopilot_ok=tel.connected,
            home_lat=home.lat if home else None,
            home_lon=home.lon if home else None,
            home_alt=home.alt if home else None,
            avoids=self.guard.avoids,
            held=self.guard.held,
            pace=self.guard.pace,
            **self._target_fields(),
        )

    def _target_fields(self) -> dict:
        runner = self._current_runner()
        paused = runner is not None and runner.paused
        target, speed = (
            self._resume_target
            if paused and self._resume_target
            else (self._target, self._target_speed)
        )
        out: dict = {"paused": paused}
        if target is not None and all(
            math.isfinite(v) for v in (target.lat, target.lon, target.alt)
        ):
            out.update(target_lat=target.lat, target_lon=target.lon, target_alt=target.alt)
            if speed is not None and math.isfinite(speed):
                out["target_speed"] = min(max(speed, 0.0), 100.0)
        return out

    def _on_commanded(self, target: GeoPoint | None, speed: float | None) -> None:
        self._target = target
        self._target_speed = (
            speed if speed is not None or target is None else self.flight.cruise_speed
        )
        if self.recorder is not None:
            self.recorder.command(target, speed if speed is not None else self.flight.cruise_speed)

    def _on_speed(self, speed: float) -> None:
        if self.recorder is not None:
            self.recorder.speed(speed)

    def _where(self, tel: Telemetry) -> dict:
        return {"lat": tel.lat, "lon": tel.lon, "rel_alt": tel.rel_alt} if tel.has_position else {}

    def _react(self, f: Finding) -> None:
        """Publish a finding and queue its reaction; the event says what the UAV really does."""
        if f.action is None:
            self.emit_event(f.kind, f.severity, f.message, **f.data)
            return
        if f.action == "drop":
            self.emit_event(f.kind, f.severity, f.message, **f.data)
            self.queue.drop_all(f"autopilot link lost before it was done: {f.message}")
            return
        self._monitor_seq += 1
        job_id = f"monitor-{f.kind}-{self._monitor_seq}"
        if f.action == "return_inside":
            lat, lon, rel_alt = f.target
            run = lambda: self._return_inside(lat, lon, rel_alt)  # noqa: E731
        else:
            action = {"hold": act.Hold(), "land": act.Land(), "rtl": act.Rtl()}[f.action]
            run = lambda: self.flight.perform(action)  # noqa: E731
        try:
            self.queue.submit(
                Job(
                    job_id, f.action, run, rank=f.rank, data=f.kind, epoch=self.autopilot.link_epoch
                )
            )
        except QueueRefused as e:
            what = f.action.replace("_", " ")
            self.emit_event(
                f.kind, f.severity, f"{f.condition} ({what} not taken: {e})", **f.data, taken=False
            )
            self.emit_event(
                "failsafe_refused",
                "warning",
                f"{f.kind}: its {what} is not taken: {e}",
                finding=f.kind,
                action=f.action,
            )
            return
        self.emit_event(f.kind, f.severity, f.message, **f.data)

    async def _return_inside(self, lat: float, lon: float, rel_alt: float) -> None:
        """Hold (stop the excursion), then fly back to a point inside the fence."""
        await self.flight.perform(act.Hold())
        if self.autopilot.telemetry().ground_speed >= 0.5:
            await self.flight.wait_until(
                lambda t: t.ground_speed < 0.5, 5.0, "stop before returning inside"
            )
        home = self.home
        if home is None:
            raise CouavError("no home position: cannot compute the return altitude")
        await self.flight.fly_to(
            GeoPoint(lat, lon, home.alt + rel_alt), None, "return inside the geofence"
        )

    async def _watch_link(self) -> None:
        """React to the autopilot link going or coming at once (the status loop would within a
        period)."""
        async for up in self.autopilot.link_changes():
            # the change as it happened: a loss judged and recovered at once is still a loss
            tel = self.autopilot.telemetry().with_(connected=up)
            for f in self.monitor.check(tel, time.monotonic(), self._target):
                self._react(f)

    # ---- bus callbacks (all on the event loop) ---------------------------------------------
    def _answer(self, cmd_id: str, state: str, reason: str = "") -> None:
        """Ack a received command and remember it: a retransmission is answered with the latest."""
        received = self._recent_cmds.get(cmd_id)
        if received is not None:
            received.state, received.reason = state, reason
        self._ack(cmd_id, state, reason)

    def _ack(self, cmd_id: str, state: str, reason: str = "") -> None:
        if self.bus is None or self.bus.closed:
            return
        self.bus.put(
            keys.ack(self.uav_id),
            Ack(
                cmd_id=cmd_id[:64], state=state, reason=reason[:1024], t=time.time(), id=self.uav_id
            ),
        )

    def _on_bad_command(self, key: str, payload: bytes, err: DecodeError) -> None:
        cmd_id = peek(payload, "cmd_id")
        cmd_id = cmd_id[:64] if isinstance(cmd_id, str) else ""
        self._ack(cmd_id, "rejected", f"unreadable command: {err}")

    def _on_command(self, key: str, cmd: Command) -> None:
        prior = self._recent_cmds.get(cmd.cmd_id)
        if prior is not None and (prior.sender, prior.seq) == (cmd.sender, cmd.seq) and prior.state:
            # the sender did not hear the ack and sent the same command again: tell it where the
            # command is (even past the window: it is not run again either way, and "stale" would
            # tell a sender that a command it may be waiting on was refused)
            self._ack(cmd.cmd_id, prior.state, prior.reason)
            return
        why = self.replay.admit_command(cmd)
        if why is not None:
            self._ack(cmd.cmd_id, "rejected", why)
            return
        if prior is not None:
            self._ack(
                cmd.cmd_id,
                "rejected",
                f"duplicate cmd_id {cmd.cmd_id!r}: already received, not run twice",
            )
            return
        self._recent_cmds[cmd.cmd_id] = _Received(cmd.sender, cmd.seq)
        if len(self._recent_cmds) > RECENT_CMD_IDS:
            self._recent_cmds.popitem(last=False)
        try:
            action, target = self._accept(cmd)
            if isinstance(action, (act.Pause, act.Resume)):
                self._task_control(cmd.cmd_id, action)
                return
        except (ValidationError, QueueRefused) as e:
            self._answer(cmd.cmd_id, "rejected", str(e))
            return
        except Refused as e:  # a safety service refuses it: nothing queued
            self._answer(cmd.cmd_id, "refused", str(e))
            return
        epoch = self.autopilot.link_epoch
        if isinstance(action, act.IMMEDIATE):
            self._answer(cmd.cmd_id, "accepted")
            self._spawn(self._run_immediate(cmd.cmd_id, action, epoch))
            return
        rank = OPERATOR if c.is_high_priority(cmd) else NORMAL
        job = Job(
            cmd.cmd_id,
            cmd.kind,
            lambda: self._run_command(action, epoch),
            rank=rank,
            target=target,
            epoch=epoch,
            data="command",
        )
        try:
            self.queue.submit(job)
        except QueueRefused as e:
            self._answer(cmd.cmd_id, "rejected", str(e))
            return
        self._answer(cmd.cmd_id, "accepted")

    def _accept(self, cmd: Command) -> tuple[act.Action, GeoPoint | None]:
        action = c.parse_command(cmd, self._params)
        tel = self.autopilot.telemetry()
        if not tel.connected:
            raise ValidationError("the autopilot link is down: command not accepted", "kind")
        if isinstance(action, act.MOTION) and self.monitor.battery_critical:
            raise ValidationError(
                f"battery {tel.battery_pct:.0f}% is below the critical threshold "
                f"{self._params.battery_crit_pct:g}%: no new flight",
                "kind",
            )
        high = c.is_high_priority(cmd)
        planned = None if high else self.queue.planned_end()
        start = planned if planned is not None else (tel.position if tel.has_position else None)
        target = c.check_target(action, start, tel.home, self._params, fences=self.fences())
        if not high and not self.queue.busy:  # flown now: the services judge it from here
            self.guard.admit(action.kind, target, getattr(action, "speed", None))
        return action, target

    # ---- pause / resume of the running task -------------------------------------------------
    def _current_runner(self):
        cur = self.queue.current
        return self._task_runners.get(cur) if cur is not None and cur.data == "task" else None

    def _task_control(self, cmd_id: str, action: act.Pause | act.Resume) -> None:
        """Pause or resume the running task beside the queue: the task job keeps running."""
        cur, runner = self.queue.current, self._current_runner()
        if runner is None:
            raise ValidationError(f"no task is running: nothing to {action.kind}", "kind")
        if action.task is not None and action.task != cur.job_id:
            raise ValidationError(
                f"task {action.task!r} is not the one running ({cur.job_id!r})", "action.task"
            )
        if isinstance(action, act.Resume) and action.by not in runner.pausers:
            who = ", ".join(sorted(runner.pausers)) or "no one"
            raise ValidationError(
                f"task {cur.job_id} is not paused by {action.by} (paused by: {who})", "action.by"
            )
        self._answer(cmd_id, "accepted")
        if isinstance(action, act.Pause):
            if runner.paused:
                runner.pausers.add(action.by)
                self._answer(
                    cmd_id, "done", f"already paused (by {', '.join(sorted(runner.pausers))})"
                )
                return
            self._resume_target = (self._target, self._target_speed)
        self._spawn(self._pause_or_resume(cmd_id, runner, action))

    async def _pause_or_resume(self, cmd_id: str, runner, action: act.Pause | act.Resume) -> None:
        try:
            if isinstance(action, act.Pause):
                await runner.pause(action.by)
                self._answer(cmd_id, "done", "holding; the task is paused")
            else:
                running = await runner.resume(action.by)
                if running:
                    self._resume_target = None
                self._answer(
                    cmd_id,
                    "done",
                    "the task goes on"
                    if running
                    else f"still paused by {', '.join(sorted(runner.pausers))}",
                )
        except CouavError as e:
            self._answer(cmd_id, "failed", str(e))
        except asyncio.CancelledError:
            self._answer(cmd_id, "failed", "the agent is stopping")
            raise

    async def _run_immediate(self, cmd_id: str, action: act.Action, epoch: int) -> None:
        try:
            said = await self._run_command(action, epoch)
        except CouavError as e:
            self._answer(cmd_id, "failed", str(e))
        except asyncio.CancelledError:
            self._answer(cmd_id, "failed", "the agent is stopping")
            raise
        else:
            self._answer(cmd_id, "done", said or "")

    async def _run_command(self, action: act.Action, epoch: int) -> str | None:
        if self.autopilot.link_epoch != epoch:
            raise LinkLost(
                "accepted before the autopilot link was lost; not executed on the new link"
            )
        return await self.flight.perform(action)

    # ---- what the safety services ask of the agent ----------------------------------------------
    def _on_guard_hold(self, reason: str | None) -> None:
        """A service holds the command under way (its ack: ``held``), or lets it go on."""
        cur = self.queue.current
        if cur is None or cur.data != "command":
            return
        received = self._recent_cmds.get(cur.job_id)
        if reason is not None:
            self._answer(cur.job_id, "held", reason)
        elif received is not None and received.state == "held":
            self._answer(cur.job_id, "accepted", "going on: the hold is over")

    def _on_fence_action(self, action: str) -> None:
        """The geofence service held the UAV at the fence: its fence action (land, rtl)."""
        self._react(
            Finding(
                "geofence_action",
                "warning",
                f"held at the geofence: {action}",
                {"action": action},
                action=action,
                rank=SAFETY,
            )
        )

    def _waited_for(self) -> bool:
        """Whether every other live member of the running task waits for us at our barrier."""
        runner = self._current_runner()
        barrier = getattr(runner, "barrier", None)
        if barrier is None:
            return False
        return not barrier.missing(barrier.current) and len(barrier.required()) > 1

    def _on_job_end(self, job: Job, state: str, reason: str) -> None:
        if self._task_runners.pop(job, None) is not None:
            self._resume_target = None
        if state != "done" and self.queue.current is None:
            self.guard.command_ended()
        if job.data == "command":
            self._answer(job.job_id, state, reason)
        elif job.data == "task":
            self.set_step(None, None)
            if state == "done":
                self.emit_event("task_done", "info", f"task {job.job_id} complete", task=job.job_id)
            else:
                self.emit_event(
                    "task_failed", "warning", f"task {job.job_id} ended: {reason}", task=job.job_id
                )
        elif state == "failed":
            self.emit_event(
                "emergency_action_failed",
                "critical",
                f"{job.kind} for {job.data} failed: {reason}",
                action=job.kind,
            )

    def _on_param(self, key: str, ps: ParamSet) -> None:
        try:
            new = apply_param_set(self._params, ps)
        except ValidationError as e:
            self.emit_event(
                "param_rejected",
                "warning",
                f"parameter setting rejected, nothing applied: {e}",
                problems=[str(p) for p in e.problems],
                seq=ps.seq,
            )
            return
        fence_changed = ps.geofence is not None
        self._params = new
        self.monitor.params = new
        self.autopilot.use_rate(new.status_rate_hz)
        self.emit_event("params_set", "info", "parameters applied", seq=ps.seq, **new.describe())
        if fence_changed:
            self._spawn(self._upload_fence())

    def _spawn(self, coro) -> None:
        task = asyncio.ensure_future(coro)
        self._immediate.add(task)
        task.add_done_callback(self._immediate.discard)

    async def _upload_fence(self) -> None:
        fence = self._params.geofence
        try:
            taken = await self.autopilot.upload_geofence(fence.spec if fence is not None else None)
        except CouavError as e:
            self.emit_event(
                "geofence_upload_failed",
                "warning",
                f"the autopilot did not take the geofence ({e}); the agent enforces it alone",
            )
            return
        if taken:
            log.info(
                "%s: geofence uploaded to the autopilot (%s)",
                self.uav_id,
                fence.describe() if fence else "cleared",
            )

    def _on_bad_param(self, key: str, payload: bytes, err: DecodeError) -> None:
        self.emit_event(
            "param_rejected", "warning", f"unreadable parameter setting, nothing applied: {err}"
        )

    def _on_task(self, key: str, assignment: TaskAssignment) -> None:
        if assignment.uav_id != self.uav_id:
            self.emit_event(
                "task_rejected",
                "warning",
                f"task {assignment.task_id} is addressed to "
                f"{assignment.uav_id!r}, not {self.uav_id!r}",
                task=assignment.task_id,
            )
            return
        try:
            runner = TaskRunner(self.autopilot, self.bus, self)
        except (
            Exception
        ) as e:  # a broken runner must not take the agent down: refuse the task, say why
            if not isinstance(e, CouavError):
                log.exception("task runner for %s failed to start", assignment.task_id)
            self.emit_event(
                "task_rejected",
                "warning",
                f"task {assignment.task_id} not started: {e}",
                task=assignment.task_id,
            )
            return
        try:
            fence = (
                Fence.from_spec(assignment.geofence) if assignment.geofence is not None else None
            )
        except ValidationError as e:
            self.emit_event(
                "task_rejected",
                "warning",
                f"task {assignment.task_id}: its geofence is unusable: {e}",
                task=assignment.task_id,
            )
            return

        async def fly() -> None:
            # the task's fence and range are in force while it runs, and only then
            self._task_fence, self._task_comm_range = fence, assignment.comm_range_m
            try:
                await runner.run(assignment)
            finally:
                self._task_fence = self._task_comm_range = None

        job = Job(assignment.task_id, "task", fly, rank=NORMAL, data="task")
        self._task_runners[job] = runner
        try:
            self.queue.submit(job)
        except QueueRefused as e:
            self._task_runners.pop(job, None)
            self.emit_event(
                "task_rejected",
                "warning",
                f"task {assignment.task_id}: {e}",
                task=assignment.task_id,
            )
            return
        self.emit_event(
            "task_accepted",
            "info",
            f"task {assignment.task_id} queued ({len(assignment.actions)} actions)",
            task=assignment.task_id,
        )

    def _on_bad_task(self, key: str, payload: bytes, err: DecodeError) -> None:
        self.emit_event("task_rejected", "warning", f"unreadable task assignment: {err}")

    def _on_heartbeat(self, key: str, hb: GsHeartbeat) -> None:
        self.monitor.note_ground_heartbeat(time.monotonic())

    def _on_alive(self, key: str, alive: bool) -> None:
        try:
            uid = keys.parse_uav_id(key, "alive")
        except ValidationError:
            return
        if uid == self.uav_id:
            return
        (self._peers.add if alive else self._peers.discard)(uid)
        if not alive:
            self.guard.peers.forget(uid)

    def _on_ping(self, key: str, ping: Ping) -> Pong:
        # runs on a Zenoh thread: reads nothing mutable, answers at once
        return Pong(id=self.uav_id, t=ping.t, seq=ping.seq, t_reply=time.time())

    async def _on_swarm_msg(self, key: str, msg: SwarmMsg) -> None:
        """A swarm message (``couav/all/msg``, ``couav/<id>/msg``) for the application's handler;
        without one, or from this agent itself, nothing."""
        on_message = getattr(self.handler, "on_message", None)
        if on_message is None or msg.sender == self.uav_id:
            return
        try:
            result = on_message(msg)
            if asyncio.iscoroutine(result) or isinstance(result, asyncio.Future):
                await result
        except Exception as e:  # the application's code failed: say so, keep the agent running
            self.emit_event(
                "handler_failed",
                "warning",
                f"the handler's on_message failed on a message from {msg.sender or '?'}: "
                f"{type(e).__name__}: {e}"[:1000],
                sender=msg.sender,
            )

    async def _on_sync_msg(self, key: str, msg: SyncMsg) -> SyncMsgReply:
        try:
            on_sync = getattr(self.handler, "on_sync_msg", None)
            result = on_sync(msg) if on_sync is not None else self._sync_msg_handler(msg)
            if asyncio.iscoroutine(result) or isinstance(result, asyncio.Future):
                result = await result
            return SyncMsgReply(id=self.uav_id, info=dict(result or {}), ok=True, t=time.time())
        except Exception as e:  # the application's handler failed: say so to the sender
            return SyncMsgReply(
                id=self.uav_id,
                info={},
                ok=False,
                reason=f"{type(e).__name__}: {e}"[:1024],
                t=time.time(),
            )


async def refuse_taken_ids(bus: Bus, uav_ids: list[str]) -> None:
    """Two agents under one id would both take its commands: refuse to be the second.

    Raises :class:`CouavError` naming the ids whose liveliness token is already on the bus."""
    loop = asyncio.get_running_loop()
    if not await loop.run_in_executor(None, bus.wait_for_peers, 1, PEER_WAIT_S):
        return  # alone on the bus: nobody to clash with

    def taken() -> set[str]:
        alive = set(bus.alive(keys.all_alive(), 1.0))
        return {u for u in uav_ids if keys.alive(u) in alive}

    # the first peer reached may not be the twin: gossip connects us to the others over the
    # next moments, so look for the tokens for a while before taking the ids as free
    deadline = time.monotonic() + PEER_WAIT_S
    clash = await loop.run_in_executor(None, taken)
    while not clash and time.monotonic() < deadline:
        clash = await loop.run_in_executor(None, taken)
    for _ in range(3):  # a predecessor killed a moment ago may still be listed: give it time to go
        if not clash:
            return
        await asyncio.sleep(1.0)
        clash &= await loop.run_in_executor(None, taken)
    if clash:
        names = ", ".join(repr(u) for u in sorted(clash))
        tokens = ", ".join(keys.alive(u) for u in sorted(clash))
        raise CouavError(
            f"an agent with id {names} is already running (its liveliness token {tokens} "
            "is present); stop it or choose another --id"
        )


def serve(config: AgentConfig, on_ready: Callable[[Agent], None] | None = None) -> None:
    """Run one agent until SIGINT or SIGTERM (what ``couav agent`` does)."""
    import signal

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await Agent(config).run(stop, on_ready)

    asyncio.run(main())
