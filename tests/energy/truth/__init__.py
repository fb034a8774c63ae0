"""The independent truth for the energy diagnosis' tests and bench: a rotorcraft written apart
from couav's flight model (``rotorcraft``) and flights with one hidden effect (``scenarios``)."""

from .scenarios import (
    EFFECTS,
    OUT_OF_VOCABULARY,
    SURVEY_EFFECTS,
    VOCABULARY,
    Truth,
    generate,
    records,
    score,
)

__all__ = [
    "EFFECTS",
    "OUT_OF_VOCABULARY",
    "SURVEY_EFFECTS",
    "VOCABULARY",
    "Truth",
    "generate",
    "records",
    "score",
]
