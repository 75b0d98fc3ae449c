"""A tractor on the bus: Tractor ECU (TECU) plus its GNSS receiver, for tests, the simulator
and bench trials against a real ECU.

* The TECU claims address 240 with a tractor NAME (industry group 2, device class 0
  "non-specific", function 134 "Tractor ECU", as AgIsoStack++ `can_NAME.hpp` lists it;
  device class 1 "tractor" functions are the hitch/valve controllers), sends wheel-based speed
  and distance (65096) every 100 ms with a realistic, slowly varying wheel slip (5..15 %), its
  heartbeat, asks for everyone's address claim once it has its address, and consumes the
  ground-based speed (65097) of the other nodes, recording ours next to its truth.
* The GNSS receiver (industry group 4, device class 60 navigation, function 145 GNSS; address
  28, self-configurable) sends NMEA 2000 COG & SOG rapid update (129026) every 250 ms with
  Gaussian speed noise (0.05 m/s by default).

Time is an argument: ``on_frame(frame, now)`` and ``tick(now)``; frames go out through the
injected ``send``.  ``truth(now)`` gives the true ground speed in m/s (negative = reverse).
"""

from __future__ import annotations

import collections
import logging
import math
import random
from dataclasses import dataclass
from typing import Any, Callable

import can

from ecu import dbc as dbcmod
from ecu.dbc import J1939Db
from ecu.isobus.name import Name
from ecu.isobus.node import PGN_ADDRESS_CLAIMED, Node, Periodic
from ecu.isobus.speed import (PGN_COG_SOG, PGN_WHEEL_SPEED, SPEED_MAX_MPS, DistanceCounter,
                              GroundSpeedReceiver)
from ecu.isobus.states import (Direction, ImplementStartStop, KeySwitchState,
                               OperatorDirectionReversed)

log = logging.getLogger(__name__)

TECU_ADDRESS = 240
GNSS_ADDRESS = 28


def tractor_name(identity_number: int = 240) -> Name:
    """The Tractor ECU NAME (not self-configurable: the TECU owns 240)."""
    return Name(identity_number=identity_number, manufacturer_code=1407, function=134,
                device_class=0, industry_group=2, self_configurable=False)


def gnss_name(identity_number: int = 28) -> Name:
    """NAME of the tractor's GNSS receiver (NMEA 2000 navigation device)."""
    return Name(identity_number=identity_number, manufacturer_code=1407, function=145,
                device_class=60, industry_group=4, self_configurable=True)


@dataclass(frozen=True)
class SpeedRecord:
    """Our ground-based speed as the tractor received it, next to the truth (m/s)."""

    time_s: float
    truth_mps: float
    ours_mps: float | None  # None = not available / error
    source: int


#: received ground speeds kept in :attr:`Tractor.records`: the last 100 s at the 10 Hz rate
RECENT_RECORDS = 1000


class SpeedStats:
    """Running comparison of received ground speeds with the truth (constant memory)."""

    def __init__(self) -> None:
        self.frames = 0
        self.valid = 0
        self.sum_error = 0.0
        self.sum_sq_error = 0.0
        self.first_s = self.last_s = math.nan
        self.max_period_s = 0.0

    def add(self, rec: SpeedRecord) -> None:
        if self.frames:
            self.max_period_s = max(self.max_period_s, rec.time_s - self.last_s)
        else:
            self.first_s = rec.time_s
        self.last_s = rec.time_s
        self.frames += 1
        if rec.ours_mps is not None:
            e = rec.ours_mps - rec.truth_mps
            self.valid += 1
            self.sum_error += e
            self.sum_sq_error += e * e


class SlipModel:
    """Wheel slip as an Ornstein-Uhlenbeck process around ``mean``, clipped to lo..hi."""

    def __init__(self, rng: random.Random, mean: float = 0.10, lo: float = 0.05,
                 hi: float = 0.15, tau_s: float = 4.0, sigma: float = 0.02) -> None:
        self.rng, self.mean, self.lo, self.hi, self.tau_s, self.sigma = rng, mean, lo, hi, tau_s, sigma
        self.value = mean
        self._t: float | None = None

    def step(self, now: float) -> float:
        if self._t is not None and now > self._t:
            dt = now - self._t
            self.value += -(self.value - self.mean) * dt / self.tau_s \
                + self.sigma * math.sqrt(dt) * self.rng.gauss(0.0, 1.0)
            self.value = min(self.hi, max(self.lo, self.value))
        self._t = now
        return self.value


