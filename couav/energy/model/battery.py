"""LiPo battery: open-circuit voltage against state of charge, internal resistance.

``current = power / voltage`` where ``voltage = ocv(soc) - current * R``: solving both gives the
current, so the voltage sags under load and, as the charge falls, over the flight. Vectorised over
vehicles: each has its own curve, sampled on a common state-of-charge grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from couav.energy.model.vehicle import BatteryParams

_GRID = np.linspace(0.0, 1.0, 101)


def ocv_table(batteries: list[BatteryParams]) -> np.ndarray:
    """Pack open-circuit voltage on a 1 % grid of soc, shape (n, 101)."""
    return np.stack([np.interp(_GRID, [p[0] for p in b.ocv_curve], [p[1] for p in b.ocv_curve]) * b.cells
                     for b in batteries])


def ocv(table: np.ndarray, soc: np.ndarray) -> np.ndarray:
    """Open-circuit voltage of each pack (rows of ``table``) at its ``soc``."""
    x = np.minimum(np.maximum(soc, 0.0), 1.0) * 100.0
    i = np.minimum(x.astype(np.int64), 99)
    f = x - i
    flat = table.ravel()
    k = i + np.arange(0, table.size, table.shape[1])
    lo = flat.take(k)
    return lo + (flat.take(k + 1) - lo) * f


def current_for_power(power_w, open_circuit_v, resistance_ohm):
    """Current, A, that delivers ``power_w`` at the terminals: R I^2 - E I + P = 0 (the smaller root).

    Beyond the pack's maximum power E^2 / 4R the current stays at the maximum-power current E / 2R.
    """
    e = np.asarray(open_circuit_v, float)
    disc = np.maximum(e * e - 4.0 * resistance_ohm * power_w, 0.0)
    return 2.0 * power_w / (e + np.sqrt(disc))


def ocv_of(battery: BatteryParams, soc) -> np.ndarray:
    """Open-circuit voltage of one pack type at ``soc`` (any shape)."""
    return np.interp(soc, [p[0] for p in battery.ocv_curve], [p[1] for p in battery.ocv_curve]) * battery.cells


@dataclass
class BatteryView:
    """The battery of one vehicle in a fleet model: read-only figures of the last step."""

    _fleet: object
    _i: int

    @property
    def soc(self) -> float:
        return float(self._fleet.soc[self._i])

    @property
    def voltage(self) -> float:
        return float(self._fleet.voltage[self._i])

    @property
    def current(self) -> float:
        return float(self._fleet.current[self._i])

    @property
    def consumed_mah(self) -> float:
        return float(self._fleet.charge_used_c[self._i] / 3.6)

    @property
    def energy_j(self) -> float:
        return float(self._fleet.energy_j[self._i])

    @property
    def cells(self) -> int:
        return self._fleet.types[self._i].battery.cells

    @property
    def capacity_mah(self) -> float:
        return self._fleet.types[self._i].battery.capacity_mah

    @property
    def empty(self) -> bool:
        return bool(self._fleet.battery_empty[self._i])


__all__ = ["ocv_table", "ocv", "ocv_of", "current_for_power", "BatteryView"]
