"""The action vocabulary: what a UAV can be told to do, one struct per kind.

The same structs travel in a bus :class:`~couav.transport.schemas.Command` (its ``action``),
make up a task (:data:`TaskAction`: an action plus the task's ``uav``, ``step``, ``sync`` and
``time_limit_s``, in the task file and in a
:class:`~couav.transport.schemas.TaskAssignment`), and are what the agent flies
(:mod:`couav.agent.commands`): one vocabulary, every range from :mod:`couav.transport.fields`.

An action is a map whose ``kind`` names the struct (a msgspec tagged union), so a typo in
``kind`` or in a field name fails at decode, before anything travels or flies. Rules across
fields are in ``__post_init__``; they only look at which fields are set, so that they hold for
a struct built in code as for one decoded.

Frames: ``lat``/``lon`` are WGS-84 degrees; ``alt`` is metres above home (in a task: above the
task's origin when it has one); ``north``/``east`` are metres in the local east-north-up frame
whose origin is home (in a task: the task's origin when it has one).

Adding an action: one struct here, added to :data:`Action` (and to :data:`TASK_KINDS` if a
task may use it), and its ``_do_<kind>`` handler in :class:`couav.agent.flight.Flight`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Annotated, Any, Union

import msgspec

from couav.errors import Problem, ValidationError
from couav.transport import codec
from couav.transport.fields import (
    MISSION_ITEMS,
    TRAJECTORY_POINTS,
    AltAmsl,
    DurationS,
    FlightAlt,
    IntParam,
    Lat,
    LocalM,
    Lon,
    ParamName,
    Pauser,
    RealParam,
    SpeedMps,
    Step,
    TaskId,
    TimeLimitS,
    ToleranceS,
    UavId,
    UpM,
    doc,
)


class ActionBase(
    msgspec.Struct,
    tag_field="kind",
    frozen=True,
    kw_only=True,
    omit_defaults=True,
    forbid_unknown_fields=True,
):
    """Base of every action: ``kind`` is the struct's tag; an unknown field is an error."""

    @property
    def kind(self) -> str:
        return self.__struct_config__.tag  # type: ignore[return-value]

    def __post_init__(self) -> None:
        problems = self.problems()
        if problems:
            raise ValidationError(problems)

    def problems(self) -> list[Problem]:
        """What is wrong across fields (none by default)."""
        return []


class Arm(ActionBase, tag="arm"):
    """Arm the motors (on the ground)."""


class Disarm(ActionBase, tag="disarm"):
    """Disarm the motors; refused in the air."""


class Takeoff(ActionBase, tag="takeoff"):
    """Arm if needed and climb to ``alt`` where the UAV is (in the air: climb or descend there)."""

    alt: Annotated[FlightAlt, doc("None: the agent's takeoff_alt_m")] | None = None
    hold_s: Annotated[DurationS, doc("hover this long once there")] | None = None


class _Target(ActionBase):
    """A point to fly to: ``lat``/``lon``, or ``north``/``east`` metres in the local frame (from
    home, or the task's origin); each a pair, one pair at most."""

    lat: Lat | None = None
    lon: Lon | None = None
    north: LocalM | None = None
    east: LocalM | None = None

    def problems(self) -> list[Problem]:
        out = []
        for x, y in (("lat", "lon"), ("north", "east")):
            gx, gy = getattr(self, x) is not None, getattr(self, y) is not None
            if gx != gy:
                out.append(Problem(y if gx else x, f"is missing: {x} and {y} go together"))
        if self.lat is not None and self.north is not None:
            out.append(Problem("lat", "give either lat/lon or north/east, not both"))
        return out

    @property
    def has_geodetic_target(self) -> bool:
        return self.lat is not None

    @property
    def has_local_target(self) -> bool:
        return self.north is not None

    @property
    def has_target(self) -> bool:
        return self.lat is not None or self.north is not None


class Goto(_Target, tag="goto"):
    """Fly straight to a point (``lat``/``lon`` or ``north``/``east``) and hover there."""

    alt: Annotated[FlightAlt, doc("None: keep the altitude the leg starts at")] | None = None
    speed: SpeedMps | None = None
    hold_s: Annotated[DurationS, doc("hover this long once there")] | None = None

    def problems(self) -> list[Problem]:
        out = super().problems()
        if not out and not self.has_target:
            out.append(Problem("lat", "is missing: a goto needs lat/lon or north/east"))
        return out


