"""A couav bus peer in its own process, driven by the transport tests.

``python transport_peer.py ROLE --config JSON [options]``: opens a Bus (``{"local": true}``
is :meth:`BusConfig.local`), does ROLE, prints
``READY <zid>`` once set up and then one line per thing it observed; exits when
stdin closes (its test ends) or on SIGTERM. Roles:

- ``status``: publish ``--count`` Status messages for ``--id`` at ``--rate`` Hz (after a match).
- ``alive``: hold the liveliness token of ``--id``.
- ``responder``: hold the token and answer ``ping`` and ``syncmsg`` queries for ``--id``.
- ``listen``: print every Status seen on ``couav/*/status`` as ``STATUS <id> <seq>``, every
  rejected payload as ``REJECTED <key> <total> <path>``, every Event as
  ``EVENT <id> <data.seq>``.
- ``mesh``: hold the token of ``--id``, publish its status at 5 Hz, print ``SEEN <id>`` per new id;
  on the stdin line ``report`` print ``HEARD <ids heard in the last second>``.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from couav.transport import Bus, BusConfig, keys
from couav.transport import schemas as m


def status(uav_id: str, seq: int = 0) -> m.Status:
    return m.Status(
        id=uav_id,
        t=time.time(),
        vt=float(seq),
        lat=47.0,
        lon=8.0,
        alt=500.0,
        rel_alt=10.0,
        vx=0.0,
        vy=0.0,
        vz=0.0,
        heading=90.0,
        armed=True,
        mode="HOLD",
        in_air=True,
        battery_pct=80.0,
        queue_len=seq,
    )


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role")
    ap.add_argument("--config", required=True, help="BusConfig fields as JSON")
    ap.add_argument("--id", default="uav1")
    ap.add_argument("--count", type=int, default=10)
    ap.add_argument("--rate", type=float, default=50.0)
    args = ap.parse_args()
    conf = json.loads(args.config)
    # {"local": true}: the zero-config default (rendezvous from $COUAV_RENDEZVOUS)
    config = BusConfig.local() if conf.pop("local", False) else BusConfig(**conf)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    out_lock = threading.Lock()
    heard: dict[str, float] = {}  # mesh role: id -> monotonic time of its last status

    def say(line: str) -> None:
        with out_lock:
            print(line, flush=True)

    def read_stdin() -> None:
        for line in sys.stdin:  # "report": which ids were heard in the last second
            if line.strip() == "report":
                now = time.monotonic()
                say("HEARD " + ",".join(sorted(i for i, t in list(heard.items()) if now - t < 1.0)))
        stop.set()

    threading.Thread(target=read_stdin, daemon=True).start()

    with Bus(config) as bus:
        if args.role == "status":
            key = keys.status(args.id)
            say(f"READY {bus.zid}")
            if not bus.wait_matching(key, 10):
                say("NOMATCH")
                return 1
            for i in range(args.count):
                bus.put(key, status(args.id, i))
                time.sleep(1.0 / args.rate)
            say("SENT")
        elif args.role == "alive":
            bus.declare_liveliness(keys.alive(args.id))
            say(f"READY {bus.zid}")
        elif args.role == "responder":
            bus.queryable(
                keys.ping(args.id),
                m.Ping,
                lambda k, r: m.Pong(id=args.id, t=r.t, seq=r.seq, t_reply=time.time()),
            )
            bus.queryable(
                keys.sync_msg(args.id),
                m.SyncMsg,
                lambda k, r: m.SyncMsgReply(id=args.id, info={"echo": r.info, "from": args.id}),
            )
            bus.declare_liveliness(keys.alive(args.id))
            say(f"READY {bus.zid}")
        elif args.role == "listen":
            bus.subscribe(
                keys.all_status(),
                m.Status,
                lambda k, s: say(f"STATUS {s.id} {s.queue_len}"),
                on_reject=lambda k, data, err: say(
                    f"REJECTED {k} {bus.rejected_total} {err.path or '-'}"
                ),
            )
            bus.subscribe(
                keys.all_events(),
                m.Event,
                lambda k, e: say(f"EVENT {e.id} {e.data.get('seq', -1)}"),
            )
            say(f"READY {bus.zid}")
        elif args.role == "mesh":
            seen: set[str] = set()

            def on_status(key: str, s: m.Status) -> None:
                heard[s.id] = time.monotonic()
                if s.id not in seen:
                    seen.add(s.id)
                    say(f"SEEN {s.id}")

            bus.subscribe(keys.all_status(), m.Status, on_status)
            bus.declare_liveliness(keys.alive(args.id))
            say(f"READY {bus.zid} {'HOLDER' if bus.holds_rendezvous else 'JOINER'}")
            i = 0
            while not stop.wait(0.2):
                bus.put(keys.status(args.id), status(args.id, i))
                i += 1
        else:
            say(f"unknown role {args.role}")
            return 2
        stop.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
