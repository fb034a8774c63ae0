"""Message schemas: every payload couav puts on the bus, in this one module.

Each message is a frozen msgspec struct under :class:`~couav.transport.codec.Message`: one
msgpack map of its fields by name, plus ``"_k"`` (its kind) and ``"_v"`` (the wire's
version); :mod:`couav.transport.codec` encodes and decodes them. Every field's type (and so its
range) comes from :mod:`couav.transport.fields`; a command's action is one of the structs of
:mod:`couav.transport.actions`. Rules that hold for every message:

- Decoding validates every field, and ``__post_init__`` the rules across fields; an invalid
  message is refused with every problem and its path (``actions[3].alt``), and
  :func:`~couav.transport.codec.encode` refuses to send one.
- Floats are always finite. A quantity that was not measured is ``None`` (msgpack nil), never
  NaN.
- Unknown extra fields of a message are ignored (an action's are not: a typo there must fail).
- A payload larger than :data:`~couav.transport.codec.MAX_PAYLOAD` bytes is refused.

Adding a message type: one struct here with ``tag="<kind>"``, listed in :data:`MESSAGES`, a key
function in :mod:`couav.transport.keys`, then ``scripts/protocol_doc.py`` to regenerate the
tables of ``docs/protocol.md``.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, get_args

import msgspec

from couav.errors import Problem, ValidationError
from couav.transport.actions import Action, TaskAction
from couav.transport.codec import Message, check_data, kind_of
from couav.transport.fields import (
    APP_DATA,
    EVENT_DATA,
    GUI_OVERLAYS,
    GUI_PANELS,
    GUI_VALUES,
    MAX_ACTIONS,
    MAX_MEMBERS,
    PLAN_DATA,
    POLYGON,
    AltAmsl,
    AltRel,
    Amps,
    AppName,
    CeilingM,
    ClockRate,
    CmdId,
    Count,
    DurationS,
    Heading,
    KindName,
    LagS,
    Lat,
    Lon,
    Percent,
    RadiusM,
    RangeM,
    RateHz,
    Seq,
    SpeedMps,
    SpeedReading,
    Step,
    TaskId,
    Text32,
    Text64,
    Text200,
    Text1024,
    Text2000,
    TimeoutS,
    UavId,
    UnixTime,
    VehicleTime,
    VelMps,
    Volts,
    WidgetId,
    doc,
)

Data = dict[str, Any]
"""Free-form data: checked by :func:`~couav.transport.codec.check_data` (finite, str keys)."""


def _raise(problems: list[Problem]) -> None:
    if problems:
        raise ValidationError(problems)


# What a UAV is doing, in couav's words whatever its autopilot: on the ground; taking off; flying a
# go-to (the agent's own command); holding; landing; returning; flying a mission; following
# offboard setpoints (a trajectory); flown by a pilot mode, or one couav does not use.
Activity = Literal[
    "unknown", "idle", "takeoff", "leg", "hold", "land", "rtl", "mission", "offboard", "manual"
]  # fmt: skip
ACTIVITIES: tuple[str, ...] = get_args(Activity)


class Status(Message, tag="status"):
    """An agent's periodic report (paper packet 2), on ``couav/<id>/status``."""

    id: UavId
    t: UnixTime
    vt: VehicleTime
    lat: Lat
    lon: Lon
    alt: AltAmsl
    rel_alt: AltRel
    vx: Annotated[VelMps, doc("east velocity, m/s")]
    vy: Annotated[VelMps, doc("north velocity, m/s")]
    vz: Annotated[VelMps, doc("up velocity, m/s")]
    heading: Heading
    armed: bool
    mode: Annotated[
        Text32,
        doc(
            "flight mode as the autopilot names it: PX4 as MAVSDK does (HOLD, TAKEOFF, MISSION), "
            "ArduPilot as ArduCopter (GUIDED, LOITER, AUTO)"
        ),
    ]
    in_air: bool
    battery_v: Annotated[Volts, doc("V; None if not measured")] | None = None
    battery_a: Annotated[Amps, doc("A; None if not measured")] | None = None
    battery_pct: Annotated[Percent, doc("%; None if not measured")] | None = None
    gps_ok: bool = False
    step: Annotated[Step, doc("task step being executed, None when idle")] | None = None
    task: TaskId | None = None
    queue_len: Annotated[Count, doc("commands waiting in the FIFO queue")] = 0
    cmd_id: Annotated[Text64, doc("command being executed")] | None = None
    link_ok: Annotated[bool, doc("ground-station heartbeat seen within the link-loss timeout")] = (
        True
    )
    autopilot_ok: Annotated[bool, doc("MAVLink link to the autopilot is up")] = True
    home_lat: Lat | None = None
    home_lon: Lon | None = None
    home_alt: Annotated[AltAmsl, doc("home, m AMSL")] | None = None
    target_lat: Lat | None = None
    target_lon: Lon | None = None
    target_alt: (
        Annotated[
            AltAmsl,
            doc("where the UAV is commanded to go, m AMSL (while paused: where it resumes to)"),
        ]
        | None
    ) = None
    target_speed: Annotated[SpeedReading, doc("the commanded speed, m/s")] | None = None
    paused: Annotated[bool, doc("its task is paused (pause command): holding, task alive")] = False
    activity: Annotated[
        Activity,
        doc(
            "what the UAV is doing, the same words whatever the autopilot: idle (on the ground), "
            "takeoff, leg (flying a go-to), hold, land, rtl, mission, offboard, manual"
        ),
    ] = "unknown"
    avoids: Annotated[
        bool, doc("its agent steers it clear of others now (it takes its share of each avoidance)")
    ] = False
    held: Annotated[Text200, doc("why its agent's safety services hold or steer it now")] | None = (
        None
    )
    pace: (
        Annotated[
            SpeedReading,
            doc(
                "m/s its agent's connectivity service slows its leg to, to keep the fleet's links "
                "(it still flies to its target; peers project it at this speed); None: not paced"
            ),
        ]
        | None
    ) = None


