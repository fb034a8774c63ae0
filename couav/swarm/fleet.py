"""``couav.Fleet``: what a swarm application holds (asyncio).

One Zenoh session. Agents are discovered by liveliness (``couav/alive/<id>``); the
latest :class:`Status` of each is kept; statuses and events reach the application as
callbacks or async streams. Commands go to one UAV, a set, or all at once (sent
concurrently through :meth:`Fleet.fan_out`), and come back as the
agents' acknowledgements. ``ping`` and ``send_sync_msg`` are the paper's swarm APIs;
``run`` hands out a task and follows it to the end (:mod:`couav.swarm.distribute`).

Errors are distinct: :class:`UnknownUAV` (no live agent has that id),
:class:`UAVGone` (it was alive and went away while we waited),
:class:`CommandTimeout` (no acknowledgement in time), :class:`CommandRejected`
(the agent refused or failed it, with its reason).
"""

from __future__ import annotations

import asyncio
import collections
import itertools
import logging
import secrets
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, Literal, TypeVar

import numpy as np

from couav.errors import (
    CommandRefused,
    CommandRejected,
    CommandTimeout,
    CouavError,
    UAVGone,
    UnknownUAV,
    ValidationError,
    check_number,
)
from couav.geo import GeoPoint, LocalFrame
from couav.swarm.distribute import TaskReport, run_task
from couav.transport import actions as act
from couav.transport import codec, keys
from couav.transport.actions import Action
from couav.transport.bus import Bus, Handle
from couav.transport.config import BusConfig
from couav.transport.replay import SendSequence
from couav.transport.schemas import (
    Ack,
    Command,
    Event,
    GsHeartbeat,
    Ping,
    Pong,
    Status,
    SwarmMsg,
    SyncMsg,
    SyncMsgReply,
)

log = logging.getLogger(__name__)
T = TypeVar("T")


@dataclass(frozen=True)
class PerUAV(Generic[T]):
    """The outcome for one UAV: ``value`` or ``error`` (a :class:`CouavError`)."""

    uav_id: str
    value: T | None = None
    error: CouavError | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def unwrap(self) -> T:
        if self.error is not None:
            raise self.error
        return self.value  # type: ignore[return-value]


Wait = Literal["accepted", "done"]
Targets = str | Iterable[str]


class _Broadcast:
    """Fan-in of bus callbacks to application callbacks and async streams, on the loop."""

    def __init__(self) -> None:
        self.callbacks: list[Callable[[Any], Any]] = []
        self.queues: list[asyncio.Queue] = []

    def push(self, item: Any) -> None:
        for cb in list(self.callbacks):
            try:
                r = cb(item)
                if asyncio.iscoroutine(r):
                    asyncio.ensure_future(r)
            except Exception:  # an application callback's bug must not stop the fleet
                log.exception("fleet callback %r failed", cb)
        for q in list(self.queues):
            if q.full():
                q.get_nowait()  # a slow consumer loses the oldest, never blocks the bus
            q.put_nowait(item)

    async def stream(self, maxsize: int) -> AsyncIterator[Any]:
        q: asyncio.Queue = asyncio.Queue(maxsize)
        self.queues.append(q)
        try:
            while True:
                yield await q.get()
        finally:
            self.queues.remove(q)


