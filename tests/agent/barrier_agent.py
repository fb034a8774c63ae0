"""A stand-in agent for the barrier tests: one process, one Zenoh session, one liveliness token.

Usage: barrier_agent.py UAV_ID INCARNATION CONFIG_JSON. Reads JSON commands on stdin:
  {"op": "join", "task": T, "members": [...], "policy": "abort"|"continue", "steps": N, "grace": s}
  {"op": "arrive", "task": T, "step": k}   (runs in the background; many may be pending)
  {"op": "finish", "task": T}
and prints: "ready", "joined T", "released T k ARRIVED_AT RELEASED_AT", "aborted T k REASON",
"lost T UAV STEP", "timeout T k". Times are time.monotonic() (system-wide on Linux).
Exits when stdin closes, closing every barrier and the session.
"""

import asyncio
import json
import sys

from couav.agent.step_sync import StepAborted, StepBarrier
from couav.errors import CouavTimeout
from couav.transport import keys
from couav.transport.bus import Bus
from couav.transport.config import BusConfig


def say(*parts) -> None:
    print(*parts, flush=True)


async def main(uav: str, incarnation: str, config: BusConfig) -> None:
    loop = asyncio.get_running_loop()
    barriers: dict[str, StepBarrier] = {}
    pending: set[asyncio.Task] = set()
    with Bus(config) as bus:
        bus.declare_liveliness(keys.alive(uav))
        say("ready")

        async def arrive(task: str, step: int) -> None:
            try:
                r = await barriers[task].arrive_and_wait(step, timeout=20.0)
                say("released", task, step, f"{r.arrived_at:.6f}", f"{r.released_at:.6f}")
            except StepAborted as e:
                say("aborted", task, step, e.reason)
            except CouavTimeout:
                say("timeout", task, step)

        reader = asyncio.StreamReader()
        await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
        try:
            while line := await reader.readline():
                cmd = json.loads(line)
                task = cmd["task"]
                if cmd["op"] == "join":
                    b = StepBarrier(
                        bus,
                        task,
                        uav,
                        cmd["members"],
                        incarnation=incarnation,
                        policy=cmd["policy"],
                        steps=cmd.get("steps"),
                        join_grace_s=cmd.get("grace", 5.0),
                        on_member_lost=lambda lost, t=task: say("lost", t, lost.uav_id, lost.step),
                    )
                    barriers[task] = await b.start()
                    say("joined", task)
                elif cmd["op"] == "arrive":
                    t = asyncio.ensure_future(arrive(task, cmd["step"]))
                    pending.add(t)
                    t.add_done_callback(pending.discard)
                elif cmd["op"] == "finish":
                    barriers[task].finish()
                    say("finished", task)
        finally:
            for t in pending:
                t.cancel()
            for b in barriers.values():
                b.close()


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], sys.argv[2], BusConfig(**json.loads(sys.argv[3]))))