class Command(Message, tag="command"):
    """A command to one agent (paper packet 4), on ``couav/<id>/cmd``: one typed action."""

    cmd_id: CmdId
    action: Action
    priority: Annotated[
        Literal["normal", "high"], doc("high: pre-empt the queue (hold, land, rtl always do)")
    ] = "normal"
    seq: Annotated[Seq, doc("sender's sequence number (replay protection)")] = 0
    t: Annotated[UnixTime, doc("unix time the command was sent")] = 0.0
    sender: Annotated[Text64, doc("who sent it (for logs and replay protection)")] = ""

    @property
    def kind(self) -> str:
        """The action's kind (``takeoff``, ``goto``, ...)."""
        return self.action.kind


class Ack(Message, tag="ack"):
    """An agent's acknowledgement of one command, on ``couav/<id>/ack``."""

    cmd_id: Annotated[Text64, doc("the command's id ('' if the command was unreadable)")]
    state: Annotated[
        Literal["accepted", "held", "done", "rejected", "refused", "failed"],
        doc(
            "held: a safety service holds it (not final); refused: a safety service refused or "
            "ended it (final)"
        ),
    ]
    reason: Text1024 = ""
    t: UnixTime = 0.0
    id: Annotated[UavId, doc("the acknowledging UAV")] | None = None


class Event(Message, tag="event"):
    """An exception or notable happening at an agent, on ``couav/<id>/event``."""

    id: UavId
    t: UnixTime
    severity: Literal["info", "warning", "critical", "emergency"]
    kind: Annotated[KindName, doc("battery_low, geofence, link_lost, gps_lost, ...")]
    message: Text1024 = ""
    data: Annotated[Data, EVENT_DATA, doc("kind-specific details (msgpack data)")] = {}

    def __post_init__(self) -> None:
        check_data(self.data, "data")


class Geofence(msgspec.Struct, frozen=True, kw_only=True):
    """A circle (``lat``, ``lon``, ``radius_m``) or a polygon of ``[lat, lon]`` vertices, with a
    ceiling."""

    shape: Literal["circle", "polygon"]
    ceiling_m: CeilingM
    lat: Lat | None = None
    lon: Lon | None = None
    radius_m: RadiusM | None = None
    polygon: Annotated[tuple[tuple[Lat, Lon], ...], POLYGON, doc("[[lat, lon], ...]")] | None = None

    def __post_init__(self) -> None:
        _raise(self.problems())

    def problems(self) -> list[Problem]:
        circle = ("lat", "lon", "radius_m")
        if self.shape == "circle":
            out = [
                Problem(n, "is required for a circle") for n in circle if getattr(self, n) is None
            ]
            if self.polygon is not None:
                out.append(Problem("polygon", "is not allowed for a circle"))
            return out
        out = [
            Problem(n, "is not allowed for a polygon")
            for n in circle
            if getattr(self, n) is not None
        ]
        if self.polygon is None:
            out.append(Problem("polygon", "is required for a polygon"))
        elif not out and len(self.polygon) >= 3:
            from shapely.geometry import Polygon

            poly = Polygon([(lo, la) for la, lo in self.polygon])
            if not poly.is_valid or poly.area <= 0:
                out.append(
                    Problem("polygon", "is not a simple polygon (edges cross or it has no area)")
                )
        return out


