"""Electrical power of a multirotor from rotor physics.

One formula, :func:`power_scalar`, compiled with numba: the flight model calls it for every
vehicle at every step, and :func:`power_terms` / :func:`power_w` apply it element-wise to numpy
arrays of any broadcastable shapes, so the energy models integrate exactly the simulator's power
along a recorded flight. Equations: docs/simulator.md, "Power".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numba
import numpy as np

from couav.energy.model.vehicle import RotorParams

G = 9.80665  # m/s^2

# The RotorParams fields the power formula reads, in the order power_scalar takes them.
POWER_FIELDS = (
    "rotors",
    "rotor_radius_m",
    "figure_of_merit",
    "induced_factor",
    "tip_speed_mps",
    "drag_area_m2",
    "drivetrain_efficiency",
    "avionics_w",
    "accel_factor",
    "brake_recovery",
    "climb_factor",
    "descent_recovery",
    "forward_flight",
)


@numba.njit(cache=True, fastmath=False)
def power_scalar(
    rotors,
    radius,
    fm,
    kappa,
    tip_speed,
    cda,
    eta,
    avionics,
    accel_f,
    brake_r,
    climb_f,
    descent_r,
    forward,
    vax,
    vay,
    vaz,
    ax,
    ay,
    az,
    vx,
    vy,
    vz,
    m,
    rho,
):
    """Power terms of one vehicle at one instant.

    ``va*``: airspeed vector (vehicle minus wind), ``a*``: acceleration, ``v*``: ground velocity
    (m/s, m/s^2, ENU); ``m`` kg, ``rho`` kg/m^3. Returns (thrust N, induced W, profile W,
    parasitic W, climb W, accel W, mechanical W, electrical W).
    """
    sa = math.sqrt(vax * vax + vay * vay + vaz * vaz)
    hd = 0.5 * rho * cda
    tx = m * ax + hd * sa * vax
    ty = m * ay + hd * sa * vay
    tz = m * (az + G) + hd * sa * vaz
    thrust = math.sqrt(tx * tx + ty * ty + tz * tz)
    area = math.pi * rotors * radius * radius
    v0 = math.sqrt(thrust / (2.0 * rho * area))  # induced velocity of hover at this thrust
    ideal = thrust * v0
    # Forward flight: Glauert's momentum theory for the induced velocity; profile power grows as
    # (1 + 3 mu^2). The rotor disk sees the horizontal airspeed.
    vh2 = (vax * vax + vay * vay) * forward * forward
    r2 = vh2 / max(v0 * v0, 1e-18)
    induced = kappa * ideal * math.sqrt(math.sqrt(1.0 + 0.25 * r2 * r2) - 0.5 * r2)
    profile = ideal * (1.0 / fm - kappa) * (1.0 + 3.0 * vh2 / (tip_speed * tip_speed))
    parasitic = hd * sa * sa * sa
    pot = m * G * vz
    climb = climb_f * pot if pot > 0.0 else descent_r * pot
    kin = m * (ax * vx + ay * vy + az * vz)
    accel = accel_f * kin if kin > 0.0 else brake_r * kin
    aero = induced + profile
    # The rotors keep spinning whatever energy comes back: shaft power never falls below a
    # quarter of the aerodynamic power of the moment.
    mech = max(aero + parasitic + climb + accel, 0.25 * aero)
    return thrust, induced, profile, parasitic, climb, accel, mech, mech / eta + avionics


@numba.njit(cache=True)
def _power_loop(p, va, a, v, m, rho, out):
    # An input with one row is the same for every sample (a scalar broadcast without copying).
    for i in range(out.shape[1]):
        k = 0 if p.shape[0] == 1 else i
        iv, ia, iw = (
            (0 if va.shape[0] == 1 else i),
            (0 if a.shape[0] == 1 else i),
            (0 if v.shape[0] == 1 else i),
        )
        r = power_scalar(
            p[k, 0],
            p[k, 1],
            p[k, 2],
            p[k, 3],
            p[k, 4],
            p[k, 5],
            p[k, 6],
            p[k, 7],
            p[k, 8],
            p[k, 9],
            p[k, 10],
            p[k, 11],
            p[k, 12],
            va[iv, 0],
            va[iv, 1],
            va[iv, 2],
            a[ia, 0],
            a[ia, 1],
            a[ia, 2],
            v[iw, 0],
            v[iw, 1],
            v[iw, 2],
            m[0 if m.shape[0] == 1 else i],
            rho[0 if rho.shape[0] == 1 else i],
        )
        for j in range(8):
            out[j, i] = r[j]


@dataclass
class PowerTerms:
    """Each term in W (arrays), and the thrust in N, so a diagnosis can look at one effect alone."""

    thrust_n: np.ndarray
    induced_w: np.ndarray
    profile_w: np.ndarray
    parasitic_w: np.ndarray
    climb_w: np.ndarray
    accel_w: np.ndarray
    mechanical_w: np.ndarray
    electrical_w: np.ndarray


def power_terms(rotor: RotorParams, airspeed, accel, velocity, mass, air_density) -> PowerTerms:
    """Power of flight with ``airspeed`` (vehicle minus wind), ``accel`` and ground ``velocity``.

    Vectors are (..., 3) ENU (m/s, m/s^2); ``mass`` (kg, with payload), ``air_density`` (kg/m^3) and
    every field of ``rotor`` may be scalars or arrays broadcastable to the vectors' leading shape.
    """
    va = np.asarray(airspeed, float)
    a = np.asarray(accel, float)
    v = np.asarray(velocity, float)
    fields_ = [np.asarray(getattr(rotor, f), float) for f in POWER_FIELDS]
    m, rho = np.asarray(mass, float), np.asarray(air_density, float)
    lead = np.broadcast_shapes(
        va.shape[:-1], a.shape[:-1], v.shape[:-1], m.shape, rho.shape, *(x.shape for x in fields_)
    )
    size = int(np.prod(lead))

    def rows(x: np.ndarray, width: int) -> np.ndarray:
        """(size, width), or (1, width) when the same for every sample."""
        shape = x.shape[:-1] if width == 3 else x.shape
        if int(np.prod(shape)) == 1:
            return np.ascontiguousarray(x.reshape(1, width))
        return np.ascontiguousarray(
            np.broadcast_to(x, lead + ((3,) if width == 3 else ())).reshape(size, width)
        )

    if all(x.ndim == 0 for x in fields_):
        params = np.array([[float(x) for x in fields_]])
    else:
        params = np.column_stack([np.broadcast_to(x, lead).reshape(-1) for x in fields_])
    out = np.empty((8, size))
    _power_loop(
        params, rows(va, 3), rows(a, 3), rows(v, 3), rows(m, 1)[:, 0], rows(rho, 1)[:, 0], out
    )
    return PowerTerms(*(o.reshape(lead) for o in out))


def power_w(rotor: RotorParams, airspeed, accel, velocity, mass, air_density) -> np.ndarray:
    """Electrical power, W, drawn from the battery in flight (see :func:`power_terms`)."""
    return power_terms(rotor, airspeed, accel, velocity, mass, air_density).electrical_w


def hover_power_w(rotor: RotorParams, mass, air_density=1.225) -> np.ndarray:
    """Electrical power to hover in still air, W."""
    z = np.zeros(np.shape(mass) + (3,))
    return power_w(rotor, z, z, z, mass, air_density)


def air_density(altitude_m=0.0, temperature_c=None, pressure_pa=None):
    """Air density, kg/m^3, of the ISA troposphere at ``altitude_m`` (above mean sea level).

    ``temperature_c`` and ``pressure_pa`` replace the standard values when measured (ideal gas).
    """
    h = np.asarray(altitude_m, float)
    t_std = 288.15 - 0.0065 * h
    p = (
        101325.0 * (t_std / 288.15) ** 5.25588
        if pressure_pa is None
        else np.asarray(pressure_pa, float)
    )
    t = t_std if temperature_c is None else np.asarray(temperature_c, float) + 273.15
    return p / (287.05 * t)


def rotor_param_matrix(rotors: list[RotorParams]) -> np.ndarray:
    """(n, len(POWER_FIELDS)) parameters in :func:`power_scalar`'s order."""
    return np.array([[float(getattr(r, f)) for f in POWER_FIELDS] for r in rotors])


assert set(POWER_FIELDS) <= {f.name for f in fields(RotorParams)}

__all__ = [
    "G",
    "POWER_FIELDS",
    "PowerTerms",
    "power_scalar",
    "power_terms",
    "power_w",
    "hover_power_w",
    "air_density",
    "rotor_param_matrix",
]
