"""The key-expression scheme: the one place in couav that spells a Zenoh key.

Every key starts with ``couav/``. Per-UAV keys put the UAV id in the second
chunk (``couav/<id>/status``); fleet-wide keys use a reserved word there
(``couav/sync/...``, ``couav/alive/<id>``, ``couav/gs/heartbeat``). Because ids
are validated against a strict pattern and the reserved words, an id can never
inject ``*``, ``**``, ``$`` or ``/`` into a key, nor collide with a fleet-wide
key: ``couav/*/status`` matches only UAVs.

Functions return plain ``str`` key expressions, ready for :class:`couav.transport.Bus`.
"""

from __future__ import annotations

import re

from couav.errors import ValidationError, check_number
from couav.transport import codec, fields

PREFIX = "couav"

ID_PATTERN = fields.ID_PATTERN
"""UAV ids, task ids and application names: the one definition (:mod:`couav.transport.fields`)
that the schemas check too."""
RESERVED = fields.RESERVED

UAV_KINDS = fields.UAV_KINDS  # couav/<id>/<kind>


_ID_TYPES = {"uav_id": fields.UavId, "task_id": fields.TaskId, "app": fields.AppName}


def _validate(value: object, what: str) -> str:
    return codec.convert(value, _ID_TYPES[what], what)


def validate_uav_id(uav_id: object) -> str:
    """Return ``uav_id`` if it is a valid UAV id, else raise :class:`ValidationError` naming it."""
    return _validate(uav_id, "uav_id")


def validate_task_id(task_id: object) -> str:
    """Task ids follow the UAV id rules (they are a key chunk too)."""
    return _validate(task_id, "task_id")


def validate_step(step: object) -> int:
    return check_number(step, "step", lo=0, hi=fields.MAX_STEP, integer=True)


def is_valid_uav_id(uav_id: object) -> bool:
    try:
        validate_uav_id(uav_id)
    except ValidationError:
        return False
    return True


def _uav_key(uav_id: str, kind: str) -> str:
    return f"{PREFIX}/{validate_uav_id(uav_id)}/{kind}"


def status(uav_id: str) -> str:
    """``couav/<id>/status``: the agent's periodic :class:`~couav.transport.schemas.Status`."""
    return _uav_key(uav_id, "status")


def cmd(uav_id: str) -> str:
    """``couav/<id>/cmd``: :class:`~couav.transport.schemas.Command` to one UAV."""
    return _uav_key(uav_id, "cmd")


def ack(uav_id: str) -> str:
    """``couav/<id>/ack``: the agent's :class:`~couav.transport.schemas.Ack` of each command."""
    return _uav_key(uav_id, "ack")


def param(uav_id: str) -> str:
    """``couav/<id>/param``: :class:`~couav.transport.schemas.ParamSet` for one UAV."""
    return _uav_key(uav_id, "param")


def event(uav_id: str) -> str:
    """``couav/<id>/event``: the agent's :class:`~couav.transport.schemas.Event` (exceptions)."""
    return _uav_key(uav_id, "event")


def task(uav_id: str) -> str:
    """``couav/<id>/task``: a :class:`~couav.transport.schemas.TaskAssignment` for one UAV."""
    return _uav_key(uav_id, "task")


def ping(uav_id: str) -> str:
    """``couav/<id>/ping``: queryable answering :class:`Ping` with :class:`Pong`."""
    return _uav_key(uav_id, "ping")


def sync_msg(uav_id: str) -> str:
    """``couav/<id>/syncmsg``: queryable for the paper's ``sendSyncMsg`` (application data)."""
    return _uav_key(uav_id, "syncmsg")


def msg(uav_id: str) -> str:
    """``couav/<id>/msg``: application data for one agent (a ``SwarmMsg``, no reply): another
    UAV's handler or an application telling it something."""
    return _uav_key(uav_id, "msg")


def all_msg() -> str:
    """``couav/all/msg``: application data for every agent, one put (``all`` is reserved: no UAV
    is called that)."""
    return f"{PREFIX}/all/msg"


def timeline(uav_id: str) -> str:
    """``couav/<id>/timeline``: how far behind its trajectory's timeline the UAV is
    (:class:`~couav.transport.schemas.TimelineLag`), for soft synchronisation."""
    return _uav_key(uav_id, "timeline")


def all_timelines() -> str:
    """``couav/*/timeline``: every UAV's :class:`~couav.transport.schemas.TimelineLag`."""
    return f"{PREFIX}/*/timeline"


def sync(task_id: str, step: int, uav_id: str) -> str:
    """``couav/sync/<task>/<step>/<id>``: ``uav_id`` finished ``step`` of ``task_id``."""
    return (
        f"{PREFIX}/sync/{validate_task_id(task_id)}/{validate_step(step)}/{validate_uav_id(uav_id)}"
    )


def alive(uav_id: str) -> str:
    """``couav/alive/<id>``: the agent's liveliness token (presence, no central allocation)."""
    return f"{PREFIX}/alive/{validate_uav_id(uav_id)}"


def gs_heartbeat() -> str:
    """``couav/gs/heartbeat``: the ground station's :class:`GsHeartbeat` (agents' link health)."""
    return f"{PREFIX}/gs/heartbeat"


def gs_alive() -> str:
    """``couav/gs/alive``: liveliness token of a ground station (monitor, Fleet application)."""
    return f"{PREFIX}/gs/alive"