class Goby(ActionBase, tag="goby"):
    """Fly ``north``/``east`` metres (and ``up``) from where the UAV is when it starts."""

    north: LocalM
    east: LocalM
    up: UpM | None = None
    alt: Annotated[FlightAlt, doc("instead of up: the altitude to end at")] | None = None
    speed: SpeedMps | None = None
    hold_s: Annotated[DurationS, doc("hover this long once there")] | None = None

    def problems(self) -> list[Problem]:
        if self.up is not None and self.alt is not None:
            return [Problem("up", "give either up or alt, not both")]
        return []


class Hold(ActionBase, tag="hold"):
    """Stop and hover where the UAV is; with ``hold_s``, done after hovering that long."""

    hold_s: DurationS | None = None


class Land(_Target, tag="land"):
    """Land where the UAV is, or first fly to ``lat``/``lon`` or ``north``/``east``."""

    speed: SpeedMps | None = None


class Rtl(ActionBase, tag="rtl"):
    """Return to launch and land (at ``speed``, if given)."""

    speed: SpeedMps | None = None


class SetSpeed(ActionBase, tag="set_speed"):
    """The cruise speed of the legs that follow."""

    speed: SpeedMps


class Waypoint(
    msgspec.Struct, frozen=True, kw_only=True, omit_defaults=True, forbid_unknown_fields=True
):
    """One mission item."""

    lat: Lat
    lon: Lon
    alt: FlightAlt
    speed: SpeedMps | None = None
    hold_s: DurationS | None = None


class Mission(ActionBase, tag="mission"):
    """Upload ``items`` to the autopilot and fly them as its mission."""

    items: Annotated[tuple[Waypoint, ...], MISSION_ITEMS]


def _time_of(row: Any) -> float:
    """A trajectory row's time, NaN when the row is not ``[t, east, north]`` numbers."""
    ok = isinstance(row, (tuple, list)) and row and isinstance(row[0], (int, float))
    return float(row[0]) if ok else math.nan


class Trajectory(ActionBase, tag="trajectory"):
    """Fly a timed path on the fleet's clock: at every instant, be where ``points`` say (through
    the autopilot's position and velocity setpoints), speeding up or slowing within the vehicle's
    limits to keep to it; done at its last point. In a task every member's starts together (the
    barrier before it releases them at once), and a member behind its timeline by more than
    ``tolerance_s`` slows every member's reference alike (soft synchronisation)."""

    points: Annotated[
        tuple[tuple[DurationS, LocalM, LocalM], ...],
        TRAJECTORY_POINTS,
        doc("[[t, east, north], ...]: s from the start, m from the frame's origin"),
    ]
    alt: FlightAlt
    origin_lat: Annotated[Lat, doc("the frame's origin; None: home")] | None = None
    origin_lon: Lon | None = None
    origin_alt: (
        Annotated[
            AltAmsl, doc("what ``alt`` is above (AMSL): one frame for a fleet's layers; None: home")
        ]
        | None
    ) = None
    lead_s: Annotated[DurationS, doc("the path starts this long after the action")] | None = None
    tolerance_s: Annotated[ToleranceS, doc("behind by more: the fleet slows")] | None = None

    def problems(self) -> list[Problem]:
        out = []
        if (self.origin_lat is None) != (self.origin_lon is None):
            missing = "origin_lon" if self.origin_lon is None else "origin_lat"
            out.append(Problem(missing, "is missing: origin_lat and origin_lon go together"))
        # times in order; rows of the wrong shape are the type check's to name (codec.validate)
        rows = self.points if isinstance(self.points, (tuple, list)) else ()
        t = [_time_of(r) for r in rows]
        for k in range(1, len(t)):
            if t[k] < t[k - 1]:
                message = f"goes back in time: t {t[k]:g} after {t[k - 1]:g}"
                out.append(Problem(f"points[{k}]", message))
                break
        return out

    @property
    def duration_s(self) -> float:
        return float(self.points[-1][0] - self.points[0][0])


class SetAutopilotParam(ActionBase, tag="set_autopilot_param"):
    """Write one autopilot parameter (``RTL_RETURN_ALT``, the simulator's ``SIM_*`` faults...);
    runs at once, beside the queue."""

    name: ParamName
    value: IntParam | RealParam  # an int is written as an integer parameter, a float as a float


class Pause(ActionBase, tag="pause"):
    """Suspend the running task: hold where it is; the task stays alive."""

    task: Annotated[TaskId, doc("the task meant; None: whichever runs")] | None = None
    by: Pauser = "operator"


