"""The Bus: one Zenoh session per process, speaking typed couav messages.

Why a wrapper: every receiver must decode and validate before its code sees a
payload, bad payloads must be counted and logged rather than raised into Zenoh's
threads, Zenoh callbacks (which run on Zenoh's threads) must reach asyncio code
safely, and every declared entity must be undeclared before the session closes
(a process that leaves a session with Python callbacks open can hang at exit).

Threading: plain ``callback``\\s passed to :meth:`Bus.subscribe`,
:meth:`Bus.watch_liveliness` and :meth:`Bus.queryable` run on a Zenoh thread
unless ``loop=`` is given, in which case they are scheduled on that asyncio loop
with ``call_soon_threadsafe``. :meth:`Bus.stream` and :meth:`Bus.liveliness_stream`
are async iterators for asyncio code. Exceptions from user callbacks are logged
and counted in :attr:`Bus.callback_errors`, never propagated into Zenoh.
"""

from __future__ import annotations

import asyncio
import atexit
import collections
import inspect
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, Literal, TypeVar

import zenoh

from couav.errors import CouavError, DecodeError, TransportError
from couav.transport import codec
from couav.transport.config import BusConfig, free_port, loopback  # noqa: F401 (re-exported)
from couav.transport.rendezvous import open_session
from couav.transport.schemas import Command, Event

log = logging.getLogger(__name__)

M = TypeVar("M")
R = TypeVar("R")

_OPEN_BUSES: set[Bus] = set()  # strong refs: an unreferenced open Bus still has live callbacks
_PRIORITY = {"normal": zenoh.Priority.DATA, "high": zenoh.Priority.INTERACTIVE_HIGH}
_MAX_REJECT_KEYS = 10_000
RENDEZVOUS_CHECK_S = 3.0


def _close_all() -> None:
    for bus in list(_OPEN_BUSES):
        try:
            bus.close()
        except Exception:  # pragma: no cover - best effort at exit
            pass


# Zenoh runs each Python callback in a thread that is no daemon, and the interpreter joins those
# *before* it runs atexit hooks: a forgotten session would hang the process at exit. The main
# thread counts as ended before that join begins, so a thread waiting on it closes every open
# Bus in time. It is no daemon either, so that the interpreter waits for the close to finish
# (a daemon thread would be cut off inside Zenoh). atexit stays, for an exit that never reaches
# the join.
_EXIT_WATCH: threading.Thread | None = None


def _close_when_main_ends() -> None:
    threading.main_thread().join()
    _close_all()


def _watch_exit() -> None:
    global _EXIT_WATCH
    if _EXIT_WATCH is None:
        _EXIT_WATCH = threading.Thread(
            target=_close_when_main_ends, name="couav-bus-exit", daemon=False
        )
        _EXIT_WATCH.start()


atexit.register(_close_all)


def _reason(err: DecodeError) -> str:
    """A low-cardinality reason for the rejection counter."""
    text = str(err)
    if "exceeds" in text:
        return "oversized"
    if text.startswith("not msgpack") or "not a map" in text or "not bytes" in text:
        return "malformed"
    if err.path in ("_k",):
        return "wrong_kind"
    if err.path in ("_v",):
        return "wrong_version"
    return f"field:{err.path}" if err.path else "invalid"


