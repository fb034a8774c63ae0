"""The task document: an ordered list of actions, typed and validated.

A task file (JSON or YAML) is parsed here into :class:`Task` and :class:`Action`
dataclasses. Parsing never stops at the first problem: every wrong key or type is
collected as a :class:`~couav.errors.Problem` with its path (``actions[3].alt``), and
the semantic checks of :mod:`couav.swarm.validate` run on top. Nothing downstream
handles raw dicts. The format is documented in ``docs/tasks.md``; the JSON schema
is ``couav/swarm/task_schema.json``.

Frames: ``north``/``east`` are metres in the task's local frame (ENU, origin the
task's ``origin`` if given, else the fleet's home point); ``alt`` is metres above
that origin; ``lat``/``lon`` are WGS-84 degrees. ``goby`` moves by ``north``/``east``
metres from where the UAV is when the action starts.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path, PurePath
from typing import Any

import yaml

from couav.errors import Problem, ValidationError, describe, is_number, number_or_problem
from couav.transport.keys import ID_PATTERN, RESERVED

KINDS = ("takeoff", "goto", "goby", "hold", "land", "rtl")
POLICIES = ("abort", "continue")
COMPULSORY = ("kind", "uav", "step", "sync")
OPTIONAL = ("alt", "lat", "lon", "north", "east", "speed", "hold_s", "time_limit_s")
TOP_LEVEL = ("version", "name", "policy", "origin", "geofence", "start", "actions")
FORMAT_VERSION = 1
MAX_STEP = 1_000_000

# Which optional keys each kind takes; anything else given is a problem (never silently ignored).
ALLOWED: dict[str, frozenset[str]] = {
    "takeoff": frozenset({"alt", "hold_s", "time_limit_s"}),
    "goto": frozenset({"alt", "lat", "lon", "north", "east", "speed", "hold_s", "time_limit_s"}),
    "goby": frozenset({"alt", "north", "east", "speed", "hold_s", "time_limit_s"}),
    "hold": frozenset({"hold_s", "time_limit_s"}),
    "land": frozenset({"lat", "lon", "north", "east", "speed", "time_limit_s"}),
    "rtl": frozenset({"speed", "time_limit_s"}),
}
# (key, lowest allowed, lowest is exclusive)
NUMBER_RANGES: dict[str, tuple[float, float, bool]] = {
    "alt": (0.0, 10_000.0, True),
    "lat": (-90.0, 90.0, False),
    "lon": (-180.0, 180.0, False),
    "north": (-1e6, 1e6, False),
    "east": (-1e6, 1e6, False),
    "speed": (0.0, 100.0, True),
    "hold_s": (0.0, 86_400.0, False),
    "time_limit_s": (0.0, 86_400.0, True),
}


@dataclass(frozen=True)
class Action:
    """One action of one UAV. ``index`` is its position in the file's ``actions`` list."""

    kind: str
    uav: str
    step: int
    sync: bool
    index: int = 0
    alt: float | None = None
    lat: float | None = None
    lon: float | None = None
    north: float | None = None
    east: float | None = None
    speed: float | None = None
    hold_s: float | None = None
    time_limit_s: float | None = None

    @property
    def path(self) -> str:
        return f"actions[{self.index}]"

    @property
    def has_geodetic_target(self) -> bool:
        return self.lat is not None and self.lon is not None

    @property
    def has_local_target(self) -> bool:
        return self.north is not None and self.east is not None

    def to_dict(self) -> dict[str, Any]:
        """The action as written in a task file (no ``index``, no unset keys)."""
        d: dict[str, Any] = {
            "kind": self.kind,
            "uav": self.uav,
            "step": self.step,
            "sync": self.sync,
        }
        for k in OPTIONAL:
            v = getattr(self, k)
            if v is not None:
                d[k] = v
        return d


@dataclass(frozen=True)
class Origin:
    lat: float
    lon: float
    alt: float = 0.0


