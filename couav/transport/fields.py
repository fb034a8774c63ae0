"""The one table of ranges: every field of every couav schema takes its type from here.

A field's range, pattern or length lives in its type (``typing.Annotated`` with a
``msgspec.Meta``), so msgspec checks it while it decodes, the JSON schema and the protocol
tables are generated from it, and no module writes a range of its own (a test looks for any
other ``msgspec.Meta`` in the source). Bus messages (:mod:`.schemas`), actions
(:mod:`.actions`), the task file (:mod:`couav.swarm.task`) and the agent's parser all use
these types, so ``alt`` means one thing with one range everywhere.

Every float has both bounds: NaN and infinity fail any bound, so none is ever accepted. A
quantity that was not measured is ``None``, never NaN.

``Meta.extra`` carries how a person names the thing (``what``), so that an error reads
``'Alpha' is not a valid UAV id (...)`` rather than quoting a regular expression; the wording
itself is :mod:`couav.transport.codec`'s.
"""

from __future__ import annotations

import re
from typing import Annotated

from msgspec import Meta

# ---- ids: the key scheme's chunks ------------------------------------------------------------

# Per-UAV key kinds: couav/<id>/<kind>. Queryables (ping, syncmsg) follow the same shape.
UAV_KINDS = (
    "status",
    "cmd",
    "ack",
    "param",
    "event",
    "task",
    "ping",
    "syncmsg",
    "timeline",
    "msg",
)

RESERVED = frozenset(
    {
        # chunks the scheme uses in the id position or in per-UAV keys
        *UAV_KINDS,
        "sync",
        "alive",
        "gs",
        "all",
        "fleet",
        "admin",
        "router",
        "monitor",
        "sim",
        "swarm",
        "heartbeat",
        # words that read as wildcards or broadcast in CLIs and logs
        "any",
        "none",
        "null",
        "self",
        "star",
    }
)
"""Words that are never a UAV, task or application id (``couav cmd all ...`` means every UAV)."""

ID_RULE = r"[a-z][a-z0-9_-]{0,31}"
"""An id: a lower-case letter, then up to 31 of ``[a-z0-9_-]``: a key chunk that can never
inject ``*``, ``**``, ``$`` or ``/``."""
ID_PATTERN = re.compile(rf"^{ID_RULE}$")
ID_HELP = "a lower-case letter first; letters, digits, '_' and '-'; at most 32 characters"
_NOT_RESERVED = "(?!(?:" + "|".join(sorted(RESERVED)) + ")$)"
ID_REGEX = f"^{_NOT_RESERVED}{ID_RULE}$"
"""The id rule and the reserved words in one expression (what msgspec checks)."""


def _id(what: str) -> Meta:
    return Meta(
        pattern=ID_REGEX,
        description=f"{what}: {ID_HELP}; not a reserved word",
        extra={"what": what, "help": ID_HELP, "reserved": RESERVED},
    )


UavId = Annotated[str, _id("UAV id")]
TaskId = Annotated[str, _id("task id")]
"""A task id is a key chunk (``couav/sync/<task>/...``), so it follows the UAV id rules."""
AppName = Annotated[str, _id("application name")]


def _named(pattern: str, what: str, rule: str, description: str | None = None) -> Meta:
    """A pattern and how a person names what matches it (the codec words errors with both)."""
    return Meta(pattern=pattern, description=description, extra={"what": what, "help": rule})


CmdId = Annotated[
    str,
    _named(
        r"^[A-Za-z0-9_.:-]{1,64}$",
        "command id",
        "1 to 64 of A-Z a-z 0-9 _ . : -",
        "unique per sender; acks carry it",
    ),
]
_LOWER = "a lower-case letter, then up to 31 of a-z 0-9 _"
KindName = Annotated[str, _named(r"^[a-z][a-z0-9_]{0,31}$", "kind", _LOWER)]
Pauser = Annotated[
    str,
    _named(
        r"^[a-z][a-z0-9_]{0,31}$",
        "pauser name",
        _LOWER,
        "who pauses: operator, connectivity, collision, ...",
    ),
]
ParamName = Annotated[
    str,
    _named(
        r"^[A-Z][A-Z0-9_]{0,15}$",
        "parameter name",
        "an upper-case letter, then up to 15 of A-Z 0-9 _",
        "a MAVLink parameter id",
    ),
]
WidgetId = Annotated[
    str,
    _named(
        r"^[A-Za-z][A-Za-z0-9_-]{0,63}$", "widget id", "a letter, then up to 63 of A-Z a-z 0-9 _ -"
    ),
]
TaskName = Annotated[str, Meta(min_length=1, max_length=200, description="a name for people")]

Text32 = Annotated[str, Meta(max_length=32)]
Text64 = Annotated[str, Meta(max_length=64)]
Text200 = Annotated[str, Meta(max_length=200)]
Text1024 = Annotated[str, Meta(max_length=1024)]
Text2000 = Annotated[str, Meta(max_length=2000)]

# ---- where: WGS-84 and the local frame ---------------------------------------------------------

