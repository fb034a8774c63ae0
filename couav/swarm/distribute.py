"""Hand a task to the agents and follow it to the end (``Fleet.run``; ``couav task run``).

The ground side only distributes and watches: each agent gets its own actions on
``couav/<id>/task`` and from then on the agents synchronise among themselves. Progress
per UAV and per step comes from the agents' own barrier arrivals
(``couav/sync/<task>/<k>/<id>``) and their task events; deaths from liveliness.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from couav.errors import CouavError
from couav.swarm.energy_gate import energy_gate
from couav.swarm.steps import assignments, barrier_count, new_task_id, split_steps
from couav.swarm.task import Task
from couav.swarm.task_file import load_task
from couav.swarm.validate import planned_positions, validate_task
from couav.transport import keys
from couav.transport.actions import Goby, Goto, Hold, Land
from couav.transport.schemas import Event, SyncArrival

TERMINAL = ("done", "failed", "lost", "rejected")


@dataclass
class UAVProgress:
    uav_id: str
    steps_total: int  # barrier steps, plus the final run after the last barrier if there is one
    state: str = "pending"  # pending, running, done, failed, lost, rejected
    steps_done: int = 0
    arrivals: dict[int, float] = field(
        default_factory=dict
    )  # barrier step -> wall time of the arrival
    reason: str = ""

    @property
    def terminal(self) -> bool:
        return self.state in TERMINAL


@dataclass(frozen=True)
class NotVisited:
    """A target the task planned for a UAV that it did not reach."""

    uav_id: str
    index: int  # action index in the task
    kind: str
    target: tuple[float, float, float] | None  # planned (east, north, up), if known before flight


@dataclass
class TaskReport:
    task_id: str
    name: str
    policy: str
    uavs: dict[str, UAVProgress]
    completed: bool = False
    reason: str = ""
    not_visited: list[NotVisited] = field(default_factory=list)
    duration_s: float = 0.0
    energy: Any = None  # the energy gate's prediction (couav.energy.feasibility.Feasibility)
    replanned: dict[str, list[str]] = field(default_factory=dict)  # lost -> survivors that took it

    def summary(self) -> str:
        lines = [
            f"task {self.task_id} ({self.name}, policy {self.policy}): "
            f"{'completed' if self.completed else 'NOT completed'} in {self.duration_s:.1f} s"
            + (f": {self.reason}" if self.reason else "")
        ]
        for u, p in self.uavs.items():
            lines.append(
                f"  {u}: {p.state}, {p.steps_done}/{p.steps_total} steps"
                + (f" ({p.reason})" if p.reason else "")
            )
        if self.not_visited:
            lines.append(
                "  not visited: "
                + ", ".join(
                    f"{n.uav_id} actions[{n.index}] {n.kind}"
                    + (f" (e {n.target[0]:.1f}, n {n.target[1]:.1f})" if n.target else "")
                    for n in self.not_visited
                )
            )
        return "\n".join(lines)


def _not_visited(task: Task, uav: str, from_step: int) -> list[NotVisited]:
    pos = planned_positions(task)
    out = []
    for s in split_steps(task)[uav][from_step:]:
        for i, a in zip(s.indexes, s.actions):
            if isinstance(a, (Goto, Goby)) or (isinstance(a, Land) and a.has_target):
                out.append(NotVisited(uav, i, a.kind, pos.get(i)))
    return out


async def run_task(
    fleet,
    task: Task | str | Path,
    *,
    policy: str | None = None,
    timeout: float = 3600.0,
    accept_timeout: float = 10.0,
    on_progress: Callable[[UAVProgress], Any] | None = None,
    task_id: str | None = None,
    vehicle_type: str | None = None,
    force: bool = False,
    energy: Any = None,
) -> TaskReport:
    """Distribute ``task`` to its UAVs' agents and follow it until every UAV is done, failed or
    lost.

    ``task_id``: the id to run it under (default a fresh one from its name), for callers that
    must know it before it starts (to pause or resume it, say). First the energy gate
    (:mod:`couav.swarm.energy_gate`): every member's route predicted for ``vehicle_type`` from its
    battery now; a task a battery cannot finish raises ``EnergyRefused`` before anything is sent,
    unless ``force``. ``energy``: the gate's prediction, made already by the caller (``couav
    demo``, with its own agent rule): not made again."""
    task = load_task(task) if isinstance(task, (str, Path)) else validate_task(task)
    if policy is not None:
        task = task.with_policy(policy)
    members = fleet.resolve(task.uavs)  # UnknownUAV before anything is sent
    tid = keys.validate_task_id(task_id) if task_id is not None else new_task_id(task.name)
    socs = {
        u: (st.battery_pct / 100.0 if st is not None and st.battery_pct is not None else None)
        for u in members
        for st in [fleet.statuses().get(u)]
    }
    loop = asyncio.get_running_loop()
    if energy is None:
        energy = await loop.run_in_executor(  # seconds of model flight: not on the loop
            None, lambda: energy_gate(task, socs, vehicle_type, force=force)
        )
    n_barriers = barrier_count(task)
    steps = split_steps(task)
    progress = {u: UAVProgress(u, len(steps[u])) for u in members}
    report = TaskReport(tid, task.name, task.policy, progress, energy=energy)
    changed = asyncio.Event()
    accepted: dict[str, asyncio.Future] = {u: loop.create_future() for u in members}
    t0 = time.monotonic()

    def note(p: UAVProgress) -> None:
        changed.set()
        if on_progress is not None:
            on_progress(p)

    def on_arrival(_key: str, msg: SyncArrival) -> None:
        p = progress.get(msg.id)
        if p is None or msg.step in p.arrivals:
            return
        p.arrivals[msg.step] = msg.t
        p.steps_done = max(p.steps_done, min(msg.step + 1, n_barriers))
        note(p)

    def on_event(ev: Event) -> None:
        p = progress.get(ev.id)
        if p is None or ev.data.get("task") != tid:
            return
        if ev.kind == "task_accepted":
            if not accepted[ev.id].done():
                accepted[ev.id].set_result(True)
            p.state = "running"
        elif ev.kind == "task_rejected":
            if not accepted[ev.id].done():
                accepted[ev.id].set_exception(CouavError(ev.message))
        elif ev.kind == "task_done" and not p.terminal:
            p.state, p.steps_done = "done", p.steps_total
        elif ev.kind == "task_failed" and not p.terminal:
            p.state, p.reason = "failed", ev.message
        elif ev.kind == "task_replanned":  # a survivor took its share of a lost member's targets
            report.replanned.setdefault(str(ev.data.get("uav")), []).append(ev.id)
        else:
            return
        note(p)

    def on_alive(change: tuple[str, bool]) -> None:
        uav, alive = change
        p = progress.get(uav)
        if p is not None and not alive and not p.terminal:
            p.state, p.reason = "lost", "its agent went away (liveliness lost)"
            f = accepted[uav]
            if not f.done():
                f.set_exception(CouavError(f"{uav} went away"))
            note(p)

    handle = fleet.bus.subscribe(keys.sync_task(tid), SyncArrival, on_arrival, loop=loop)
    stop_event = fleet.on_event(on_event)
    stop_alive = fleet.on_alive(on_alive)
    try:
        sts = fleet.statuses()
        home_alts = {u: st.home_alt for u, st in sts.items() if st.home_alt is not None}
        for u, a in assignments(task, tid, members, fleet.frame, home_alts).items():
            fleet.bus.put(keys.task(u), a)

        async def accept(u: str) -> bool:
            return await asyncio.wait_for(accepted[u], accept_timeout)

        results = await asyncio.gather(*(accept(u) for u in members), return_exceptions=True)
        refused = {u: r for u, r in zip(members, results) if isinstance(r, BaseException)}
        if refused:
            for u, r in refused.items():
                p = progress[u]
                if not p.terminal:
                    p.state = "rejected"
                    p.reason = str(r) or f"no answer within {accept_timeout:g} s"
            # nobody may wait at a barrier for a member that never started: stop the task everywhere
            await fleet.command(
                [u for u in members if fleet.is_alive(u) and u not in refused],
                Hold(),
                priority="high",
            )
            report.reason = "; ".join(f"{u}: {progress[u].reason}" for u in refused)
            return report

        deadline = t0 + timeout
        while not all(p.terminal for p in progress.values()):
            left = deadline - time.monotonic()
            if left <= 0:
                await fleet.command(
                    [u for u in members if fleet.is_alive(u)], Hold(), priority="high"
                )
                report.reason = f"timed out after {timeout:g} s"
                break
            changed.clear()
            try:
                await asyncio.wait_for(changed.wait(), min(left, 1.0))
            except TimeoutError:
                pass
    finally:
        handle.close()
        stop_event()
        stop_alive()
        report.duration_s = time.monotonic() - t0

    def taken_over(u: str) -> bool:  # policy replan: the survivors re-planned its targets
        return task.policy == "replan" and bool(report.replanned.get(u))

    for u, p in progress.items():
        if p.state in ("lost", "failed") and not taken_over(u):
            report.not_visited += _not_visited(task, u, min(len(p.arrivals), len(steps[u])))
    report.completed = all(
        p.state == "done" or (p.state in ("lost", "failed") and taken_over(u))
        for u, p in progress.items()
    )
    if not report.reason and not report.completed:
        bad = [f"{u} {p.state}: {p.reason}" for u, p in progress.items() if p.state != "done"]
        report.reason = "; ".join(bad)
    return report
