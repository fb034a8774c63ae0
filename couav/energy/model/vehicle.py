"""Vehicle types as data: every physical and controller parameter of one airframe.

A vehicle type is a JSON file (``couav/energy/vehicles/<name>.json`` ships ``quad-3s`` and
``hexa-6s``; a user passes a path to add one). Loading validates every field and names the bad
one, so a typo in a file never becomes a silently wrong flight.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from couav.energy.model.motion import MotionProfile
from couav.errors import Problem, ValidationError, number_or_problem

VEHICLES_DIR = Path(__file__).resolve().parent.parent / "vehicles"

# LiPo open-circuit voltage per cell against state of charge (resting, 25 C): a typical curve.
LIPO_OCV_CURVE: tuple[tuple[float, float], ...] = (
    (0.00, 3.27),
    (0.05, 3.61),
    (0.10, 3.69),
    (0.15, 3.71),
    (0.20, 3.73),
    (0.25, 3.75),
    (0.30, 3.77),
    (0.35, 3.79),
    (0.40, 3.80),
    (0.45, 3.82),
    (0.50, 3.84),
    (0.55, 3.85),
    (0.60, 3.87),
    (0.65, 3.91),
    (0.70, 3.95),
    (0.75, 3.98),
    (0.80, 4.02),
    (0.85, 4.08),
    (0.90, 4.11),
    (0.95, 4.15),
    (1.00, 4.20),
)


@dataclass(frozen=True)
class RotorParams:
    """Rotor and airframe aerodynamics (see docs/simulator.md, "Power")."""

    rotors: int = 4
    rotor_radius_m: float = 0.127  # 10-inch propeller
    figure_of_merit: float = 0.65  # ideal hover power / mechanical hover power
    induced_factor: float = 1.15  # kappa: real / ideal induced power
    tip_speed_mps: float = 100.0  # blade tip speed in hover (profile power vs airspeed)
    drag_area_m2: float = 0.04  # body Cd*A for parasitic drag
    drivetrain_efficiency: float = 0.80  # electrical -> shaft (motors + ESCs)
    avionics_w: float = 3.0  # flight controller, radios, GPS: always on
    idle_w: float = 8.0  # armed on the ground, props spinning slowly
    max_thrust_to_weight: float = 2.0  # at the vehicle's own mass (no payload)
    # Effect switches and factors (1 = physics as modelled, 0 = effect off): the energy
    # diagnosis turns these off for its baseline and fits them.
    accel_factor: float = 1.0  # x kinetic-energy rate when speeding up
    brake_recovery: float = 0.0  # share of kinetic energy given back when braking
    climb_factor: float = 1.0  # x potential-energy rate when climbing
    descent_recovery: float = 0.3  # share of potential energy given back when descending
    forward_flight: float = 1.0  # 1: induced/profile power vary with airspeed; 0: hover value

    @property
    def disk_area_m2(self) -> float:
        return self.rotors * math.pi * self.rotor_radius_m**2


@dataclass(frozen=True)
class BatteryParams:
    cells: int = 3
    capacity_mah: float = 5200.0
    internal_resistance_ohm: float = 0.05  # whole pack, including wiring
    polarization_ohm: float = (
        0.0  # RC branch: sag that builds up under load over polarization_tau_s
    )
    polarization_tau_s: float = 20.0
    ocv_curve: tuple[tuple[float, float], ...] = LIPO_OCV_CURVE  # (soc, volts per cell)
    min_cell_v: float = 3.3  # below this under load the pack counts as empty

    @property
    def capacity_c(self) -> float:
        return self.capacity_mah * 3.6


@dataclass(frozen=True)
class LimitParams:
    """Position controller limits; the defaults follow the field logs' ArduCopter (WPNAV_*)."""

    speed_h_mps: float = 4.0  # default cruise speed (WPNAV_SPEED)
    max_speed_h_mps: float = 15.0  # a commanded speed is clipped to this
    speed_up_mps: float = 2.5  # WPNAV_SPEED_UP
    speed_down_mps: float = 1.5  # WPNAV_SPEED_DN
    accel_h_mps2: float = 1.0  # WPNAV_ACCEL
    accel_z_mps2: float = 1.0  # WPNAV_ACCEL_Z
    jerk_mps3: float = 5.0  # trajectory jerk limit
    tilt_max_deg: float = 45.0  # ANGLE_MAX
    land_speed_mps: float = 0.5  # LAND_SPEED
    yaw_rate_deg_s: float = 90.0  # heading changes no faster than this


