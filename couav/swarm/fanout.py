"""Fan-out over many UAVs, done once.

Every fleet-wide operation (command all, ping a set, hand out a task) is the same
shape: run one single-UAV coroutine for each UAV at once, and give back a result or
the error per UAV, never one UAV's failure in place of everyone's answer. A driver
implements only the single-UAV step; :meth:`FanOut.fan_out` does the rest.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass
from typing import Generic, TypeVar

from couav.errors import CouavError

T = TypeVar("T")


@dataclass(frozen=True)
class PerUAV(Generic[T]):
    """The outcome for one UAV: ``value`` or ``error`` (a :class:`CouavError`)."""

    uav_id: str
    value: T | None = None
    error: CouavError | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def unwrap(self) -> T:
        if self.error is not None:
            raise self.error
        return self.value  # type: ignore[return-value]


class FanOut:
    """Base of drivers over many UAVs: subclasses write the single-UAV coroutine only."""

    async def fan_out(
        self, uav_ids: Iterable[str], one: Callable[[str], Awaitable[T]]
    ) -> dict[str, PerUAV[T]]:
        """Run ``one(uav_id)`` for every id concurrently; a :class:`PerUAV` per id, in order.

        CouavErrors become that UAV's ``error``; anything else is a bug and is raised.
        """
        ids = list(dict.fromkeys(uav_ids))
        results = await asyncio.gather(*(one(u) for u in ids), return_exceptions=True)
        out: dict[str, PerUAV[T]] = {}
        for u, r in zip(ids, results):
            if isinstance(r, CouavError):
                out[u] = PerUAV(u, error=r)
            elif isinstance(r, BaseException):
                raise r
            else:
                out[u] = PerUAV(u, value=r)
        return out