@dataclass(frozen=True)
class Geofence:
    """Where targets may lie: a polygon ``[[east, north], ...]`` or a circle, plus altitude
    limits."""

    polygon: tuple[tuple[float, float], ...] | None = None
    center: tuple[float, float] | None = None  # (east, north)
    radius: float | None = None
    max_alt: float | None = None
    min_alt: float | None = None

    def contains_horizontal(self, east: float, north: float) -> bool:
        if self.polygon is not None:
            from shapely.geometry import Point, Polygon

            return Polygon(self.polygon).covers(Point(east, north))
        if self.center is not None and self.radius is not None:
            return math.hypot(east - self.center[0], north - self.center[1]) <= self.radius + 1e-9
        return True

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {}
        if self.polygon is not None:
            d["polygon"] = [list(p) for p in self.polygon]
        if self.center is not None:
            d["center"] = {"east": self.center[0], "north": self.center[1]}
        if self.radius is not None:
            d["radius"] = self.radius
        if self.max_alt is not None:
            d["max_alt"] = self.max_alt
        if self.min_alt is not None:
            d["min_alt"] = self.min_alt
        return d


@dataclass(frozen=True)
class Task:
    """A validated task: every UAV's actions in file order, plus what the fleet agrees on."""

    actions: tuple[Action, ...]
    name: str = "task"
    policy: str = "abort"
    origin: Origin | None = None
    geofence: Geofence | None = None
    start: Mapping[str, tuple[float, float]] = field(default_factory=dict)  # uav -> (east, north)
    version: int = FORMAT_VERSION

    @property
    def uavs(self) -> list[str]:
        """UAV ids in order of first appearance."""
        seen: dict[str, None] = {}
        for a in self.actions:
            seen.setdefault(a.uav, None)
        return list(seen)

    def actions_of(self, uav: str) -> list[Action]:
        return [a for a in self.actions if a.uav == uav]

    def with_policy(self, policy: str) -> Task:
        if policy not in POLICIES:
            raise ValidationError(f"must be one of {', '.join(POLICIES)}, got {policy!r}", "policy")
        return replace(self, policy=policy)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"version": self.version, "name": self.name, "policy": self.policy}
        if self.origin is not None:
            d["origin"] = {"lat": self.origin.lat, "lon": self.origin.lon, "alt": self.origin.alt}
        if self.geofence is not None:
            d["geofence"] = self.geofence.to_dict()
        if self.start:
            d["start"] = {u: {"east": e, "north": n} for u, (e, n) in self.start.items()}
        d["actions"] = [a.to_dict() for a in self.actions]
        return d


# ---- parsing: collect every problem ---------------------------------------------------------


def uav_id_problem(v: object) -> str | None:
    """Why ``v`` is not a UAV id (the transport key scheme's rules), or None."""
    if not isinstance(v, str):
        return f"must be a UAV id string, got {describe(v)}"
    if not ID_PATTERN.fullmatch(v):
        return f"{v!r} is not a valid UAV id (a lower-case letter, then up to 31 of a-z 0-9 _ -)"
    if v in RESERVED:
        return f"{v!r} is a reserved word, not a UAV id"
    return None


