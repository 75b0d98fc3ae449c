"""Speed messages: ground-based speed out (65097, optional 61474), wheel-based speed (65096)
and NMEA 2000 SOG (129026) in.

Builders are pure functions of values -> ``can.Message`` through ``dbc/isobus.dbc``.  Senders
and receivers take ``now`` (seconds).  Speeds are in m/s, distances in m.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable

import can

from ecu import dbc as dbcmod
from ecu.dbc import J1939Db, pgn_of
from ecu.errors import InputError, ProtocolError
from ecu.isobus.config import IsobusConfig
from ecu.isobus.node import Node, PeriodicSender
from ecu.isobus.states import Direction, LimitStatus, Range, SpeedSource, classify_raw

log = logging.getLogger(__name__)

PGN_GROUND_SPEED = 65097
PGN_WHEEL_SPEED = 65096
PGN_MACHINE_SELECTED_SPEED = 61474
PGN_COG_SOG = 129026

SPEED_MAX_MPS = 64.255            # 0xFAFF x 0.001 m/s
DISTANCE_WRAP_MM = 0xFAFFFFFF + 1  # distance counts 0..0xFAFFFFFF mm, then wraps to 0
DISTANCE_MAX_M = 0xFAFFFFFF / 1000.0
# the defaults of the config keys isobus.speed_period_ms / speed_stale_ms (their one home)
PERIOD_S = IsobusConfig().speed_period_s
STALE_S = IsobusConfig().speed_stale_s

NOT_AVAILABLE = "NotAvailable"
ERROR = "Error"


def speed_signal(speed_mps: float | None, fault: bool = False) -> float | str:
    """The DBC value of a 16-bit 0.001 m/s speed: a number, "Error" or "NotAvailable".

    None or NaN -> not available; a fault, an infinite, negative or over-range
    (> 64.255 m/s) speed -> error.
    """
    if fault:
        return ERROR
    if speed_mps is None or math.isnan(speed_mps):
        return NOT_AVAILABLE
    if not 0.0 <= speed_mps <= SPEED_MAX_MPS:
        return ERROR
    return round(speed_mps, 3)


def build_ground_speed(db: J1939Db, speed_mps: float | None, distance_m: float | None,
                       direction: Direction, source: int, fault: bool = False) -> can.Message:
    """A Ground-based speed and distance frame (PGN 65097) from ``source``.

    ``distance_m`` None -> not available; it must lie in 0..4211081.215 m (wrap it first).
    """
    if distance_m is None or math.isnan(distance_m):
        dist: float | str = NOT_AVAILABLE
    else:
        dist = round(distance_m, 3)
    direction = Direction(direction)
    if fault:
        direction = Direction.ERROR
    return db.encode("GroundBasedSpeedAndDistance", {
        "GroundBasedSpeed": speed_signal(speed_mps, fault), "GroundBasedDistance": dist,
        "GroundBasedDirection": int(direction)}, source=source)


def build_machine_selected_speed(db: J1939Db, speed_mps: float | None, distance_m: float | None,
                                 direction: Direction, source: int, fault: bool = False,
                                 speed_source: SpeedSource = SpeedSource.GROUND_BASED,
                                 limit: LimitStatus = LimitStatus.NOT_LIMITED) -> can.Message:
    """A Machine selected speed frame (PGN 61474); exit/reason code not available."""
    dist: float | str = NOT_AVAILABLE if distance_m is None else round(distance_m, 3)
    return db.encode("MachineSelectedSpeed", {
        "MachineSelectedSpeed": speed_signal(speed_mps, fault), "MachineSelectedDistance": dist,
        "ExitReasonCode": 63,
        "MachineSelectedDirection": int(Direction.ERROR if fault else Direction(direction)),
        "SpeedSource": int(speed_source), "LimitStatus": int(limit)}, source=source)


class DistanceCounter:
    """Accumulated distance in whole mm that wraps to 0 after 0xFAFFFFFF mm (ISO 11783-7)."""

    def __init__(self, start_m: float = 0.0) -> None:
        if not start_m >= 0:
            raise InputError(f"start_m: expected >= 0 m, got {start_m!r}")
        self._mm = round(start_m * 1000.0) % DISTANCE_WRAP_MM  # whole mm
        self._frac_mm = 0.0                                      # remainder below 1 mm

    def add(self, delta_m: float) -> None:
        """Add ``delta_m`` metres (>= 0)."""
        if not delta_m >= 0 or math.isinf(delta_m):
            raise InputError(f"distance delta: expected 0..inf m, got {delta_m!r}")
        total = self._frac_mm + delta_m * 1000.0
        whole = math.floor(total + 1e-9)
        self._frac_mm = max(0.0, total - whole)
        self._mm = (self._mm + whole) % DISTANCE_WRAP_MM

    @property
    def metres(self) -> float:
        """Distance in m at the 1 mm resolution of the message (0..4211081.215)."""
        return self._mm / 1000.0


class GroundSpeedSender(PeriodicSender):
    """Broadcasts our optical ground speed every 100 ms while ``node`` holds an address.

    Call :meth:`update` with every new speed estimate and attach the sender with
    ``node.add_app(sender)`` (the node ticks it) or call :meth:`tick` yourself.  A speed not
    updated for more than ``stale_s`` goes out as not available; a tracker fault as error.
    """

    def __init__(self, node: Node, db: J1939Db | None = None, period_s: float = PERIOD_S,
                 stale_s: float = STALE_S, machine_selected_speed: bool = False) -> None:
        super().__init__(node, period_s)
        self.db = db if db is not None else dbcmod.load("isobus")
        self.stale_s = stale_s
        self.machine_selected_speed = machine_selected_speed
        self.distance = DistanceCounter()
        self._speed: float | None = None
        self._direction = Direction.NOT_AVAILABLE
        self._valid = False
        self._fault = False
        self._t: float | None = None
        node.produce(PGN_GROUND_SPEED, self.frame)
        if machine_selected_speed:
            node.produce(PGN_MACHINE_SELECTED_SPEED, self.mss_frame)

    def update(self, speed_mps: float, direction: Direction = Direction.FORWARD,
               valid: bool = True, fault: bool = False, now: float = 0.0) -> None:
        """A new optical speed estimate at ``now``.

        ``speed_mps`` is a magnitude; a negative value is taken as its magnitude with the
        direction reversed.  Distance integrates the previous valid speed over the time since
        the previous update.
        """
        if self._t is not None and self._valid and not self._fault and self._speed is not None \
                and math.isfinite(self._speed):
            dt = now - self._t
            if 0 < dt <= self.stale_s + 1e-9:
                self.distance.add(min(self._speed, SPEED_MAX_MPS) * dt)
        if valid and speed_mps is not None and not math.isnan(speed_mps) and speed_mps < 0:
            speed_mps = -speed_mps
            direction = Direction.REVERSE if Direction(direction) is Direction.FORWARD \
                else Direction.FORWARD
        self._speed = speed_mps
        self._direction = Direction(direction)
        self._valid = bool(valid)
        self._fault = bool(fault)
        self._t = now

    def current(self, now: float) -> tuple[float | None, Direction, bool]:
        """(speed or None when not available, direction, fault) as it would be sent at ``now``."""
        if self._fault and self._t is not None and now - self._t <= self.stale_s + 1e-9:
            return None, Direction.ERROR, True
        if not self._valid or self._t is None or now - self._t > self.stale_s + 1e-9:
            return None, Direction.NOT_AVAILABLE, False
        return self._speed, self._direction, False

    def frame(self, now: float) -> can.Message | None:
        """The ground-based speed frame for ``now`` (None while we hold no address)."""
        addr = self.node.address
        if addr is None:
            return None
        speed, direction, fault = self.current(now)
        return build_ground_speed(self.db, speed, self.distance.metres, direction, addr, fault)

    def mss_frame(self, now: float) -> can.Message | None:
        addr = self.node.address
        if addr is None:
            return None
        speed, direction, fault = self.current(now)
        return build_machine_selected_speed(self.db, speed, self.distance.metres, direction,
                                            addr, fault)

    def next_due(self) -> float | None:
        """The next broadcast slot (s; None before the first one)."""
        return self._sched.next_s

    def after_slot(self, now: float) -> None:
        if self.machine_selected_speed:
            mss = self.mss_frame(now)
            if mss is not None:
                self.node.transmit(mss, now)


@dataclass(frozen=True)
class SpeedReading:
    """A received speed: ``valid`` is False when missing, not available or stale."""

    speed_mps: float | None
    direction: Direction
    valid: bool
    age_s: float | None
    source: int | None


class _SpeedReceiver:
    message = ""
    speed_signal = ""
    pgn = 0

    def __init__(self, db: J1939Db | None = None, stale_s: float = STALE_S,
                 known_source: Callable[[int], bool] | None = None) -> None:
        self.db = db if db is not None else dbcmod.load("isobus")
        self.stale_s = stale_s
        self.known_source = known_source
        self._speed: float | None = None
        self._direction = Direction.NOT_AVAILABLE
        self._t: float | None = None
        self._source: int | None = None
        self.received = 0
        self.malformed = 0
        self.rejected: dict[str, int] = {}
        self._bits = self.db.message(self.message).get_signal_by_name(self.speed_signal).length

    def attach(self, node: Node) -> None:
        """Receive through ``node`` and accept only sources that claimed an address on it."""
        if self.known_source is None:
            self.known_source = node.is_known_source
        node.subscribe(self.pgn, self.on_frame)

    def _reject(self, why: str) -> None:
        self.malformed += 1
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def on_frame(self, frame: can.Message, now: float) -> None:
        """Handle one frame; anything malformed is counted and ignored (never raises)."""
        if not frame.is_extended_id or pgn_of(frame.arbitration_id) != self.pgn:
            return
        sa = frame.arbitration_id & 0xFF
        if sa >= 254 or (self.known_source is not None and not self.known_source(sa)):
            self._reject("unknown source")
            return
        try:
            dec = self.db.decode(frame)
        except ProtocolError:
            self._reject("wrong length")
            return
        if dec is None:
            return
        raw = dbcmod.raw_value(self.db, self.message, self.speed_signal, frame)
        rng = classify_raw(int(raw), self._bits)
        if rng in (Range.ERROR, Range.RESERVED):
            self._reject("error value")
            return
        self.received += 1
        self._t = now
        self._source = sa
        if rng is Range.NOT_AVAILABLE:
            self._speed = None
        else:
            self._speed = float(dec.signals[self.speed_signal])
        self._direction = self._direction_of(dec.signals)

    def _direction_of(self, signals: dict) -> Direction:
        return Direction.NOT_AVAILABLE

    def reading(self, now: float) -> SpeedReading:
        """The latest speed as of ``now`` (invalid when older than ``stale_s``)."""
        if self._t is None:
            return SpeedReading(None, Direction.NOT_AVAILABLE, False, None, None)
        age = now - self._t
        valid = self._speed is not None and age <= self.stale_s + 1e-9
        return SpeedReading(self._speed if valid else None, self._direction, valid, age,
                            self._source)


class WheelSpeedReceiver(_SpeedReceiver):
    """The tractor's wheel-based speed (PGN 65096)."""

    message = "WheelBasedSpeedAndDistance"
    speed_signal = "WheelBasedSpeed"
    pgn = PGN_WHEEL_SPEED

    def _direction_of(self, signals: dict) -> Direction:
        return Direction(int(signals["WheelBasedDirection"]))


