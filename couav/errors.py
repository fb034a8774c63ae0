"""One exception hierarchy for couav.

Every error a user can cause is a :class:`CouavError`; the CLI prints it as one
line and exits non-zero. Anything else reaching the top is a bug.
"""

from __future__ import annotations

from dataclasses import dataclass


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
