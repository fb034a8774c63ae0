"""Flight model, energy models, log readers and the diagnosis: no transport.

``couav.energy.diagnose(measured, ...)`` is the diagnosis (``couav.energy.diagnosis.diagnose``),
imported on first use so that the simulator, which imports only the flight model, does not load
scikit-learn, scipy and matplotlib.
"""

from __future__ import annotations

_LAZY = {
    "diagnose": ("couav.energy.diagnosis", "diagnose"),
    "read_flight": ("couav.energy.logs", "read_flight"),
    "read_flights": ("couav.energy.logs", "read_flights"),
    "predict_plan": ("couav.energy.feasibility", "predict_plan"),
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'couav.energy' has no attribute {name!r}")


__all__ = list(_LAZY)
