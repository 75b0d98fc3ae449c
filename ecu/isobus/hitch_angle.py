"""Hitch angle in: our Proprietary B message ``HitchAngle`` (PGN 65353, ``dbc/hitch_angle.dbc``).

A pivot hitch's angle sensor broadcasts the implement's yaw from the travel axis every 20 ms
(the DBC's cycle time); with ``orientation.source = "bus"`` the ECU compensates its row
offsets with it (:class:`ecu.vision.orientation.RowOrientation`).

:func:`build_hitch_angle` is a pure function of values -> ``can.Message`` (the sensor's side:
the simulator's emulated sensor, tests); :class:`HitchAngleReceiver` keeps the newest message
from the sensor (any source that claimed an address, or the one ``orientation.bus_address``
names) as a :class:`HitchAngleMsg`.  The receiver only decodes: whether an angle is fresh, in
range and usable is the orientation's judgement (it knows ``orientation.bus_timeout_s`` and
``max_deg``).  Angles in deg, times in s.
"""

from __future__ import annotations

import enum
import logging
import math
from collections import deque
from dataclasses import dataclass
from typing import Callable

import can

from ecu import dbc as dbcmod
from ecu.dbc import J1939Db, pgn_of
from ecu.errors import ProtocolError
from ecu.isobus.node import Node
from ecu.isobus.states import Range, classify_raw

log = logging.getLogger(__name__)

MESSAGE = "HitchAngle"
ANGLE = "HitchAngle"
STATE = "HitchAngleState"
COUNTER = "HitchAngleCounter"
CHECKSUM = "HitchAngleChecksum"
PGN_HITCH_ANGLE = 65353
NOT_AVAILABLE = "NotAvailable"
ERROR = "Error"
#: messages the receiver keeps (:attr:`HitchAngleReceiver.recent`): 0.64 s at 20 ms, more
#: than the oldest row frame a control step uses (two control periods + 0.1 s)
HISTORY = 32


class AngleState(enum.IntEnum):
    """The sensor's two-bit judgement of its angle (``HitchAngleState``)."""

    FULLY_FUNCTIONAL = 0
    DEGRADED = 1
    ERROR = 2
    NOT_AVAILABLE = 3


def hitch_angle_db() -> J1939Db:
    return dbcmod.load("hitch_angle")


def cycle_time_s(db: J1939Db | None = None) -> float:
    """The message's cycle time (s), the DBC's ``GenMsgCycleTime``: the one home of the
    sensor's period (the simulator's sensor sends at it; ``orientation.bus_timeout_s``
    defaults to 3 of it)."""
    ms = (db or hitch_angle_db()).message(MESSAGE).cycle_time
    if not ms:
        raise ProtocolError(f"{MESSAGE}: the DBC gives no GenMsgCycleTime")
    return ms / 1000.0


def angle_range_deg(db: J1939Db | None = None) -> tuple[float, float]:
    """The valid angle range of the message (deg): raw 0..0xFAFF."""
    sig = (db or hitch_angle_db()).message(MESSAGE).get_signal_by_name(ANGLE)
    return float(sig.minimum), float(sig.maximum)


def angle_signal(angle_deg: float | None, fault: bool = False,
                 db: J1939Db | None = None) -> float | str:
    """The DBC value of the angle: a number (rounded to the 0.002 deg resolution), "Error"
    or "NotAvailable".  None or NaN -> not available; a fault, an infinite or out-of-range
    angle (beyond -64..64.51 deg) -> error."""
    if fault:
        return ERROR
    if angle_deg is None or math.isnan(angle_deg):
        return NOT_AVAILABLE
    lo, hi = angle_range_deg(db)
    if not lo <= angle_deg <= hi:
        return ERROR
    sig = (db or hitch_angle_db()).message(MESSAGE).get_signal_by_name(ANGLE)
    raw = round((angle_deg - sig.offset) / sig.scale)
    return min(hi, max(lo, raw * sig.scale + sig.offset))


def build_hitch_angle(db: J1939Db, angle_deg: float | None, state: AngleState,
                      source: int, counter: int = 0) -> can.Message:
    """A HitchAngle frame from ``source`` with rolling ``counter`` (mod 16) and its checksum.
    The angle as :func:`angle_signal` maps it; a state of error or not available sends the
    angle as error / not available too."""
    state = AngleState(state)
    if state is AngleState.ERROR:
        value: float | str = ERROR
    elif state is AngleState.NOT_AVAILABLE:
        value = NOT_AVAILABLE
    else:
        value = angle_signal(angle_deg, db=db)
        if value == ERROR:
            state = AngleState.ERROR
        elif value == NOT_AVAILABLE:
            state = AngleState.NOT_AVAILABLE
    return dbcmod.encode_checked(db, MESSAGE, {ANGLE: value, STATE: int(state),
                                               COUNTER: counter & 0xF}, CHECKSUM, source)


