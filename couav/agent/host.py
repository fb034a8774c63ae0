"""Several agents in one process, for simulation: ``couav agent --id uav1,uav2,...``.

On a companion computer one agent is one process. A fleet rehearsed in simulation on one
small machine would pay twenty Python interpreters, twenty MAVSDK instances and twenty Zenoh
sessions meshed with each other for the same work; here the agents of one process share:

- one MAVSDK instance (:class:`~couav.agent.mavsdk_autopilot.MavsdkHub`): MAVSDK 4 serves
  many systems on many connections, told apart by system id;
- one Zenoh session, when the deployment gives the agents no identity of their own (the local
  rendezvous, an open deployment file). Each agent still declares its own liveliness token,
  subscriptions and queryables on it, has its own replay guard, command queue, exception
  monitor and record, and undeclares what it declared when it stops: on the bus it is what a
  separate process would be, except for the Zenoh session id, which couav never ties to a UAV.
  In a secured deployment each agent opens its own session as its own identity (the router's
  access control lets identity X put only X's keys: one session cannot speak for two UAVs);
- one table of every UAV's latest status (:class:`~couav.agent.services.peers.PeerTable`), fed
  by one subscription: each status on the bus is decoded once for all the agents of the
  process, not once per agent.

An agent that fails (its autopilot not heard, an error) ends alone, as its process would; the
others fly on. SIGINT/SIGTERM stops them all, each leaving its UAV safe.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Sequence

from couav.agent.agent import Agent, AgentConfig, refuse_taken_ids
from couav.agent.services.peers import PeerTable, subscribe_peers
from couav.errors import CouavError, ValidationError
from couav.transport.bus import Bus, BusConfig

log = logging.getLogger(__name__)


def has_identity(config: BusConfig | None) -> bool:
    """Whether a session authenticates as someone (then it speaks for that identity only)."""
    return config is not None and (
        config.user is not None or (config.tls is not None and config.tls.cert is not None)
    )


class AgentHost:
    """The agents of one process. ``await host.run(stop)`` until ``stop`` is set or all ended.

    ``system_ids[i]`` is the MAVLink system id of agent i's autopilot (None: the first autopilot
    heard on its URL that no other agent took).
    """

    def __init__(
        self, configs: Sequence[AgentConfig], system_ids: Sequence[int | None] | None = None
    ) -> None:
        ids = [c.uav_id for c in configs]
        if not ids:
            raise ValidationError("no agent to host", "uav_id")
        twice = sorted({u for u in ids if ids.count(u) > 1})
        if twice:
            raise ValidationError(f"an id is given twice: {', '.join(twice)}", "uav_id")
        system_ids = list(system_ids) if system_ids is not None else [None] * len(ids)
        if len(system_ids) != len(ids):
            raise ValidationError(
                f"{len(system_ids)} system ids for {len(ids)} agents", "system_ids"
            )
        given = [s for s in system_ids if s is not None]
        if len(set(given)) != len(given):
            raise ValidationError("a system id is given twice", "system_ids")
        self.configs = list(configs)
        self.system_ids = system_ids
        self.agents: dict[str, Agent] = {}
        self.errors: dict[str, BaseException] = {}
        self._stops: dict[str, asyncio.Event] = {}

    def stop(self, uav_id: str) -> None:
        """Stop one agent (as SIGTERM stops one process); the others go on."""
        self._stops[uav_id].set()

    async def run(
        self, stop: asyncio.Event, on_ready: Callable[[Agent], None] | None = None
    ) -> None:
        from couav.agent.mavsdk_autopilot import MavsdkAutopilot, MavsdkHub

        hub = MavsdkHub()
        shared = not any(has_identity(c.bus) for c in self.configs) and all(
            c.bus == self.configs[0].bus for c in self.configs
        )
        # the peers' table rides on the shared session, or on one of its own (as the first agent)
        bus = Bus(self.configs[0].bus)
        peers = PeerTable()
        feed = subscribe_peers(bus, peers)
        tasks: dict[str, asyncio.Task] = {}
        try:
            if shared:
                await refuse_taken_ids(bus, [c.uav_id for c in self.configs])
            for config, sid in zip(self.configs, self.system_ids):
                uid = config.uav_id
                autopilot = MavsdkAutopilot(config.autopilot_url, hub=hub, system_id=sid)
                agent = Agent(config, autopilot, bus=bus if shared else None, peers=peers)
                self.agents[uid] = agent
                self._stops[uid] = asyncio.Event()
                tasks[uid] = asyncio.create_task(
                    agent.run(self._stops[uid], on_ready), name=f"agent-{uid}"
                )
            stopper = asyncio.create_task(stop.wait())
            pending = set(tasks.values())
            while pending:
                done, pending = await asyncio.wait(
                    pending | {stopper}, return_when=asyncio.FIRST_COMPLETED
                )
                if stopper in done:
                    for ev in self._stops.values():
                        ev.set()
                    done, _ = await asyncio.wait(pending) if pending else (set(), set())
                    pending = set()
                pending.discard(stopper)
                for uid, t in tasks.items():
                    if t in done and not t.cancelled() and t.exception() is not None:
                        self._failed(uid, t.exception())
            stopper.cancel()
        finally:
            for ev in self._stops.values():
                ev.set()
            if tasks:
                await asyncio.gather(*tasks.values(), return_exceptions=True)
            feed.close()
            bus.close()

    def _failed(self, uav_id: str, e: BaseException) -> None:
        self.errors[uav_id] = e
        if isinstance(e, CouavError):
            log.error("agent %s ended: %s", uav_id, e)
        else:
            log.error("agent %s crashed", uav_id, exc_info=e)


def serve_many(
    configs: Sequence[AgentConfig],
    system_ids: Sequence[int | None] | None = None,
    on_ready: Callable[[Agent], None] | None = None,
) -> dict[str, BaseException]:
    """Run the agents until SIGINT or SIGTERM (what ``couav agent --id a,b,...`` does); returns the
    errors of those that ended on their own."""
    import signal

    host = AgentHost(configs, system_ids)

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await host.run(stop, on_ready)

    asyncio.run(main())
    return host.errors
