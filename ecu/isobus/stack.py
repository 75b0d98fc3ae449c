"""The ECU's side of the bus in one object, built from :class:`IsobusConfig`.

``IsobusStack`` bundles our :class:`Node` (NAME, address claim, requests, heartbeat), the
:class:`GroundSpeedSender` (65097 and optionally 61474) and the wheel-based / GNSS speed
receivers.  The runtime and the simulator give it a ``send`` callable (``BusRunner.send``),
register it with the runner (``runner.add(stack)``) and call :meth:`update_speed` with every
optical speed estimate.  Time is an argument everywhere.
"""

from __future__ import annotations

import random
from typing import Any, Callable

import can

from ecu.health import Health
from ecu.isobus.config import IsobusConfig
from ecu.isobus.name import Name
from ecu.isobus.node import ClaimState, Node
from ecu.isobus.speed import (GnssSpeedReceiver, GroundSpeedSender, SpeedReading,
                              WheelSpeedReceiver, wheel_slip)
from ecu.isobus.states import Direction


class IsobusStack:
    """Our control function on the bus (see the module docstring)."""

    def __init__(self, cfg: IsobusConfig, send: Callable[[can.Message], Any],
                 rng: random.Random | None = None) -> None:
        self.cfg = cfg
        self.node = Node(Name.from_config(cfg.name), cfg.preferred_address, send, rng,
                         address_range=(cfg.address_min, cfg.address_max),
                         heartbeat=cfg.heartbeat, label="ecu")
        stale = cfg.speed_stale_ms / 1000.0
        self.speed = GroundSpeedSender(self.node, period_s=cfg.speed_period_ms / 1000.0,
                                       stale_s=stale,
                                       machine_selected_speed=cfg.send_machine_selected_speed)
        self.node.add_app(self.speed)
        self.wheel = WheelSpeedReceiver(stale_s=stale)
        self.wheel.attach(self.node)
        self.gnss = GnssSpeedReceiver(stale_s=stale)
        self.gnss.attach(self.node)
        self._started = False

    # bus handler protocol (BusRunner)
    def on_frame(self, frame: can.Message, now: float) -> None:
        self.node.on_frame(frame, now)

    def tick(self, now: float) -> None:
        """Start the address claim on the first tick, then run timers and the speed sender."""
        if not self._started:
            self.start(now)
        self.node.tick(now)

    def start(self, now: float) -> None:
        if not self._started:
            self._started = True
            self.node.start(now)

    def shutdown(self, now: float) -> None:
        """Send the heartbeat's shutdown value and stop transmitting."""
        self.node.shutdown(now)

    # application side
    def update_speed(self, speed_mps: float, direction: Direction = Direction.FORWARD,
                     valid: bool = True, fault: bool = False, now: float = 0.0) -> None:
        """A new optical ground speed estimate (m/s) at ``now`` (see GroundSpeedSender.update)."""
        self.speed.update(speed_mps, direction, valid, fault, now)

    def set_error(self, error: bool) -> None:
        """Heartbeat shows 254 (sender error) while ``error``."""
        self.node.heartbeat_error = error

    def wheel_speed(self, now: float) -> SpeedReading:
        return self.wheel.reading(now)

    def gnss_speed(self, now: float) -> SpeedReading:
        return self.gnss.reading(now)

    def slip(self, ground_mps: float | None, now: float) -> float | None:
        """Wheel slip 1 - ground/wheel against the tractor's wheel-based speed (None if unknown)."""
        return wheel_slip(ground_mps, self.wheel.reading(now))

    @property
    def address(self) -> int | None:
        return self.node.address

    def health(self) -> Health:
        """OK while claimed; degraded while claiming; failed when no address could be claimed."""
        st = self.node.state
        if st is ClaimState.CLAIMED:
            return Health.good()
        if st is ClaimState.CANNOT_CLAIM:
            return Health.failed("address claim lost: no address left (cannot claim)")
        if st is ClaimState.STOPPED:
            return Health.failed("stopped")
        if self.node.stats.claims_lost:
            return Health.degraded(f"address claim lost, re-claiming ({st.value})")
        return Health.degraded(f"address claim in progress ({st.value})")