class Fleet:
    """The fleet as an application sees it. ``async with couav.Fleet() as fleet: ...``

    ``config``: how to join the bus (default: the zero-config local rendezvous).
    ``heartbeat_s``: period of the ground-station heartbeat the agents' link-loss
    detection listens for (None: send none, e.g. a passive observer).
    ``command_retries``: how many times a command is sent again, unchanged (same ``cmd_id`` and
    ``seq``), while its awaited ack has not come: after ``retry_s``, then twice that, and so on,
    within ``command_timeout``. The agent answers a retransmission with the command's latest ack
    and never runs it twice, so a lost command or a lost ack costs a retry, not a timeout.
    ``ack_poll_s``: once the agent has acknowledged a command, a final ack that is still missing
    (``wait="done"``) is asked for by the same retransmission every ``ack_poll_s`` until the
    timeout, so that a ``done`` lost on the link costs a poll, not the command (None: no polls).
    """

    def __init__(
        self,
        config: BusConfig | None = None,
        *,
        bus: Bus | None = None,
        name: str = "fleet",
        command_timeout: float = 5.0,
        heartbeat_s: float | None = 0.5,
        origin: GeoPoint | None = None,
        command_retries: int = 3,
        retry_s: float = 0.5,
        ack_poll_s: float | None = 2.0,
    ) -> None:
        self._config = config
        self._bus = bus
        self._own_bus = bus is None
        self.name = name
        self.command_timeout = command_timeout
        self.command_retries = check_number(
            command_retries, "command_retries", lo=0, hi=20, integer=True
        )
        self.retry_s = check_number(retry_s, "retry_s", lo=0.01, hi=60.0)  # seconds
        self.ack_poll_s = (
            None if ack_poll_s is None else check_number(ack_poll_s, "ack_poll_s", lo=0.1, hi=60.0)
        )
        self.retransmissions = 0  # commands sent again for want of an ack (see command_retries)
        self.ack_polls = (
            0  # acknowledged commands sent again for want of their final ack (ack_poll_s)
        )
        self.heartbeat_s = heartbeat_s
        self._alive: set[str] = set()
        self._ever: set[str] = set()
        self._status: dict[str, Status] = {}
        self._status_at: dict[str, float] = {}
        self._statuses = _Broadcast()
        self._events = _Broadcast()
        self._alive_changes = _Broadcast()
        self.recent_events: collections.deque[Event] = collections.deque(maxlen=1000)
        self._acks: dict[str, asyncio.Queue[Ack]] = {}
        self._pending: dict[str, set[asyncio.Future]] = collections.defaultdict(set)
        self._handles: list[Handle] = []
        self._seq = itertools.count(1)
        self._prefix = (
            f"{name[:20]}-{secrets.token_hex(3)}"  # also the commands' sender: unique per Fleet
        )
        self._cmd_seq = SendSequence()  # replay protection: increasing, and above a predecessor's
        self._heartbeat: asyncio.Task | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._changed: asyncio.Event | None = None
        self._origin = origin

    # ---- lifecycle --------------------------------------------------------------------------

    @property
    def bus(self) -> Bus:
        if self._bus is None:
            raise CouavError("the fleet is not open (use 'async with Fleet() as fleet')")
        return self._bus

    async def open(self) -> Fleet:
        self._loop = asyncio.get_running_loop()
        self._changed = asyncio.Event()
        if self._bus is None:
            self._bus = Bus(self._config)
        bus, loop = self._bus, self._loop
        self._handles += [
            bus.watch_liveliness(keys.all_alive(), self._on_alive, loop=loop),
            bus.subscribe(keys.all_status(), Status, self._on_status, loop=loop),
            bus.subscribe(keys.all_events(), Event, self._on_event, loop=loop),
            bus.subscribe(keys.all_acks(), Ack, self._on_ack, loop=loop),
            bus.declare_liveliness(keys.gs_alive()),
        ]
        if self.heartbeat_s:
            self._heartbeat = asyncio.ensure_future(self._beat())
        return self

    async def close(self) -> None:
        if self._heartbeat is not None:
            self._heartbeat.cancel()
            try:
                await self._heartbeat
            except (asyncio.CancelledError, CouavError):
                pass
        for h in self._handles:
            h.close()
        self._handles.clear()
        if self._own_bus and self._bus is not None:
            self._bus.close()
            self._bus = None

    async def __aenter__(self) -> Fleet:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _beat(self) -> None:
        for seq in itertools.count():
            self.bus.put(keys.gs_heartbeat(), GsHeartbeat(t=time.time(), seq=seq, sender=self.name))
            await asyncio.sleep(self.heartbeat_s)

    # ---- what the bus tells us ----------------------------------------------------------------

    def _kick(self) -> None:
        if self._changed is not None:
            self._changed.set()

    def _on_alive(self, key: str, alive: bool) -> None:
        try:
            uav = keys.parse_uav_id(key, "alive")
        except ValidationError:
            return
        if alive:
            self._alive.add(uav)
            self._ever.add(uav)
        else:
            self._alive.discard(uav)
            for fut in list(self._pending.get(uav, ())):
                if not fut.done():
                    fut.set_exception(
                        UAVGone(f"{uav} went away (its liveliness token disappeared)")
                    )
        self._alive_changes.push((uav, alive))
        self._kick()

    def _on_status(self, key: str, st: Status) -> None:
        self._status[st.id] = st
        self._status_at[st.id] = time.monotonic()
        self._statuses.push(st)
        self._kick()

    def _on_event(self, key: str, ev: Event) -> None:
        self.recent_events.append(ev)
        self._events.push(ev)
        self._kick()

    def _on_ack(self, key: str, ack: Ack) -> None:
        q = self._acks.get(ack.cmd_id)
        if q is not None:
            q.put_nowait(ack)

    # ---- who is there -----------------------------------------------------------------------

    @property
    def uavs(self) -> list[str]:
        """Ids of the agents alive now, sorted."""
        return sorted(self._alive)

    def is_alive(self, uav_id: str) -> bool:
        return uav_id in self._alive

    def status(self, uav_id: str) -> Status | None:
        """The latest status of ``uav_id`` (None before its first); UnknownUAV if never seen."""
        if uav_id not in self._alive and uav_id not in self._status:
            raise UnknownUAV(f"no agent {uav_id!r} (alive: {', '.join(self.uavs) or 'none'})")
        return self._status.get(uav_id)

    def statuses(self) -> dict[str, Status]:
        """Latest status of every live UAV."""
        return {u: s for u, s in self._status.items() if u in self._alive}

    def status_age(self, uav_id: str) -> float | None:
        t = self._status_at.get(uav_id)
        return None if t is None else time.monotonic() - t

    def on_status(self, callback: Callable[[Status], Any]) -> Callable[[], None]:
        """Call ``callback(status)`` for every status; returns a function that stops it."""
        self._statuses.callbacks.append(callback)
        return lambda: self._statuses.callbacks.remove(callback)

    def on_event(self, callback: Callable[[Event], Any]) -> Callable[[], None]:
        self._events.callbacks.append(callback)
        return lambda: self._events.callbacks.remove(callback)

    def on_alive(self, callback: Callable[[tuple[str, bool]], Any]) -> Callable[[], None]:
        """``callback((uav_id, alive))`` when an agent appears or goes."""
        self._alive_changes.callbacks.append(callback)
        return lambda: self._alive_changes.callbacks.remove(callback)

    def status_stream(self, maxsize: int = 1000) -> AsyncIterator[Status]:
        """``async for status in fleet.status_stream(): ...``"""
        return self._statuses.stream(maxsize)

    def event_stream(self, maxsize: int = 1000) -> AsyncIterator[Event]:
        return self._events.stream(maxsize)

    async def until(self, predicate: Callable[[], Any], timeout: float, what: str) -> Any:
        """Wait until ``predicate()`` is true (re-checked on every status, event, liveliness
        change)."""
        deadline = time.monotonic() + timeout
        while True:
            got = predicate()
            if got:
                return got
            left = deadline - time.monotonic()
            if left <= 0:
                raise CouavError(f"timed out after {timeout:g} s waiting for {what}")
            assert self._changed is not None
            self._changed.clear()
            try:
                await asyncio.wait_for(self._changed.wait(), min(left, 0.5))
            except TimeoutError:
                pass

    async def wait_for_uavs(
        self, n: int | Iterable[str], timeout: float = 30.0, with_status: bool = True
    ) -> list[str]:
        """Wait until ``n`` agents (or the named ones) are alive (and have sent a status)."""
        want = None if isinstance(n, int) else set(n)

        def ready():
            alive = {u for u in self._alive if not with_status or u in self._status}
            if want is None:
                return len(alive) >= n
            return want <= alive

        await self.until(ready, timeout, f"UAVs {sorted(want) if want else n}")
        return self.uavs

    def resolve(self, targets: Targets) -> list[str]:
        """``"all"``, one id or several ids -> the ids, each checked to be alive (UnknownUAV)."""
        if isinstance(targets, str):
            if targets == "all":
                if not self._alive:
                    raise UnknownUAV("no agent is alive")
                return self.uavs
            targets = [targets]
        ids = list(dict.fromkeys(targets))
        for u in ids:
            keys.validate_uav_id(u)
        unknown = [u for u in ids if u not in self._alive]
        if unknown:
            raise UnknownUAV(
                f"no live agent {', '.join(map(repr, unknown))} (alive: "
                f"{', '.join(self.uavs) or 'none'})"
            )
        return ids

    async def fan_out(
        self, targets: Targets, one: Callable[[str], Awaitable[T]]
    ) -> dict[str, PerUAV[T]]:
        """``one(uav_id)`` for every target at once: a :class:`PerUAV` per UAV, in order.

        The one fan-out of every fleet-wide operation (Skybrush-style: an operation writes only
        its single-UAV step). Targets are resolved first (UnknownUAV before anything is sent);
        a UAV's CouavError is that UAV's ``error``, never everyone's; anything else is a bug and
        is raised.
        """
        ids = self.resolve(targets)
        results = await asyncio.gather(*(one(u) for u in ids), return_exceptions=True)
        out: dict[str, PerUAV[T]] = {}
        for u, r in zip(ids, results):
            if isinstance(r, CouavError):
                out[u] = PerUAV(u, error=r)
            elif isinstance(r, BaseException):
                raise r
            else:
                out[u] = PerUAV(u, value=r)
        return out

    # ---- the common frame -------------------------------------------------------------------

    @property
    def frame(self) -> LocalFrame | None:
        """The fleet's local ENU frame: ``origin`` if given, else the home of the lowest live id."""
        if self._origin is None:
            for u in sorted(self._status):
                st = self._status[u]
                if st.home_lat is not None and st.home_lon is not None and st.home_alt is not None:
                    self._origin = GeoPoint(st.home_lat, st.home_lon, st.home_alt)
                    break
        return LocalFrame(self._origin) if self._origin is not None else None

    def position(self, uav_id: str) -> np.ndarray | None:
        """``uav_id``'s position (east, north, up) in :attr:`frame`, metres; None before a
        status."""
        st, frame = self._status.get(uav_id), self.frame
        if st is None or frame is None:
            return None
        return np.array(frame.to_enu(st.lat, st.lon, st.alt), float)

    def goto_enu(
        self, uav_id: str, east: float, north: float, alt: float, speed: float | None = None, **kw
    ):
        """``goto`` a point of the fleet's frame (east, north metres; alt above the UAV's home)."""
        frame = self.frame
        if frame is None:
            raise CouavError("the fleet's frame is not known yet (no home position reported)")
        lat, lon, _ = frame.to_geodetic(east, north, 0.0)
        return self.command_one(
            uav_id, act.Goto(lat=float(lat), lon=float(lon), alt=alt, speed=speed), **kw
        )

    # ---- commands ---------------------------------------------------------------------------

    def _track(self, uav: str, fut: asyncio.Future) -> None:
        self._pending[uav].add(fut)
        fut.add_done_callback(lambda f: self._pending[uav].discard(f))

    async def _await(self, uav: str, aw, timeout: float, timeout_error: CouavError):
        """Await ``aw`` but fail with UAVGone if ``uav`` goes away, ``timeout_error`` after
        ``timeout``."""
        assert self._loop is not None
        gone = self._loop.create_future()
        self._track(uav, gone)
        task = asyncio.ensure_future(aw)
        try:
            done, _ = await asyncio.wait(
                {task, gone}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED
            )
            if task in done:
                return task.result()
            if gone in done:
                raise gone.exception()  # type: ignore[misc]
            raise timeout_error
        finally:
            task.cancel()
            if not gone.done():
                gone.cancel()

    async def command_one(
        self,
        uav_id: str,
        action: Action | str,
        args: dict | None = None,
        *,
        wait: Wait = "accepted",
        timeout: float | None = None,
        priority: str = "normal",
    ) -> Ack:
        """Send one action to one UAV; the ``accepted`` (or with ``wait="done"``, the final) ack.

        ``action``: an :data:`~couav.transport.actions.Action` struct, or its kind with ``args``
        (``"goto", {"lat": ...}``: input from a person). Raises ValidationError (before anything
        is sent), UnknownUAV, UAVGone, CommandTimeout, CommandRefused (a safety service of the
        agent refused it or ended it: it would disconnect the fleet, say) or CommandRejected
        (rejected or failed). A command the agent's services hold (ack ``held``) is waited for
        with ``wait="done"``; a timeout then says what held it.
        """
        action = _action(action, args)
        self.resolve(uav_id)
        timeout = self.command_timeout if timeout is None else timeout
        cmd_id = f"{self._prefix}-{next(self._seq)}"
        cmd = Command(
            cmd_id=cmd_id,
            action=action,
            priority=priority,
            seq=self._cmd_seq.next(),
            t=time.time(),
            sender=self._prefix,
        )
        kind = action.kind
        q: asyncio.Queue[Ack] = asyncio.Queue()
        self._acks[cmd_id] = q

        held: list[str] = []  # why the agent's services hold it, if they do

        async def final() -> Ack:
            gap, retries = self.retry_s, self.command_retries
            heard = False  # an ack came: the agent has the command, only its final ack may be lost
            while True:
                wait_s = (
                    self.ack_poll_s if heard else (gap if retries > 0 else None)
                )  # None: wait on
                try:
                    ack = await (
                        asyncio.wait_for(q.get(), wait_s) if wait_s is not None else q.get()
                    )
                except TimeoutError:  # the command or its ack was lost: the same command again
                    if heard:
                        self.ack_polls += 1
                    else:
                        retries, gap = retries - 1, gap * 2
                        self.retransmissions += 1
                    self.bus.put(keys.cmd(uav_id), cmd)
                    continue
                heard = True
                if ack.state == "refused":
                    raise CommandRefused(uav_id, cmd_id, ack.reason or ack.state)
                if ack.state in ("rejected", "failed"):
                    raise CommandRejected(uav_id, cmd_id, ack.reason or ack.state)
                if ack.state == "held":
                    held[:] = [ack.reason]
                    if wait == "accepted":
                        return ack
                    continue
                if ack.state == "accepted":
                    held.clear()
                if ack.state == wait or ack.state == "done":
                    return ack

        try:
            self.bus.put(keys.cmd(uav_id), cmd)
            return await self._await(
                uav_id,
                final(),
                timeout,
                CommandTimeout(
                    f"{uav_id}: no {'acknowledgement' if wait == 'accepted' else 'completion'} "
                    f"of {kind} "
                    f"({cmd_id}) within {timeout:g} s"
                ),
            )
        except CommandTimeout as e:
            if held:  # say what kept it: the agent's safety services hold it
                raise CommandTimeout(f"{e}; held: {held[0]}") from None
            raise
        finally:
            self._acks.pop(cmd_id, None)

    async def command(
        self,
        targets: Targets,
        action: Action | str,
        args: dict | None = None,
        *,
        wait: Wait = "accepted",
        timeout: float | None = None,
        priority: str = "normal",
    ) -> dict[str, PerUAV[Ack]]:
        """Send one action to one UAV, a set, or ``"all"`` at once; a result or an error per UAV.

        ``action``: any :data:`~couav.transport.actions.Action` struct (the typed methods below
        build them), or its kind with ``args`` as plain data. A bad action raises
        ValidationError before anything is sent.
        """
        action = _action(action, args)
        return await self.fan_out(
            targets,
            lambda u: self.command_one(u, action, wait=wait, timeout=timeout, priority=priority),
        )

    # ---- the actions, typed -----------------------------------------------------------------
    # Each returns what command() returns: a PerUAV[Ack] per target (``.ok``, ``.value``,
    # ``.error``; ``.unwrap()`` raises the error). A bad argument raises ValidationError before
    # anything is sent; per UAV the errors are UnknownUAV, UAVGone, CommandTimeout and
    # CommandRejected. ``wait="done"`` returns when the UAV has done it, ``"accepted"`` (default)
    # when its agent has queued it; ``priority="high"`` pre-empts what the UAV is doing.

    async def takeoff(
        self,
        targets: Targets,
        alt: float | None = None,
        *,
        hold_s: float | None = None,
        wait: Wait = "accepted",
        timeout: float | None = None,
        priority: str = "normal",
    ) -> dict[str, PerUAV[Ack]]:
        """Arm if needed and climb straight up to ``alt`` metres above home (in the air: climb
        or descend there); done at that altitude.

        ``alt``: metres above home, [1, 10000] (None: the agent's default take-off altitude);
        ``hold_s``: hover that long once there (seconds).
        """
        a = act.Takeoff(alt=alt, hold_s=hold_s)
        return await self.command(targets, a, wait=wait, timeout=timeout, priority=priority)

    async def goto(
        self,
        targets: Targets,
        lat: float | None = None,
        lon: float | None = None,
        alt: float | None = None,
        *,
        north: float | None = None,
        east: float | None = None,
        speed: float | None = None,
        hold_s: float | None = None,
        wait: Wait = "accepted",
        timeout: float | None = None,
        priority: str = "normal",
    ) -> dict[str, PerUAV[Ack]]:
        """Fly straight to a point and hover there; done within the agent's acceptance radius.

        The point: ``lat``/``lon`` (degrees WGS-84), or ``north``/``east`` (metres from the UAV's
        home). ``alt``: metres above home (None: the altitude the leg starts at); ``speed``: m/s
        for this leg (None: the cruise speed); ``hold_s``: hover that long once there. The
        agent refuses a target outside its geofence or above its ceiling (CommandRejected).
        """
        a = act.Goto(lat=lat, lon=lon, north=north, east=east, alt=alt, speed=speed, hold_s=hold_s)
        return await self.command(targets, a, wait=wait, timeout=timeout, priority=priority)

    async def goby(
        self,
        targets: Targets,
        north: float,
        east: float,
        up: float | None = None,
        *,
        alt: float | None = None,
        speed: float | None = None,
        hold_s: float | None = None,
        wait: Wait = "accepted",
        timeout: float | None = None,
        priority: str = "normal",
    ) -> dict[str, PerUAV[Ack]]:
        """Fly ``north``/``east`` metres (and ``up`` metres, or to ``alt`` above home) from where
        each UAV is when it starts, and hover there; ``speed`` m/s, ``hold_s`` as for goto."""
        a = act.Goby(north=north, east=east, up=up, alt=alt, speed=speed, hold_s=hold_s)
        return await self.command(targets, a, wait=wait, timeout=timeout, priority=priority)

    async def hold(
        self,
        targets: Targets,
        hold_s: float | None = None,
        *,
        wait: Wait = "accepted",
        timeout: float | None = None,
    ) -> dict[str, PerUAV[Ack]]:
        """Stop and hover where each UAV is, pre-empting what it does (its task ends); done once
        holding, or after ``hold_s`` seconds of hovering."""
        return await self.command(targets, act.Hold(hold_s=hold_s), wait=wait, timeout=timeout)

    async def land(
        self,
        targets: Targets,
        *,
        lat: float | None = None,
        lon: float | None = None,
        north: float | None = None,
        east: float | None = None,
        speed: float | None = None,
        wait: Wait = "accepted",
        timeout: float | None = None,
    ) -> dict[str, PerUAV[Ack]]:
        """Land where each UAV is (pre-empting what it does), or first fly to ``lat``/``lon`` or
        ``north``/``east`` (metres from home) at ``speed`` m/s; done on the ground."""
        a = act.Land(lat=lat, lon=lon, north=north, east=east, speed=speed)
        return await self.command(targets, a, wait=wait, timeout=timeout)

    async def rtl(
        self,
        targets: Targets,
        speed: float | None = None,
        *,
        wait: Wait = "accepted",
        timeout: float | None = None,
    ) -> dict[str, PerUAV[Ack]]:
        """Return to launch and land (pre-empting what the UAV does), at ``speed`` m/s if given;
        done on the ground."""
        return await self.command(targets, act.Rtl(speed=speed), wait=wait, timeout=timeout)

    async def set_speed(
        self,
        targets: Targets,
        speed: float,
        *,
        wait: Wait = "accepted",
        timeout: float | None = None,
        priority: str = "normal",
    ) -> dict[str, PerUAV[Ack]]:
        """The cruise speed, m/s in (0, the agent's maximum], of the legs that follow."""
        a = act.SetSpeed(speed=speed)
        return await self.command(targets, a, wait=wait, timeout=timeout, priority=priority)

    async def mission(
        self,
        targets: Targets,
        items: Iterable[act.Waypoint | dict],
        *,
        wait: Wait = "accepted",
        timeout: float | None = None,
        priority: str = "normal",
    ) -> dict[str, PerUAV[Ack]]:
        """Upload ``items`` (waypoints: ``lat``, ``lon``, ``alt`` metres above home, optional
        ``speed`` m/s and ``hold_s``) as the autopilot's mission and fly it; done after the
        last item. Every leg is checked against the geofence first."""
        wps = tuple(
            w if isinstance(w, act.Waypoint) else codec.convert(w, act.Waypoint, f"items[{i}]")
            for i, w in enumerate(items)
        )
        a = act.Mission(items=wps)
        return await self.command(targets, a, wait=wait, timeout=timeout, priority=priority)

    async def trajectory(
        self,
        targets: Targets,
        points: Iterable[Sequence[float]],
        alt: float,
        *,
        origin_lat: float | None = None,
        origin_lon: float | None = None,
        lead_s: float | None = None,
        wait: Wait = "accepted",
        timeout: float | None = None,
        priority: str = "normal",
    ) -> dict[str, PerUAV[Ack]]:
        """Fly a timed path: ``points`` are ``[t, east, north]`` rows (seconds from its start,
        metres from ``origin_lat``/``origin_lon``, or from home), ``alt`` metres above home; the
        UAV is where a row says at its time, within its limits; done at the last row. ``lead_s``:
        seconds from the command to the path's start. Every point is checked against the
        geofence first. Several UAVs keep to one another's timelines only inside a task."""
        rows = points.tolist() if hasattr(points, "tolist") else list(points)  # numpy as well
        args = {"points": rows, "alt": alt, "origin_lat": origin_lat, "origin_lon": origin_lon}
        args["lead_s"] = lead_s
        a = act.parse("trajectory", {k: v for k, v in args.items() if v is not None}, "")
        return await self.command(targets, a, wait=wait, timeout=timeout, priority=priority)

    async def pause(
        self,
        targets: Targets,
        *,
        task: str | None = None,
        by: str | None = None,
        wait: Wait = "done",
        timeout: float | None = None,
    ) -> dict[str, PerUAV[Ack]]:
        """Pause the task each target runs: it holds where it is, the task stays alive (see
        ``resume``).

        ``task``: refuse unless that task is the one running; ``by``: who pauses (default the
        operator): a task paused by several goes on when every one of them has resumed it.
        """
        a = act.Pause(task=task, by=by or "operator")
        return await self.command(targets, a, wait=wait, timeout=timeout, priority="high")

    async def resume(
        self,
        targets: Targets,
        *,
        task: str | None = None,
        by: str | None = None,
        wait: Wait = "done",
        timeout: float | None = None,
    ) -> dict[str, PerUAV[Ack]]:
        """Lift ``by``'s pause; the suspended action is issued again toward the same target."""
        a = act.Resume(task=task, by=by or "operator")
        return await self.command(targets, a, wait=wait, timeout=timeout, priority="high")

    async def ping(self, uav_id: str, timeout: float = 2.0) -> float:
        """Round-trip time to ``uav_id``'s agent, in seconds (the paper's ``ping(ID)``)."""
        self.resolve(uav_id)
        seq = next(self._seq)
        t0 = time.monotonic()

        async def ask() -> float:
            replies = await self.bus.query(
                keys.ping(uav_id), Ping(t=time.time(), seq=seq), Pong, timeout=timeout
            )
            for r in replies:
                if r.msg.id == uav_id and r.msg.seq == seq:
                    return time.monotonic() - t0
            raise CommandTimeout(f"{uav_id}: no answer to ping within {timeout:g} s")

        return await self._await(
            uav_id, ask(), timeout + 1.0, CommandTimeout(f"{uav_id}: no answer to ping")
        )

    async def ping_many(
        self, targets: Targets = "all", timeout: float = 2.0
    ) -> dict[str, PerUAV[float]]:
        return await self.fan_out(targets, lambda u: self.ping(u, timeout))

    async def send_sync_msg(
        self,
        uav_id: str,
        info: dict[str, Any],
        callback: Callable[[dict], Any] | None = None,
        timeout: float = 2.0,
    ) -> dict[str, Any]:
        """Deliver application data to ``uav_id``'s agent; its reply (the paper's ``sendSyncMsg``).

        With ``callback``, it is also called with the reply. A reply with ``ok=False`` raises
        CommandRejected with the agent's reason.
        """
        self.resolve(uav_id)
        msg = SyncMsg(info=dict(info), t=time.time(), sender=self.name)

        async def ask() -> SyncMsgReply:
            replies = await self.bus.query(
                keys.sync_msg(uav_id), msg, SyncMsgReply, timeout=timeout
            )
            for r in replies:
                if r.msg.id == uav_id:
                    return r.msg
            raise CommandTimeout(f"{uav_id}: no reply to sync message within {timeout:g} s")

        reply = await self._await(
            uav_id, ask(), timeout + 1.0, CommandTimeout(f"{uav_id}: no reply to sync message")
        )
        if not reply.ok:
            raise CommandRejected(uav_id, "syncmsg", reply.reason)
        if callback is not None:
            r = callback(dict(reply.info))
            if asyncio.iscoroutine(r):
                await r
        return dict(reply.info)

    def broadcast(self, info: dict[str, Any]) -> None:
        """Tell every agent's handler ``info``: one put on ``couav/all/msg``, no reply (an agent
        without a handler ignores it; see ``couav agent --handler``)."""
        self.bus.put(keys.all_msg(), SwarmMsg(info=dict(info), sender=self.name, t=time.time()))

    def send_msg(self, uav_id: str, info: dict[str, Any]) -> None:
        """Tell one agent's handler ``info``: one put on ``couav/<id>/msg``, no reply."""
        self.resolve(uav_id)
        self.bus.put(keys.msg(uav_id), SwarmMsg(info=dict(info), sender=self.name, t=time.time()))

    # ---- tasks ------------------------------------------------------------------------------

    async def run(
        self,
        task,
        *,
        policy: str | None = None,
        timeout: float = 3600.0,
        on_progress: Callable[[Any], Any] | None = None,
        task_id: str | None = None,
        vehicle_type: str | None = None,
        force: bool = False,
    ) -> TaskReport:
        """Distribute ``task`` (a :class:`~couav.swarm.task.Task` or a file path) and follow it to
        the end; a :class:`~couav.swarm.distribute.TaskReport` (``.completed``). ``task_id``: run
        it under that id (default: a fresh one from its name). A task some member's battery
        cannot finish (predicted for ``vehicle_type``, default ``quad-3s``, from its battery now)
        raises :class:`~couav.swarm.energy_gate.EnergyRefused` before anything is sent, unless
        ``force``."""
        return await run_task(
            self,
            task,
            policy=policy,
            timeout=timeout,
            on_progress=on_progress,
            task_id=task_id,
            vehicle_type=vehicle_type,
            force=force,
        )