class Tractor:
    """Tractor ECU + GNSS receiver as one bus handler (see the module docstring).

    :param send: ``send(frame, now)`` transmits one frame (e.g. ``BusRunner.send``).
    :param truth: ``truth(now) -> true ground speed in m/s``.
    :param rng: random source for claim delays, slip and GNSS noise.
    """

    def __init__(self, send: Callable[[can.Message, float], Any], truth: Callable[[float], float],
                 rng: random.Random | None = None, *, db: J1939Db | None = None,
                 tecu_address: int = TECU_ADDRESS, gnss: bool = True,
                 gnss_address: int = GNSS_ADDRESS, gnss_noise_mps: float = 0.05,
                 gnss_period_s: float = 0.25, heading_rad: float = 0.0,
                 slip: SlipModel | None = None, max_records: int | None = None) -> None:
        self.rng = rng if rng is not None else random.Random()
        self.db = db if db is not None else dbcmod.load("isobus")
        self.truth = truth
        self.tecu = Node(tractor_name(), tecu_address, send, self.rng, db=self.db, label="tecu")
        self.gnss: Node | None = None
        if gnss:
            self.gnss = Node(gnss_name(), gnss_address, send, self.rng, db=self.db, label="gnss")
        self.gnss_noise_mps = gnss_noise_mps
        self.heading_rad = heading_rad % (2 * math.pi)
        self.slip = slip if slip is not None else SlipModel(self.rng)
        self.wheel_distance = DistanceCounter()
        self._wheel = Periodic(0.1)
        self._sog = Periodic(gnss_period_s)
        self._sid = 0
        self._last_t: float | None = None
        self._last_wheel_mps = 0.0
        self._started = False
        self._requested = False
        self.ground = GroundSpeedReceiver(known_source=self._known)
        self.tecu.produce(PGN_WHEEL_SPEED, self._wheel_frame)
        self.tecu.subscribe(65097, self._on_ground)
        if self.gnss is not None:
            self.gnss.produce(PGN_COG_SOG, self._sog_frame)
        #: the most recent ``max_records`` received ground speeds (bounded: a tractor runs for
        #: hours); :meth:`summary` is computed over all of them by :class:`SpeedStats`
        self.records: collections.deque[SpeedRecord] = collections.deque(
            maxlen=max_records or RECENT_RECORDS)
        self.stats = SpeedStats()
        self.wheel_mps = 0.0
        self.gnss_mps: float | None = None

    # ------------------------------------------------------------------ bus handler
    def nodes(self) -> list[Node]:
        return [n for n in (self.tecu, self.gnss) if n is not None]

    def _known(self, sa: int) -> bool:
        return self.tecu.is_known_source(sa)

    def on_frame(self, frame: can.Message, now: float) -> None:
        for n in self.nodes():
            n.on_frame(frame, now)

    def tick(self, now: float) -> None:
        if not self._started:
            for n in self.nodes():
                n.start(now)
            self._started = True
        self._integrate(now)
        for n in self.nodes():
            n.tick(now)
        if self.tecu.claimed:
            if not self._requested:
                self._requested = self.tecu.request(PGN_ADDRESS_CLAIMED, now)
            if self._wheel.due(now):
                self.tecu.transmit(self._wheel_frame(now), now)
        else:
            self._wheel.reset()
        if self.gnss is not None and self.gnss.claimed and self._sog.due(now):
            self.gnss.transmit(self._sog_frame(now), now)

    def shutdown(self, now: float) -> None:
        for n in self.nodes():
            n.shutdown(now)

    # ------------------------------------------------------------------ speeds
    def _integrate(self, now: float) -> None:
        v = self.truth(now)
        slip = self.slip.step(now)
        self.wheel_mps = abs(v) / (1.0 - slip) if abs(v) > 0 else 0.0
        if self._last_t is not None and now > self._last_t:
            self.wheel_distance.add(self._last_wheel_mps * (now - self._last_t))
        self._last_t = now
        self._last_wheel_mps = self.wheel_mps

    def _wheel_frame(self, now: float) -> can.Message:
        v = self.truth(now)
        return self.tecu.encode("WheelBasedSpeedAndDistance", {
            "WheelBasedSpeed": round(min(self.wheel_mps, SPEED_MAX_MPS), 3),
            "WheelBasedDistance": self.wheel_distance.metres,
            "MaxTimeOfTractorPower": 0,
            "WheelBasedDirection": int(Direction.REVERSE if v < 0 else Direction.FORWARD),
            "KeySwitchState": int(KeySwitchState.NOT_OFF),
            "ImplementStartStopPermitted": int(ImplementStartStop.START_ENABLE),
            "OperatorDirectionReversed": int(OperatorDirectionReversed.NOT_REVERSED)})

    def _sog_frame(self, now: float) -> can.Message:
        assert self.gnss is not None
        sog = max(0.0, abs(self.truth(now)) + self.rng.gauss(0.0, self.gnss_noise_mps))
        self.gnss_mps = sog
        self._sid = (self._sid + 1) % 253
        return self.gnss.encode("CogSogRapidUpdate", {
            "SequenceId": self._sid, "CogReference": 0,
            "CourseOverGround": round(min(self.heading_rad, 6.2831), 4),
            "SpeedOverGround": round(min(sog, 642.55), 2)})

    def _on_ground(self, frame: can.Message, now: float) -> None:
        before = self.ground.received
        self.ground.on_frame(frame, now)
        if self.ground.received == before:
            return
        reading = self.ground.reading(now)
        truth = abs(self.truth(now))
        rec = SpeedRecord(now, truth, reading.speed_mps, reading.source or 0)
        self.records.append(rec)
        self.stats.add(rec)
        log.debug("tractor: ground speed from 0x%02X: ours %s m/s, truth %.3f m/s",
                  rec.source, "n/a" if rec.ours_mps is None else f"{rec.ours_mps:.3f}", truth)

    # ------------------------------------------------------------------ results
    def summary(self) -> dict:
        """Comparison of the received ground-based speed with the truth (m/s, s), over every
        frame received (not only the recent :attr:`records`)."""
        st = self.stats
        out: dict = {"frames": st.frames, "valid": st.valid,
                     "malformed": self.ground.malformed, "tecu_address": self.tecu.address,
                     "gnss_address": self.gnss.address if self.gnss else None,
                     "ecu_addresses": sorted(a for a in self.tecu.address_table
                                             if a not in (self.tecu.address,
                                                          self.gnss.address if self.gnss else None))}
        if st.valid:
            out["mean_error_mps"] = st.sum_error / st.valid
            out["rmse_mps"] = math.sqrt(st.sum_sq_error / st.valid)
        if st.frames > 1:
            out["mean_period_s"] = (st.last_s - st.first_s) / (st.frames - 1)
            out["max_period_s"] = st.max_period_s
        return out
