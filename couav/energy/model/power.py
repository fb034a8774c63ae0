"""Electrical power of a multirotor from rotor physics, as plain vectorised functions.

Every argument broadcasts: one vehicle along a recorded flight (arrays of shape (T, 3)), or a
fleet at one instant (shape (n, 3)). The energy models integrate these along flights; the
simulator calls the same functions each step. Equations: docs/simulator.md, "Power".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from couav.energy.model.vehicle import RotorParams

G = 9.80665  # m/s^2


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


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", x, x))


def thrust_vector(rotor: RotorParams, airspeed, accel, mass, air_density) -> np.ndarray:
    """Rotor thrust (N, ENU) that gives ``accel`` against gravity and body drag."""
    va = np.asarray(airspeed, float)
    m = np.asarray(mass, float)[..., None]
    half_rho_cda = (0.5 * np.asarray(air_density, float) * np.asarray(rotor.drag_area_m2, float))[..., None]
    t = m * np.asarray(accel, float) + half_rho_cda * _norm(va)[..., None] * va
    t[..., 2] += m[..., 0] * G
    return t


def power_terms(rotor: RotorParams, airspeed, accel, velocity, mass, air_density) -> PowerTerms:
    """Power of flight with ``airspeed`` (vehicle minus wind), ``accel`` and ground ``velocity`` (m/s, ENU)."""
    va = np.asarray(airspeed, float)
    v = np.asarray(velocity, float)
    a = np.asarray(accel, float)
    m = np.asarray(mass, float)
    rho = np.asarray(air_density, float)
    thrust = _norm(thrust_vector(rotor, va, a, m, rho))
    area = np.pi * rotor.rotors * np.square(rotor.rotor_radius_m)
    v0 = np.sqrt(thrust / (2.0 * rho * area))           # hover induced velocity at this thrust
    ideal = thrust * v0
    # Forward flight: Glauert's momentum theory for induced velocity, profile power grows as
    # (1 + 3 mu^2). The disk sees the horizontal airspeed.
    vh2 = (va[..., 0] ** 2 + va[..., 1] ** 2) * rotor.forward_flight ** 2
    r2 = vh2 / np.maximum(v0 * v0, 1e-18)
    induced = rotor.induced_factor * ideal * np.sqrt(np.sqrt(1.0 + 0.25 * r2 * r2) - 0.5 * r2)
    profile0 = ideal * (1.0 / rotor.figure_of_merit - rotor.induced_factor)
    profile = profile0 * (1.0 + 3.0 * vh2 / np.square(rotor.tip_speed_mps))
    speed_air = _norm(va)
    parasitic = 0.5 * rho * rotor.drag_area_m2 * speed_air ** 3
    pot = m * G * v[..., 2]
    climb = np.where(pot > 0, rotor.climb_factor, rotor.descent_recovery) * pot
    kin = m * np.einsum("...i,...i->...", a, v)
    accel_w = np.where(kin > 0, rotor.accel_factor, rotor.brake_recovery) * kin
    aero = induced + profile
    # Rotors keep spinning whatever energy comes back: the shaft power never falls below a
    # quarter of the aerodynamic power of the moment.
    mech = np.maximum(aero + parasitic + climb + accel_w, 0.25 * aero)
    elec = mech / rotor.drivetrain_efficiency + rotor.avionics_w
    return PowerTerms(thrust, induced, profile, parasitic, climb, accel_w, mech, elec)


def power_w(rotor: RotorParams, airspeed, accel, velocity, mass, air_density) -> np.ndarray:
    """Electrical power, W, drawn from the battery in flight (see :func:`power_terms`)."""
    return power_terms(rotor, airspeed, accel, velocity, mass, air_density).electrical_w


def hover_power_w(rotor: RotorParams, mass, air_density=1.225) -> np.ndarray:
    """Electrical power to hover in still air, W."""
    z = np.zeros(np.shape(mass) + (3,))
    return power_w(rotor, z, z, z, mass, air_density)


__all__ = ["G", "PowerTerms", "thrust_vector", "power_terms", "power_w", "hover_power_w"]
