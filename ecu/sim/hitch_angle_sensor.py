"""Emulated hitch angle sensor of a pivot hitch (the sender of ``dbc/hitch_angle.dbc``).

It claims an address with its own NAME through :class:`ecu.isobus.node.Node` and, once
claimed, broadcasts ``HitchAngle`` every cycle of the DBC (20 ms): the true hitch angle
``angle_deg()`` (the simulator passes the pivot cylinders' angle, which is the implement's
yaw) plus the sensor's zero error ``offset_deg`` and white noise of ``noise_deg`` (1 sigma),
quantised to the message's 0.002 deg by the encoding.  Faults: :attr:`stopped` (the sensor
sends nothing, e.g. its connector is off or its firmware hangs; its node still answers
network management) and :attr:`error` (it sends the angle and its state as error).

Time is an argument (``node.tick(now)`` ticks it).  Use::

    emu = HitchAngleSensorEmu.on_bus(runner.send, lambda: angle, rng=random.Random(3))
    runner.add(emu.node)
    emu.node.start(now)
"""

from __future__ import annotations

import random
from typing import Any, Callable

import can

from ecu.isobus.hitch_angle import AngleState, build_hitch_angle, cycle_time_s, hitch_angle_db
from ecu.isobus.name import Name
from ecu.isobus.node import Node, PeriodicSender

#: no ISO 11783 function code we know of names a hitch angle sensor: the first of the device
#: class specific codes (128) of device class 17, sensor systems, as a placeholder (not 130,
#: rear hitch control, which the J1939 hitch output looks for)
SENSOR_FUNCTION = 128
SENSOR_DEVICE_CLASS = 17
PREFERRED_ADDRESS = 0x91


def hitch_angle_sensor_name(identity: int = 0x4A49) -> Name:
    """A self-configurable NAME of the hitch angle sensor (industry group 2)."""
    return Name(identity_number=identity, manufacturer_code=1407, function=SENSOR_FUNCTION,
                device_class=SENSOR_DEVICE_CLASS, industry_group=2, self_configurable=True)


class HitchAngleSensorEmu(PeriodicSender):
    """The sensor (see the module docstring); ``sent`` counts the frames it broadcast.

    :param angle_deg: the true hitch angle (deg, the orientation convention) now.
    :param noise_deg: white noise per message, 1 sigma (deg).
    :param offset_deg: zero error (deg), added to every reading.
    :param period_s: broadcast period (default the DBC's cycle time).
    """

    def __init__(self, node: Node, angle_deg: Callable[[], float],
                 rng: random.Random | None = None, noise_deg: float = 0.0,
                 offset_deg: float = 0.0, period_s: float | None = None) -> None:
        self.db = hitch_angle_db()
        super().__init__(node, period_s if period_s is not None else cycle_time_s(self.db))
        self.angle_deg = angle_deg
        self.rng = rng or random.Random()
        self.noise_deg = float(noise_deg)
        self.offset_deg = float(offset_deg)
        self.stopped = False
        self.error = False
        self.last_deg: float | None = None   # the last reading sent (None: error / nothing)
        self.counter = 0                     # the rolling counter of the last frame sent
        node.add_app(self)

    @classmethod
    def on_bus(cls, send: Callable[[can.Message, float], Any], angle_deg: Callable[[], float],
               rng: random.Random | None = None, preferred_address: int = PREFERRED_ADDRESS,
               name: Name | None = None, **kw: Any) -> "HitchAngleSensorEmu":
        """A sensor with its own Node sending through ``send`` (e.g. ``BusRunner.send``)."""
        node = Node(name or hitch_angle_sensor_name(), preferred_address, send, rng=rng,
                    heartbeat=False, label="angle-sensor")
        return cls(node, angle_deg, rng=rng, **kw)

    def reading_deg(self) -> float:
        """What the sensor measures now: the truth + zero error + noise (deg)."""
        noise = self.rng.gauss(0.0, self.noise_deg) if self.noise_deg > 0 else 0.0
        return float(self.angle_deg()) + self.offset_deg + noise

    def frame(self, now: float) -> can.Message | None:
        """The HitchAngle frame of this cycle (None while stopped or without an address)."""
        addr = self.node.address
        if self.stopped or addr is None:
            return None
        self.counter = (self.counter + 1) & 0xF
        if self.error:
            self.last_deg = None
            return build_hitch_angle(self.db, None, AngleState.ERROR, addr, self.counter)
        self.last_deg = self.reading_deg()
        return build_hitch_angle(self.db, self.last_deg, AngleState.FULLY_FUNCTIONAL, addr,
                                 self.counter)