def _parse_action(raw: object, i: int, problems: list[Problem]) -> Action | None:
    path = f"actions[{i}]"
    if not isinstance(raw, Mapping):
        problems.append(
            Problem(
                path, f"must be an object with keys {', '.join(COMPULSORY)}, got {describe(raw)}"
            )
        )
        return None
    before = len(problems)
    for k in COMPULSORY:
        if k not in raw:
            problems.append(Problem(f"{path}.{k}", "missing (compulsory key)"))
    for k in raw:
        if k not in COMPULSORY and k not in OPTIONAL:
            problems.append(
                Problem(f"{path}.{k}", f"unknown key (known: {', '.join(COMPULSORY + OPTIONAL)})")
            )
    kind = raw.get("kind")
    if "kind" in raw and kind not in KINDS:
        problems.append(
            Problem(f"{path}.kind", f"must be one of {', '.join(KINDS)}, got {describe(kind)}")
        )
        kind = None
    uav = raw.get("uav")
    if "uav" in raw and (why := uav_id_problem(uav)):
        problems.append(Problem(f"{path}.uav", why))
    step = raw.get("step")
    if "step" in raw:
        step = number_or_problem(step, f"{path}.step", problems, lo=0, hi=MAX_STEP, integer=True)
    sync = raw.get("sync")
    if "sync" in raw and not isinstance(sync, bool):
        problems.append(Problem(f"{path}.sync", f"must be true or false, got {describe(sync)}"))
    values: dict[str, float] = {}
    for k in OPTIONAL:
        if k not in raw:
            continue
        if kind is not None and k not in ALLOWED[kind]:
            problems.append(
                Problem(
                    f"{path}.{k}",
                    f"not allowed for kind {kind} (allowed: "
                    f"{', '.join(sorted(ALLOWED[kind])) or 'none'})",
                )
            )
            continue
        lo, hi, excl = NUMBER_RANGES[k]
        v = number_or_problem(raw[k], f"{path}.{k}", problems, lo=lo, hi=hi, lo_open=excl)
        if v is not None:
            values[k] = v
    if kind is not None:
        _check_kind_keys(raw, kind, path, problems)
    if len(problems) > before:
        return None
    return Action(kind=kind, uav=uav, step=step, sync=sync, index=i, **values)


def _check_kind_keys(raw: Mapping, kind: str, path: str, problems: list[Problem]) -> None:
    has = {k for k in ("lat", "lon", "north", "east") if k in raw}
    for a, b in (("lat", "lon"), ("north", "east")):
        if (a in has) != (b in has):
            missing = b if a in has else a
            problems.append(Problem(f"{path}.{missing}", f"missing: {a} and {b} go together"))
    if has & {"lat", "lon"} and has & {"north", "east"}:
        problems.append(Problem(f"{path}.lat", "give either lat/lon or north/east, not both"))
    if kind == "takeoff" and "alt" not in raw:
        problems.append(Problem(f"{path}.alt", "missing: a takeoff needs alt (metres)"))
    if kind == "goto" and not has:
        problems.append(Problem(f"{path}.north", "missing: a goto needs lat/lon or north/east"))
    if kind == "goby" and not has:
        problems.append(
            Problem(
                f"{path}.north", "missing: a goby needs north/east (metres from where the UAV is)"
            )
        )
    if kind == "hold" and "hold_s" not in raw:
        problems.append(Problem(f"{path}.hold_s", "missing: a hold needs hold_s (seconds)"))


def _parse_point(raw: object, path: str, problems: list[Problem]) -> tuple[float, float] | None:
    if not isinstance(raw, Mapping) or set(raw) != {"east", "north"}:
        problems.append(
            Problem(path, f"must be an object {{east, north}} in metres, got {describe(raw)}")
        )
        return None
    e = number_or_problem(raw["east"], f"{path}.east", problems, lo=-1e6, hi=1e6)
    n = number_or_problem(raw["north"], f"{path}.north", problems, lo=-1e6, hi=1e6)
    return None if e is None or n is None else (e, n)


