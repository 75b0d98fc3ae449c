"""Canopy height out: our Proprietary B message ``CanopyHeight`` (PGN 65360, ``dbc/canopy.dbc``).

:func:`build_canopy_height` is a pure function of values -> ``can.Message``;
:class:`CanopyHeightSender` broadcasts the latest estimate every 500 ms while the node holds an
address (attach with ``node.add_app``).  Heights in cm in code, m on the bus.
"""

from __future__ import annotations

import can

from ecu import dbc as dbcmod
from ecu.dbc import J1939Db
from ecu.isobus.node import Node, PeriodicSender
from ecu.vision.canopy import CanopyEstimate, CanopyState

PGN_CANOPY_HEIGHT = 65360
PERIOD_S = 0.5
NOT_AVAILABLE = "NotAvailable"


def build_canopy_height(db: J1939Db, height_cm: float | None, factor: float | None,
                        distance_m: float | None, state: CanopyState, source: int
                        ) -> can.Message:
    """A CanopyHeight frame: None values go out as not available (distance clamped to the
    6425.5 m the signal holds)."""
    def val(v: float | None, scale: float, top: float) -> float | str:
        return NOT_AVAILABLE if v is None else round(min(max(v * scale, 0.0), top), 4)

    return db.encode("CanopyHeight", {
        "CanopyHeight": val(height_cm, 0.01, 64.255),
        "CanopyScaleFactor": val(factor, 1.0, 6.4255),
        "CanopyDistance": val(distance_m, 1.0, 6425.5),
        "CanopyHeightState": int(CanopyState(state))}, source=source)


class CanopyHeightSender(PeriodicSender):
    """Broadcasts the latest :class:`~ecu.vision.canopy.CanopyEstimate` every ``period_s``."""

    def __init__(self, node: Node, db: J1939Db | None = None, period_s: float = PERIOD_S) -> None:
        super().__init__(node, period_s)
        self.db = db if db is not None else dbcmod.load("canopy")
        self._est: CanopyEstimate | None = None
        node.produce(PGN_CANOPY_HEIGHT, self.frame)

    def update(self, est: CanopyEstimate) -> None:
        """The newest estimate."""
        self._est = est

    def frame(self, now: float) -> can.Message | None:
        """The CanopyHeight frame for ``now`` (None while we hold no address)."""
        addr = self.node.address
        if addr is None:
            return None
        e = self._est
        if e is None:
            return build_canopy_height(self.db, None, None, None, CanopyState.NOT_AVAILABLE, addr)
        return build_canopy_height(self.db, e.height_cm, e.factor, e.distance_m, e.state, addr)
