"""The ``physics`` energy model: the flight model's power with a vehicle type's parameters fitted
to measured flights of that type, saved to and loaded from a versioned JSON file.

Every error it reports is held out (leave one flight out): the model is refitted without the
flight, the flight's commanded path is re-simulated, and its energy compared with the measured.
The spread of those held-out errors is the uncertainty every prediction carries.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from couav.energy.calibration.effects import Effects, sample
from couav.energy.calibration.fitting import fit_power, fit_resistance
from couav.energy.calibration.resim import resimulate
from couav.energy.estimators import Prediction
from couav.energy.metrics import summarize_airborne
from couav.energy.model import VehicleType, load_vehicle_type, vehicle_type_from_dict
from couav.energy.serial import to_json
from couav.errors import ValidationError
from couav.records import FlightRecord

FORMAT = "couav-energy-model"
VERSION = 1
PRIOR_REL_SIGMA = 0.10  # uncertainty of a model that could not be validated on held-out flights


class ModelWarning(UserWarning):
    """A model could be fitted or used, but with less than it should have (said in the message)."""


@dataclass
class PhysicsModel:
    vehicle: VehicleType
    effects: Effects = field(default_factory=Effects)
    fitted: tuple[str, ...] = ("figure_of_merit",)
    causes: list[str] = field(default_factory=list)  # effects switched on beyond the baseline
    energy_rel_sigma: float = PRIOR_REL_SIGMA  # held-out RMS relative energy error
    heldout: dict = field(default_factory=dict)  # the held-out figures behind energy_rel_sigma
    flights: list[str] = field(default_factory=list)
    # how the fitted flights' autopilot navigates ("leash": ArduCopter's sliding target) and the
    # vehicle-type overrides its logged navigation parameters give: plans are flown the same way
    navigation: str = "direct"
    nav_overrides: dict = field(default_factory=dict)

    def flown_vehicle(self) -> VehicleType:
        """The vehicle type as it flies a plan: the fitted effects and the autopilot's navigation
        parameters."""
        base = (
            self.vehicle.with_overrides(self.nav_overrides) if self.nav_overrides else self.vehicle
        )
        return self.effects.vehicle(base)

    # --- fitting ---------------------------------------------------------------------------
    @classmethod
    def fit(
        cls,
        records: list[FlightRecord],
        vehicle: VehicleType | str,
        causes: list[str] = (),
        start: Effects | None = None,
        validate: bool = True,
    ) -> PhysicsModel:
        from couav.energy.calibration.fitting import CAUSE_PARAMS

        base = load_vehicle_type(vehicle)
        usable = _with_power(records)
        free = ("figure_of_merit",) + tuple(p for c in causes for p in CAUSE_PARAMS.get(c, ()))
        samples = [sample(r) for r in usable]
        e = fit_power(samples, base, start or Effects(), free)
        if "battery_sag" in causes:
            e = fit_resistance(samples, base, e)
        navigation, nav_overrides = navigation_of(usable)
        model = cls(
            base,
            e,
            free,
            list(causes),
            flights=[r.name for r in usable],
            navigation=navigation,
            nav_overrides=nav_overrides,
        )
        if validate:
            model.heldout = heldout_errors(usable, base, list(causes), start)
            rel = model.heldout.get("energy_rel_errors", [])
            if rel:
                model.energy_rel_sigma = float(np.sqrt(np.mean(np.square(rel))))
            else:
                warnings.warn(
                    f"{len(usable)} flight(s): too few to hold one out; the uncertainty is a prior "
                    f"{PRIOR_REL_SIGMA:.0%}, not measured",
                    ModelWarning,
                    stacklevel=2,
                )
        return model

    # --- prediction ------------------------------------------------------------------------
    def resimulate(self, record: FlightRecord) -> FlightRecord:
        return resimulate(record, self.vehicle, self.effects)

    def predict_energy(self, record: FlightRecord) -> Prediction:
        """Energy (J) of flying ``record``'s commanded path, with its one-sigma uncertainty."""
        sim = self.resimulate(record)
        e = summarize_airborne(sim).energy_j
        return Prediction(e, abs(e) * self.energy_rel_sigma)

    # --- files -----------------------------------------------------------------------------
    def to_json(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "kind": "physics",
            "vehicle_type": self.vehicle.name,
            "vehicle": self.vehicle.to_json(),
            "effects": self.effects.as_dict(),
            "fitted": list(self.fitted),
            "causes": self.causes,
            "energy_rel_sigma": self.energy_rel_sigma,
            "heldout": self.heldout,
            "flights": self.flights,
            "navigation": self.navigation,
            "nav_overrides": self.nav_overrides,
        }

    def save(self, path: str | os.PathLike) -> Path:
        p = Path(path)
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text(to_json(self.to_json(), indent=2), encoding="utf-8")
        os.replace(tmp, p)
        return p

    @classmethod
    def load(cls, path: str | os.PathLike) -> PhysicsModel:
        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ValidationError(f"no such model file: {p}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValidationError(f"{p} is not a couav energy model file (not JSON: {e})") from None
        return cls.from_json(d, str(p))

    @classmethod
    def from_json(cls, d: dict, where: str = "model") -> PhysicsModel:
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ValidationError(
                f'{where} is not a couav energy model file (no "format": "{FORMAT}")', "format"
            )
        if d.get("version") != VERSION:
            raise ValidationError(
                f"{where}: energy model file version {d.get('version')!r} is not supported "
                f"(this couav reads version {VERSION}); refit it with `couav energy fit`",
                "version",
            )
        if d.get("kind") != "physics":
            raise ValidationError(f"{where}: model kind {d.get('kind')!r} is not 'physics'", "kind")
        try:
            veh = vehicle_type_from_dict(d["vehicle"], where=f"{where}: vehicle")
            eff = Effects(**d["effects"])
        except (KeyError, TypeError) as e:
            raise ValidationError(f"{where}: incomplete model file ({e})") from None
        navigation = d.get("navigation", "direct")
        if navigation not in ("direct", "leash"):
            raise ValidationError(
                f"{where}: navigation {navigation!r} is not 'direct' or 'leash'", "navigation"
            )
        overrides = d.get("nav_overrides", {})
        if not isinstance(overrides, dict):
            raise ValidationError(
                f"{where}: nav_overrides must be an object of vehicle-type fields", "nav_overrides"
            )
        try:
            veh.with_overrides(overrides)
        except ValidationError as e:
            raise ValidationError(f"{where}: nav_overrides: {e}", "nav_overrides") from None
        return cls(
            veh,
            eff,
            tuple(d.get("fitted", ())),
            list(d.get("causes", [])),
            float(d.get("energy_rel_sigma", PRIOR_REL_SIGMA)),
            d.get("heldout", {}),
            d.get("flights", []),
            navigation,
            dict(overrides),
        )


def navigation_of(records: list[FlightRecord]) -> tuple[str, dict]:
    """How the records' autopilot navigated, when they agree ("direct" and no overrides
    otherwise)."""
    from couav.energy.calibration.resim import autopilot_navigation
    from couav.energy.model.leash import LeashNavigator

    found = [autopilot_navigation(r) for r in records]
    kinds = {nav is LeashNavigator for nav, _ in found}
    if kinds != {True}:
        if True in kinds:
            warnings.warn(
                "the flights were navigated in different ways (ArduCopter's sliding target and "
                "others): "
                "plans are flown with the direct navigator",
                ModelWarning,
                stacklevel=3,
            )
        return "direct", {}
    overrides = found[0][1]
    if any(o != overrides for _, o in found[1:]):
        warnings.warn(
            "the flights' logged navigation parameters differ: plans are flown with the first "
            "flight's",
            ModelWarning,
            stacklevel=3,
        )
    return "leash", dict(overrides)


def _with_power(records: list[FlightRecord]) -> list[FlightRecord]:
    usable, left = [], []
    for r in records:
        (usable if np.isfinite(r.power()).sum() > 10 else left).append(r)
    if left:
        warnings.warn(
            f"left out of the fit, no battery data: {', '.join(r.name for r in left)}",
            ModelWarning,
            stacklevel=3,
        )
    if not usable:
        raise ValidationError(
            "none of the flights has battery data (voltage and current, or power): "
            "nothing to fit an energy model to"
        )
    return usable


def heldout_errors(
    records: list[FlightRecord], base: VehicleType, causes: list[str], start: Effects | None = None
) -> dict:
    """Leave one flight out: fit on the others, re-simulate the one left out, compare."""
    from couav.energy.calibration.fitting import CAUSE_PARAMS

    if len(records) < 2:
        return {}
    free = ("figure_of_merit",) + tuple(p for c in causes for p in CAUSE_PARAMS.get(c, ()))
    samples = [sample(r) for r in records]
    rel, rows = [], []
    for i, r in enumerate(records):
        train = [s for j, s in enumerate(samples) if j != i]
        e = fit_power(train, base, start or Effects(), free)
        if "battery_sag" in causes:
            e = fit_resistance(train, base, e)
        sim = summarize_airborne(resimulate(r, base, e))
        meas = summarize_airborne(r)
        err = (sim.energy_j - meas.energy_j) / meas.energy_j
        rel.append(err)
        rows.append(
            {
                "flight": r.name,
                "energy_measured_j": meas.energy_j,
                "energy_predicted_j": sim.energy_j,
                "energy_error_pct": 100 * err,
            }
        )
    return {
        "cv": "leave-one-flight-out",
        "energy_rel_errors": rel,
        "flights": rows,
        "energy_error_pct": 100 * float(np.mean(np.abs(rel))),
    }