def _parse_geofence(raw: object, problems: list[Problem]) -> Geofence | None:
    path = "geofence"
    if not isinstance(raw, Mapping):
        problems.append(Problem(path, f"must be an object, got {describe(raw)}"))
        return None
    before = len(problems)
    known = {"polygon", "center", "radius", "max_alt", "min_alt"}
    for k in raw:
        if k not in known:
            problems.append(
                Problem(f"{path}.{k}", f"unknown key (known: {', '.join(sorted(known))})")
            )
    polygon = center = radius = None
    if "polygon" in raw:
        pts = raw["polygon"]
        if not isinstance(pts, list) or len(pts) < 3:
            problems.append(
                Problem(f"{path}.polygon", "must be a list of at least 3 [east, north] points")
            )
        else:
            out = []
            for j, p in enumerate(pts):
                if not isinstance(p, list) or len(p) != 2 or not all(is_number(c) for c in p):
                    problems.append(
                        Problem(
                            f"{path}.polygon[{j}]",
                            f"must be [east, north] in metres, got {describe(p)}",
                        )
                    )
                else:
                    out.append((float(p[0]), float(p[1])))
            if len(out) == len(pts):
                from shapely.geometry import Polygon

                if not Polygon(out).is_valid:
                    problems.append(
                        Problem(f"{path}.polygon", "is not a simple polygon (its edges cross)")
                    )
                polygon = tuple(out)
    if "center" in raw or "radius" in raw:
        if "polygon" in raw:
            problems.append(
                Problem(f"{path}.center", "give either polygon or center/radius, not both")
            )
        if "center" not in raw or "radius" not in raw:
            problems.append(
                Problem(
                    f"{path}.{'radius' if 'center' in raw else 'center'}",
                    "missing: center and radius go together",
                )
            )
        if "center" in raw:
            center = _parse_point(raw["center"], f"{path}.center", problems)
        if "radius" in raw:
            radius = number_or_problem(
                raw["radius"], f"{path}.radius", problems, lo=0.0, hi=1e6, lo_open=True
            )
    if not {"polygon", "center", "radius", "max_alt"} & set(raw):
        problems.append(Problem(path, "must give polygon, center/radius or max_alt"))
    max_alt = min_alt = None
    if "max_alt" in raw:
        max_alt = number_or_problem(
            raw["max_alt"], f"{path}.max_alt", problems, lo=0.0, hi=10_000.0, lo_open=True
        )
    if "min_alt" in raw:
        min_alt = number_or_problem(
            raw["min_alt"], f"{path}.min_alt", problems, lo=0.0, hi=10_000.0
        )
    if max_alt is not None and min_alt is not None and min_alt >= max_alt:
        problems.append(
            Problem(f"{path}.min_alt", f"must be below max_alt ({max_alt:g}), got {min_alt:g}")
        )
    if len(problems) > before:
        return None
    return Geofence(polygon=polygon, center=center, radius=radius, max_alt=max_alt, min_alt=min_alt)


def parse_task(doc: object) -> tuple[Task | None, list[Problem]]:
    """Parse a task document; see :func:`parse_task_detailed`."""
    task, problems, _ = parse_task_detailed(doc)
    return task, problems