@dataclass(frozen=True)
class ControllerParams:
    pos_gain: float = 1.0  # 1/s: position error -> velocity demand (sqrt controller)
    vel_gain: float = 2.0  # 1/s: velocity tracking error -> acceleration
    vel_i_gain: float = 1.0  # 1/s^2: integral of velocity error (rejects wind)
    vel_i_max_mps2: float = 4.0  # anti-windup limit of the integral term
    vel_shape_gain: float = 2.0  # 1/s: velocity demand shaping under the jerk limit


@dataclass(frozen=True)
class NavParams:
    acceptance_radius_m: float = 2.0  # WPNAV_RADIUS
    arrive_speed_mps: float = 0.5  # "arrived" (stop, hold, land) needs less than this
    takeoff_alt_m: float = 10.0


@dataclass(frozen=True)
class VehicleType:
    name: str
    frame: str = "quad"
    mass_kg: float = 1.5  # without payload, with battery
    max_payload_kg: float = 0.5
    rotor: RotorParams = field(default_factory=RotorParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    limits: LimitParams = field(default_factory=LimitParams)
    controller: ControllerParams = field(default_factory=ControllerParams)
    nav: NavParams = field(default_factory=NavParams)
    motion: MotionProfile = field(default_factory=MotionProfile)
    notes: str = ""

    def to_json(self) -> dict:
        d = asdict(self)
        d["battery"]["ocv_curve"] = [list(p) for p in self.battery.ocv_curve]
        return d

    def with_overrides(self, overrides: Mapping[str, Any]) -> VehicleType:
        """A copy with dotted fields replaced, e.g.
        ``{"rotor.drag_area_m2": 0.06, "mass_kg": 1.6}``."""
        d = self.to_json()
        for key, value in overrides.items():
            node = d
            parts = key.split(".")
            for p in parts[:-1]:
                if not isinstance(node.get(p), dict):
                    raise ValidationError(f"vehicle type has no group {p!r}", key)
                node = node[p]
            if parts[-1] not in node:
                raise ValidationError(f"vehicle type has no field {parts[-1]!r}", key)
            node[parts[-1]] = value
        return vehicle_type_from_dict(d, where=f"{self.name} overrides")


# --- validation ---------------------------------------------------------------

# (group, field) -> (lo, hi, lo_open): the physically possible range of each number.
_RANGES: dict[str, tuple[float, float, bool]] = {
    "mass_kg": (0.0, 1000.0, True),
    "max_payload_kg": (0.0, 1000.0, False),
    "rotor.rotors": (1, 32, False),
    "rotor.rotor_radius_m": (0.0, 10.0, True),
    "rotor.figure_of_merit": (0.0, 1.0, True),
    "rotor.induced_factor": (1.0, 3.0, False),
    "rotor.tip_speed_mps": (0.0, 340.0, True),
    "rotor.drag_area_m2": (0.0, 100.0, False),
    "rotor.drivetrain_efficiency": (0.0, 1.0, True),
    "rotor.avionics_w": (0.0, 1e4, False),
    "rotor.idle_w": (0.0, 1e5, False),
    "rotor.max_thrust_to_weight": (1.0, 20.0, True),
    "rotor.accel_factor": (0.0, 10.0, False),
    "rotor.brake_recovery": (0.0, 1.0, False),
    "rotor.climb_factor": (0.0, 10.0, False),
    "rotor.descent_recovery": (0.0, 1.0, False),
    "rotor.forward_flight": (0.0, 1.0, False),
    "battery.cells": (1, 30, False),
    "battery.capacity_mah": (0.0, 1e7, True),
    "battery.internal_resistance_ohm": (0.0, 10.0, False),
    "battery.min_cell_v": (2.0, 4.5, False),
    "battery.polarization_ohm": (0.0, 10.0, False),
    "battery.polarization_tau_s": (0.0, 1e5, True),
    "limits.speed_h_mps": (0.0, 100.0, True),
    "limits.max_speed_h_mps": (0.0, 100.0, True),
    "limits.speed_up_mps": (0.0, 50.0, True),
    "limits.speed_down_mps": (0.0, 50.0, True),
    "limits.accel_h_mps2": (0.0, 50.0, True),
    "limits.accel_z_mps2": (0.0, 50.0, True),
    "limits.jerk_mps3": (0.0, 500.0, True),
    "limits.tilt_max_deg": (0.0, 80.0, True),
    "limits.land_speed_mps": (0.0, 20.0, True),
    "limits.yaw_rate_deg_s": (0.0, 3600.0, True),
    "controller.pos_gain": (0.0, 20.0, True),
    "controller.vel_gain": (0.0, 50.0, True),
    "controller.vel_i_gain": (0.0, 50.0, False),
    "controller.vel_i_max_mps2": (0.0, 50.0, False),
    "controller.vel_shape_gain": (0.0, 50.0, True),
    "nav.acceptance_radius_m": (0.0, 1000.0, True),
    "nav.arrive_speed_mps": (0.0, 20.0, True),
    "nav.takeoff_alt_m": (0.0, 10000.0, True),
    "motion.cruise_speed_factor": (0.0, 3.0, True),
    "motion.dwell_s": (0.0, 3600.0, False),
    "motion.corner_accel_factor": (0.0, 1.0, True),
    "motion.takeoff_speed_mps": (0.0, 50.0, True),
    "motion.land_speed_high_mps": (0.0, 50.0, True),
    "motion.land_alt_low_m": (0.0, 1000.0, False),
}
_BOOL_FIELDS = {"motion.pass_through", "motion.jerk_limited_braking", "motion.unshaped_braking"}
_OPTIONAL_FIELDS = {"motion.takeoff_speed_mps", "motion.land_speed_high_mps"}  # null: the default
_INT_FIELDS = {"rotor.rotors", "battery.cells"}
_GROUPS = {
    "rotor": RotorParams,
    "battery": BatteryParams,
    "limits": LimitParams,
    "controller": ControllerParams,
    "nav": NavParams,
    "motion": MotionProfile,
}


def _check_number(path: str, v: Any, problems: list[Problem]) -> float | int | None:
    lo, hi, lo_open = _RANGES[path]
    return number_or_problem(
        v, path, problems, lo=lo, hi=hi, lo_open=lo_open, integer=path in _INT_FIELDS
    )


def _ocv_curve(path: str, v: Any, problems: list[Problem]) -> tuple | None:
    try:
        pts = tuple((float(s), float(u)) for s, u in v)
    except (TypeError, ValueError):
        problems.append(Problem(path, "must be a list of [soc, volts_per_cell] pairs"))
        return None
    socs = [p[0] for p in pts]
    volts = [p[1] for p in pts]
    if (
        len(pts) < 2
        or socs[0] != 0.0
        or socs[-1] != 1.0
        or any(b <= a for a, b in zip(socs, socs[1:]))
    ):
        problems.append(Problem(path, "soc must rise strictly from 0 to 1"))
        return None
    if any(b < a for a, b in zip(volts, volts[1:])) or not all(1.0 < u < 5.0 for u in volts):
        problems.append(
            Problem(path, "volts per cell must be within (1, 5) and must not fall as soc rises")
        )
        return None
    return pts


def vehicle_type_from_dict(d: Any, where: str = "") -> VehicleType:
    """Build and validate a :class:`VehicleType`; every problem is reported with its field path."""
    prefix = f"{where}: " if where else ""
    if not isinstance(d, Mapping):
        raise ValidationError(f"{prefix}a vehicle type must be a JSON object")
    problems: list[Problem] = []
    name = d.get("name")
    if not isinstance(name, str) or not name.strip():
        problems.append(Problem("name", "must be a non-empty string"))
    top_known = {f.name for f in fields(VehicleType)}
    for k in d:
        if k not in top_known:
            problems.append(Problem(k, "unknown field"))
    kw: dict[str, Any] = {}
    for k in ("mass_kg", "max_payload_kg"):
        if k in d:
            kw[k] = _check_number(k, d[k], problems)
    for k in ("frame", "notes"):
        if k in d:
            if not isinstance(d[k], str):
                problems.append(Problem(k, "must be a string"))
            else:
                kw[k] = d[k]
    for group, cls in _GROUPS.items():
        sub = d.get(group, {})
        if not isinstance(sub, Mapping):
            problems.append(Problem(group, "must be an object"))
            continue
        names = {f.name for f in fields(cls)}
        gkw: dict[str, Any] = {}
        for k, v in sub.items():
            path = f"{group}.{k}"
            if k not in names:
                problems.append(Problem(path, "unknown field"))
            elif path == "battery.ocv_curve":
                gkw[k] = _ocv_curve(path, v, problems)
            elif path in _BOOL_FIELDS:
                if isinstance(v, bool):
                    gkw[k] = v
                else:
                    problems.append(Problem(path, f"must be true or false, got {v!r}"))
            elif path in _OPTIONAL_FIELDS and v is None:
                continue
            else:
                gkw[k] = _check_number(path, v, problems)
        kw[group] = cls(**{k: v for k, v in gkw.items() if v is not None})
    if problems:
        raise ValidationError([Problem(p.path, f"{prefix}{p.message}") for p in problems])
    vt = VehicleType(name=name, **{k: v for k, v in kw.items() if v is not None})
    if vt.rotor.figure_of_merit * vt.rotor.induced_factor >= 1.0:
        raise ValidationError(
            f"{prefix}figure_of_merit x induced_factor must be < 1 (profile power cannot be "
            "negative)",
            "rotor.figure_of_merit",
        )
    if vt.limits.speed_h_mps > vt.limits.max_speed_h_mps:
        raise ValidationError(
            f"{prefix}must not exceed limits.max_speed_h_mps", "limits.speed_h_mps"
        )
    return vt


def list_vehicle_types() -> list[str]:
    return sorted(p.stem for p in VEHICLES_DIR.glob("*.json"))


def load_vehicle_type(name_or_path: str | Path | VehicleType) -> VehicleType:
    """A shipped type by name (``quad-3s``) or a user's JSON file by path."""
    if isinstance(name_or_path, VehicleType):
        return name_or_path
    s = str(name_or_path)
    path = Path(s)
    if not (s.endswith(".json") or path.exists()):
        path = VEHICLES_DIR / f"{s}.json"
        if not path.exists():
            raise ValidationError(
                f"unknown vehicle type {s!r} (known: {', '.join(list_vehicle_types())}; "
                "or give the path of a JSON file)",
                "type",
            )
    try:
        text = path.read_text(encoding="utf-8")
    except (FileNotFoundError, IsADirectoryError):
        raise ValidationError(f"no such vehicle file: {path}", "type") from None
    except UnicodeDecodeError:
        raise ValidationError(f"vehicle file {path} is not UTF-8 text", "type") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValidationError(f"vehicle file {path} is not valid JSON: {e}", "type") from None
    return vehicle_type_from_dict(d, where=str(path))


__all__ = [
    "VehicleType",
    "RotorParams",
    "BatteryParams",
    "LimitParams",
    "ControllerParams",
    "NavParams",
    "MotionProfile",
    "LIPO_OCV_CURVE",
    "load_vehicle_type",
    "list_vehicle_types",
    "vehicle_type_from_dict",
    "replace",
]
