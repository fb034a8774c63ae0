"""A multirotor position controller, vectorised over vehicles.

Shaped like ArduPilot's and PX4's: a square-root controller turns the position error into a
velocity demand no faster than the vehicle can brake (so it slows down before a target and speeds
up after), the demand is shaped under acceleration and jerk limits into a reference trajectory, and
a PI velocity loop tracks that reference against drag and wind. Equations: docs/simulator.md.

Horizontal and vertical channels are handled as columns 0 and 1 of (n, 2) arrays, so every
vehicle and both channels go through one call: the offline mode's speed comes from this.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from couav.energy.model.power import G


@dataclass
class SqrtLimits:
    """Constants of a sqrt controller, (n, 2): gain, and the second-order limit per channel."""

    gain: np.ndarray
    limit: np.ndarray

    def __post_init__(self) -> None:
        self.linear = self.limit / (self.gain * self.gain)
        self.two_limit = 2.0 * self.limit
        self.half_linear = 0.5 * self.linear


def sqrt_controller(err: np.ndarray, c: SqrtLimits, dt: float) -> np.ndarray:
    """ArduPilot's sqrt controller on non-negative error magnitudes: linear near zero, sqrt(2 a d) far away.

    Never asks for more than closes the error in one step.
    """
    far = np.sqrt(c.two_limit * np.maximum(err - c.half_linear, 0.0))
    out = np.where(err > c.linear, far, c.gain * err)
    return np.minimum(out, err * (1.0 / dt))


def _split(vec3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) -> magnitudes (n, 2) of the horizontal part and of the vertical part, and its sign."""
    mag = np.empty((len(vec3), 2))
    mag[:, 0] = np.sqrt(vec3[:, 0] ** 2 + vec3[:, 1] ** 2)
    mag[:, 1] = np.abs(vec3[:, 2])
    return mag, np.sign(vec3[:, 2])


def _join(vec3: np.ndarray, mag: np.ndarray, new_mag: np.ndarray, sign_z: np.ndarray) -> np.ndarray:
    out = np.empty_like(vec3)
    out[:, :2] = vec3[:, :2] * (new_mag[:, 0] / np.maximum(mag[:, 0], 1e-12))[:, None]
    out[:, 2] = sign_z * new_mag[:, 1]
    return out


def velocity_demand(err: np.ndarray, pos: SqrtLimits, speed_max: np.ndarray, dt: float) -> np.ndarray:
    """Velocity demand (n, 3) toward the target from the position error (n, 3).

    ``speed_max`` (n, 2): horizontal speed, and vertical speed (up or down by the error's sign).
    """
    mag, sz = _split(err)
    return _join(err, mag, np.minimum(sqrt_controller(mag, pos, dt), speed_max), sz)


def shape_reference(v_des: np.ndarray, v_ref: np.ndarray, a_ref: np.ndarray, shape: SqrtLimits,
                    accel_max: np.ndarray, jerk: np.ndarray, dt: float) -> None:
    """Move the reference velocity toward the demand under acceleration and jerk limits (in place).

    Horizontally as a vector, so a turn is limited like a change of speed.
    """
    ev = v_des - v_ref
    mag, sz = _split(ev)
    want = _join(ev, mag, np.minimum(sqrt_controller(mag, shape, dt), accel_max), sz)
    da = want - a_ref
    dn = np.sqrt(np.einsum("ij,ij->i", da, da))
    a_ref += da * (np.minimum(dn, jerk * dt) / np.maximum(dn, 1e-12))[:, None]
    v_ref += a_ref * dt


def tracking_accel(v_ref: np.ndarray, a_ref: np.ndarray, v: np.ndarray, vel_int: np.ndarray, drag_ff: np.ndarray,
                   vel_gain: np.ndarray, vel_i_gain: np.ndarray, int_max: np.ndarray, tilt_accel_max: np.ndarray,
                   climb_accel_max: np.ndarray, dt: float) -> np.ndarray:
    """Commanded acceleration (n, 3): reference + PI on velocity error + still-air drag feed-forward.

    Updates the integral in place (anti-windup: its norm stays below ``int_max``); the result
    respects the tilt limit and the thrust available.
    """
    ev = v_ref - v
    vel_int += ev * dt
    n = np.sqrt(np.einsum("ij,ij->i", vel_int, vel_int))
    vel_int *= (np.minimum(n, int_max) / np.maximum(n, 1e-12))[:, None]
    a = a_ref + vel_gain[:, None] * ev + vel_i_gain[:, None] * vel_int + drag_ff
    ah = np.sqrt(a[:, 0] ** 2 + a[:, 1] ** 2)
    a[:, :2] *= (np.minimum(ah, tilt_accel_max) / np.maximum(ah, 1e-12))[:, None]
    np.clip(a[:, 2], -0.9 * G, climb_accel_max, out=a[:, 2])
    return a


__all__ = ["SqrtLimits", "sqrt_controller", "velocity_demand", "shape_reference", "tracking_accel"]