def parse_task_detailed(doc: object) -> tuple[Task | None, list[Problem], set[str] | None]:
    """Parse a task document (already loaded from JSON/YAML) into a :class:`Task`.

    Returns the task built from every well-formed part and the list of problems found;
    the task is None only when the document has no usable actions list at all. The third
    item names the UAVs with an action that did not parse (their sequence cannot be
    judged), or is None when an action's UAV itself is unknown. Callers that must not
    proceed on problems use :func:`couav.swarm.validate.check_task`.
    """
    problems: list[Problem] = []
    if isinstance(doc, list):
        doc = {"actions": doc}  # a bare list of actions, as the original platform wrote them
    if not isinstance(doc, Mapping):
        return (
            None,
            [Problem("", f"a task must be an object with an 'actions' list, got {describe(doc)}")],
            None,
        )
    for k in doc:
        if k not in TOP_LEVEL:
            problems.append(Problem(str(k), f"unknown key (known: {', '.join(TOP_LEVEL)})"))
    version = doc.get("version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        problems.append(Problem("version", f"must be {FORMAT_VERSION}, got {describe(version)}"))
    name = doc.get("name", "task")
    if not isinstance(name, str) or not name.strip():
        problems.append(Problem("name", f"must be a non-empty string, got {describe(name)}"))
        name = "task"
    policy = doc.get("policy", "abort")
    if policy not in POLICIES:
        problems.append(
            Problem("policy", f"must be one of {', '.join(POLICIES)}, got {describe(policy)}")
        )
        policy = "abort"
    origin = None
    if "origin" in doc:
        o = doc["origin"]
        if (
            not isinstance(o, Mapping)
            or not {"lat", "lon"} <= set(o)
            or not set(o) <= {"lat", "lon", "alt"}
        ):
            problems.append(
                Problem("origin", f"must be an object {{lat, lon[, alt]}}, got {describe(o)}")
            )
        else:
            lat = number_or_problem(o["lat"], "origin.lat", problems, lo=-90, hi=90)
            lon = number_or_problem(o["lon"], "origin.lon", problems, lo=-180, hi=180)
            alt = number_or_problem(o.get("alt", 0.0), "origin.alt", problems, lo=-1000, hi=20000)
            if None not in (lat, lon, alt):
                origin = Origin(lat, lon, alt)
    geofence = _parse_geofence(doc["geofence"], problems) if "geofence" in doc else None
    start: dict[str, tuple[float, float]] = {}
    if "start" in doc:
        s = doc["start"]
        if not isinstance(s, Mapping):
            problems.append(
                Problem("start", f"must map UAV ids to {{east, north}}, got {describe(s)}")
            )
        else:
            for u, p in s.items():
                if why := uav_id_problem(u):
                    problems.append(Problem(f"start.{u}", why))
                    continue
                if (pt := _parse_point(p, f"start.{u}", problems)) is not None:
                    start[u] = pt
    raw_actions = doc.get("actions")
    if raw_actions is None:
        problems.append(Problem("actions", "missing (a task is an ordered list of actions)"))
        return None, problems, None
    if not isinstance(raw_actions, list):
        problems.append(
            Problem("actions", f"must be a list of actions, got {describe(raw_actions)}")
        )
        return None, problems, None
    if not raw_actions:
        problems.append(Problem("actions", "is empty: a task needs at least one UAV's actions"))
    actions: list[Action] = []
    incomplete: set[str] | None = set()
    for i, raw in enumerate(raw_actions):
        a = _parse_action(raw, i, problems)
        if a is not None:
            actions.append(a)
        elif incomplete is not None:
            uav = raw.get("uav") if isinstance(raw, Mapping) else None
            if uav_id_problem(uav) is None:
                incomplete.add(uav)
            else:
                incomplete = None
    for u in start:
        if all(a.uav != u for a in actions):
            problems.append(Problem(f"start.{u}", "names a UAV that has no actions"))
    task = Task(
        actions=tuple(actions),
        name=name,
        policy=policy,
        origin=origin,
        geofence=geofence,
        start=start,
        version=FORMAT_VERSION,
    )
    return task, problems, incomplete


# ---- files ----------------------------------------------------------------------------------


def read_document(path: str | Path) -> object:
    """Load a JSON or YAML file (by extension; YAML also reads JSON) into plain data."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValidationError(f"no such file: {p}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValidationError(f"cannot read {p}: {e}") from None
    return parse_document(text, str(p))


def parse_document(text: str, name: str) -> object:
    """JSON or YAML text (by the extension of ``name``; YAML also reads JSON) into plain data."""
    try:
        if PurePath(name).suffix.lower() == ".json":
            return json.loads(text)
        return yaml.safe_load(text)
    except json.JSONDecodeError as e:
        raise ValidationError(
            f"{name}: not valid JSON: {e.msg} at line {e.lineno} column {e.colno}"
        ) from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1} column {mark.column + 1}" if mark else ""
        raise ValidationError(
            f"{name}: not valid YAML{where}: {getattr(e, 'problem', e)}"
        ) from None


def dump_task(task: Task, path: str | Path) -> Path:
    """Write a task as JSON or YAML (by extension), in the documented format."""
    p = Path(path)
    doc = task.to_dict()
    if p.suffix.lower() in (".yaml", ".yml"):
        text = yaml.safe_dump(doc, sort_keys=False)
    else:
        text = json.dumps(doc, indent=2) + "\n"
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(p)
    return p
