"""Least-squares fits of effect parameters to measured flights (scipy), shared by the physics model
and the diagnosis. Residuals are model minus measured power on airborne rows, averaged per second
so that one long flight does not outweigh the others by its sample count alone."""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from couav.energy.calibration.effects import Effects, Sampled, model_power, model_voltage, stack
from couav.energy.model import VehicleType

# Each parameter's physically possible range. The hover efficiency's upper end also depends on the
# vehicle type (figure of merit x induced factor < 1: profile power cannot be negative), see
# ``bounds``; a fit never leaves these, so its result is always a valid vehicle type.
BOUNDS = {
    "figure_of_merit": (0.15, 0.98),
    "drag_area_m2": (0.0, 1.0),
    "wind_e": (-20.0, 20.0),
    "wind_n": (-20.0, 20.0),
    "payload_factor": (0.0, 10.0),
    "accel_factor": (0.0, 10.0),
    "climb_factor": (0.0, 10.0),
    "descent_recovery": (0.0, 1.0),
    "density_exponent": (-3.0, 5.0),
    "loss_ohm": (0.0, 2.0),
}
# free parameters each cause adds to the fit
CAUSE_PARAMS = {
    "wind": ("wind_e", "wind_n"),
    "payload": ("payload_factor",),
    "acceleration": ("accel_factor",),
    "climb": ("climb_factor", "descent_recovery"),
    "speed": ("drag_area_m2",),
    "air_density": ("density_exponent",),
    "battery_sag": ("loss_ohm",),
}
BIN_S = 1.0


def bounds(name: str, base: VehicleType) -> tuple[float, float]:
    """The range a fit may give ``name`` for vehicle type ``base``."""
    lo, hi = BOUNDS[name]
    if name == "figure_of_merit":
        hi = min(hi, 0.995 / base.rotor.induced_factor)
    return lo, hi


def _bins(s: Sampled) -> tuple[np.ndarray, np.ndarray]:
    """Index of the 1 s bin of each row, and which rows count (airborne, measured)."""
    use = s.airborne & np.isfinite(s.power)
    b = getattr(s, "bins", None)
    if b is None:
        b = np.floor((s.t - s.t[0]) / BIN_S).astype(int)
    return b, use


def binned_residual(s: Sampled, base: VehicleType, e: Effects) -> np.ndarray:
    b, use = _bins(s)
    if not use.any():
        return np.zeros(0)
    r = model_power(s, base, e) - s.power
    bb = b[use]
    sums = np.bincount(bb, r[use])
    cnt = np.bincount(bb)
    return sums[cnt > 0] / cnt[cnt > 0]


def fit_power(
    samples: list[Sampled], base: VehicleType, start: Effects, free: tuple[str, ...]
) -> Effects:
    """Effects with ``free`` parameters fitted to the measured power of ``samples``."""
    free = tuple(dict.fromkeys(free))
    if all(
        np.all(np.asarray(s.payload_kg) == 0) for s in samples
    ):  # no payload flown: its factor is not identifiable
        free = tuple(k for k in free if k != "payload_factor")
    if (
        len({round(s.air_density, 4) for s in samples}) < 2
    ):  # one density: absorbed by the hover efficiency
        free = tuple(k for k in free if k != "density_exponent")
    x0 = []
    for k in free:
        v = getattr(start, k)
        if v is None:
            v = getattr(base.rotor, k)
        if k == "loss_ohm" and v == 0:
            v = 0.05
        lo, hi = bounds(k, base)
        x0.append(float(np.clip(v, lo + 1e-6, hi - 1e-6)))

    def make(x) -> Effects:
        return start.replace(**{k: float(v) for k, v in zip(free, x)})

    whole = stack(samples)

    def res(x):
        return binned_residual(whole, base, make(x))

    if not free:
        return start
    lo = [bounds(k, base)[0] for k in free]
    hi = [bounds(k, base)[1] for k in free]
    # parameters to a part in 10^5 are far finer than any flight tells them apart
    sol = least_squares(
        res,
        np.array(x0),
        bounds=(lo, hi),
        x_scale="jac",
        diff_step=1e-3,
        max_nfev=200,
        ftol=1e-5,
        xtol=1e-5,
        gtol=1e-5,
    )
    return make(sol.x)


def power_mse(s: Sampled, base: VehicleType, e: Effects) -> float:
    r = binned_residual(s, base, e)
    return float(np.mean(r**2)) if len(r) else float("nan")


def fit_resistance(samples: list[Sampled], base: VehicleType, start: Effects) -> Effects:
    """Internal resistance by linear least squares: V = OCV(soc) - I R."""
    num = den = 0.0
    for s in samples:
        ok = np.isfinite(s.voltage) & np.isfinite(s.current)
        if ok.sum() < 10:
            continue
        v0 = model_voltage(s, base, start.replace(resistance_ohm=0.0))
        i = s.current[ok]
        num += float(np.sum(i * (v0[ok] - s.voltage[ok])))
        den += float(np.sum(i * i))
    r = max(0.0, num / den) if den > 0 else 0.0
    return start.replace(resistance_ohm=r)


def voltage_mse(s: Sampled, base: VehicleType, e: Effects) -> float:
    ok = np.isfinite(s.voltage) & np.isfinite(s.current)
    if ok.sum() < 10:
        return float("nan")
    r = model_voltage(s, base, e)[ok] - s.voltage[ok]
    return float(np.mean(r**2))


def fit_speed_factor(records, base: VehicleType, e: Effects, bounds=(0.8, 1.15)) -> Effects:
    """Calibrate the flown cruise speed against the commanded one so re-simulated flying times
    match."""
    from scipy.optimize import minimize_scalar

    from couav.energy.calibration.resim import resimulate
    from couav.energy.metrics import summarize_airborne

    meas = np.array([summarize_airborne(r).time_s for r in records])

    def cost(f):
        sim = np.array(
            [
                summarize_airborne(
                    resimulate(r, base, e.replace(speed_factor=float(f)), dt=0.2)
                ).time_s
                for r in records
            ]
        )
        return float(np.mean((sim / meas - 1.0) ** 2))

    sol = minimize_scalar(
        cost, bounds=bounds, method="bounded", options={"xatol": 0.004, "maxiter": 14}
    )
    return e.replace(speed_factor=float(sol.x))
