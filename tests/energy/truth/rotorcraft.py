"""An independent rotorcraft: its own power model, navigation, battery and sensors.

Written apart from couav's flight model (``couav.energy.model``) and its effects so that a hidden
effect found by the diagnosis is found in physics it did not write:

- power: the rotary-wing model of Zeng, Xu & Zhang (2019, "Energy minimization for wireless
  communication with rotary-wing UAV", IEEE TWC 18(4), eq. 12):
  ``P(V) = P0 (1 + 3 V^2 / U_tip^2) + Pi (sqrt(1 + V^4 / 4 v0^4) - V^2 / 2 v0^2)^(1/2)
  + 1/2 d0 rho s A V^3`` for the airspeed V, with the thrust in place of the weight in Pi and v0
  (so payload, acceleration and tilt go through the induced term), plus W Vz climbing (30 % of it
  back descending) and the kinetic-energy rate speeding up;
- navigation: straight legs flown with a trapezoidal speed profile (its own acceleration, cruise
  speed, corner speed from a lateral-acceleration limit or a stop), a pause at each stop, a
  take-off and a two-stage landing of its own, then a second-order position lag (the vehicle's
  tracking) that rounds corners;
- battery: Tremblay's (Shepherd) discharge curve per cell,
  ``E = E0 - K f / (1 - f) + A exp(-B f)`` with f the share of the capacity used, and its own
  internal resistance;
- sensors: GPS fixes at 5 Hz with white noise, velocity noise, a current sensor with a gain error
  and 2 % noise, voltage noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter

G = 9.81
DT = 0.1  # s: the truth is integrated at 10 Hz
TAKEOFF_DONE_M = 0.5


@dataclass(frozen=True)
class Airframe:
    """A multirotor as Zeng et al. describe a rotorcraft, with an electrical drivetrain."""

    mass_kg: float = 1.45
    rotors: int = 4
    rotor_radius_m: float = 0.127
    tip_speed_mps: float = 110.0  # U_tip = Omega R
    blade_drag_coef: float = 0.012  # delta: profile drag coefficient of the blades
    solidity: float = 0.06  # s: blade area / disc area
    induced_correction: float = 0.12  # k: Pi = (1 + k) W^1.5 / sqrt(2 rho A)
    fuselage_drag_ratio: float = 2.0  # d0 (with s A: flat-plate area d0 s A, m^2)
    efficiency: float = 0.74  # electrical -> shaft, motors and ESCs
    avionics_w: float = 4.0
    idle_w: float = 9.0  # armed on the ground
    cells: int = 3
    capacity_mah: float = 5200.0
    resistance_ohm: float = 0.06  # whole pack
    wear_per_600s: float = 0.0  # a motor that degrades: efficiency falls by this share per 600 s
    induced_flatten: float = 1.0  # < 1: the induced power falls less with speed than Zeng's
    climb_cost: float = 1.0  # x W Vz climbing (> 1: a rotor that climbs less efficiently)

    @property
    def disc_area_m2(self) -> float:
        return self.rotors * math.pi * self.rotor_radius_m**2

    @property
    def omega_r(self) -> float:
        return self.tip_speed_mps

    def profile_hover_w(self, rho: float) -> float:
        """P0 = delta / 8 rho s A Omega^3 R^3 (eq. 12's blade profile power in hover)."""
        return (
            self.blade_drag_coef / 8.0 * rho * self.solidity * self.disc_area_m2 * self.omega_r**3
        )


def shaft_power_w(
    af: Airframe,
    airspeed_h: np.ndarray,
    thrust_n: np.ndarray,
    airspeed_3d: np.ndarray,
    climb_mps: np.ndarray,
    kinetic_w: np.ndarray,
    rho: float | np.ndarray,
) -> np.ndarray:
    """Zeng et al.'s eq. 12 with the thrust for the weight, plus climb and acceleration terms."""
    A = af.disc_area_m2
    V = airspeed_h
    p0 = af.profile_hover_w(rho) * (1.0 + 3.0 * V**2 / af.tip_speed_mps**2)
    v0 = np.sqrt(thrust_n / (2.0 * rho * A))
    pi = (1.0 + af.induced_correction) * thrust_n**1.5 / np.sqrt(2.0 * rho * A)
    Vi = V * af.induced_flatten
    induced = pi * np.sqrt(np.sqrt(1.0 + Vi**4 / (4.0 * v0**4)) - Vi**2 / (2.0 * v0**2))
    parasitic = 0.5 * af.fuselage_drag_ratio * rho * af.solidity * A * airspeed_3d**3
    weight = thrust_n  # close enough in the climb term: the vertical work of the thrust
    climb = np.where(climb_mps > 0, af.climb_cost * weight * climb_mps, 0.3 * weight * climb_mps)
    accel = np.maximum(kinetic_w, 0.0)
    return np.maximum(p0 + induced + parasitic + climb + accel, 0.6 * (p0 + induced))


def hover_power_w(af: Airframe, mass_kg: float, rho: float = 1.225) -> float:
    """Electrical power to hover in still air, W."""
    w = np.array([mass_kg * G])
    z = np.zeros(1)
    return float(shaft_power_w(af, z, w, z, z, z, rho)[0] / af.efficiency + af.avionics_w)


# --- battery ------------------------------------------------------------------------------------

E0, K_POL, A_EXP, B_EXP = 3.86, 0.045, 0.34, 28.0  # per cell: Tremblay's parameters, f in [0, 1)


def open_circuit_v(cells: int, used: np.ndarray | float) -> np.ndarray:
    f = np.clip(np.asarray(used, float), 0.0, 0.97)
    return cells * (E0 - K_POL * f / (1.0 - f) + A_EXP * np.exp(-B_EXP * f))


# --- navigation ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Motion:
    """How the truth's autopilot flies a mission."""

    cruise_factor: float = 1.0  # speed reached / commanded
    accel_h: float = 1.0  # m/s^2
    accel_z: float = 1.0
    speed_up: float = 2.5  # m/s: climbs
    speed_down: float = 1.5
    takeoff_speed: float = 2.5
    land_speed_high: float = 1.5  # above land_alt_low
    land_speed_low: float = 0.5
    land_alt_low: float = 4.0
    dwell_s: float = 0.0  # extra pause at every stop
    pass_through: bool = True  # waypoints without a hold: flown through at a corner speed
    # the corner speed as PX4 documents it: a turn on the circle tangent to both legs at the
    # acceptance radius, at corner_factor x accel_h sideways (MPC_XY_TRAJ_P); a corner where the
    # altitude changes is a stop
    corner_factor: float = 0.5
    corner_radius_m: float = 2.0
    lag_omega: float = 3.5  # rad/s: the tracking lag (critically damped second order)
    ground_before_s: float = 3.0  # armed on the ground before take-off
    ground_after_s: float = 2.0  # and after touch-down


def _leg_profile(length, v0, v1, vmax, a, dt):
    """Distances along a leg at steps of dt: trapezoid from v0 to v1 with cruise vmax."""
    vmax = max(vmax, v0, v1, 1e-3)
    # peak speed reachable in the leg
    vp = math.sqrt(max((2 * a * length + v0**2 + v1**2) / 2.0, 0.0))
    vc = min(vmax, vp)
    d_acc = max((vc**2 - v0**2) / (2 * a), 0.0)
    d_dec = max((vc**2 - v1**2) / (2 * a), 0.0)
    d_cru = max(length - d_acc - d_dec, 0.0)
    t_acc = max(vc - v0, 0.0) / a
    t_dec = max(vc - v1, 0.0) / a
    t_cru = d_cru / vc if vc > 0 else 0.0
    T = t_acc + t_cru + t_dec
    n = max(int(math.ceil(T / dt)), 1)
    t = np.arange(1, n + 1) * (T / n)
    s = np.where(
        t < t_acc,
        v0 * t + 0.5 * a * t**2,
        np.where(
            t < t_acc + t_cru,
            d_acc + vc * (t - t_acc),
            d_acc + d_cru + vc * (t - t_acc - t_cru) - 0.5 * a * (t - t_acc - t_cru) ** 2,
        ),
    )
    return np.minimum(s, length), T


@dataclass
class Flown:
    t: np.ndarray
    pos: np.ndarray  # true, ENU m
    vel: np.ndarray
    acc: np.ndarray
    airborne: np.ndarray
    stops: list[tuple[float, float]] = field(default_factory=list)  # (start, end) of each pause


def _corner_speed(m: Motion, cruise: float, a_in: np.ndarray, a_out: np.ndarray) -> float:
    """Speed through a waypoint passed without stopping: the lateral-acceleration limit on the
    turn's arc (its radius shrinks as the turn sharpens)."""
    n = np.linalg.norm(a_in[:2]) * np.linalg.norm(a_out[:2])
    if n < 1e-9:
        return 0.0
    theta = math.acos(max(-1.0, min(1.0, float(np.dot(a_in[:2], a_out[:2]) / n))))
    if theta < math.radians(12):
        return cruise
    r = m.corner_radius_m / max(math.tan(theta / 2.0), 0.05)
    return min(cruise, max(0.3, math.sqrt(m.corner_factor * m.accel_h * r)))


def fly_path(
    waypoints: np.ndarray, holds: np.ndarray, speed: float, m: Motion, start=(0.0, 0.0)
) -> Flown:
    """The truth's trajectory: ground, take-off, legs, pauses, landing, ground (10 Hz)."""
    dt = DT
    planned: list[np.ndarray] = []  # per step: the position on the planned path
    stops: list[tuple[float, float]] = []
    steps = 0

    def pause(p, seconds):
        nonlocal steps
        n = int(round(seconds / dt))
        if n > 0:
            planned.append(np.repeat(p[None, :], n, axis=0))
            stops.append((steps * dt, (steps + n) * dt))
            steps += n

    def leg(p0, p1, v0, v1, v_h, v_up, v_down):
        nonlocal steps
        d = p1 - p0
        L = float(np.linalg.norm(d))
        if L < 1e-6:
            return
        u = d / L
        ch, sz = math.hypot(u[0], u[1]), abs(u[2])
        vz = v_up if u[2] > 0 else v_down
        vmax = min(v_h / ch if ch > 1e-9 else 1e9, vz / sz if sz > 1e-9 else 1e9)
        a = min(m.accel_h / ch if ch > 1e-9 else 1e9, m.accel_z / sz if sz > 1e-9 else 1e9)
        s, _ = _leg_profile(L, min(v0, vmax), min(v1, vmax), vmax, a, dt)
        planned.append(p0[None, :] + s[:, None] * u[None, :])
        steps += len(s)

    home = np.array([start[0], start[1], 0.0])
    pause(home, m.ground_before_s)
    take_off = steps
    top = np.array([home[0], home[1], float(waypoints[0][2])])
    leg(home, top, 0.0, 0.0, 1e9, m.takeoff_speed, m.speed_down)
    # the take-off is done within TAKEOFF_DONE_M of its height: the mission starts from there
    # and the first leg climbs the rest
    climb = planned[-1]
    done = int(np.argmax(climb[:, 2] >= top[2] - TAKEOFF_DONE_M)) + 1
    steps -= len(climb) - done
    planned[-1] = climb[:done]
    prev, v_in = climb[done - 1].copy(), 0.0
    cruise = speed * m.cruise_factor
    W = np.asarray(waypoints, float)
    for k in range(len(W)):
        stop_here = k == len(W) - 1 or holds[k] > 0 or not m.pass_through
        if not stop_here and (abs(W[k + 1][2] - W[k][2]) > 0.8 or abs(W[k][2] - prev[2]) > 0.8):
            stop_here = True  # a corner where the altitude changes
        v_out = 0.0 if stop_here else _corner_speed(m, cruise, W[k] - prev, W[k + 1] - W[k])
        leg(prev, W[k], v_in, v_out, cruise, m.speed_up, m.speed_down)
        if stop_here:
            pause(W[k], holds[k] + m.dwell_s)
        prev, v_in = W[k], v_out
    # landing in place: fast down to the low altitude, then slowly
    low = np.array([prev[0], prev[1], min(m.land_alt_low, prev[2])])
    ground = np.array([prev[0], prev[1], 0.0])
    # the autopilot starts slowing to the last speed when it passes the low altitude
    leg(prev, low, 0.0, m.land_speed_high, 1e9, m.speed_up, m.land_speed_high)
    hi, lo = m.land_speed_high, m.land_speed_low
    brake = min(max((hi * hi - lo * lo) / (2 * m.accel_z), 0.0), 0.9 * low[2])
    mid = np.array([low[0], low[1], low[2] - brake])
    leg(low, mid, hi, lo, 1e9, m.speed_up, hi)
    leg(mid, ground, lo, 0.0, 1e9, m.speed_up, lo)
    touch_down = steps
    pause(ground, m.ground_after_s)
    path = np.concatenate(planned)
    # the vehicle tracks the planned path with a critically damped lag (its controller)
    a1 = math.exp(-m.lag_omega * dt)
    pos = path[0] + lfilter([(1 - a1) ** 2], [1.0, -2 * a1, a1 * a1], path - path[0], axis=0)
    pos[:, 2] = np.maximum(pos[:, 2], 0.0)
    t = np.arange(len(pos)) * dt
    vel = np.gradient(pos, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    airborne = np.zeros(len(pos), bool)
    airborne[take_off:touch_down] = True
    airborne &= pos[:, 2] > 0.02
    return Flown(t, pos, vel, acc, airborne, stops)


def power_along(
    af: Airframe,
    fl: Flown,
    mass_kg: float,
    wind: np.ndarray,
    rho: float = 1.225,
    efficiency_scale: float = 1.0,
) -> np.ndarray:
    """Electrical power along a trajectory, W (``wind``: (n, 3) the air moves toward)."""
    air = fl.vel - wind
    ah = np.hypot(air[:, 0], air[:, 1])
    a3 = np.linalg.norm(air, axis=1)
    # thrust: weight, acceleration and the body's drag, as one vector
    drag = 0.5 * af.fuselage_drag_ratio * rho * af.solidity * af.disc_area_m2 * a3[:, None] * air
    f = mass_kg * (fl.acc + np.array([0.0, 0.0, G])) + drag
    thrust = np.maximum(np.linalg.norm(f, axis=1), 0.3 * mass_kg * G)
    kin = mass_kg * np.einsum("ij,ij->i", fl.acc, fl.vel)
    shaft = shaft_power_w(af, ah, thrust, a3, fl.vel[:, 2], kin, rho)
    eta = af.efficiency * efficiency_scale * (1.0 - af.wear_per_600s * fl.t / 600.0)
    p = shaft / eta + af.avionics_w
    return np.where(fl.airborne, p, af.idle_w + af.avionics_w)


def discharge(
    af: Airframe, power_w: np.ndarray, start_used: float = 0.0, resistance_ohm: float | None = None
):
    """(voltage, current) at the terminals delivering ``power_w`` (10 Hz), Tremblay's curve."""
    R = af.resistance_ohm if resistance_ohm is None else resistance_ohm
    cap_c = af.capacity_mah * 3.6
    used_c = start_used * cap_c
    v = np.empty(len(power_w))
    i = np.empty(len(power_w))
    for k, p in enumerate(power_w):
        e = float(open_circuit_v(af.cells, used_c / cap_c))
        cur = (e - math.sqrt(max(e * e - 4 * R * p, 0.0))) / (2 * R) if R > 0 else p / e
        v[k] = e - cur * R
        i[k] = cur
        used_c += cur * DT
    return v, i
