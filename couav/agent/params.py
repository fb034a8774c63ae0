"""The agent's parameters, and how a parameter setting changes them.

A :class:`~couav.transport.schemas.ParamSet` (from the bus or a file) is merged
into the current :class:`AgentParams` and the *result* validated as a whole, so a
setting that would leave the agent inconsistent (a critical battery threshold
above the warning one, counting the values already in force) is refused and
nothing of it applied.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import yaml

from couav.agent.fence import Fence
from couav.errors import Problem, ValidationError
from couav.transport import codec
from couav.transport.schemas import ParamSet

SETTABLE = (
    "geofence",
    "comm_range_m",
    "battery_warn_pct",
    "battery_crit_pct",
    "battery_crit_action",
    "default_speed",
    "link_loss_timeout_s",
    "link_loss_rtl_s",
    "status_rate_hz",
)


@dataclass(frozen=True)
class AgentParams:
    """Everything the agent can be told. Times are seconds, speeds m/s, distances m."""

    geofence: Fence | None = None
    comm_range_m: float | None = None  # the fleet's range: connectivity maintenance is on with it
    battery_warn_pct: float = 30.0
    battery_crit_pct: float = 15.0
    battery_crit_action: Literal["land", "rtl"] = "rtl"
    default_speed: float = 5.0
    link_loss_timeout_s: float = 10.0  # no ground heartbeat and no peer this long: hold
    link_loss_rtl_s: float = 20.0  # ... and this much longer again: return to launch
    status_rate_hz: float = 10.0
    # not settable over the bus (agent configuration):
    max_speed: float = 20.0
    acceptance_radius_m: float = (
        1.0  # a go-to is done within this distance (horizontal and vertical)
    )
    fence_margin_m: float = 3.0  # how far inside the fence a breach is brought back
    takeoff_alt_m: float = 10.0  # when a takeoff command gives none

    def check(self) -> list[Problem]:
        problems = []
        if not self.battery_crit_pct < self.battery_warn_pct:
            problems.append(
                Problem(
                    "battery_crit_pct",
                    f"{self.battery_crit_pct:g} must be below "
                    f"battery_warn_pct {self.battery_warn_pct:g}",
                )
            )
        if self.default_speed > self.max_speed:
            problems.append(
                Problem(
                    "default_speed",
                    f"{self.default_speed:g} m/s is above the agent's "
                    f"maximum {self.max_speed:g} m/s",
                )
            )
        if self.geofence is not None and self.takeoff_alt_m > self.geofence.ceiling_m:
            problems.append(
                Problem(
                    "geofence.ceiling_m",
                    f"{self.geofence.ceiling_m:g} m is below the "
                    f"default takeoff altitude {self.takeoff_alt_m:g} m",
                )
            )
        return problems

    def describe(self) -> dict:
        """The parameters as plain data (for logs and the param event)."""
        d = {k: getattr(self, k) for k in SETTABLE}
        d["geofence"] = self.geofence.describe() if self.geofence else None
        return d


def apply_param_set(current: AgentParams, ps: ParamSet) -> AgentParams:
    """The parameters after ``ps``; raises :class:`ValidationError` listing every problem, changing
    nothing."""
    changes: dict = {}
    problems: list[Problem] = []
    for name in SETTABLE:
        value = getattr(ps, name)
        if value is None:
            continue
        if name == "geofence":
            try:
                value = Fence.from_spec(value)
            except ValidationError as e:
                problems.extend(e.problems)
                continue
        changes[name] = value
    if problems:
        raise ValidationError(problems)
    new = dataclasses.replace(current, **changes)
    problems = new.check()
    if problems:
        raise ValidationError(problems)
    return new


def param_set_from_mapping(data: Mapping, where: str = "") -> ParamSet:
    """A :class:`ParamSet` from a parsed file; unknown keys are errors here (a typo must not
    pass)."""
    if not isinstance(data, Mapping):
        raise ValidationError(f"{where}parameters must be a mapping of name: value")
    unknown = [k for k in data if k not in SETTABLE]
    if unknown:
        raise ValidationError(
            [
                Problem(str(k), f"{where}unknown parameter (known: {', '.join(SETTABLE)})")
                for k in unknown
            ]
        )
    return codec.convert(dict(data), ParamSet)


def load_params_file(path: str | Path, base: AgentParams | None = None) -> AgentParams:
    """Read a YAML or JSON parameter file and apply it to ``base`` (default parameters)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ValidationError(f"cannot read parameter file {p}: {e.strerror}") from None
    try:
        data = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as e:
        raise ValidationError(
            f"{p} is not valid {'JSON' if p.suffix == '.json' else 'YAML'}: {e}"
        ) from None
    try:
        return apply_param_set(base or AgentParams(), param_set_from_mapping(data or {}))
    except ValidationError as e:
        raise ValidationError(
            [Problem(pr.path, f"{p}: {pr.message}") for pr in e.problems]
        ) from None
