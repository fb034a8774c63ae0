"""One exception hierarchy for couav.

Every error a user can cause is a :class:`CouavError`; the CLI prints it as one
line and exits non-zero. Anything else reaching the top is a bug.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any


class CouavError(Exception):
    """Base of every error couav raises on purpose."""


@dataclass(frozen=True)
class Problem:
    """One thing wrong with an input, and where: ``path`` is like ``actions[3].alt``."""

    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class ValidationError(CouavError, ValueError):
    """An input is invalid. Carries every problem found, each with the path to its field."""

    def __init__(self, problems: list[Problem] | str, path: str = "") -> None:
        if isinstance(problems, str):
            problems = [Problem(path, problems)]
        self.problems: list[Problem] = list(problems)
        super().__init__("; ".join(str(p) for p in self.problems))

    @property
    def path(self) -> str:
        return self.problems[0].path if self.problems else ""


# ---- numbers: one check, one wording ---------------------------------------------------------
# Every hand-written input check asks the same question (a real number, not a bool, finite, in a
# range, maybe whole); these answer it once so that every field's error reads the same way.


def _real(v: object) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def is_number(v: object) -> bool:
    """True for a finite real number that is not a bool: an int or float, or a numpy scalar of
    either (an int beyond float range is not)."""
    if not _real(v):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:  # an int too large for a float
        return False


def describe(v: object) -> str:
    """A bad value for an error message, with its kind: ``string 'x'``, ``boolean True``,
    ``null``."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return f"boolean {v!r}"
    if isinstance(v, str):
        return f"string {v!r}"[:80]
    return f"{type(v).__name__} {v!r}"[:80]


def _fmt(v: float | int) -> str:
    """A bound or value as a person writes it: 60 rather than 60.0, 0.5, 1e-05."""
    x = int(v) if isinstance(v, numbers.Integral) else float(v)
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x) if isinstance(x, float) else str(x)


def number_problem(
    v: object,
    *,
    lo: float = -math.inf,
    hi: float = math.inf,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: bool = False,
) -> str | None:
    """Why ``v`` is not a number in the range (``integer``: a whole one), or None if it is.

    The messages: ``must be a number, got string 'x'`` (``integer``: ``a whole number``),
    ``must be a finite number, got nan``, ``must be a whole number, got 2.5``,
    ``must be > 0 and <= 60, got 0``. A whole float (``4.0``) passes ``integer``.
    """
    if not _real(v):
        return f"must be a {'whole ' if integer else ''}number, got {describe(v)}"
    if not is_number(v):
        return f"must be a finite number, got {str(v)[:40]}"
    if integer and not isinstance(v, numbers.Integral) and not float(v).is_integer():
        return f"must be a whole number, got {_fmt(v)}"
    low = (v <= lo) if lo_open else (v < lo)
    high = (v >= hi) if hi_open else (v > hi)
    if low or high:
        bounds = []
        if lo > -math.inf:
            bounds.append(f"{'>' if lo_open else '>='} {_fmt(lo)}")
        if hi < math.inf:
            bounds.append(f"{'<' if hi_open else '<='} {_fmt(hi)}")
        return f"must be {' and '.join(bounds)}, got {_fmt(v)}"
    return None


def number_or_problem(
    v: object, path: str, problems: list[Problem], **range_: Any
) -> float | int | None:
    """``v`` as a Python float (``integer=True``: an int) if :func:`number_problem` finds nothing;
    else None, with the problem at ``path`` appended (for parsers that report every problem)."""
    why = number_problem(v, **range_)
    if why is not None:
        problems.append(Problem(path, why))
        return None
    return int(v) if range_.get("integer") else float(v)  # type: ignore[arg-type]


def check_number(v: object, path: str, **range_: Any) -> float | int:
    """As :func:`number_or_problem`, but a problem is raised as :class:`ValidationError` at
    ``path``."""
    problems: list[Problem] = []
    got = number_or_problem(v, path, problems, **range_)
    if got is None:
        raise ValidationError(problems)
    return got


class TransportError(CouavError):
    """The Zenoh bus could not do what was asked (open, publish, query)."""


class DecodeError(ValidationError):
    """A payload received on the bus is malformed, oversized or wrongly typed."""


class AutopilotError(CouavError):
    """The autopilot refused a command or could not be reached."""


class CouavTimeout(CouavError, TimeoutError):
    """Something did not happen within its time limit."""


class UnknownUAV(CouavError, KeyError):
    """A UAV id that no live agent answers to."""

    def __str__(self) -> str:  # KeyError quotes its argument; keep the message plain
        return str(self.args[0]) if self.args else "unknown UAV"


class UAVGone(CouavError):
    """A UAV that was alive went away (its liveliness token disappeared)."""


class CommandTimeout(CouavTimeout):
    """A command was sent but its acknowledgement did not come in time."""


class CommandRejected(CouavError):
    """An agent rejected or failed a command; ``reason`` says why."""

    def __init__(self, uav_id: str, cmd_id: str, reason: str) -> None:
        self.uav_id, self.cmd_id, self.reason = uav_id, cmd_id, reason
        super().__init__(f"{uav_id}: command {cmd_id} rejected: {reason}")


class CommandRefused(CommandRejected):
    """An agent's safety service refused a command, or ended it (ack ``refused``): a valid
    command that would have been unsafe (it would disconnect the fleet, say); ``reason`` says
    which service and why."""

    def __init__(self, uav_id: str, cmd_id: str, reason: str) -> None:
        super().__init__(uav_id, cmd_id, reason)
        self.args = (f"{uav_id}: command {cmd_id} refused: {reason}",)