def _action(action: Action | str, args: dict | None) -> Action:
    """A validated action: a struct as given (checked as if decoded), or built from its kind and
    plain ``args``; ValidationError names what is wrong, before anything is sent."""
    if isinstance(action, str):
        return act.parse(action, args)
    if args:
        raise ValidationError("give either an action struct or a kind with args, not both")
    if not isinstance(action, act.ActionBase):
        raise ValidationError(f"must be an action, got {type(action).__name__}", "action")
    return codec.validate(action)


# ---- one-shot helpers for the command line ------------------------------------------------------


async def _with_fleet(config: BusConfig | None, wait_s: float, fn, heartbeat: bool = False):
    async with Fleet(config, name="cli", heartbeat_s=0.5 if heartbeat else None) as fleet:
        # liveliness history and the first statuses arrive within a status period or two
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and not (
            fleet.uavs and set(fleet.uavs) <= set(fleet._status)
        ):
            await asyncio.sleep(0.05)
        await asyncio.sleep(min(0.3, max(0.0, deadline - time.monotonic())))
        return await fn(fleet)


def fleet_snapshot(
    config: BusConfig | None = None, wait_s: float = 2.0
) -> list[tuple[str, Status | None]]:
    """The UAVs alive now and their latest status (``couav fleet status``)."""

    async def snap(fleet: Fleet):
        return [(u, fleet._status.get(u)) for u in fleet.uavs]

    return asyncio.run(_with_fleet(config, wait_s, snap))


