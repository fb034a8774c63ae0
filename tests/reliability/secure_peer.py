"""One process of a secured deployment, driven by the reliability tests and bench.

``python secure_peer.py CONFIG_JSON ROLE [KEY...]`` opens a Bus with the BusConfig fields in
CONFIG_JSON (``{"deployment": FILE, "identity": NAME}`` takes them from a deployment file).
It prints ``READY`` once open, or ``REFUSED <error>`` and exits 3 when the session cannot open.

- ``listen KEY...``: print ``GOT <key> <cmd_id or seq>`` for each message received on the keys
  (Command on cmd, ParamSet on param, TaskAssignment on task, Status on status).
- ``put``: for each stdin line ``KEY TAG`` put a message of the key's kind tagged TAG, print
  ``SENT``.
"""

from __future__ import annotations

import json
import sys
import threading
import time

from couav.errors import CouavError
from couav.transport import Bus, BusConfig
from couav.transport import schemas as m
from couav.transport.actions import parse as parse_action
from couav.transport.deployment import Deployment


def _num(tag: str) -> int:
    tail = tag.rsplit("-", 1)[-1]
    return int(tail) if tail.isdigit() else 0


def message_for(key: str, tag: str):
    kind = key.rsplit("/", 1)[-1]
    uav = key.split("/")[1]
    if kind == "cmd":
        return m.Command(cmd_id=tag, action=parse_action("arm", {}), t=time.time(), sender="test")
    if kind == "param":
        return m.ParamSet(status_rate_hz=5.0, seq=_num(tag))
    if kind == "task":
        return m.TaskAssignment(
            task_id="t1", uav_id=uav, members=(uav,), policy="abort", actions=(), t=float(_num(tag))
        )
    if kind == "status":
        return m.Status(
            id=uav,
            t=time.time(),
            vt=0.0,
            lat=47.0,
            lon=8.0,
            alt=500.0,
            rel_alt=0.0,
            vx=0.0,
            vy=0.0,
            vz=0.0,
            heading=0.0,
            armed=False,
            mode="HOLD",
            in_air=False,
            battery_pct=90.0,
            queue_len=_num(tag),
        )
    raise SystemExit(f"no message for {key}")


TYPES = {"cmd": m.Command, "param": m.ParamSet, "task": m.TaskAssignment, "status": m.Status}


def tag_of(msg) -> str:
    if isinstance(msg, m.TaskAssignment):
        return str(int(msg.t))
    if isinstance(msg, m.Status):
        return str(msg.queue_len)
    for name in ("cmd_id", "seq"):
        if hasattr(msg, name):
            return str(getattr(msg, name))
    return "?"


def main() -> int:
    conf = json.loads(sys.argv[1])
    role, keys_ = sys.argv[2], sys.argv[3:]
    try:
        if "deployment" in conf:
            config = Deployment.from_file(conf["deployment"]).bus_config(conf["identity"])
            if conf.get(
                "override"
            ):  # the tests' forgeries: another identity's password, no certificate
                config = config.replace(**conf["override"])
        else:
            config = BusConfig(**conf)
        bus = Bus(config)
    except CouavError as e:
        print(f"REFUSED {e}"[:300], flush=True)
        return 3
    lock = threading.Lock()

    def say(line: str) -> None:
        with lock:
            print(line, flush=True)

    with bus:
        if role == "listen":
            for key in keys_:
                bus.subscribe(
                    key, TYPES[key.rsplit("/", 1)[-1]], lambda k, msg: say(f"GOT {k} {tag_of(msg)}")
                )
            say("READY")
            for _ in sys.stdin:
                pass
        elif role == "put":
            say("READY")
            for line in sys.stdin:
                key, tag = line.split()
                bus.put(key, message_for(key, tag))
                say(f"SENT {key} {tag}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
