"""One monitor process: a Bus, the view model, the feed and the HTTP server, started and stopped
together."""

from __future__ import annotations

import asyncio
import logging
import signal
from collections.abc import Callable

from couav.errors import CouavError
from couav.monitor.feed import MonitorFeed
from couav.monitor.security import new_secret
from couav.monitor.server import HttpAddress, MonitorServer, TaskStarter
from couav.monitor.state import MonitorConfig, MonitorState
from couav.monitor.tiles import Tiles
from couav.transport import Bus, BusConfig

log = logging.getLogger("couav.monitor")
DEFAULT_HTTP = HttpAddress()  # frozen: one shared default is safe


class FleetTaskStarter:
    """Starts a checked task from the page with ``couav.Fleet.run`` on the monitor's own bus,
    and follows it in the background; the outcome goes to the event log."""

    def __init__(self, bus: Bus, state: MonitorState) -> None:
        self.bus, self.state = bus, state
        self.running: set[asyncio.Task] = set()

    async def __call__(self, task) -> str:
        try:
            from couav.swarm.fleet import Fleet
        except ImportError:
            raise CouavError(
                "this installation has no couav.swarm Fleet to run tasks with"
            ) from None
        fleet = Fleet(
            bus=self.bus, name="monitor", heartbeat_s=None
        )  # the monitor sends the heartbeat
        await fleet.open()
        try:
            await fleet.wait_for_uavs(task.uavs, timeout=5.0)
        except CouavError:
            missing = [u for u in task.uavs if not fleet.is_alive(u)]
            await fleet.close()
            raise CouavError(f"no live agent for {', '.join(missing)}: nothing was sent") from None
        from couav.swarm.steps import new_task_id

        task_id = new_task_id(
            task.name
        )  # the id the agents run it under: the page pauses/resumes by it
        job = asyncio.ensure_future(self._follow(fleet, task, task_id))
        self.running.add(job)
        job.add_done_callback(self.running.discard)
        return task_id

    async def _follow(self, fleet, task, task_id: str) -> None:
        try:
            report = await fleet.run(task, task_id=task_id)
            self.state.log(
                "monitor",
                "info" if report.completed else "critical",
                "task",
                report.summary()[:1000],
            )
        except CouavError as e:
            self.state.log("monitor", "critical", "task", f"task {task.name} failed: {e}"[:1000])
        except asyncio.CancelledError:
            pass
        finally:
            await fleet.close()

    async def stop(self) -> None:
        for job in list(self.running):
            job.cancel()
        for job in list(self.running):
            try:
                await job
            except BaseException:
                pass


class MonitorService:
    """``async with MonitorService(...) as m: print(m.url)``; everything is closed on exit."""

    def __init__(
        self,
        http: HttpAddress = DEFAULT_HTTP,
        bus_config: BusConfig | None = None,
        config: MonitorConfig | None = None,
        task_starter: TaskStarter | None = None,
        *,
        secret: str | None = None,
        tiles: Tiles | None = None,
    ) -> None:
        self.http, self.bus_config, self.config = http, bus_config, config or MonitorConfig()
        self.task_starter = task_starter
        self.secret = secret or new_secret()
        self.tiles = tiles
        self.bus: Bus | None = None
        self.state = MonitorState(self.config)
        self.feed: MonitorFeed | None = None
        self.server: MonitorServer | None = None
        self.url = ""
        self._starter: FleetTaskStarter | None = None

    async def __aenter__(self) -> MonitorService:
        loop = asyncio.get_running_loop()
        self.bus = await loop.run_in_executor(None, Bus, self.bus_config)
        try:
            self.feed = MonitorFeed(self.bus, self.state)
            await loop.run_in_executor(None, self.feed.start)
            if self.task_starter is None:
                self.task_starter = self._starter = FleetTaskStarter(self.bus, self.state)
            self.server = MonitorServer(
                self.state, self.feed, self.task_starter, secret=self.secret, tiles=self.tiles
            )
            self.url = await self.server.start(self.http)  # with ?token=: what the operator opens
        except BaseException:
            await self.__aexit__(None, None, None)
            raise
        return self

    async def __aexit__(self, *exc) -> None:
        if self.server is not None:
            await self.server.stop()
        if self._starter is not None:
            await self._starter.stop()
        if self.feed is not None:
            self.feed.close()
        if self.bus is not None:
            self.bus.close()


async def _serve(
    http: HttpAddress,
    bus_config: BusConfig | None,
    config: MonitorConfig,
    on_ready: Callable[[str], None],
    secret: str | None,
    tiles: Tiles | None,
) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):  # not the main thread
            pass
    async with MonitorService(http, bus_config, config, secret=secret, tiles=tiles) as m:
        on_ready(m.url)
        await stop.wait()


def run_monitor(
    http: HttpAddress,
    bus_config: BusConfig | None = None,
    config: MonitorConfig | None = None,
    on_ready: Callable[[str], None] = print,
    *,
    secret: str | None = None,
    tiles: Tiles | None = None,
) -> None:
    """Serve until SIGINT or SIGTERM; ``on_ready(url)`` once the page can be loaded (the URL
    carries the commanding secret: a fresh one per run unless ``secret`` is given)."""
    asyncio.run(_serve(http, bus_config, config or MonitorConfig(), on_ready, secret, tiles))