def format_status_table(rows: list[tuple[str, Status | None]]) -> str:
    head = (
        f"{'id':<12} {'mode':<10} {'armed':<5} {'lat':>11} {'lon':>11} {'alt m':>7} "
        f"{'battery':>8} {'step':>5} task"
    )
    out = [head]
    for u, s in rows:
        if s is None:
            out.append(f"{u:<12} {'(no status yet)'}")
            continue
        batt = f"{s.battery_pct:.0f}%" if s.battery_pct is not None else "-"
        step = "-" if s.step is None else str(s.step)
        out.append(
            f"{u:<12} {s.mode:<10} {'yes' if s.armed else 'no':<5} {s.lat:>11.6f} {s.lon:>11.6f} "
            f"{s.rel_alt:>7.1f} {batt:>8} {step:>5} {s.task or '-'}"
        )
    if not rows:
        out.append("(no UAV alive)")
    return "\n".join(out)


def command_once(
    targets: Targets,
    kind: str,
    args: dict,
    *,
    config: BusConfig | None = None,
    wait: Wait = "accepted",
    priority: str = "normal",
    timeout: float = 5.0,
    discover_s: float = 2.0,
) -> dict[str, PerUAV[Ack]]:
    """Send one command (``couav cmd``) and return each UAV's acknowledgement or error.

    Named UAVs are waited for, up to ``timeout``, before anything is sent: a new session sees
    the agents' liveliness tokens one by one, and on a loaded ground station the last of twenty
    can take seconds. If one is still missing, nothing is sent to any (UnknownUAV). ``"all"``
    is whoever is seen within ``discover_s``.
    """
    named = None if targets == "all" else [targets] if isinstance(targets, str) else list(targets)
    action = _action(kind, args)  # a bad command or id is refused at once, not after the wait
    for u in named or ():
        keys.validate_uav_id(u)

    async def send(fleet: Fleet):
        if named is not None:
            try:
                await fleet.wait_for_uavs(named, timeout=timeout, with_status=False)
            except CouavError:
                missing = [u for u in named if not fleet.is_alive(u)]
                raise UnknownUAV(
                    f"no live agent {', '.join(map(repr, missing))} within {timeout:g} s "
                    f"(alive: {', '.join(fleet.uavs) or 'none'}): nothing was sent"
                ) from None
        return await fleet.command(targets, action, wait=wait, timeout=timeout, priority=priority)

    wait_s = discover_s if named is None else 0.0
    return asyncio.run(_with_fleet(config, wait_s, send, heartbeat=True))