class Resume(ActionBase, tag="resume"):
    """Lift ``by``'s pause; the task goes on once no one holds it (its action issued again)."""

    task: TaskId | None = None
    by: Pauser = "operator"


Action = Union[  # noqa: UP007 - msgspec needs the union as an object
    Arm,
    Disarm,
    Takeoff,
    Goto,
    Goby,
    Hold,
    Land,
    Rtl,
    SetSpeed,
    Mission,
    Trajectory,
    SetAutopilotParam,
    Pause,
    Resume,
]
"""Every action an agent flies (the ``action`` of a bus command)."""

ACTIONS: tuple[type[ActionBase], ...] = Action.__args__  # type: ignore[attr-defined]
KINDS = tuple(c.__struct_config__.tag for c in ACTIONS)
HIGH_PRIORITY = (Hold, Land, Rtl)
"""Actions that pre-empt the queue (cancel what runs, tasks included)."""
TASK_CONTROL = (Pause, Resume)
"""Actions that act at once on the running task without ending it (never queued)."""
IMMEDIATE = (SetAutopilotParam,)
"""Actions that do not move the UAV: run at once beside the queue, not after it."""
MOTION = (Takeoff, Goto, Goby, Mission, Trajectory)
"""Actions that start a flight (refused on a critical battery)."""


def parse(kind: Any, args: Mapping | None = None, path: str = "action") -> Action:
    """The action of a ``kind`` and its arguments given apart (the command line, the monitor's
    page); :class:`ValidationError` names every problem (``action.lat: ...``)."""
    if args is not None and not isinstance(args, Mapping):
        raise ValidationError(f"must be a map of arguments, got {type(args).__name__}", path)
    return codec.convert({**(args or {}), "kind": kind}, Action, path)


# ---- actions in a task ----------------------------------------------------------------------

TASK_FIELDS = (
    ("uav", UavId),
    ("step", Step),
    ("sync", Annotated[bool, doc("the step ends here: wait for every member (a barrier)")]),
    ("time_limit_s", TimeLimitS | None, None),
)
"""What a task adds to an action: whose it is, its step, whether the step's barrier follows."""

TASK_KINDS: tuple[type[ActionBase], ...] = (Takeoff, Goto, Goby, Hold, Land, Rtl, Trajectory)
"""The actions a task may use (the file's ``kind``)."""


def _task_form(cls: type[ActionBase]) -> type:
    """``cls`` plus :data:`TASK_FIELDS`: a subclass, so a task's goto *is* a :class:`Goto`."""
    form = msgspec.defstruct(
        f"Task{cls.__name__}",
        TASK_FIELDS,
        bases=(cls,),
        tag=cls.__struct_config__.tag,
        module=__name__,
        kw_only=True,
        frozen=True,
        omit_defaults=True,
        forbid_unknown_fields=True,
    )
    form.__doc__ = f"A task's {cls.__struct_config__.tag}: {cls.__doc__}"
    return form


TaskTakeoff = _task_form(Takeoff)
TaskGoto = _task_form(Goto)
TaskGoby = _task_form(Goby)
TaskHold = _task_form(Hold)
TaskLand = _task_form(Land)
TaskRtl = _task_form(Rtl)
TaskTrajectory = _task_form(Trajectory)
TASK_FORMS: dict[type[ActionBase], type] = dict(
    zip(
        TASK_KINDS,
        (TaskTakeoff, TaskGoto, TaskGoby, TaskHold, TaskLand, TaskRtl, TaskTrajectory),
    )
)

TaskAction = Union[  # noqa: UP007
    TaskTakeoff, TaskGoto, TaskGoby, TaskHold, TaskLand, TaskRtl, TaskTrajectory
]
"""One action of a task: the action's fields plus ``uav``, ``step``, ``sync``, ``time_limit_s``."""


def task_action(kind: str, **fields: Any) -> Any:
    """A task action built in code (``task_action("goto", uav="a", step=1, sync=False, ...)``),
    validated like one read from a file."""
    return codec.convert({**fields, "kind": kind}, TaskAction)


def plain(action: ActionBase) -> Action:
    """The bare action of a task action (what a command would carry)."""
    for base, form in TASK_FORMS.items():
        if type(action) is form:
            values = {f: getattr(action, f) for f in base.__struct_fields__}
            return base(**values)
    return action  # type: ignore[return-value]