@dataclass(frozen=True)
class HitchAngleMsg:
    """One received HitchAngle.

    ``angle_deg``: None unless the raw angle is in the valid range and the state is fully
    functional or degraded; ``state``: the sensor's state, ERROR / NOT_AVAILABLE also when the
    raw angle says so; ``reason``: why there is no angle ('' when there is one); ``source``:
    the sender's address; ``t_s``: when it was received (s, the runtime's clock).
    """

    angle_deg: float | None
    state: AngleState
    reason: str
    source: int
    t_s: float

    @property
    def degraded(self) -> bool:
        """The sensor says its angle is less accurate (still usable)."""
        return self.state is AngleState.DEGRADED


class HitchAngleReceiver:
    """The newest HitchAngle from the sensor (see the module docstring).

    :param address: accept only this source address (``orientation.bus_address``); None = any
        source that claimed an address on the bus (the node's address table), the newest frame
        wins.
    :param known_source: ``sa -> bool``; :meth:`attach` sets the node's ``is_known_source``.

    ``latest`` is the newest message (None before the first), ``recent`` the last
    :data:`HISTORY` messages, oldest first; ``received`` counts accepted
    frames, ``rejected`` the dropped ones by reason (unknown source, other address, wrong
    length, bad checksum, a repeated rolling counter: a sender stuck on one frame, whose angle
    then goes stale rather than frozen).  Never raises on a received frame.
    """

    def __init__(self, db: J1939Db | None = None, address: int | None = None,
                 known_source: Callable[[int], bool] | None = None) -> None:
        self.db = db if db is not None else hitch_angle_db()
        self.address = address
        self.known_source = known_source
        self.latest: HitchAngleMsg | None = None
        #: the last HISTORY messages, oldest first (the orientation takes the angle at the
        #: row frames' capture time from them)
        self.recent: deque[HitchAngleMsg] = deque(maxlen=HISTORY)
        self.received = 0
        self.rejected: dict[str, int] = {}
        self._counters: dict[int, int] = {}     # the last rolling counter of each sender
        self._bits = self.db.message(MESSAGE).get_signal_by_name(ANGLE).length

    def attach(self, node: Node) -> None:
        """Receive through ``node``; accept only sources that claimed an address on it."""
        if self.known_source is None:
            self.known_source = node.is_known_source
        node.subscribe(PGN_HITCH_ANGLE, self.on_frame)

    def _reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def on_frame(self, frame: can.Message, now: float) -> None:
        """Handle one frame; anything malformed or from elsewhere is counted and ignored."""
        if not frame.is_extended_id or pgn_of(frame.arbitration_id) != PGN_HITCH_ANGLE:
            return
        sa = frame.arbitration_id & 0xFF
        if self.address is not None and sa != self.address:
            self._reject("other address")
            return
        if sa >= 254 or (self.known_source is not None and not self.known_source(sa)):
            self._reject("unknown source")
            return
        try:
            dec = dbcmod.decode_checked(self.db, frame, MESSAGE, CHECKSUM)
            raw = dbcmod.raw_value(self.db, MESSAGE, ANGLE, frame)
        except ProtocolError as e:
            self._reject("bad checksum" if "checksum" in str(e) else "wrong length")
            return
        if dec is None:
            return
        counter = int(dec.signals[COUNTER])
        if self._counters.get(sa) == counter:
            self._reject("repeated counter")      # a sender stuck on one frame: no news
            return
        self._counters[sa] = counter
        self.received += 1
        self.latest = self._message(dec.signals, int(raw), sa, now)
        self.recent.append(self.latest)

    def _message(self, signals: dict, raw: int, sa: int, now: float) -> HitchAngleMsg:
        state = AngleState(int(signals[STATE]) & 3)
        rng = classify_raw(raw, self._bits)
        if state is AngleState.ERROR or rng is Range.ERROR:
            return HitchAngleMsg(None, AngleState.ERROR, "hitch angle sensor error", sa, now)
        if state is AngleState.NOT_AVAILABLE or rng is Range.NOT_AVAILABLE:
            return HitchAngleMsg(None, AngleState.NOT_AVAILABLE, "hitch angle not available",
                                 sa, now)
        if rng is Range.RESERVED:
            return HitchAngleMsg(None, AngleState.ERROR, f"hitch angle raw 0x{raw:04X} in "
                                 "the reserved range", sa, now)
        return HitchAngleMsg(float(signals[ANGLE]), state, "", sa, now)

    def stats(self) -> dict:
        return {"received": self.received, "rejected": dict(self.rejected),
                "source": None if self.latest is None else self.latest.source}
