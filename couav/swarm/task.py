"""The task document: an ordered list of actions, typed and validated.

A task file (JSON or YAML) is read into :class:`Task`, whose actions are the structs of
:mod:`couav.transport.actions` (:data:`~couav.transport.actions.TaskAction`: an action plus
``uav``, ``step``, ``sync`` and ``time_limit_s``), the same ones a
:class:`~couav.transport.schemas.TaskAssignment` carries and the agent flies: every key and
range is the vocabulary's. Reading never stops at the first problem: every wrong key or type is
a :class:`~couav.errors.Problem` with its path (``actions[3].alt``), and the semantic checks of
:mod:`couav.swarm.validate` run on top. The format is documented in ``docs/tasks.md``; its JSON
schema, ``couav/swarm/task_schema.json``, is generated from these structs
(``scripts/protocol_doc.py``).

Files (JSON, YAML, the original platform's format) are read and written by
:mod:`couav.swarm.task_file`.

Frames: ``north``/``east`` are metres in the task's local frame (ENU, origin the task's
``origin`` if given, else the fleet's home point); ``alt`` is metres above that origin;
``lat``/``lon`` are WGS-84 degrees. ``goby`` moves by ``north``/``east`` metres from where the
UAV is when the action starts.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from couav.errors import Problem, ValidationError, describe
from couav.transport import codec
from couav.transport.actions import TASK_FIELDS, TASK_KINDS, Hold, Takeoff, TaskAction
from couav.transport.fields import (
    MAX_ACTIONS,
    POLYGON,
    AltAmsl,
    CeilingM,
    FloorM,
    Lat,
    LocalM,
    Lon,
    RadiusM,
    RangeM,
    TaskName,
    UavId,
    doc,
)

FORMAT_VERSION = 1
POLICIES = ("abort", "continue", "replan")


class Origin(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The task's local frame: its origin on WGS-84."""

    lat: Lat
    lon: Lon
    alt: AltAmsl = 0.0


