"""Agents hosted in one process (couav.agent.host), driven from a test: a file ``stop-ID``
appearing in CONTROL_DIR stops that agent alone, as SIGTERM stops one agent process; SIGTERM stops
them all.

    python tests/agent/hosted_driver.py CONTROL_DIR BASE_PORT ID,ID,... [PARAMS.json]
"""

from __future__ import annotations

import asyncio
import signal
import sys
from pathlib import Path

from couav.agent.agent import AgentConfig
from couav.agent.host import AgentHost
from couav.agent.params import AgentParams, load_params_file


async def main(control: Path, base_port: int, ids: list[str], params: AgentParams) -> int:
    configs = [
        AgentConfig(uav_id=u, autopilot_url=f"udpin://127.0.0.1:{base_port + i + 1}", params=params)
        for i, u in enumerate(ids)
    ]
    host = AgentHost(configs, list(range(1, len(ids) + 1)))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGTERM, stop.set)

    async def commands() -> None:
        stopped: set[str] = set()
        while True:  # ends when the host does (cancelled)
            for u in ids:
                if u not in stopped and (control / f"stop-{u}").exists():
                    stopped.add(u)
                    print(f"stopping {u}", flush=True)
                    host.stop(u)
            await asyncio.sleep(0.1)

    feeder = asyncio.create_task(commands())
    try:
        await host.run(
            stop, lambda a: print(f"hosted {a.uav_id} connected (bus {a.bus.zid})", flush=True)
        )
    finally:
        feeder.cancel()
    for uid, e in host.errors.items():
        print(f"hosted {uid} failed: {e}", flush=True)
    return 1 if host.errors else 0


if __name__ == "__main__":
    params = load_params_file(sys.argv[4]) if len(sys.argv) > 4 else AgentParams()
    sys.exit(asyncio.run(main(Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3].split(","), params)))
