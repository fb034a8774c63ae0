"""LiPo battery: open-circuit voltage against state of charge, internal resistance.

``current = power / voltage`` where ``voltage = ocv(soc) - current * R``: solving both gives the
current, so the voltage sags under load and, as the charge falls, over the flight. One formula for
each, compiled with numba: the step kernel calls the scalar forms, energy models the array forms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from couav.energy.model.vehicle import BatteryParams

GRID_POINTS = 101  # the open-circuit curve is sampled on a 1 % grid of state of charge


def _current(power_w, open_circuit_v, resistance_ohm):
    """Current, A, that delivers ``power_w`` at the terminals: R I^2 - E I + P = 0 (the smaller
    root).

    Beyond the pack's maximum power E^2 / 4R the current stays at the maximum-power current E / 2R.
    """
    disc = max(open_circuit_v * open_circuit_v - 4.0 * resistance_ohm * power_w, 0.0)
    return 2.0 * power_w / (open_circuit_v + math.sqrt(disc))


current_scalar = numba.njit(cache=True)(_current)
current_for_power = numba.vectorize(["float64(float64, float64, float64)"], cache=True)(_current)
current_for_power.__doc__ = _current.__doc__


@numba.njit(cache=True)
def ocv_scalar(table, i, soc):
    """Open-circuit voltage of pack ``i`` (row of ``table``) at ``soc``: linear on the grid."""
    x = min(max(soc, 0.0), 1.0) * (table.shape[1] - 1)
    k = min(int(x), table.shape[1] - 2)
    return table[i, k] + (table[i, k + 1] - table[i, k]) * (x - k)


@numba.njit(cache=True)
def _ocv_many(table, rows, soc, out):
    for j in range(soc.shape[0]):
        out[j] = ocv_scalar(table, rows[j], soc[j])


def ocv_table(batteries: list[BatteryParams]) -> np.ndarray:
    """Pack open-circuit voltage on the soc grid, shape (n, GRID_POINTS)."""
    grid = np.linspace(0.0, 1.0, GRID_POINTS)
    return np.stack(
        [
            np.interp(grid, [p[0] for p in b.ocv_curve], [p[1] for p in b.ocv_curve]) * b.cells
            for b in batteries
        ]
    )


def ocv(table: np.ndarray, soc: np.ndarray) -> np.ndarray:
    """Open-circuit voltage of each pack (rows of ``table``) at its ``soc`` (n,)."""
    soc = np.ascontiguousarray(soc, dtype=float)
    out = np.empty(len(soc))
    _ocv_many(table, np.arange(len(soc)), soc, out)
    return out


def ocv_of(battery: BatteryParams, soc) -> np.ndarray:
    """Open-circuit voltage of one pack type at ``soc`` (any shape): the same curve the model
    flies."""
    s = np.asarray(soc, dtype=float)
    flat = np.ascontiguousarray(s.reshape(-1))
    out = np.empty(len(flat))
    _ocv_many(ocv_table([battery]), np.zeros(len(flat), dtype=np.int64), flat, out)
    return out.reshape(s.shape)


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


__all__ = [
    "GRID_POINTS",
    "ocv_table",
    "ocv",
    "ocv_of",
    "ocv_scalar",
    "current_for_power",
    "current_scalar",
    "BatteryView",
]
