"""A separate process that speaks for a few UAVs on the real bus: the monitor's tests drive it.

Each UAV flies a circle around home (position, heading, velocity, battery that
drains), declares its liveliness token, publishes Status at ``--rate`` Hz, answers the
ground's pings and acknowledges every Command it receives (``done``). Lines on stdin steer it:

- ``garbage ID``: ID's next statuses are random bytes (until ``sane ID``)
- ``vanish ID``: ID stops talking and its liveliness token goes (a crash)
- ``stop ID``: ID stops in order, as an agent does: its ``agent_stopping`` event, then the token
- ``park ID``: ID sits at home (labels of UAVs on one spot)
- ``pause ID TASK`` / ``gpsbad ID`` / ``target ID EAST NORTH``: status flags and a go-to target
- ``event ID SEVERITY KIND [k=v ...] TEXT``: publish an Event (``k=v`` words go to its data)
- ``held ID TEXT`` / ``avoids ID``: a safety service of its agent holds it (TEXT, the agent's
  words) / it takes its share of every avoidance
- ``mute ID``: ID stops answering pings (a lossy ground link; its statuses still come)
- ``ack ID STATE REASON``: ID answers its next commands with STATE (any word) and REASON
- ``sync TASK STEP ID``: publish a step arrival
- ``quit``
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time

from couav.transport import Bus, BusConfig, keys
from couav.transport.schemas import Ack, Command, Event, Ping, Pong, Status, SyncArrival

HOME = (47.397742, 8.545594, 488.0)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", type=int, required=True)
    ap.add_argument("--uavs", default="uav1,uav2")
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--radius", type=float, default=20.0)
    ap.add_argument("--speed", type=float, default=5.0)
    ap.add_argument("--spacing", type=float, default=30.0, help="east metres between circles")
    args = ap.parse_args()
    ids = args.uavs.split(",")
    bus = Bus(BusConfig.for_test(None, [args.connect]))
    tokens = {u: bus.declare_liveliness(keys.alive(u)) for u in ids}
    mode = {u: "ok" for u in ids}
    flags: dict[str, dict] = {u: {} for u in ids}
    lock = threading.Lock()
    out_lock = threading.Lock()
    last_cmd: dict[str, str] = {}
    answers: dict[str, tuple[str, str]] = {}

    def say(line: str) -> None:  # callbacks run on several threads: one whole line at a time
        with out_lock:
            sys.stdout.write(line + "\n")
            sys.stdout.flush()

    def on_cmd(key: str, cmd: Command) -> None:
        uav = keys.parse_uav_id(key, "cmd")
        with lock:
            if mode.get(uav) != "ok":
                return
            last_cmd[uav] = cmd.kind
        state, reason = answers.get(uav, ("done", f"{cmd.kind} done"))
        bus.put(
            keys.ack(uav),
            Ack(cmd_id=cmd.cmd_id, state=state, reason=reason, t=time.time(), id=uav),
        )
        say(f"cmd {uav} {cmd.kind} {cmd.cmd_id}")

    def on_ping(key: str, ping: Ping) -> Pong | None:
        uav = keys.parse_uav_id(key, "ping")
        with lock:
            if mode.get(uav) != "ok" or flags[uav].get("mute"):
                return None
        return Pong(id=uav, t=ping.t, seq=ping.seq, t_reply=time.time())

    for u in ids:
        bus.subscribe(keys.cmd(u), Command, on_cmd)
        bus.queryable(keys.ping(u), Ping, on_ping)

    def commands() -> None:
        for line in sys.stdin:
            parts = line.split()
            if not parts:
                continue
            with lock:
                if parts[0] == "quit":
                    mode["__quit"] = "quit"
                    return
                if parts[0] == "garbage":
                    mode[parts[1]] = "garbage"
                elif parts[0] == "sane":
                    mode[parts[1]] = "ok"
                elif parts[0] == "vanish":
                    mode[parts[1]] = "gone"
                    tokens.pop(parts[1]).close()
                elif parts[0] == "ack":
                    answers[parts[1]] = (parts[2], " ".join(parts[3:]))
                elif parts[0] == "held":
                    flags[parts[1]]["held"] = " ".join(parts[2:])
                elif parts[0] == "avoids":
                    flags[parts[1]]["avoids"] = True
                elif parts[0] == "mute":
                    flags[parts[1]]["mute"] = True
                elif parts[0] == "park":
                    flags[parts[1]]["park"] = True
                elif parts[0] == "pause":
                    flags[parts[1]].update(paused=True, task=parts[2])
                elif parts[0] == "gpsbad":
                    flags[parts[1]]["gps_ok"] = False
                elif parts[0] == "target":
                    flags[parts[1]]["target"] = (float(parts[2]), float(parts[3]))
            if parts[0] == "stop":
                with lock:
                    mode[parts[1]] = "gone"
                bus.put(
                    keys.event(parts[1]),
                    Event(
                        id=parts[1],
                        t=time.time(),
                        severity="info",
                        kind="agent_stopping",
                        message="agent stopping in order: UAV on the ground",
                    ),
                )
                time.sleep(0.05)
                tokens.pop(parts[1]).close()
            if parts[0] == "event":
                words = parts[4:]
                data = {}
                while words and "=" in words[0]:
                    k, _, v = words.pop(0).partition("=")
                    data[k] = int(v) if v.isdigit() else v
                bus.put(
                    keys.event(parts[1]),
                    Event(
                        id=parts[1],
                        t=time.time(),
                        severity=parts[2],
                        kind=parts[3],
                        message=" ".join(words),
                        data=data,
                    ),
                )
            elif parts[0] == "sync":
                task, step, uav = parts[1], int(parts[2]), parts[3]
                bus.put(
                    keys.sync(task, step, uav),
                    SyncArrival(task_id=task, step=step, id=uav, t=time.time(), incarnation="x"),
                )
            say(f"did {' '.join(parts)}")

    threading.Thread(target=commands, daemon=True).start()
    print(f"fake uavs ready pid={os.getpid()}", flush=True)
    t0 = time.monotonic()
    period = 1.0 / args.rate
    from couav.geo import GeoPoint, LocalFrame

    frame = LocalFrame(GeoPoint(*HOME))
    omega = args.speed / args.radius
    try:
        while mode.get("__quit") != "quit":
            t = time.monotonic() - t0
            for i, u in enumerate(ids):
                with lock:
                    m = mode[u]
                    held = last_cmd.get(u) in ("hold", "land", "rtl")
                if m == "gone":
                    continue
                if m == "garbage":
                    bus.put_raw(keys.status(u), os.urandom(40))
                    continue
                f = flags[u]
                phase = 0.0 if held else omega * t + i * 2 * math.pi / len(ids)
                cx, cy = args.spacing * i, 0.0
                e, n = cx + args.radius * math.cos(phase), cy + args.radius * math.sin(phase)
                ve, vn = (
                    (0.0, 0.0)
                    if held
                    else (-args.speed * math.sin(phase), args.speed * math.cos(phase))
                )
                if f.get("park"):
                    e, n, ve, vn = 0.0, 0.0, 0.0, 0.0
                lat, lon, alt = frame.to_geodetic(e, n, 20.0)
                target = {}
                if "target" in f:
                    tl, to, ta = frame.to_geodetic(*f["target"], 20.0)
                    target = dict(
                        target_lat=float(tl),
                        target_lon=float(to),
                        target_alt=float(ta),
                        target_speed=args.speed,
                    )
                safety = {k: f[k] for k in ("held", "avoids") if k in f}  # set: #15's fields
                heading = math.degrees(math.atan2(ve, vn)) % 360.0
                bus.put(
                    keys.status(u),
                    Status(
                        id=u,
                        t=time.time(),
                        vt=t,
                        lat=float(lat),
                        lon=float(lon),
                        alt=float(alt),
                        rel_alt=20.0,
                        vx=ve,
                        vy=vn,
                        vz=0.0,
                        heading=heading,
                        armed=True,
                        mode="HOLD" if held else "MISSION",
                        in_air=True,
                        battery_v=16.4 - 0.01 * t,
                        battery_a=12.0,
                        battery_pct=max(0.0, 95.0 - 0.1 * t),
                        gps_ok=f.get("gps_ok", True),
                        step=1,
                        task=f.get("task", "search"),
                        paused=f.get("paused", False),
                        home_lat=HOME[0],
                        home_lon=HOME[1],
                        home_alt=HOME[2],
                        **target,
                        **safety,
                    ),
                )
            time.sleep(period)
    finally:
        bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