class Handle:
    """A declared subscriber / queryable / liveliness token; :meth:`close` undeclares it
    (idempotent)."""

    def __init__(self, bus: Bus, entity: Any, what: str) -> None:
        self._bus, self._entity, self.what = bus, entity, what
        self._closed = False

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._entity.undeclare()
        except Exception as e:  # session already closed: nothing left to undeclare
            log.debug("undeclare %s: %s", self.what, e)
        self._bus._forget(self)

    undeclare = close

    def __enter__(self) -> Handle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Stream(Generic[R]):
    """An async iterator over items pushed from Zenoh threads; bounded, oldest dropped first.

    Use as ``async with bus.stream(...) as s: async for key, msg in s: ...`` or close it
    with :meth:`close`. ``dropped`` counts items lost because the consumer was too slow.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, maxsize: int) -> None:
        self._loop = loop
        self._queue: collections.deque[R] = collections.deque()
        self._maxsize = maxsize
        self._waiter: asyncio.Future[None] | None = None
        self._handle: Handle | None = None
        self._closed = False
        self.dropped = 0

    def _push_threadsafe(self, item: R) -> None:
        try:
            self._loop.call_soon_threadsafe(self._push, item)
        except RuntimeError:  # loop closed: the consumer is gone
            pass

    def _push(self, item: R) -> None:
        if self._closed:
            return
        if len(self._queue) >= self._maxsize:
            self._queue.popleft()
            self.dropped += 1
        self._queue.append(item)
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    def __aiter__(self) -> Stream[R]:
        return self

    async def __anext__(self) -> R:
        while not self._queue:
            if self._closed:
                raise StopAsyncIteration
            self._waiter = self._loop.create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        return self._queue.popleft()

    async def get(self, timeout: float | None = None) -> R:
        """The next item, or :class:`asyncio.TimeoutError` after ``timeout`` seconds."""
        return await asyncio.wait_for(self.__anext__(), timeout)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._handle is not None:
            self._handle.close()
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    aclose = close

    async def __aenter__(self) -> Stream[R]:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def __enter__(self) -> Stream[R]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class QueryReply(Generic[M]):
    """One reply to :meth:`Bus.query`: the replying key, the decoded message and the Zenoh
    session id of the replier (set by Zenoh, not by the replier's code)."""

    key: str
    msg: M
    replier: str | None = None

    def __iter__(self):  # lets callers write ``for key, msg in await bus.query(...)``
        return iter((self.key, self.msg))


class Bus:
    """One Zenoh session speaking couav messages. Open with a :class:`BusConfig`
    (default: :meth:`BusConfig.local`, the zero-config rendezvous); close with
    :meth:`close`, ``with`` or ``async with``.
    """

    def __init__(self, config: BusConfig | None = None) -> None:
        self.config = config if config is not None else BusConfig.local()
        self._lock = threading.Lock()
        self._handles: set[Handle] = set()
        self._publishers: dict[tuple[str, Any], zenoh.Publisher] = {}
        self._closed = False
        self._warned: set[tuple[str, str]] = set()
        self.rejected: collections.Counter[tuple[str, str]] = collections.Counter()
        """``(key, reason)`` -> number of payloads rejected (malformed, oversized, wrong
        type...)."""
        self.callback_errors = 0
        """Exceptions raised by user callbacks (logged with their traceback)."""
        self._session, self.holds_rendezvous = open_session(self.config)
        _OPEN_BUSES.add(self)
        _watch_exit()
        self._rendezvous_check: threading.Timer | None = None
        if self.config.rendezvous and not self.holds_rendezvous:
            self._rendezvous_check = threading.Timer(RENDEZVOUS_CHECK_S, self._check_rendezvous)
            self._rendezvous_check.daemon = True
            self._rendezvous_check.start()

    def _check_rendezvous(self) -> None:
        """The rendezvous port was busy but nobody answers there: say so (a foreign program?)."""
        try:
            if not self._closed and not self.peers() and not self.routers():
                log.warning(
                    "rendezvous %s is taken but no Zenoh peer answers there after %.0f s: is "
                    "another "
                    "program using that port? Set COUAV_RENDEZVOUS to a free port for every couav "
                    "process",
                    self.config.rendezvous,
                    RENDEZVOUS_CHECK_S,
                )
        except Exception:  # pragma: no cover - session closing meanwhile
            pass

    # ---- lifecycle --------------------------------------------------------------------------

    @property
    def session(self) -> zenoh.Session:
        """The raw Zenoh session, for what the Bus does not wrap (use sparingly)."""
        self._check_open()
        return self._session

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def zid(self) -> str:
        return str(self._session.zid())

    def peers(self) -> list[str]:
        """Zenoh ids of the peers this session has a direct link to."""
        return [str(z) for z in self._session.info.peers_zid()]

    def routers(self) -> list[str]:
        return [str(z) for z in self._session.info.routers_zid()]

    def wait_for_peers(self, n: int, timeout: float = 5.0) -> bool:
        """Block until at least ``n`` peers (or routers, for a client) are linked; False on
        timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(self.peers()) + len(self.routers()) >= n:
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        """Undeclare every subscriber, queryable, token and publisher, then close the session."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._rendezvous_check is not None:
                self._rendezvous_check.cancel()
            handles = list(self._handles)
            publishers = list(self._publishers.values())
            self._publishers.clear()
        for h in handles:
            h.close()
        for p in publishers:
            try:
                p.undeclare()
            except Exception:
                pass
        try:
            self._session.close()
        except Exception as e:  # pragma: no cover
            log.debug("session close: %s", e)
        _OPEN_BUSES.discard(self)

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    async def __aenter__(self) -> Bus:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def _check_open(self) -> None:
        if self._closed:
            raise TransportError("the bus is closed")

    def _keep(self, h: Handle) -> Handle:
        with self._lock:
            if self._closed:
                h.close()
                raise TransportError("the bus is closed")
            self._handles.add(h)
        return h

    def _forget(self, h: Handle) -> None:
        with self._lock:
            self._handles.discard(h)

    # ---- rejection and callback bookkeeping -------------------------------------------------

    def _reject(self, key: str, err: DecodeError) -> None:
        reason = _reason(err)
        with self._lock:
            # bounded: a sender spraying random keys must not grow the counter without end
            slot = (
                (key, reason)
                if len(self.rejected) < _MAX_REJECT_KEYS or (key, reason) in self.rejected
                else ("*", reason)
            )
            self.rejected[slot] += 1
            first = slot not in self._warned
            self._warned.add(slot)
        log.log(logging.WARNING if first else logging.DEBUG, "rejected payload on %s: %s", key, err)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def _callback_failed(self, fn: Any, exc: BaseException) -> None:
        with self._lock:
            self.callback_errors += 1
        log.error("callback %r failed", fn, exc_info=exc)

    def _call(self, fn: Callable[..., Any], *args: Any) -> None:
        try:
            result = fn(*args)
        except Exception as e:
            self._callback_failed(fn, e)
            return
        if inspect.isawaitable(result):  # an async callback: run it as a task on this loop
            try:
                task = asyncio.ensure_future(result)
            except RuntimeError as e:  # no loop on this (Zenoh) thread
                if inspect.iscoroutine(result):
                    result.close()
                self._callback_failed(fn, TransportError(f"an async callback needs loop= ({e})"))
                return

            def done(t: asyncio.Future) -> None:
                if not t.cancelled() and t.exception() is not None:
                    self._callback_failed(fn, t.exception())  # type: ignore[arg-type]

            task.add_done_callback(done)

    def _dispatcher(
        self, callback: Callable[..., Any], loop: asyncio.AbstractEventLoop | None
    ) -> Callable[..., None]:
        if loop is None:
            return lambda *args: self._call(callback, *args)

        def dispatch(*args: Any) -> None:
            try:
                loop.call_soon_threadsafe(self._call, callback, *args)
            except RuntimeError:  # loop closed
                pass

        return dispatch

    def _decode(self, key: str, msg_type: type[M], payload: bytes) -> M | None:
        try:
            return codec.decode(msg_type, payload)
        except DecodeError as e:
            self._reject(key, e)
            return None

    # ---- publish / subscribe ----------------------------------------------------------------

    def put(
        self,
        key: str,
        msg: codec.Message,
        *,
        block: bool = True,
        express: bool = False,
        priority: Literal["normal", "high"] | None = None,
    ) -> None:
        """Publish ``msg`` on ``key`` (a concrete key from :mod:`couav.transport.keys`).

        ``block`` (default): under congestion, wait for the queue rather than drop (Zenoh's own
        default drops, which would lose a command after a burst). ``block=False`` suits telemetry
        where the next sample supersedes this one. ``priority`` defaults to ``"high"`` for
        high-priority commands and critical/emergency events, else ``"normal"``.
        """
        if priority is None:
            urgent = (isinstance(msg, Command) and msg.priority == "high") or (
                isinstance(msg, Event) and msg.severity in ("critical", "emergency")
            )
            priority = "high" if urgent else "normal"
        self.put_raw(key, codec.encode(msg), block=block, express=express, priority=priority)

    def put_raw(
        self,
        key: str,
        payload: bytes,
        *,
        block: bool = True,
        express: bool = False,
        priority: Literal["normal", "high"] = "normal",
    ) -> None:
        """Publish raw bytes (tools and tests; couav code uses :meth:`put`)."""
        self._check_open()
        opts = (block, express, priority)
        try:
            pub = self._publishers.get((key, opts))
            if pub is None:
                with self._lock:
                    self._check_open()
                    pub = self._publishers.get((key, opts))
                    if pub is None and len(self._publishers) < 4096:
                        pub = self._session.declare_publisher(
                            key,
                            congestion_control=zenoh.CongestionControl.BLOCK
                            if block
                            else zenoh.CongestionControl.DROP,
                            priority=_PRIORITY[priority],
                            express=express,
                        )
                        self._publishers[(key, opts)] = pub
            if pub is not None:
                pub.put(payload)
            else:  # very many distinct keys: do not cache
                self._session.put(
                    key,
                    payload,
                    express=express,
                    priority=_PRIORITY[priority],
                    congestion_control=zenoh.CongestionControl.BLOCK
                    if block
                    else zenoh.CongestionControl.DROP,
                )
        except zenoh.ZError as e:
            raise TransportError(f"put on {key!r} failed: {e}") from None

    def wait_matching(self, key: str, timeout: float = 5.0) -> bool:
        """Block until some subscriber matches ``key`` (so a first put is not lost); False on
        timeout."""
        self._check_open()
        with self._lock:
            pub = self._publishers.get((key, "probe"))
            if pub is None:
                pub = self._session.declare_publisher(key)
                self._publishers[(key, "probe")] = pub
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pub.matching_status.matching:
                return True
            time.sleep(0.01)
        return False

    def subscribe(
        self,
        keyexpr: str,
        msg_type: type[M],
        callback: Callable[[str, M], Any],
        *,
        loop: asyncio.AbstractEventLoop | None = None,
        on_reject: Callable[[str, bytes, DecodeError], Any] | None = None,
    ) -> Handle:
        """Call ``callback(key, msg)`` for every valid ``msg_type`` on ``keyexpr``.

        Invalid payloads are counted in :attr:`rejected`, logged, and passed to
        ``on_reject(key, payload, error)`` if given (an agent acks a bad command with it).
        """
        self._check_open()
        deliver = self._dispatcher(callback, loop)
        rejected = self._dispatcher(on_reject, loop) if on_reject is not None else None

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            try:
                msg = codec.decode(msg_type, payload)
            except DecodeError as e:
                self._reject(key, e)
                if rejected is not None:
                    rejected(key, payload, e)
                return
            deliver(key, msg)

        try:
            sub = self._session.declare_subscriber(keyexpr, zenoh.handlers.Callback(on_sample))
        except zenoh.ZError as e:
            raise TransportError(f"subscribe to {keyexpr!r} failed: {e}") from None
        return self._keep(Handle(self, sub, f"subscriber {keyexpr}"))

    def stream(
        self, keyexpr: str, msg_type: type[M], *, maxsize: int = 10_000
    ) -> Stream[tuple[str, M]]:
        """Async iterator of ``(key, msg)`` on ``keyexpr``; call from a running event loop."""
        loop = _running_loop("stream")
        s: Stream[tuple[str, M]] = Stream(loop, maxsize)
        s._handle = self.subscribe(keyexpr, msg_type, lambda k, m: s._push_threadsafe((k, m)))
        return s

    # ---- liveliness -------------------------------------------------------------------------

    def declare_liveliness(self, key: str) -> Handle:
        """Declare a liveliness token on ``key`` (e.g. ``keys.alive(id)``); gone on close or
        death."""
        self._check_open()
        try:
            token = self._session.liveliness().declare_token(key)
        except zenoh.ZError as e:
            raise TransportError(f"liveliness token {key!r} failed: {e}") from None
        return self._keep(Handle(self, token, f"token {key}"))

    def watch_liveliness(
        self,
        pattern: str,
        on_change: Callable[[str, bool], Any],
        *,
        history: bool = True,
        loop: asyncio.AbstractEventLoop | None = None,
    ) -> Handle:
        """Call ``on_change(key, alive)`` when a token matching ``pattern`` appears or goes.

        With ``history`` (default) the tokens already alive are reported first.
        """
        self._check_open()
        deliver = self._dispatcher(on_change, loop)

        def on_sample(sample: zenoh.Sample) -> None:
            deliver(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        try:
            sub = self._session.liveliness().declare_subscriber(
                pattern, zenoh.handlers.Callback(on_sample), history=history
            )
        except zenoh.ZError as e:
            raise TransportError(f"liveliness subscriber {pattern!r} failed: {e}") from None
        return self._keep(Handle(self, sub, f"liveliness subscriber {pattern}"))

    def liveliness_stream(self, pattern: str, *, history: bool = True) -> Stream[tuple[str, bool]]:
        """Async iterator of ``(key, alive)``; call from a running event loop."""
        loop = _running_loop("liveliness_stream")
        s: Stream[tuple[str, bool]] = Stream(loop, 10_000)
        s._handle = self.watch_liveliness(
            pattern, lambda k, a: s._push_threadsafe((k, a)), history=history
        )
        return s

    def alive(self, pattern: str, timeout: float = 1.0) -> list[str]:
        """Keys of the tokens matching ``pattern`` alive now (a liveliness query; blocking)."""
        self._check_open()
        try:
            replies = self._session.liveliness().get(pattern, timeout=timeout)
            out = []
            for reply in replies:
                if reply.ok is not None:
                    out.append(str(reply.ok.key_expr))
            return sorted(set(out))
        except zenoh.ZError as e:
            raise TransportError(f"liveliness query {pattern!r} failed: {e}") from None

    # ---- queries ----------------------------------------------------------------------------

    def queryable(
        self,
        key: str,
        msg_type: type[M],
        handler: Callable[[str, M], Any],
        *,
        loop: asyncio.AbstractEventLoop | None = None,
        handler_timeout: float = 5.0,
    ) -> Handle:
        """Answer queries on ``key``: ``handler(query_key, request)`` returns the reply.

        The handler returns a message (sent on the query's key if that is concrete, else on
        ``key``), a ``(reply_key, message)`` pair (for a wildcard queryable answering with a
        concrete key), or ``None`` for no reply. With ``loop=``, the handler runs on that
        event loop (it may be ``async``); the Zenoh thread waits up to ``handler_timeout``.
        A bad request or a handler error gets an error reply (the querier skips it).
        """
        self._check_open()
        wildcard = wildcard_query(key)

        def run_handler(qkey: str, request: M) -> Any:
            if loop is None:
                result = handler(qkey, request)
                if inspect.isawaitable(result):
                    raise TransportError("an async queryable handler needs loop=")
                return result

            async def call() -> Any:
                result = handler(qkey, request)
                return await result if inspect.isawaitable(result) else result

            return asyncio.run_coroutine_threadsafe(call(), loop).result(handler_timeout)

        def on_query(query: zenoh.Query) -> None:
            qkey = str(query.key_expr)
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                try:
                    request = codec.decode(msg_type, payload)
                except DecodeError as e:
                    self._reject(qkey, e)
                    _reply_err(query, f"bad request: {e}")
                    return
                reply = run_handler(qkey, request)
                if reply is None:
                    return
                if isinstance(reply, tuple):
                    reply_key, reply = reply
                else:
                    reply_key = key if wildcard_query(qkey) and not wildcard else qkey
                query.reply(reply_key, codec.encode(reply))
            except Exception as e:
                with self._lock:
                    self.callback_errors += 1
                log.exception("queryable %s handler failed", key)
                _reply_err(query, f"handler failed: {type(e).__name__}: {e}")
            finally:
                query.drop()

        try:
            q = self._session.declare_queryable(key, zenoh.handlers.Callback(on_query))
        except zenoh.ZError as e:
            raise TransportError(f"queryable {key!r} failed: {e}") from None
        return self._keep(Handle(self, q, f"queryable {key}"))

    def _start_query(
        self,
        keyexpr: str,
        msg: codec.Message,
        reply_type: type[M],
        timeout: float,
        done: Callable[[list[QueryReply[M]]], None],
    ) -> None:
        self._check_open()
        payload = codec.encode(msg)
        replies: list[QueryReply[M]] = []
        lock = threading.Lock()

        def on_reply(reply: zenoh.Reply) -> None:
            sample = reply.ok
            if sample is None:
                err = reply.err
                log.debug("error reply to %s: %s", keyexpr, err.payload.to_string() if err else "?")
                return
            key = str(sample.key_expr)
            decoded = self._decode(key, reply_type, sample.payload.to_bytes())
            if decoded is not None:
                rid = reply.replier_id
                with lock:
                    replies.append(QueryReply(key, decoded, str(rid.zid) if rid else None))

        def on_done() -> None:
            with lock:
                got = list(replies)
            done(got)

        try:
            self._session.get(
                keyexpr,
                zenoh.handlers.Callback(on_reply, on_done),
                payload=payload,
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=timeout,
            )
        except zenoh.ZError as e:
            raise TransportError(f"query {keyexpr!r} failed: {e}") from None

    async def query(
        self, keyexpr: str, msg: codec.Message, reply_type: type[M], timeout: float = 1.0
    ) -> list[QueryReply[M]]:
        """Ask every queryable matching ``keyexpr``; return each valid reply (``.key``, ``.msg``)
        once all answered or after ``timeout`` seconds. No reply gives ``[]``, not an error."""
        loop = _running_loop("query")
        fut: asyncio.Future[list[QueryReply[M]]] = loop.create_future()

        def done(got: list[QueryReply[M]]) -> None:
            def resolve() -> None:
                if not fut.done():
                    fut.set_result(got)

            try:
                loop.call_soon_threadsafe(resolve)
            except RuntimeError:
                pass

        self._start_query(keyexpr, msg, reply_type, timeout, done)
        return await asyncio.wait_for(fut, timeout + 2.0)

    def query_sync(
        self, keyexpr: str, msg: codec.Message, reply_type: type[M], timeout: float = 1.0
    ) -> list[QueryReply[M]]:
        """Blocking :meth:`query`, for code without an event loop (CLI, tests)."""
        event = threading.Event()
        box: list[list[QueryReply[M]]] = []

        def done(got: list[QueryReply[M]]) -> None:
            box.append(got)
            event.set()

        self._start_query(keyexpr, msg, reply_type, timeout, done)
        if not event.wait(timeout + 2.0):
            raise TransportError(f"query {keyexpr!r} did not finish")
        return box[0]


def wildcard_query(key: str) -> bool:
    return "*" in key or "$" in key


def _reply_err(query: zenoh.Query, text: str) -> None:
    try:
        query.reply_err(text.encode()[:1024])
    except Exception as e:  # pragma: no cover - querier gone
        log.debug("reply_err: %s", e)


def _running_loop(what: str) -> asyncio.AbstractEventLoop:
    try:
        return asyncio.get_running_loop()
    except RuntimeError:
        raise TransportError(f"Bus.{what}() needs a running asyncio event loop") from None


__all__ = ["Bus", "BusConfig", "Handle", "Stream", "QueryReply", "free_port", "CouavError"]
