"""What the operator's buttons do: check a request, then command one UAV, all, or a task's members.

Every request is checked whole before anything goes on the bus (:func:`parse_uav_control`,
:func:`parse_task_control`): an unknown field, a timeout that is not a number in (0, 30], a
``confirm`` that is not a boolean are each a :class:`ValidationError` naming the field, and
nothing is sent. A control that moves a UAV needs ``confirm: true`` (the page asks the operator
first; a script must say so explicitly). The command itself is built in one place,
:func:`outgoing`: decoded into the shared vocabulary's action struct, so the monitor can send
nothing an agent would refuse as malformed. A task with any problem is never sent:
:func:`check_task_text` returns every problem with its path.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from couav.errors import CouavError, Problem, UnknownUAV, ValidationError, number_problem
from couav.monitor.state import MonitorState
from couav.swarm.task_file import couav_document, parse_document
from couav.transport import actions, keys

UAV_COMMANDS = ("hold", "land", "rtl")
"""One UAV or all: the high-priority commands every agent executes at once."""
TASK_COMMANDS = ("pause", "resume", "abort")
"""Task controls, sent to every member of the task (pause/resume keep the task alive; abort holds
everyone)."""
MAX_TASK_BYTES = 2 * 1024 * 1024
DEFAULT_ACK_TIMEOUT_S = 3.0
MAX_ACK_TIMEOUT_S = 30.0


class NeedsConfirmation(CouavError):
    """A control that moves a UAV was asked for without the operator's confirmation."""


class Conflict(CouavError):
    """A control that makes no sense now (a task that has finished): nothing was sent."""


@dataclass(frozen=True)
class Sent:
    uav: str
    cmd_id: str
    kind: str


@dataclass(frozen=True)
class Control:
    """``POST /api/command`` (``target``: a UAV id or "all") or ``POST /api/task/control``
    (``target``: a task id), checked."""

    target: str
    kind: str
    timeout_s: float


@dataclass(frozen=True)
class Outgoing:
    """One command as it goes on the bus: its action (a struct of the shared vocabulary) and its
    priority."""

    action: actions.Action
    high: bool

    @property
    def kind(self) -> str:
        return self.action.kind


# ---- request bodies ------------------------------------------------------------------------------


def _fields(body: Any, allowed: tuple[str, ...], problems: list[Problem]) -> Mapping:
    if not isinstance(body, Mapping):
        raise ValidationError("request body must be a JSON object")
    for k in body:
        if k not in allowed:
            problems.append(Problem(str(k)[:40], f"unknown field (known: {', '.join(allowed)})"))
    return body


def _choice(body: Mapping, name: str, options: tuple[str, ...], problems: list[Problem]) -> str:
    v = body.get(name)
    if not isinstance(v, str) or v not in options:
        problems.append(Problem(name, f"must be one of {', '.join(options)}, got {v!r}"[:200]))
        return ""
    return v


def _timeout(body: Mapping, problems: list[Problem]) -> float:
    if "timeout" not in body:
        return DEFAULT_ACK_TIMEOUT_S
    v = body["timeout"]
    why = number_problem(v, lo=0, lo_open=True, hi=MAX_ACK_TIMEOUT_S)
    if why is not None:
        problems.append(Problem("timeout", f"seconds to wait for the acks: {why}"))
        return DEFAULT_ACK_TIMEOUT_S
    return float(v)


def _confirmed(body: Mapping, problems: list[Problem]) -> bool:
    v = body.get("confirm", False)
    if not isinstance(v, bool):
        problems.append(Problem("confirm", f"must be true or false, got {v!r}"[:100]))
        return False
    return v


def _id(body: Mapping, name: str, check, problems: list[Problem]) -> str:
    v = body.get(name)
    try:
        return check(v)
    except ValidationError as e:
        problems.append(Problem(name, e.problems[0].message))
        return ""


def _uav_target(v: Any) -> str:
    return v if v == "all" else keys.validate_uav_id(v)


def parse_uav_control(body: Any) -> Control:
    """``{"uav": ID|"all", "kind": "hold"|"land"|"rtl", "confirm": true, "timeout": S}``,
    checked whole; :class:`NeedsConfirmation` only once every field is right."""
    problems: list[Problem] = []
    body = _fields(body, ("uav", "kind", "confirm", "timeout"), problems)
    kind = _choice(body, "kind", UAV_COMMANDS, problems)
    target = _id(body, "uav", _uav_target, problems)
    timeout = _timeout(body, problems)
    confirmed = _confirmed(body, problems)
    if problems:
        raise ValidationError(problems)
    if not confirmed:
        raise NeedsConfirmation(f"{kind} moves UAVs: confirm it first")
    return Control(target, kind, timeout)