class ParamSet(Message, tag="param"):
    """Parameter settings for one agent (paper packet 3 and more), on ``couav/<id>/param``.

    Every field is optional; ``None`` leaves that parameter unchanged. The set is validated as
    a whole, so an inconsistent one is rejected before any is applied.
    """

    geofence: Geofence | None = None
    comm_range_m: RangeM | None = None
    battery_warn_pct: Percent | None = None
    battery_crit_pct: Percent | None = None
    battery_crit_action: Literal["land", "rtl"] | None = None
    default_speed: SpeedMps | None = None
    link_loss_timeout_s: TimeoutS | None = None
    link_loss_rtl_s: TimeoutS | None = None
    status_rate_hz: RateHz | None = None
    t: UnixTime = 0.0
    seq: Seq = 0

    def __post_init__(self) -> None:
        w, c = self.battery_warn_pct, self.battery_crit_pct
        if w is not None and c is not None and c >= w:
            raise ValidationError(f"{c} must be below battery_warn_pct {w}", "battery_crit_pct")


class PlannedTarget(msgspec.Struct, frozen=True, array_like=True):
    """One go-to target of a member's part of a task: in which step it is flown (the barriers
    passed before it), where (WGS-84) and how high (m above that member's home; None: at the
    altitude it flies)."""

    step: Step
    lat: Lat
    lon: Lon
    alt: AltRel | None = None


class MemberTargets(msgspec.Struct, frozen=True, kw_only=True):
    """Every planned go-to target of one member, in order (policy ``replan``)."""

    uav: UavId
    targets: Annotated[tuple[PlannedTarget, ...], MAX_ACTIONS]


class TaskAssignment(Message, tag="task"):
    """A UAV's own actions of a task (paper packet 4 for a sub-task), on ``couav/<id>/task``."""

    task_id: TaskId
    uav_id: UavId
    members: Annotated[tuple[UavId, ...], MAX_MEMBERS]
    policy: Annotated[
        Literal["abort", "continue", "replan"],
        doc("a member lost: everyone holds; the others go on; they re-plan its targets"),
    ]
    actions: Annotated[tuple[TaskAction, ...], MAX_ACTIONS]
    t: UnixTime = 0.0
    geofence: (
        Annotated[Geofence, doc("the task's geofence: enforced in flight while the task runs")]
        | None
    ) = None
    comm_range_m: (
        Annotated[RangeM, doc("the fleet's communication range while the task runs")] | None
    ) = None
    plan: (
        Annotated[
            tuple[MemberTargets, ...],
            MAX_MEMBERS,
            doc("policy replan: every member's go-to targets, the same for all (re-plan inputs)"),
        ]
        | None
    ) = None

    def __post_init__(self) -> None:
        problems = []
        if self.uav_id not in self.members:
            problems.append(Problem("members", f"does not include uav_id {self.uav_id!r}"))
        if len(set(self.members)) != len(self.members):
            problems.append(Problem("members", "has duplicates"))
        prev = -1
        for i, a in enumerate(self.actions):
            if a.uav != self.uav_id:
                problems.append(Problem(f"actions[{i}].uav", f"is not uav_id {self.uav_id!r}"))
            if a.step < prev:
                problems.append(
                    Problem(f"actions[{i}].step", f"{a.step} is before the previous step {prev}")
                )
            prev = a.step
        _raise(problems)


class SyncArrival(Message, tag="sync"):
    """ "I finished step ``step`` of ``task_id``" (paper packet 5), on
    ``couav/sync/<task>/<step>/<id>``."""

    task_id: TaskId
    step: Step
    id: UavId
    t: UnixTime
    incarnation: Annotated[Text64, doc("random per agent start: tells a restarted agent apart")]


class TimelineLag(Message, tag="timeline"):
    """ "I am ``lag_s`` behind my trajectory at reference time ``s``" on ``couav/<id>/timeline``:
    every member of the trajectory's step slows the fleet's reference alike on the worst lag
    (soft synchronisation, :mod:`couav.agent.trajectory`)."""

    task_id: TaskId
    step: Step
    id: UavId
    lag_s: LagS
    s: Annotated[DurationS, doc("the reference time on the trajectory")]
    vt: VehicleTime
    t: UnixTime
    rate: Annotated[
        ClockRate, doc("the rate its own lag asks of its reference (the others carry it so)")
    ] = 1.0


class GsHeartbeat(Message, tag="gs_heartbeat"):
    """The ground station is there, on ``couav/gs/heartbeat`` (agents' link-loss detection)."""

    t: UnixTime
    seq: Seq
    sender: Text64 = ""


