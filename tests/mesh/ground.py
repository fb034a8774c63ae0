"""The ground station of the mesh tests and bench: one Fleet in the ground station's namespace.

Usage (inside the namespace): ground.py DEPLOYMENT_FILE. Reads JSON lines on stdin, each run in
the background, and prints one line per result (times are time.time(), one clock for every
namespace of the machine):

  {"op": "ready", "uavs": [...]}                     -> "ready"
  {"op": "cmd", "uav": U, "kind": K, "args": {...}, "timeout": S}
                                                     -> "ack U STATE T" (wait done) or "error ..."
  {"op": "task", "task": {...}}                      -> "task {report}"
  {"op": "status", "uav": U}                         -> "status {json}"
  {"op": "counters"}                                 -> "counters {retransmissions, ack_polls}"

and, as they happen, "alive U true|false T" for every liveliness change and "heard U T ST" for
the first status from U after each time it came back (ST: that status's own time). Exits when
stdin closes.
"""

import asyncio
import json
import sys
import time

import msgspec

from couav.swarm.distribute import run_task
from couav.swarm.fleet import Fleet
from couav.swarm.validate import check_task
from couav.transport.deployment import bus_config_from_file


def say(*parts) -> None:
    print(*parts, flush=True)


async def main(config_path: str) -> None:
    loop = asyncio.get_running_loop()
    pending: set[asyncio.Task] = set()
    fresh: set[str] = set()  # came back, no status since
    async with Fleet(bus_config_from_file(config_path), name="ground", command_timeout=60) as fleet:

        def on_alive(change) -> None:
            uav, alive = change
            say("alive", uav, "true" if alive else "false", f"{time.time():.3f}")
            if alive:
                fresh.add(uav)

        def on_status(st) -> None:
            if st.id in fresh:
                fresh.discard(st.id)
                say("heard", st.id, f"{time.time():.3f}", f"{st.t:.3f}")

        fleet.on_alive(on_alive)
        fleet.on_status(on_status)

        async def do(cmd: dict) -> None:
            op = cmd["op"]
            try:
                if op == "ready":
                    await fleet.wait_for_uavs(cmd["uavs"], timeout=cmd.get("timeout", 90))
                    await fleet.until(
                        lambda: all(fleet.status(u).gps_ok for u in cmd["uavs"]), 60, "GPS fixes"
                    )
                    say("ready")
                elif op == "cmd":
                    ack = await fleet.command_one(
                        cmd["uav"],
                        cmd["kind"],
                        cmd.get("args", {}),
                        wait="done",
                        timeout=cmd.get("timeout", 60),
                    )
                    say("ack", cmd["uav"], ack.state, f"{time.time():.3f}")
                elif op == "task":
                    rep = await run_task(fleet, check_task(cmd["task"]), timeout=300)
                    states = {u: [p.state, p.reason] for u, p in rep.uavs.items()}
                    say("task", json.dumps({"completed": rep.completed, "states": states}))
                elif op == "status":
                    st = fleet.status(cmd["uav"])
                    say("status", json.dumps(msgspec.structs.asdict(st) if st else None))
                elif op == "counters":
                    c = {"retransmissions": fleet.retransmissions, "ack_polls": fleet.ack_polls}
                    say("counters", json.dumps(c))
            except Exception as e:  # the test reads the line; the ground station goes on
                say("error", op, f"{type(e).__name__}: {e}".replace("\n", " "))

        reader = asyncio.StreamReader()
        await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
        say("started")
        try:
            while line := await reader.readline():
                t = asyncio.ensure_future(do(json.loads(line)))
                pending.add(t)
                t.add_done_callback(pending.discard)
        finally:
            for t in pending:
                t.cancel()


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1]))