def parse_task_control(body: Any) -> Control:
    """``{"task": ID, "kind": "pause"|"resume"|"abort", "confirm": true, "timeout": S}``."""
    problems: list[Problem] = []
    body = _fields(body, ("task", "kind", "confirm", "timeout"), problems)
    kind = _choice(body, "kind", TASK_COMMANDS, problems)
    task = _id(body, "task", keys.validate_task_id, problems)
    timeout = _timeout(body, problems)
    confirmed = _confirmed(body, problems)
    if problems:
        raise ValidationError(problems)
    if not confirmed:
        raise NeedsConfirmation(f"{kind} changes what the UAVs do: confirm it first")
    return Control(task, kind, timeout)


# ---- the commands --------------------------------------------------------------------------------


def outgoing(kind: str, args: Mapping[str, Any] | None = None) -> Outgoing:
    """The one place a command is built: decoded into the action struct of the vocabulary every
    agent decodes it with (:mod:`couav.transport.actions`), so anything malformed is refused here,
    with its field named, before the bus. The operator's controls all pre-empt the queue."""
    return Outgoing(actions.parse(kind, args), high=True)


def targets(state: MonitorState, target: str) -> list[str]:
    """The UAV ids a control addresses: one known UAV, or ``all`` that are alive."""
    if target == "all":
        ids = state.alive_ids()
        if not ids:
            raise CouavError("no UAV is alive")
        return ids
    if target not in state.uavs:
        raise UnknownUAV(f"no UAV {target!r} has been seen")
    return [target]


def send(feed: Any, ids: list[str], out: Outgoing) -> list[Sent]:
    """One Command per UAV (``out`` was built and checked once, for all of them)."""
    return [Sent(u, feed.send_command(u, out.action, high=out.high), out.kind) for u in ids]


def send_uav_control(feed: Any, state: MonitorState, control: Control) -> list[Sent]:
    out = outgoing(control.kind)
    return send(feed, targets(state, control.target), out)


def send_task_control(feed: Any, state: MonitorState, control: Control) -> list[Sent]:
    """Pause/resume: every live member holds its task where it is / re-issues its action. Abort:
    a high-priority hold to every member (an agent ends its task when a hold takes over)."""
    members, finished = state.task_outlook(control.target)
    if members is None:
        raise ValidationError(f"no task {control.target!r} is known to the monitor", path="task")
    if finished:
        raise Conflict(f"task {control.target} has {finished}: nothing to {control.kind}")
    if not members:
        raise CouavError(f"no member of task {control.target!r} is alive")
    if control.kind == "abort":
        sent = send(feed, members, outgoing("hold"))
        state.log(
            "monitor",
            "warning",
            "task",
            f"abort {control.target}: hold sent to {', '.join(members)}",
        )
        return sent
    return send(feed, members, outgoing(control.kind, {"task": control.target}))


# ---- task files ----------------------------------------------------------------------------------


def parse_task_text(text: str, filename: str = "task.json") -> Any:
    """A task document from uploaded text (JSON or YAML by extension); ValidationError if
    unreadable."""
    if len(text.encode("utf-8", "replace")) > MAX_TASK_BYTES:
        raise ValidationError(f"task file is larger than {MAX_TASK_BYTES} bytes")
    return parse_document(text, filename)


def check_task_text(text: str, filename: str = "task.json") -> tuple[Any, list[Problem]]:
    """``(task, [])`` for a good task file, ``(None, problems)`` with every problem otherwise."""
    from couav.swarm.validate import check_task

    try:
        return check_task(couav_document(parse_task_text(text, filename))), []
    except ValidationError as e:
        return None, list(e.problems)


# ---- acknowledgements ----------------------------------------------------------------------------


NOT_FINAL = ("accepted", "held")  # an agent acks these, then the command's end


async def wait_acks(state: MonitorState, sent: list[Sent], timeout: float = 3.0) -> list[dict]:
    """The acknowledgements of ``sent`` that arrive within ``timeout``: the first per command, or
    the latest when the first was not final (``accepted``; ``held``: a safety service holds it)
    and more came (whatever the agent calls it: done, refused...)."""
    want = {s.cmd_id: s for s in sent}
    deadline = time.monotonic() + timeout
    got: dict[str, dict] = {}
    while time.monotonic() < deadline:
        for a in state.acks_for(want):
            if a.cmd_id not in got or got[a.cmd_id]["state"] in NOT_FINAL:
                got[a.cmd_id] = {
                    "uav": a.uav,
                    "cmd_id": a.cmd_id,
                    "state": a.state,
                    "reason": a.reason,
                }
        if len(got) == len(want):  # the page's list shows what follows (done, refused...)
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
                    "reason": f"no acknowledgement within {timeout:g} s",
                },
            )
        )
    return out