# ---- wildcards ------------------------------------------------------------------------------


def all_status() -> str:
    """``couav/*/status``: every UAV's status (``*`` is one chunk: never matches sync keys)."""
    return f"{PREFIX}/*/status"


def all_events() -> str:
    return f"{PREFIX}/*/event"


def all_acks() -> str:
    return f"{PREFIX}/*/ack"


def all_alive() -> str:
    """``couav/alive/*``: liveliness of every UAV agent."""
    return f"{PREFIX}/alive/*"


def sync_step(task_id: str, step: int) -> str:
    """``couav/sync/<task>/<step>/*``: every arrival at ``step`` of ``task_id``."""
    return f"{PREFIX}/sync/{validate_task_id(task_id)}/{validate_step(step)}/*"


def sync_task(task_id: str) -> str:
    """``couav/sync/<task>/*/*``: every arrival of ``task_id``, all steps."""
    return f"{PREFIX}/sync/{validate_task_id(task_id)}/*/*"


def sync_member(task_id: str, uav_id: str) -> str:
    """``couav/sync/<task>/*/<id>``: every arrival of one member of ``task_id``."""
    return f"{PREFIX}/sync/{validate_task_id(task_id)}/*/{validate_uav_id(uav_id)}"


# ---- the monitor and its GUI APIs ------------------------------------------------------------
# ``monitor`` is reserved, so none of these can collide with a UAV's keys. Application names
# follow the id rules.


def validate_app(app: object) -> str:
    return _validate(app, "app")


def monitor_plan() -> str:
    """``couav/monitor/plan``: the plan the monitor page draws."""
    return f"{PREFIX}/monitor/plan"


def gui_spec(app: str) -> str:
    """``couav/monitor/gui/<app>/spec``: an application's panels and overlays (put and
    queryable)."""
    return f"{PREFIX}/monitor/gui/{validate_app(app)}/spec"


def gui_event(app: str) -> str:
    """``couav/monitor/gui/<app>/event``: the application's queryable for operator actions."""
    return f"{PREFIX}/monitor/gui/{validate_app(app)}/event"


def gui_alive(app: str, zid: str) -> str:
    """``couav/monitor/gui/<app>/alive/<zid>``: the application's liveliness token, naming the
    Zenoh session that owns the card (the monitor takes the card's spec from that session
    only)."""
    return f"{PREFIX}/monitor/gui/{validate_app(app)}/alive/{_validate_zid(zid)}"


def _validate_zid(zid: object) -> str:
    if not isinstance(zid, str) or not re.fullmatch(r"[0-9a-f]{1,32}", zid):
        raise ValidationError(f"{zid!r} is not a Zenoh session id (hex)", path="zid")
    return zid


def all_gui_specs() -> str:
    return f"{PREFIX}/monitor/gui/*/spec"


def all_gui_alive() -> str:
    return f"{PREFIX}/monitor/gui/*/alive/*"


def all_sync() -> str:
    """``couav/sync/*/*/*``: every step arrival of every task (the monitor watches them)."""
    return f"{PREFIX}/sync/*/*/*"


def parse_app(key: str) -> str:
    """The application name in a ``couav/monitor/gui/<app>/...`` key (validated)."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[:3] != [PREFIX, "monitor", "gui"]:
        raise ValidationError(f"key {key!r} is not a couav GUI key", path="key")
    return validate_app(parts[3])


def parse_gui_alive(key: str) -> tuple[str, str]:
    """``(app, zid)`` of a ``couav/monitor/gui/<app>/alive/<zid>`` token."""
    parts = str(key).split("/")
    if len(parts) != 6 or parts[:3] != [PREFIX, "monitor", "gui"] or parts[4] != "alive":
        raise ValidationError(f"key {key!r} is not a couav GUI liveliness key", path="key")
    return validate_app(parts[3]), _validate_zid(parts[5])


# ---- parsing received keys -------------------------------------------------------------------


def parse_uav_id(key: str, kind: str) -> str:
    """The UAV id in a received ``key`` of ``kind`` (``status``, ..., ``alive`` or ``sync``).

    Raises :class:`ValidationError` when the key does not have that shape or the id is
    invalid, so a key from a foreign program never yields a bogus id.
    """
    parts = str(key).split("/")
    if kind == "alive":
        ok = len(parts) == 3 and parts[0] == PREFIX and parts[1] == "alive"
        uav_id = parts[2] if ok else None
    elif kind == "sync":
        ok = len(parts) == 5 and parts[0] == PREFIX and parts[1] == "sync"
        uav_id = parts[4] if ok else None
    elif kind in UAV_KINDS:
        ok = len(parts) == 3 and parts[0] == PREFIX and parts[2] == kind
        uav_id = parts[1] if ok else None
    else:
        raise ValidationError(f"unknown key kind {kind!r}", path="kind")
    if uav_id is None:
        raise ValidationError(f"key {key!r} is not a couav {kind} key", path="key")
    return validate_uav_id(uav_id)


def parse_sync(key: str) -> tuple[str, int, str]:
    """``(task_id, step, uav_id)`` of a ``couav/sync/<task>/<step>/<id>`` key."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != PREFIX or parts[1] != "sync" or not parts[3].isdigit():
        raise ValidationError(f"key {key!r} is not a couav sync key", path="key")
    return validate_task_id(parts[2]), validate_step(int(parts[3])), validate_uav_id(parts[4])
