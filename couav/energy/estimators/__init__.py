"""Energy estimators: the paper's two-step regression (``paper``) and couav's flight model fitted
to measured flights (``physics``). Both answer with a :class:`Prediction`.

``paper`` loads scikit-learn; importing this package does not.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Prediction:
    """A value and its one-sigma uncertainty, in the same unit."""

    value: float
    sigma: float

    def as_dict(self) -> dict:
        return {"value": self.value, "sigma": self.sigma}


__all__ = ["Prediction"]