class Ping(Message, tag="ping"):
    """Query payload on ``couav/<id>/ping``: the swarm API ``ping(ID)``."""

    t: UnixTime
    seq: Seq = 0


class Pong(Message, tag="pong"):
    """Reply to :class:`Ping`: echoes ``t`` and ``seq``; ``t_reply`` is the replier's clock."""

    id: UavId
    t: UnixTime
    seq: Seq = 0
    t_reply: UnixTime = 0.0


class SyncMsg(Message, tag="syncmsg"):
    """Query payload on ``couav/<id>/syncmsg``: the paper's ``sendSyncMsg(ID, info, callback)``."""

    info: Annotated[Data, APP_DATA, doc("application data")]
    t: UnixTime = 0.0
    sender: Text64 = ""

    def __post_init__(self) -> None:
        check_data(self.info, "info")


class SwarmMsg(Message, tag="msg"):
    """Application data on ``couav/all/msg`` (every agent) or ``couav/<id>/msg`` (one): a put, no
    reply; the receiving agent hands it to its handler (``couav agent --handler``)."""

    info: Annotated[Data, APP_DATA, doc("application data")]
    sender: Annotated[Text64, doc("the UAV or application that sent it")] = ""
    t: UnixTime = 0.0

    def __post_init__(self) -> None:
        check_data(self.info, "info")


class SyncMsgReply(Message, tag="syncmsg_reply"):
    """The agent's answer to a :class:`SyncMsg`."""

    id: UavId
    info: Annotated[Data, APP_DATA]
    ok: bool = True
    reason: Text1024 = ""
    t: UnixTime = 0.0

    def __post_init__(self) -> None:
        check_data(self.info, "info")


# ---- the monitor and its GUI APIs (keys: couav/monitor/...) ----------------------------------


class MonitorPlan(Message, tag="monitor_plan"):
    """A plan for the page to draw, on ``couav/monitor/plan`` (see
    :class:`~couav.monitor.plan_view.PlanView`)."""

    plan: Annotated[Data, PLAN_DATA, doc("PlanView.to_json()")]
    started: Annotated[bool, doc("the routes' clock starts now (the fleet took off)")] = False
    t: UnixTime = 0.0

    def __post_init__(self) -> None:
        check_data(self.plan, "plan")


class GuiSpec(Message, tag="gui_spec"):
    """An application's panels and map overlays, on ``couav/monitor/gui/<app>/spec``."""

    app: AppName
    seq: Annotated[Seq, doc("increases with every change; the monitor drops older ones")]
    title: Text200 = ""
    panels: Annotated[tuple[Data, ...], GUI_PANELS] = ()
    overlays: Annotated[tuple[Data, ...], GUI_OVERLAYS] = ()
    t: UnixTime = 0.0

    def __post_init__(self) -> None:
        check_data([self.panels, self.overlays], "")


class GuiEvent(Message, tag="gui_event"):
    """An operator action (query payload on ``couav/monitor/gui/<app>/event``)."""

    app: AppName
    widget: WidgetId
    kind: Literal["click", "change"]
    value: Annotated[Any, doc("the widget's new value (change)")] = None
    values: Annotated[Data, GUI_VALUES, doc("every input of the application, by widget id")] = {}
    t: UnixTime = 0.0

    def __post_init__(self) -> None:
        check_data({"value": self.value, "values": self.values}, "")


class GuiReply(Message, tag="gui_reply"):
    """The application's answer to a :class:`GuiEvent`: shown to the operator."""

    ok: bool = True
    message: Text2000 = ""
    t: UnixTime = 0.0


class MonitorHello(Message, tag="monitor_hello"):
    """A monitor's query for the specs and plan that were published before it started."""

    t: UnixTime = 0.0


MESSAGES: tuple[type[Message], ...] = (
    Status,
    Command,
    Ack,
    Event,
    ParamSet,
    TaskAssignment,
    SyncArrival,
    TimelineLag,
    GsHeartbeat,
    Ping,
    Pong,
    SyncMsg,
    SyncMsgReply,
    SwarmMsg,
    MonitorPlan,
    GuiSpec,
    GuiEvent,
    GuiReply,
    MonitorHello,
)
"""Every message on the bus."""

REGISTRY: dict[str, type[Message]] = {kind_of(c): c for c in MESSAGES}
"""``"_k"`` -> message class."""

RECORDS: tuple[type, ...] = (Geofence,)
"""Records nested in messages (the action structs are in :mod:`couav.transport.actions`)."""
