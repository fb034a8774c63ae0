"""When a service's pause of a task must be lifted, or the fleet would wait for ever.

A service pauses a UAV flying a task until a condition clears: the conflict is gone, the
graph stays connected with it moving. Those conditions depend on the *other* UAVs moving.
Inside a task the others may be waiting at a barrier for the paused one: then nothing will
ever move, the condition never clears, and the fleet stalls (a hovering member in the
yielder's path; followers that would have to come closer first). The rules here make that
impossible; the runner lifts the pause with an event naming the cause:

- ``at_barrier``: the paused UAV has itself arrived at its step's barrier: the move that was
  paused is over (the next move is judged afresh when it begins).
- ``deadlock``: every other live member of its task has arrived at the barrier of the step
  it flies, so none of them will move before it does.
- ``timeout``: the pause has lasted longer than the bound (a UAV outside the task, idle for
  ever, in its way; an arrival the service missed).
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Literal

Cause = Literal["at_barrier", "deadlock", "timeout"]


def stalled_pause(
    uav: str,
    step: int | None,
    members: Collection[str],
    arrived: Collection[str],
    paused_for_s: float,
    max_pause_s: float | None,
) -> Cause | None:
    """Why the pause of ``uav`` (flying ``step`` of a task with live ``members``; ``arrived``: who
    has arrived at that step's barrier) must be lifted now, or None while it may still clear."""
    if step is not None and uav in arrived:
        return "at_barrier"
    others = set(members) - {uav}
    if step is not None and others and others <= set(arrived):
        return "deadlock"
    if max_pause_s is not None and paused_for_s > max_pause_s:
        return "timeout"
    return None
