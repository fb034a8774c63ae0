"""The original CoUAV platform's task files, read and converted to couav's format.

The old format (``shared/data/couav-tasks/README.md``) is a bare JSON list of actions
with ``Action_type`` (0 arm-and-takeoff {Alt}, 1 go-to {Lat, Lon, Alt, Time}, 2 go-by
{N, E, Alt, Time} in metres from the current position, 3 land {Lat, Lon}, 0,0 = where
it is), ``CID`` (1-based connection id), ``Step`` (the action's sequence number in its
drone's task) and ``Sync``. ``Time`` is the leg's expected duration in seconds: the old
agent flew a go-by at distance / Time (0 = its default speed), so a go-by's Time becomes
``speed``; a go-to's Time cannot (its distance depends on where the UAV is) and is dropped.

Conversion is one action to one action, in file order, so an index in a problem is the
same in both files; problems found by couav's rules are reported with the old key names
(``actions[60].Step``, by :mod:`couav.swarm.task_file`). CIDs become UAV ids through a
table, a list taken in CID order, or by default ``uav<CID>``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from couav.errors import Problem, ValidationError, number_problem
from couav.transport import codec
from couav.transport.fields import UavId

ACTION_TYPES = {0: "takeoff", 1: "goto", 2: "goby", 3: "land"}
COMPULSORY = ("Action_type", "CID", "Step", "Sync")
TYPE_KEYS = {
    0: ("Alt",),
    1: ("Lat", "Lon", "Alt", "Time"),
    2: ("N", "E", "Alt", "Time"),
    3: ("Lat", "Lon"),
}
REQUIRED_BY_TYPE = {0: ("Alt",), 1: ("Lat", "Lon"), 2: ("N", "E"), 3: ()}
NEW_TO_OLD = {
    "kind": "Action_type",
    "uav": "CID",
    "step": "Step",
    "sync": "Sync",
    "alt": "Alt",
    "north": "N",
    "east": "E",
    "lat": "Lat",
    "lon": "Lon",
    "time_limit_s": "Time",
}
DATUMS = ("wgs84",)


def is_legacy(doc: object) -> bool:
    """True for a bare list whose actions use the old keys."""
    return isinstance(doc, list) and any(
        isinstance(a, Mapping) and ("Action_type" in a or "CID" in a) for a in doc
    )


def _cid_table(
    cids: list[int], cid_map: Mapping[int, str] | Sequence[str] | None, problems: list[Problem]
) -> dict[int, str]:
    distinct = sorted(set(cids))
    if cid_map is None:
        return {c: f"uav{c}" for c in distinct}
    if isinstance(cid_map, Mapping):
        table = {int(k): v for k, v in cid_map.items()}
        for c in distinct:
            if c not in table:
                problems.append(Problem("cid_map", f"has no UAV id for CID {c}"))
    else:
        ids = list(cid_map)
        if len(ids) < len(distinct):
            problems.append(
                Problem(
                    "cid_map",
                    f"gives {len(ids)} UAV ids for {len(distinct)} CIDs "
                    f"({', '.join(map(str, distinct))})",
                )
            )
        table = dict(zip(distinct, ids))
    for c, u in table.items():
        problems += codec.parse(u, UavId, f"cid_map.{c}")[1]
    if len(set(table.values())) != len(table):
        problems.append(Problem("cid_map", "maps two CIDs to the same UAV id"))
    return table


def convert_legacy(
    doc: object,
    cid_map: Mapping[int, str] | Sequence[str] | None = None,
    *,
    name: str = "legacy",
    goto_datum: str | None = None,
    renumber_steps: bool = False,
    finish: str | None = None,
    policy: str = "abort",
) -> tuple[dict[str, Any], list[Problem]]:
    """The couav task document of an old task file, and the problems of the old file itself.

    ``renumber_steps`` sets each action's step to its sequence number in its UAV's task
    (what the old platform meant by Step) where the file's own numbers are out of order;
    ``finish`` ('land' or 'rtl') appends that action to a UAV whose task does not end
    with land, as the old files planned by PSA do not. Both are explicit: by default a
    file is converted as it is, and its faults are reported, not repaired.
    """
    problems: list[Problem] = []
    if not isinstance(doc, list):
        return {}, [Problem("", "an original CoUAV task file is a JSON list of actions")]
    if finish not in (None, "land", "rtl"):
        problems.append(Problem("finish", f"must be land or rtl, got {finish!r}"))
    if goto_datum is not None and goto_datum not in DATUMS:
        problems.append(
            Problem(
                "goto_datum",
                f"must be one of {', '.join(DATUMS)} (GCJ-02 is not converted), got {goto_datum!r}",
            )
        )
    parsed: list[tuple[int, Mapping]] = []
    for i, raw in enumerate(doc):
        path = f"actions[{i}]"
        if not isinstance(raw, Mapping):
            problems.append(Problem(path, "must be an object"))
            continue
        before = len(problems)
        for k in COMPULSORY:
            if k not in raw:
                problems.append(
                    Problem(f"{path}.{k}", "missing (compulsory key of the original format)")
                )
        t = raw.get("Action_type")
        if "Action_type" in raw and t not in ACTION_TYPES:
            problems.append(
                Problem(
                    f"{path}.Action_type",
                    f"must be 0 (takeoff), 1 (go-to), 2 (go-by) or 3 (land), got {t!r}",
                )
            )
            t = None
        if "CID" in raw and (
            isinstance(raw["CID"], bool) or not isinstance(raw["CID"], int) or raw["CID"] < 1
        ):
            problems.append(Problem(f"{path}.CID", f"must be an integer >= 1, got {raw['CID']!r}"))
        if "Step" in raw and (
            isinstance(raw["Step"], bool) or not isinstance(raw["Step"], int) or raw["Step"] < 0
        ):
            problems.append(
                Problem(f"{path}.Step", f"must be an integer >= 0, got {raw['Step']!r}")
            )
        if "Sync" in raw and not isinstance(raw["Sync"], bool):
            problems.append(Problem(f"{path}.Sync", f"must be true or false, got {raw['Sync']!r}"))
        if t is not None:
            allowed = set(COMPULSORY) | set(TYPE_KEYS[t])
            for k in raw:
                if k not in allowed:
                    problems.append(
                        Problem(
                            f"{path}.{k}",
                            f"unknown key for Action_type {t} (known: "
                            f"{', '.join(sorted(allowed))})",
                        )
                    )
            for k in REQUIRED_BY_TYPE[t]:
                if k not in raw:
                    problems.append(
                        Problem(
                            f"{path}.{k}",
                            f"missing (Action_type {t} needs {', '.join(REQUIRED_BY_TYPE[t])})",
                        )
                    )
            for k in TYPE_KEYS[t]:
                if k in raw and (why := number_problem(raw[k])) is not None:
                    problems.append(Problem(f"{path}.{k}", why))
            if t == 1 and goto_datum is None:
                problems.append(
                    Problem(
                        f"{path}.Lat",
                        "the original platform read go-to coordinates as GCJ-02, which couav "
                        "does not convert; "
                        "if they are WGS-84, convert with goto_datum='wgs84' (--goto-datum wgs84)",
                    )
                )
        if len(problems) == before:
            parsed.append((i, raw))
    table = _cid_table([raw["CID"] for _, raw in parsed], cid_map, problems)
    actions: list[dict[str, Any]] = []
    seq: dict[int, int] = {}
    for _, raw in parsed:
        t, cid = raw["Action_type"], raw["CID"]
        a: dict[str, Any] = {
            "kind": ACTION_TYPES[t],
            "uav": table.get(cid, f"uav{cid}"),
            "step": raw["Step"],
            "sync": raw["Sync"],
        }
        if renumber_steps:
            a["step"] = seq.get(cid, -1) + 1
        seq[cid] = a["step"] if renumber_steps else seq.get(cid, -1) + 1
        if t in (0, 1, 2) and "Alt" in raw:
            a["alt"] = float(raw["Alt"])
        if t == 2:
            a["north"], a["east"] = float(raw["N"]), float(raw["E"])
        if t == 1 or (t == 3 and (raw.get("Lat", 0) != 0 or raw.get("Lon", 0) != 0)):
            a["lat"], a["lon"] = float(raw["Lat"]), float(raw["Lon"])
        if t == 2 and raw.get("Time", 0) > 0 and math.hypot(raw["N"], raw["E"]) > 0:
            # the old agent set airspeed = distance / Time: Time is the leg's expected duration
            a["speed"] = round(math.hypot(raw["N"], raw["E"]) / float(raw["Time"]), 6)
        actions.append(a)
    if finish is not None and not problems:
        last: dict[str, dict[str, Any]] = {}
        for a in actions:
            last[a["uav"]] = a
        for uav, a in last.items():
            if a["kind"] not in ("land", "rtl"):
                actions.append({"kind": finish, "uav": uav, "step": a["step"] + 1, "sync": False})
    return {"version": 1, "name": name, "policy": policy, "actions": actions}, problems


def legacy_to_document(doc: object, **kw) -> dict[str, Any]:
    """Convert, raising :class:`ValidationError` with the old file's own problems."""
    new, problems = convert_legacy(doc, **kw)
    if problems:
        raise ValidationError(problems)
    return new


def to_legacy_path(path: str) -> str:
    """``actions[3].step`` -> ``actions[3].Step``: a problem found on the converted task,
    named with the key the old file uses."""
    head, _, key = path.rpartition(".")
    if head.startswith("actions[") and key in NEW_TO_OLD:
        return f"{head}.{NEW_TO_OLD[key]}"
    return path
