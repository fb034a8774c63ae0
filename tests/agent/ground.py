"""Test-side ground station: one Bus that sends commands and collects status, acks and events."""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable

from couav.transport import codec, keys
from couav.transport.bus import Bus, BusConfig
from couav.transport.replay import SendSequence, sender_name
from couav.transport.schemas import Ack, Event, GsHeartbeat, ParamSet, Status


class Ground:
    def __init__(self, uav_id: str, rendezvous_port: int) -> None:
        self.uav_id = uav_id
        self.bus = Bus(BusConfig.local(rendezvous_port))
        self.lock = threading.Lock()
        self.status: list[tuple[float, Status]] = []  # (monotonic receive time, status)
        self.acks: list[Ack] = []
        self.events: list[Event] = []
        self._ids = itertools.count(1)
        self.sender = sender_name("test")
        self._seq = SendSequence()
        self.bus.subscribe(
            keys.status(uav_id), Status, lambda k, m: self._add(self.status, (time.monotonic(), m))
        )
        self.ack_rx: dict[tuple[str, str], float] = {}  # (cmd_id, state) -> wall time received
        self.bus.subscribe(keys.ack(uav_id), Ack, self._on_ack)
        self.bus.subscribe(keys.event(uav_id), Event, lambda k, m: self._add(self.events, m))
        self._hb_stop = threading.Event()
        self._hb: threading.Thread | None = None

    def _on_ack(self, key: str, ack: Ack) -> None:
        with self.lock:
            self.ack_rx[(ack.cmd_id, ack.state)] = time.time()
            self.acks.append(ack)

    def _add(self, lst, item) -> None:
        with self.lock:
            lst.append(item)

    def close(self) -> None:
        self.stop_heartbeat()
        self.bus.close()

    # ---- sending --------------------------------------------------------------------------
    def send(self, kind: str, priority: str = "normal", cmd_id: str | None = None, **args) -> str:
        """Send a command as any peer may: the bytes go out unchecked (a bad one too), so that
        what the agent refuses is the agent's doing."""
        cmd_id = cmd_id or f"c{next(self._ids)}"
        self.send_raw(
            {
                "cmd_id": cmd_id,
                "action": {**args, "kind": kind},
                "priority": priority,
                "seq": self._seq.next(),
                "t": time.time(),
                "sender": self.sender,
            }
        )
        return cmd_id

    def send_raw(self, body: dict) -> None:
        import msgpack

        payload = {"_k": "command", "_v": codec.VERSION, **body}
        self.bus.put_raw(keys.cmd(self.uav_id), msgpack.packb(payload))

    def set_params(self, **values) -> None:
        self.bus.put(keys.param(self.uav_id), codec.convert(values, ParamSet))

    def start_heartbeat(self, period_s: float = 0.2) -> None:
        def beat():
            for seq in itertools.count():
                if self._hb_stop.wait(period_s):
                    return
                self.bus.put(
                    keys.gs_heartbeat(), GsHeartbeat(t=time.time(), seq=seq, sender="test")
                )

        self._hb_stop.clear()
        self._hb = threading.Thread(target=beat, daemon=True)
        self._hb.start()

    def stop_heartbeat(self) -> None:
        self._hb_stop.set()
        if self._hb is not None:
            self._hb.join(2)
            self._hb = None

    # ---- waiting --------------------------------------------------------------------------
    def wait(self, pred: Callable[[], object], timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                got = pred()
            if got:
                return got
            time.sleep(0.02)
        raise AssertionError(
            f"timed out after {timeout:g} s waiting for {what}; last status: {self.last()}; "
            f"acks: {[(a.cmd_id, a.state, a.reason) for a in self.acks[-6:]]}; "
            f"events: {[(e.kind, e.message) for e in self.events[-6:]]}"
        )

    def last(self) -> Status | None:
        with self.lock:
            return self.status[-1][1] if self.status else None

    def ack(self, cmd_id: str, state: str, timeout: float = 10.0) -> Ack:
        return self.wait(
            lambda: next((a for a in self.acks if a.cmd_id == cmd_id and a.state == state), None),
            timeout,
            f"ack {state} of {cmd_id}",
        )

    def final(self, cmd_id: str, timeout: float = 30.0) -> Ack:
        return self.wait(
            lambda: next(
                (
                    a
                    for a in self.acks
                    if a.cmd_id == cmd_id and a.state in ("done", "failed", "rejected", "refused")
                ),
                None,
            ),
            timeout,
            f"final ack of {cmd_id}",
        )

    def event(self, kind: str, timeout: float = 10.0) -> Event:
        return self.wait(
            lambda: next((e for e in self.events if e.kind == kind), None), timeout, f"event {kind}"
        )

    def status_where(self, pred: Callable[[Status], bool], timeout: float, what: str) -> Status:
        """The first status received from now on that satisfies ``pred``.

        Only statuses that arrive after the call count: one from before (a hover before a breach,
        say) would otherwise answer for the state the test is waiting for.
        """
        with self.lock:
            start = len(self.status)
        return self.wait(
            lambda: next((s for _, s in self.status[start:] if pred(s)), None), timeout, what
        )