Lat = Annotated[float, Meta(ge=-90.0, le=90.0, description="latitude, degrees WGS-84")]
Lon = Annotated[float, Meta(ge=-180.0, le=180.0, description="longitude, degrees WGS-84")]
AltAmsl = Annotated[float, Meta(ge=-1000.0, le=100_000.0, description="m above mean sea level")]
AltRel = Annotated[float, Meta(ge=-10_000.0, le=100_000.0, description="m above home, as measured")]
MIN_FLIGHT_ALT = 1.0
"""A target closer to home than this is not flown (a go-to or take-off to 0.2 m is a mistake)."""
MAX_FLIGHT_ALT = 10_000.0
MIN_TARGET_ALT = -100.0
"""The lowest a motion may end below home (a goby down a slope, a point in a valley): lower is a
sign error, not a flight. The highest is MAX_FLIGHT_ALT, as for a commanded altitude."""
FlightAlt = Annotated[
    float,
    Meta(ge=MIN_FLIGHT_ALT, le=MAX_FLIGHT_ALT, description="m above home (task: above its origin)"),
]
LocalM = Annotated[float, Meta(ge=-1e5, le=1e5, description="m in the local east-north-up frame")]
UpM = Annotated[float, Meta(ge=-1e4, le=1e4, description="m up (negative: down)")]
Heading = Annotated[
    float,
    Meta(
        ge=0.0,
        le=360.0,
        description="degrees from north, clockwise (360 == 0: x % 360 can round to 360)",
    ),
]
RadiusM = Annotated[float, Meta(gt=0.0, le=1e6, description="m")]
RangeM = Annotated[float, Meta(gt=0.0, le=1e6, description="m")]
SeparationM = Annotated[float, Meta(gt=0.0, le=1000.0, description="m")]
MarginM = Annotated[float, Meta(ge=0.0, le=1000.0, description="m")]
CeilingM = Annotated[float, Meta(gt=0.0, le=MAX_FLIGHT_ALT, description="m above home")]
FloorM = Annotated[float, Meta(ge=0.0, le=MAX_FLIGHT_ALT, description="m above home")]

# ---- how fast, how long, when ------------------------------------------------------------------

SpeedMps = Annotated[float, Meta(gt=0.0, le=100.0, description="m/s")]
SpeedReading = Annotated[float, Meta(ge=0.0, le=100.0, description="m/s")]
VelMps = Annotated[float, Meta(ge=-500.0, le=500.0, description="m/s")]
DurationS = Annotated[float, Meta(ge=0.0, le=86_400.0, description="s")]
LagS = Annotated[
    float, Meta(ge=-86_400.0, le=86_400.0, description="s behind a timeline (< 0: ahead)")
]
ToleranceS = Annotated[float, Meta(gt=0.0, le=3600.0, description="s")]
ClockRate = Annotated[
    float, Meta(ge=0.0, le=1.0, description="s of a timeline per s of the clock (1: on time)")
]
TimeLimitS = Annotated[float, Meta(gt=0.0, le=86_400.0, description="s of vehicle time")]
TimeoutS = Annotated[float, Meta(gt=0.0, le=3600.0, description="s")]
LookaheadS = Annotated[float, Meta(gt=0.0, le=3600.0, description="s (vehicle time)")]
AccelMps2 = Annotated[float, Meta(gt=0.0, le=50.0, description="m/s^2")]
Retries = Annotated[int, Meta(ge=0, le=100)]
RateHz = Annotated[float, Meta(ge=0.1, le=100.0, description="Hz")]
UnixTime = Annotated[
    float, Meta(ge=0.0, le=1e11, description="unix time, s (wall clock of the sender)")
]
VehicleTime = Annotated[
    float,
    Meta(
        ge=0.0, le=1e11, description="vehicle time, s (autopilot clock; runs at the sim speed-up)"
    ),
]

# ---- counts and readings -------------------------------------------------------------------------

MAX_STEP = 1_000_000
Step = Annotated[int, Meta(ge=0, le=MAX_STEP, description="a task step")]
Seq = Annotated[int, Meta(ge=0, le=2**63 - 1, description="increases with every message")]
Count = Annotated[int, Meta(ge=0, le=2**31 - 1)]
Percent = Annotated[float, Meta(ge=0.0, le=100.0, description="%")]
Volts = Annotated[float, Meta(ge=0.0, le=1000.0, description="V")]
Amps = Annotated[float, Meta(ge=-1000.0, le=1000.0, description="A")]
IntParam = Annotated[int, Meta(ge=-(2**31), le=2**31 - 1, description="an integer parameter")]
RealParam = Annotated[float, Meta(ge=-3.4e38, le=3.4e38, description="a float parameter")]

# ---- sizes of collections ----------------------------------------------------------------------

MAX_ACTIONS = Meta(max_length=10_000)
MAX_MEMBERS = Meta(max_length=256)
MISSION_ITEMS = Meta(min_length=1, max_length=1000)
TRAJECTORY_POINTS = Meta(min_length=2, max_length=5000)
POLYGON = Meta(min_length=3, max_length=1000)
EVENT_DATA = Meta(max_length=256)
APP_DATA = Meta(max_length=1024)
PLAN_DATA = Meta(max_length=64)
GUI_PANELS = Meta(max_length=20)
GUI_OVERLAYS = Meta(max_length=100)
GUI_VALUES = Meta(max_length=200)


def doc(text: str) -> Meta:
    """What one field means (a range-free ``Meta`` for a field whose type says the rest)."""
    return Meta(description=text)
