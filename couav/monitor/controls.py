"""What the operator's buttons do: check a task file, start it, command one UAV or all.

Every control that moves a UAV needs ``confirm=True`` (the page asks the
operator first; a script must say so explicitly). A task with any problem is
never sent: :func:`check_task_text` returns every problem with its path, the
page lists them, and nothing goes on the bus.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from typing import Any

from couav.errors import CouavError, Problem, ValidationError
from couav.monitor.state import MonitorState
from couav.swarm.task import parse_document
from couav.transport import keys

UAV_COMMANDS = ("hold", "land", "rtl")
"""One UAV or all: the high-priority commands every agent executes at once."""
TASK_COMMANDS = ("pause", "resume", "abort")
"""Task controls, sent to every member of the task (pause/resume keep the task alive; abort holds
everyone)."""
MOVES = frozenset(UAV_COMMANDS + TASK_COMMANDS + ("start",))
MAX_TASK_BYTES = 2 * 1024 * 1024


class NeedsConfirmation(CouavError):
    """A control that moves a UAV was asked for without the operator's confirmation."""


@dataclass(frozen=True)
class Sent:
    uav: str
    cmd_id: str
    kind: str


def parse_task_text(text: str, filename: str = "task.json") -> Any:
    """A task document from uploaded text (JSON or YAML by extension); ValidationError if
    unreadable."""
    if len(text.encode("utf-8", "replace")) > MAX_TASK_BYTES:
        raise ValidationError(f"task file is larger than {MAX_TASK_BYTES} bytes")
    return parse_document(text, filename)


def check_task_text(text: str, filename: str = "task.json") -> tuple[Any, list[Problem]]:
    """``(task, [])`` for a good task file, ``(None, problems)`` with every problem otherwise."""
    from couav.swarm.legacy import is_legacy, legacy_to_document
    from couav.swarm.validate import check_task

    try:
        doc = parse_task_text(text, filename)
        if is_legacy(doc):
            doc = legacy_to_document(doc)
        return check_task(doc), []
    except ValidationError as e:
        return None, list(e.problems)


def targets(state: MonitorState, target: str) -> list[str]:
    """The UAV ids a control addresses: one known UAV, or ``all`` that are not lost."""
    if target == "all":
        data = state.to_json()["uavs"]
        ids = [u["id"] for u in data if u["alive"]]
        if not ids:
            raise CouavError("no UAV is alive")
        return ids
    keys.validate_uav_id(target)
    if target not in state.uavs:
        from couav.errors import UnknownUAV

        raise UnknownUAV(f"no UAV {target!r} has been seen")
    return [target]


def send(
    feed: Any, state: MonitorState, target: str, kind: str, confirm: bool, args: dict | None = None
) -> list[Sent]:
    """Send ``kind`` to ``target`` (a UAV id or ``all``): one Command per UAV, none without
    confirmation."""
    if kind not in UAV_COMMANDS + TASK_COMMANDS:
        raise ValidationError(
            f"unknown control {kind!r}: one of {', '.join(UAV_COMMANDS + TASK_COMMANDS)}",
            path="kind",
        )
    if kind in MOVES and not confirm:
        raise NeedsConfirmation(f"{kind} moves UAVs: confirm it first")
    ids = targets(state, target)
    high = kind in UAV_COMMANDS
    return [Sent(u, feed.send_command(u, kind, args or {}, high=high), kind) for u in ids]


async def wait_acks(state: MonitorState, sent: list[Sent], timeout: float = 3.0) -> list[dict]:
    """The acknowledgements of ``sent`` that arrive within ``timeout`` (the latest per command)."""
    want = {s.cmd_id: s for s in sent}
    deadline = time.monotonic() + timeout
    got: dict[str, dict] = {}
    while time.monotonic() < deadline:
        for a in list(state.acks):
            if a.cmd_id in want and (a.cmd_id not in got or got[a.cmd_id]["state"] == "accepted"):
                got[a.cmd_id] = {
                    "uav": a.uav,
                    "cmd_id": a.cmd_id,
                    "state": a.state,
                    "reason": a.reason,
                }
        if len(got) == len(want):
            break
        await asyncio.sleep(0.05)
    out = []
    for cmd_id, s in want.items():
        out.append(
            got.get(
                cmd_id,
                {
                    "uav": s.uav,
                    "cmd_id": cmd_id,
                    "state": "no ack",
                    "reason": f"no acknowledgement within {timeout:.0f} s",
                },
            )
        )
    return out
