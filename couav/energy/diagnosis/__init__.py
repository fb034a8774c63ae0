"""The energy diagnosis: what the simulation gets wrong about measured flights, named and
measured."""

from couav.energy.diagnosis.core import THRESHOLD, Cause, Diagnosis, Errors, diagnose

__all__ = ["diagnose", "Diagnosis", "Cause", "Errors", "THRESHOLD"]