class EastNorth(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A point of the task's local frame, metres."""

    east: LocalM
    north: LocalM

    def __iter__(self):  # unpacks as (east, north)
        return iter((self.east, self.north))


class TaskGeofence(
    msgspec.Struct, frozen=True, kw_only=True, omit_defaults=True, forbid_unknown_fields=True
):
    """Where targets may lie: a polygon ``[[east, north], ...]`` or a circle, plus altitude
    limits (metres above the task's origin)."""

    polygon: (
        Annotated[tuple[tuple[LocalM, LocalM], ...], POLYGON, doc("[[east, north], ...]")] | None
    ) = None
    center: EastNorth | None = None
    radius: RadiusM | None = None
    max_alt: CeilingM | None = None
    min_alt: FloorM | None = None

    def __post_init__(self) -> None:
        problems = []
        if self.polygon is not None and (self.center is not None or self.radius is not None):
            problems.append(Problem("center", "give either polygon or center/radius, not both"))
        if (self.center is None) != (self.radius is None):
            missing = "radius" if self.center is not None else "center"
            problems.append(Problem(missing, "is missing: center and radius go together"))
        if (
            self.polygon is None
            and self.center is None
            and self.radius is None
            and self.max_alt is None
        ):
            problems.append(Problem("", "must give polygon, center/radius or max_alt"))
        if self.max_alt is not None and self.min_alt is not None and self.min_alt >= self.max_alt:
            problems.append(
                Problem(
                    "min_alt", f"must be below max_alt ({self.max_alt:g}), got {self.min_alt:g}"
                )
            )
        if self.polygon is not None and len(self.polygon) >= 3:
            from shapely.geometry import Polygon

            if not Polygon(self.polygon).is_valid:
                problems.append(Problem("polygon", "is not a simple polygon (its edges cross)"))
        if problems:
            raise ValidationError(problems)

    def contains_horizontal(self, east: float, north: float) -> bool:
        return bool(self.covers_horizontal([east], [north])[0])

    def covers_horizontal(self, east, north) -> np.ndarray:
        """:meth:`contains_horizontal` of many points at once (a trajectory's thousands)."""
        e, n = np.asarray(east, float), np.asarray(north, float)
        if self.polygon is not None:
            import shapely
            from shapely.geometry import Polygon

            return np.asarray(shapely.covers(Polygon(self.polygon), shapely.points(e, n)), bool)
        if self.center is not None and self.radius is not None:
            c = self.center
            return np.hypot(e - c.east, n - c.north) <= self.radius + 1e-9
        return np.ones(e.shape, bool)


class Task(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A task: every UAV's actions in file order, plus what the fleet agrees on."""

    version: Literal[1] = FORMAT_VERSION
    name: TaskName = "task"
    policy: Annotated[
        Literal["abort", "continue", "replan"],
        doc(
            "when a member is lost: abort (everyone holds), continue (survivors go on) or "
            "replan (survivors go on and fly its remaining targets too; needs an origin)"
        ),
    ] = "abort"
    origin: Origin | None = None
    geofence: TaskGeofence | None = None
    comm_range_m: (
        Annotated[
            RangeM,
            doc("the fleet's communication range: the agents keep it connected while it runs"),
        ]
        | None
    ) = None
    start: Annotated[
        dict[UavId, EastNorth], doc("where each UAV starts, when not at the origin")
    ] = {}
    actions: Annotated[tuple[TaskAction, ...], MAX_ACTIONS] = ()

    @property
    def uavs(self) -> list[str]:
        """UAV ids in order of first appearance."""
        return list(dict.fromkeys(a.uav for a in self.actions))

    def actions_of(self, uav: str) -> list[TaskAction]:
        return [a for a in self.actions if a.uav == uav]

    def indexed(self, uav: str | None = None) -> list[tuple[int, TaskAction]]:
        """``(index in the file, action)`` of every action (of ``uav``): ``actions[index]`` is the
        path of its problems."""
        return [(i, a) for i, a in enumerate(self.actions) if uav is None or a.uav == uav]

    def start_of(self, uav: str) -> tuple[float, float]:
        """Where ``uav`` starts, (east, north) metres."""
        p = self.start.get(uav)
        return (0.0, 0.0) if p is None else (p.east, p.north)

    def with_policy(self, policy: str) -> Task:
        if policy not in POLICIES:
            raise ValidationError(f"must be one of {', '.join(POLICIES)}, got {policy!r}", "policy")
        if policy == "replan" and self.origin is None:
            raise ValidationError("policy replan needs the task's origin", "policy")
        return msgspec.structs.replace(self, policy=policy)

    def to_dict(self) -> dict[str, Any]:
        """The task as written in a task file (unset keys left out)."""
        d = codec.plain(self)
        for key in ("origin", "geofence", "start", "comm_range_m"):
            if not d.get(key):
                d.pop(key, None)
        return d


# derived from the structs, for people and tools (never a second table)
KINDS = tuple(c.__struct_config__.tag for c in TASK_KINDS)
COMPULSORY = ("kind", "uav", "step", "sync")
ALLOWED: dict[str, frozenset[str]] = {
    c.__struct_config__.tag: frozenset((*c.__struct_fields__, "time_limit_s")) for c in TASK_KINDS
}
OPTIONAL = tuple(sorted(set().union(*ALLOWED.values())))
TOP_LEVEL = Task.__struct_fields__
assert [f[0] for f in TASK_FIELDS] == ["uav", "step", "sync", "time_limit_s"]


# ---- parsing: collect every problem ---------------------------------------------------------


def _task_rules(a: TaskAction, path: str) -> list[Problem]:
    """What a task needs beyond a command (an agent has defaults; a task says what it means)."""
    if isinstance(a, Takeoff) and a.alt is None:
        return [Problem(f"{path}.alt", "is missing: a takeoff needs alt (metres)")]
    if isinstance(a, Hold) and a.hold_s is None:
        return [Problem(f"{path}.hold_s", "is missing: a hold needs hold_s (seconds)")]
    return []


def parse_task(doc: object) -> tuple[Task | None, list[Problem]]:
    """Parse a task document; see :func:`parse_task_detailed`."""
    task, problems, _ = parse_task_detailed(doc)
    return task, problems


def parse_task_detailed(doc: object) -> tuple[Task | None, list[Problem], set[str] | None]:
    """Parse a task document (already loaded from JSON/YAML) into a :class:`Task`.

    Returns the task built from every well-formed part and the list of problems found (the
    document's own first, then by action); the task is None only when the document has no
    usable actions list at all. The third item names the UAVs with an action that did not parse
    (their sequence cannot be judged), or is None when an action's UAV itself is unknown.
    Callers that must not proceed on problems use :func:`couav.swarm.validate.check_task`.
    """
    task, found, incomplete = parse_task_indexed(doc)
    return task, [p for _, p in found], incomplete


def parse_task_indexed(
    doc: object,
) -> tuple[Task | None, list[tuple[int, Problem]], set[str] | None]:
    """As :func:`parse_task_detailed`, each problem with the index of its action (-1: the
    document's own keys), in that order."""
    if isinstance(doc, list):
        doc = {"actions": doc}  # a bare list of actions, as the original platform wrote them
    if not isinstance(doc, dict):
        message = f"a task must be an object with an 'actions' list, got {describe(doc)}"
        return None, [(-1, Problem("", message))], None
    problems: list[Problem] = []
    good: dict[str, Any] = {}
    for key, value in doc.items():  # key by key, so that one bad key keeps the others
        if key == "actions":
            continue
        _, p = codec.parse({key: value}, Task)
        if p:
            problems += p
        else:
            good[key] = value
    header, p = codec.parse(good, Task)
    problems += p
    header = header or Task()
    raw_actions = doc.get("actions")
    if raw_actions is None:
        problems.append(Problem("actions", "is missing (a task is an ordered list of actions)"))
        return None, [(-1, p) for p in problems], None
    if not isinstance(raw_actions, list):
        problems.append(
            Problem("actions", f"must be a list of actions, got {describe(raw_actions)}")
        )
        return None, [(-1, p) for p in problems], None
    if not raw_actions:
        problems.append(Problem("actions", "is empty: a task needs at least one UAV's actions"))
    actions: list[TaskAction] = []
    per_action: list[tuple[int, Problem]] = []
    incomplete: set[str] | None = set()
    for i, raw in enumerate(raw_actions):
        a, p = codec.parse(raw, TaskAction, f"actions[{i}]")
        p = p or _task_rules(a, f"actions[{i}]")
        if not p:
            actions.append(a)
            continue
        per_action += [(i, x) for x in p]
        if incomplete is not None:
            uav = raw.get("uav") if isinstance(raw, dict) else None
            if codec.parse(uav, UavId)[1]:
                incomplete = None
            else:
                incomplete.add(uav)
    for u in header.start:
        if all(a.uav != u for a in actions):
            problems.append(Problem(f"start.{u}", "names a UAV that has no actions"))
    task = msgspec.structs.replace(header, actions=tuple(actions))
    return task, [(-1, p) for p in problems] + per_action, incomplete
