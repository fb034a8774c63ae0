"""The services' settings: the deployment file's ``[services]`` table, then command-line flags.

Every field has a documented default (``docs/agent.md``): collision avoidance is on with
``min_sep_m`` 5; connectivity maintenance is on whenever a communication range is given (here,
by the agent's ``comm_range_m`` parameter, or by the task being flown); the geofence and
divergence services are on. A typo or a value out of range is a :class:`ValidationError`
naming ``services.<service>.<field>``, and nothing starts.

The margins of collision avoidance are not tuned here: the guard computes them from the UAV's
speed, ``accel_mps2`` and the status ages and command latency it observes (see
:mod:`couav.agent.services.collision`). ``position_uncertainty_m`` is what two positions of the
fleet's receivers may disagree by: 3.5 m by default, 2.5 standard deviations of the difference of
two independent standard GPS fixes whose slow bias is 1 m per axis (RTK: 0.1 m). Vertically the
autopilots hold a barometric altitude: ``altitude_uncertainty_m`` (1.0) is 2.5 standard deviations
of the difference of two baro drifts of 0.3 m each, and ``vertical_sep_m`` (1.0) the true gap two
UAVs passing over each other keep; altitude layers farther apart than their sum (the demo's 3 m)
never conflict.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, Literal

import msgspec

from couav.errors import Problem, ValidationError
from couav.transport import codec
from couav.transport.fields import (
    AccelMps2,
    LookaheadS,
    MarginM,
    RangeM,
    Retries,
    SeparationM,
    doc,
)


class _Table(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    enabled: Annotated[bool, doc("run this service")] = True


class CollisionConfig(_Table, frozen=True, kw_only=True):
    """Collision avoidance (:mod:`couav.agent.services.collision`)."""

    min_sep_m: Annotated[SeparationM, doc("no two UAVs closer than this (true positions)")] = 5.0
    position_uncertainty_m: Annotated[
        MarginM, doc("how far two UAVs' reported positions may disagree")
    ] = 3.5
    accel_mps2: Annotated[
        AccelMps2,
        doc("the vehicle's horizontal acceleration (PX4 MPC_ACC_HOR, ArduCopter WPNAV_ACCEL)"),
    ] = 1.0
    horizon_s: Annotated[
        LookaheadS, doc("pairs that would meet later than this are left alone")
    ] = 30.0
    vertical_sep_m: Annotated[
        SeparationM,
        doc("UAVs whose altitudes stay farther apart than this (true) do not conflict"),
    ] = 1.0
    altitude_uncertainty_m: Annotated[
        MarginM, doc("how far two UAVs' reported altitudes may disagree (baro-held)")
    ] = 1.0


class ConnectivityConfig(_Table, frozen=True, kw_only=True):
    """Connectivity maintenance (:mod:`couav.agent.services.connectivity`); on only with a
    range (the agent's ``comm_range_m`` parameter, or the task's)."""

    comm_range_m: Annotated[RangeM, doc("the fleet's communication range (None: off)")] | None = (
        None
    )
    horizon_s: Annotated[LookaheadS, doc("look-ahead along every UAV's commanded leg")] = 10.0
    max_hold_s: Annotated[
        LookaheadS, doc("a command held longer than this for connectivity is refused")
    ] = 60.0


class GeofenceConfig(_Table, frozen=True, kw_only=True):
    """Geofence keeping in flight (:mod:`couav.agent.services.geofence`)."""

    action: Annotated[
        Literal["hold", "resume", "land", "rtl"],
        doc("after holding at the boundary: stay, go on when the way is inside, land, return"),
    ] = "resume"


class DivergenceConfig(_Table, frozen=True, kw_only=True):
    """Divergence from the commanded leg (:mod:`couav.agent.services.divergence`)."""

    threshold_m: Annotated[
        SeparationM, doc("off the leg by more than this, and not on its way")
    ] = 3.0
    max_reissues: Annotated[Retries, doc("re-issues before giving up")] = 2
    settle_s: Annotated[LookaheadS, doc("after a re-issue, judge again only this much later")] = 3.0


class ServicesConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The ``[services]`` table."""

    collision: CollisionConfig = CollisionConfig()
    connectivity: ConnectivityConfig = ConnectivityConfig()
    geofence: GeofenceConfig = GeofenceConfig()
    divergence: DivergenceConfig = DivergenceConfig()
    stale_s: Annotated[
        LookaheadS, doc("a peer's status older than this (wall s) no longer counts")
    ] = 3.0

    def replace(self, service: str, **changes: Any) -> ServicesConfig:
        return msgspec.structs.replace(
            self, **{service: msgspec.structs.replace(getattr(self, service), **changes)}
        )


SERVICES = ("collision", "connectivity", "geofence", "divergence")


def services_from_mapping(table: Mapping[str, Any] | None, where: str = "") -> ServicesConfig:
    """The services' settings from a parsed ``[services]`` table (None: the defaults).

    ``collision = false`` is short for ``[services.collision] enabled = false``."""
    if table is None:
        return ServicesConfig()
    if not isinstance(table, Mapping):
        raise ValidationError(f"{where}must be a table", "services")
    data = dict(table)
    for name in SERVICES:
        if isinstance(data.get(name), bool):
            data[name] = {"enabled": data[name]}
    try:
        return codec.convert(data, ServicesConfig, "services")
    except ValidationError as e:
        raise ValidationError([Problem(p.path, where + p.message) for p in e.problems]) from None


def services_from_file(path: str | None) -> ServicesConfig:
    """The ``[services]`` table of a deployment file (the defaults without a file or table)."""
    if path is None:
        return ServicesConfig()
    from couav.transport.deployment import load_deployment

    return services_from_mapping(load_deployment(path).get("services"), f"{path}: ")