class GnssSpeedReceiver(_SpeedReceiver):
    """NMEA 2000 speed over ground (PGN 129026), direction not available."""

    message = "CogSogRapidUpdate"
    speed_signal = "SpeedOverGround"
    pgn = PGN_COG_SOG


class GroundSpeedReceiver(_SpeedReceiver):
    """Someone's ground-based speed (PGN 65097): used by the tractor emulator and tools."""

    message = "GroundBasedSpeedAndDistance"
    speed_signal = "GroundBasedSpeed"
    pgn = PGN_GROUND_SPEED

    def _direction_of(self, signals: dict) -> Direction:
        return Direction(int(signals["GroundBasedDirection"]))


MIN_SLIP_SPEED_MPS = 0.1


def wheel_slip(ground: SpeedReading | float | None, wheel: SpeedReading | float | None) -> float | None:
    """Wheel slip = 1 - ground / wheel, or None when either is invalid or wheel < 0.1 m/s."""
    def val(x: SpeedReading | float | None) -> float | None:
        if isinstance(x, SpeedReading):
            return x.speed_mps if x.valid else None
        return None if x is None or math.isnan(x) else float(x)

    g, w = val(ground), val(wheel)
    if g is None or w is None or w < MIN_SLIP_SPEED_MPS:
        return None
    return 1.0 - g / w
