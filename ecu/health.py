"""Health states shared by every source and output of the ECU."""

from __future__ import annotations

import enum
from dataclasses import dataclass


class State(enum.IntEnum):
    """Ordered: a larger value is worse."""

    OK = 0
    DEGRADED = 1
    FAILED = 2


@dataclass(frozen=True)
class Health:
    """The state of one component and why (``reason`` is '' when OK)."""

    state: State = State.OK
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.state is State.OK

    @staticmethod
    def good() -> "Health":
        return Health(State.OK, "")

    @staticmethod
    def degraded(reason: str) -> "Health":
        return Health(State.DEGRADED, reason)

    @staticmethod
    def failed(reason: str) -> "Health":
        return Health(State.FAILED, reason)


def worst(*items: Health) -> Health:
    """The worst of several health values (first reason among the worst)."""
    if not items:
        return Health.good()
    return max(items, key=lambda h: h.state)
