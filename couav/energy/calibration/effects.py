"""Physical effects the energy diagnosis can switch on, and the flight model's power along a flight.

A :class:`Effects` is a set of parameter values. It turns into (a) vehicle-type overrides and
arguments for a re-simulation with the shared flight model (``couav.energy.model``), and (b) the
model's power evaluated along a *measured* flight (its own velocities and accelerations), which
is what fitting uses: one vectorised call per evaluation instead of a simulation.

The baseline couav calibrates is the vehicle type as written (its acceleration and climb physics,
its power-versus-airspeed curve, its pack resistance, its motion) in still air, payload ignored,
sea-level air, exact positions. Each effect adds one condition the type does not know, or refits
one piece of its physics, with the parameters the diagnosis estimates.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from couav.energy.model import VehicleType, power_terms
from couav.energy.model.battery import ocv_of
from couav.errors import ValidationError
from couav.records import FlightRecord

RHO0 = 1.225  # kg/m^3, ISA sea level
CAUSES = (
    "wind",
    "payload",
    "acceleration",
    "climb",
    "battery_sag",
    "gps_noise",
    "speed",
    "air_density",
)
# which residual each cause is tested on
CHANNEL = {"battery_sag": "voltage", "gps_noise": "distance"}
GRID_DT = 0.2  # s: flights are evaluated on a uniform grid


@dataclass
class Effects:
    """Parameter values of the model. Defaults are the baseline (every effect off)."""

    figure_of_merit: float | None = None  # calibrated hover efficiency (None: the vehicle type's)
    drag_area_m2: float | None = None  # speed: parasitic drag area (None: the vehicle type's)
    wind_e: float = 0.0  # wind: steady wind, m/s toward east / north
    wind_n: float = 0.0
    payload_factor: float = 0.0  # payload: share of the record's payload mass that is flown
    # acceleration and climb: the vehicle type's physics unless fitted (None)
    accel_factor: float | None = None  # x kinetic-energy rate when speeding up
    climb_factor: float | None = None  # x potential-energy rate when climbing
    descent_recovery: float | None = None  # share of the potential energy given back descending
    density_exponent: float = 0.0  # air_density: rho used = RHO0 * (rho_record / RHO0) ** k
    resistance_ohm: float | None = None  # battery_sag: pack resistance (None: the type's own)
    gps_sigma_m: float = 0.0  # gps_noise: position noise per axis of the measurement
    loss_ohm: float = 0.0  # battery_sag: I^2 R loss behind the power sensor (ESCs, motors,
    # wiring): current rises as voltage falls, and so does the loss
    # calibration: flown cruise speed / commanded speed (None: the vehicle type's own
    # motion.cruise_speed_factor, as a calibrated type or a model file carries it)
    speed_factor: float | None = None
    # the rest of the motion the vehicle was found to fly: vehicle-type overrides of
    # couav.energy.model.MOTION_FIELDS (accelerations, climb and landing speeds, dwell, stops)
    motion: dict = field(default_factory=dict)

    def replace(self, **kw) -> Effects:
        return replace(self, **kw)

    def as_dict(self) -> dict:
        return asdict(self)

    def _rotor_fields(self) -> dict:
        names = ("figure_of_merit", "drag_area_m2", "accel_factor", "climb_factor")
        return {
            k: getattr(self, k)
            for k in names + ("descent_recovery",)
            if getattr(self, k) is not None
        }

    def vehicle(self, base: VehicleType) -> VehicleType:
        o = {f"rotor.{k}": v for k, v in self._rotor_fields().items()}
        if self.speed_factor is not None:
            o["motion.cruise_speed_factor"] = self.speed_factor
        o.update(self.motion)
        if self.resistance_ohm is not None:
            o["battery.internal_resistance_ohm"] = self.resistance_ohm
        return base.with_overrides(o)

    def rotor(self, base: VehicleType):
        """The rotor parameters with these effects (no validation: the fit's inner loop calls
        it)."""
        return replace(base.rotor, **self._rotor_fields())

    @property
    def wind_enu(self) -> np.ndarray:
        return np.array([self.wind_e, self.wind_n, 0.0])


def flight_conditions(record: FlightRecord) -> tuple[float, float]:
    """(payload kg, air density kg/m^3) a record says it flew with; sea level and none when
    unsaid."""
    payload = record.meta.payload_kg or 0.0
    if "payload_kg" in record:
        payload = float(np.nanmedian(record["payload_kg"]))
    rho = record.meta.extra.get("air_density_kgm3", RHO0)
    return float(payload), float(rho)


def with_hover_masses(records: list[FlightRecord], base: VehicleType) -> list[FlightRecord]:
    """The records, each with the mass its hover thrust demand measures, when every one of them
    measured it and none says its mass: ``base.mass_kg`` x its demand / the records' mean demand
    (``meta.extra["hover_thrust_demand"]``, logs/common.py).

    In hover thrust is weight, and thrust goes as (throttle x voltage)^2, so the demand compares
    the take-off weights of flights of one airframe (another pack, a camera) without their energy;
    the absolute scale (the airframe's thrust constant) is left to the calibrated hover
    efficiency. The records are copies; the input is not changed."""
    import copy

    demand = [
        (r.meta.extra.get("hover_thrust_demand") or {}).get("throttle_v2")
        if isinstance(r.meta.extra, dict)
        else None
        for r in records
    ]
    if (
        len(records) < 2
        or any(d is None or not d > 0 for d in demand)
        or any(r.meta.mass_kg for r in records)
    ):
        return records
    mean = float(np.mean(demand))
    out = []
    for r, d in zip(records, demand):
        c = copy.copy(r)
        c.meta = copy.deepcopy(r.meta)
        c.meta.mass_kg = base.mass_kg * d / mean
        out.append(c)
    return out


@dataclass
class Sampled:
    """A measured flight on a uniform grid: what the power model needs, and what was measured."""

    name: str
    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    airborne: np.ndarray
    power: np.ndarray  # measured, W (NaN where not measured)
    voltage: np.ndarray
    current: np.ndarray
    payload_kg: float | np.ndarray
    air_density: float | np.ndarray
    capacity_mah: float | None
    mass_kg: float | np.ndarray | None
    # the wind the record measured (its wind_x/wind_y columns: logs/wind.py), m/s ENU per row;
    # zero when unmeasured. The ``wind`` effect is wind beyond it.
    wind: np.ndarray | None = None

    def measured_wind(self) -> np.ndarray:
        return np.zeros((len(self.t), 3)) if self.wind is None else self.wind


def measured_wind(record: FlightRecord) -> np.ndarray:
    """The steady wind a record says it measured (m/s toward east, north, up; zero when unsaid)."""
    w = [record[c] if c in record else np.full(len(record.t), np.nan) for c in ("wind_x", "wind_y")]
    out = [float(np.nanmedian(c)) if np.any(np.isfinite(c)) else 0.0 for c in w]
    return np.array(out + [0.0])


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(x) < n:
        return x
    k = np.ones(n) / n
    pad = np.pad(x, [(n // 2, n - 1 - n // 2)] + [(0, 0)] * (x.ndim - 1), mode="edge")
    return np.apply_along_axis(lambda c: np.convolve(c, k, mode="valid"), 0, pad)


def sample(record: FlightRecord, dt: float = GRID_DT) -> Sampled:
    """Resample a record on a uniform grid; velocity and acceleration from smoothed positions."""
    pos = record.local_position()
    ok = np.all(np.isfinite(pos), axis=1)
    if ok.sum() < 5:
        raise ValidationError(
            f"{record.name}: fewer than 5 rows with a position: nothing to evaluate the model on"
        )
    t = record.t
    tg = np.arange(t[ok][0], t[ok][-1] + 1e-9, dt)
    P = np.column_stack([np.interp(tg, t[ok], pos[ok, k]) for k in range(3)])
    if all(c in record for c in ("vx", "vy", "vz")):
        v = np.column_stack([record[c] for c in ("vx", "vy", "vz")])
        vok = np.all(np.isfinite(v), axis=1)
        V = (
            np.column_stack([np.interp(tg, t[vok], v[vok, k]) for k in range(3)])
            if vok.sum() > 5
            else None
        )
    else:
        V = None
    if V is None:
        V = np.gradient(_smooth(P, 5), dt, axis=0)
    V = _smooth(V, 3)
    A = np.gradient(_smooth(V, 5), dt, axis=0)

    def col(name):
        if name in record:
            c = record[name]
            m = np.isfinite(c)
            return np.interp(tg, t[m], c[m]) if m.sum() > 1 else np.full(len(tg), np.nan)
        return np.full(len(tg), np.nan)

    power = record.power()
    pm = np.isfinite(power)
    Pw = np.interp(tg, t[pm], power[pm]) if pm.sum() > 1 else np.full(len(tg), np.nan)
    z0 = np.nanpercentile(P[:, 2], 2)
    airborne = ((P[:, 2] - z0) > 0.4) | (np.linalg.norm(V, axis=1) > 0.6)
    payload, rho = flight_conditions(record)
    cap = record.meta.battery.capacity_mah if record.meta.battery else None
    return Sampled(
        record.name,
        tg,
        P,
        V,
        A,
        airborne,
        Pw,
        col("voltage"),
        col("current"),
        payload,
        rho,
        cap,
        record.meta.mass_kg,
        np.column_stack(
            [np.nan_to_num(col(c)) for c in ("wind_x", "wind_y")] + [np.zeros(len(tg))]
        ),
    )


def coarsen(s: Sampled, seconds: float = 1.0) -> Sampled:
    """The flight in bins of ``seconds`` (means of each row's quantities): what the fits evaluate,
    about five times fewer rows than the grid, in the same 1 s bins their residuals use."""
    b = np.floor((s.t - s.t[0]) / seconds).astype(int)
    cnt = np.bincount(b)
    keep = cnt > 0

    def mean(x):
        x = np.asarray(x, float)
        if x.ndim == 1:
            ok = np.isfinite(x)
            tot = np.bincount(b[ok], x[ok], minlength=len(cnt))
            n = np.bincount(b[ok], minlength=len(cnt))
            with np.errstate(invalid="ignore", divide="ignore"):
                return (tot / n)[keep]
        return np.column_stack([mean(x[:, k]) for k in range(x.shape[1])])

    return Sampled(
        s.name,
        mean(s.t),
        mean(s.pos),
        mean(s.vel),
        mean(s.acc),
        mean(s.airborne.astype(float)) > 0.5,
        mean(s.power),
        mean(s.voltage),
        mean(s.current),
        s.payload_kg,
        s.air_density,
        s.capacity_mah,
        s.mass_kg,
        mean(s.measured_wind()),
    )


def model_power(s: Sampled, base: VehicleType, e: Effects) -> np.ndarray:
    """The flight model's electrical power along a measured flight (W, one per grid row)."""
    rotor = e.rotor(base)
    m = np.asarray(np.nan if s.mass_kg is None else s.mass_kg, float)
    mass = np.where(np.isfinite(m), m, base.mass_kg) + e.payload_factor * np.asarray(
        s.payload_kg, float
    )
    rho = RHO0 * (s.air_density / RHO0) ** e.density_exponent
    air = s.vel - s.measured_wind() - e.wind_enu
    p = power_terms(rotor, air, s.acc, s.vel, mass, rho).electrical_w
    if e.loss_ohm > 0:
        v = (
            s.voltage
            if np.any(np.isfinite(s.voltage))
            else np.full(len(s.t), base.battery.cells * 3.8)
        )
        p = with_loss(p, np.where(np.isfinite(v), v, np.nanmedian(v)), e.loss_ohm)
    ground = rotor.avionics_w + rotor.idle_w
    return np.where(s.airborne, p, ground)


def with_loss(p_model: np.ndarray, voltage: np.ndarray, loss_ohm: float) -> np.ndarray:
    """Power at the sensor when the load also burns I^2 R with I = P / V: R P^2 / V^2 - P + P_model
    = 0."""
    if loss_ohm <= 0:
        return p_model
    a = loss_ohm / np.maximum(voltage, 1.0) ** 2
    disc = np.maximum(1.0 - 4.0 * a * p_model, 0.0)
    return 2.0 * p_model / (1.0 + np.sqrt(disc))


def stack(samples: list[Sampled]) -> Sampled:
    """Several flights as one (per-row payload, density and mass), so a fit evaluates them in one
    call."""
    n = [len(s.t) for s in samples]

    def per_row(f):
        return np.concatenate(
            [
                np.full(k, np.nan if getattr(s, f) is None else getattr(s, f), float)
                for s, k in zip(samples, n)
            ]
        )

    def cat(f):
        return np.concatenate([getattr(s, f) for s in samples])

    out = Sampled(
        "+".join(s.name for s in samples),
        cat("t"),
        cat("pos"),
        cat("vel"),
        cat("acc"),
        cat("airborne"),
        cat("power"),
        cat("voltage"),
        cat("current"),
        per_row("payload_kg"),
        per_row("air_density"),
        None,
        per_row("mass_kg"),
        np.concatenate([s.measured_wind() for s in samples]),
    )
    # 1 s bins that never straddle two flights
    bins, off = [], 0
    for s in samples:
        b = np.floor((s.t - s.t[0]) / 1.0).astype(int)
        bins.append(b + off)
        off += int(b.max()) + 1 if len(b) else 0
    out.bins = np.concatenate(bins)  # type: ignore[attr-defined]
    return out


def model_voltage(s: Sampled, base: VehicleType, e: Effects) -> np.ndarray:
    """Terminal voltage from the measured current: OCV at the charge used so far, minus I R."""
    veh = base
    cap = s.capacity_mah or veh.battery.capacity_mah
    i = np.nan_to_num(s.current)
    used_c = np.concatenate([[0.0], np.cumsum(0.5 * (i[1:] + i[:-1]) * np.diff(s.t))])
    soc = np.clip(1.0 - used_c / (cap * 3.6), 0, 1)
    v0 = (
        np.nanmax(s.voltage[: max(3, len(s.voltage) // 50)])
        if np.any(np.isfinite(s.voltage))
        else np.nan
    )
    # the pack's start charge from its resting voltage before take-off
    grid = np.linspace(0, 1, 201)
    ocv = ocv_of(veh.battery, grid)
    soc0 = float(np.interp(v0, ocv, grid)) if np.isfinite(v0) else 1.0
    r = veh.battery.internal_resistance_ohm if e.resistance_ohm is None else e.resistance_ohm
    return ocv_of(veh.battery, np.clip(soc - (1.0 - soc0), 0, 1)) - i * r


def measured_distance_inflation(step_m: np.ndarray, sigma: float, rng_seed: int = 0) -> float:
    """Expected measured length / true length of a path sampled with steps ``step_m`` when each fix
    has Gaussian noise ``sigma`` per horizontal axis (Monte Carlo, fixed seed: deterministic)."""
    if sigma <= 0 or len(step_m) == 0:
        return 1.0
    rng = np.random.default_rng(rng_seed)
    n = min(len(step_m), 4000)
    steps = np.resize(step_m, n)
    noise = rng.normal(0.0, sigma, (n + 1, 2))
    d = np.diff(noise, axis=0)
    meas = np.hypot(steps + d[:, 0], d[:, 1])
    return float(np.sum(meas) / max(np.sum(steps), 1e-9))


def estimate_gps_sigma(record: FlightRecord) -> float:
    """Position noise per axis from second differences of the fixes, m.

    For white noise, x_k - 2 x_{k-1} + x_{k-2} has variance 6 sigma^2; a smooth flight adds
    almost nothing at GPS rates (1 m/s^2 x (0.2 s)^2 = 4 cm). Robust (median absolute deviation),
    so turns at waypoints do not count as noise.
    """
    p = record.local_position()[:, :2]
    ok = np.all(np.isfinite(p), axis=1)
    p = p[ok]
    # rows between fixes (a battery sample interpolated onto the path) would hide noise: keep fixes
    # only
    keep = np.concatenate([[True], np.any(np.abs(np.diff(p, axis=0)) > 0, axis=1)])
    p = p[keep]
    if len(p) < 10:
        return 0.0
    d2 = p[2:] - 2 * p[1:-1] + p[:-2]
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0) * 1.4826
    return float(np.mean(mad) / np.sqrt(6.0))
