"""Emulated J1939 side-shift hitch controller (the other end of ``dbc/hitch.dbc``).

It claims an address with a hitch-controller NAME (function 130 rear hitch control, device
class 1, industry group 2) through :class:`ecu.isobus.node.Node`, acts on ``HitchCommand``
frames addressed to it, moves a simulated actuator, broadcasts ``HitchStatus`` every period,
and goes to neutral (holds, fault CommandTimeout) when no valid command arrives for
``timeout_s``.  Time is an argument (``tick(now)``, ``on_frame(frame, now)``).

The actuator is a cylinder behind a proportional valve (:class:`ecu.sim.actuator.ServoCylinder`,
shared with the CANopen valve): ``position_pct`` (% of half stroke) moves at
``valve_pct / 100 * rate_pct_per_s``.  What sets the valve depends on the mode:

* lateral set-point: the controller's own position loop, like a real digital hitch
  controller: ``valve = clamp(gain_per_s * (target - position) / rate * 100, +-100 %)`` (full
  flow beyond ``rate / gain_per_s`` % of error, proportional inside; the default 40/s with the
  thesis cylinder's 29 %/s saturates beyond 0.73 % = 0.55 deg, about where the analog
  Auto-Guide opens its valve fully), with a deadband against
  hunting: the valve opens when the error exceeds ``deadband_pct`` and closes again when it is
  within ``deadband_pct / 10`` (the hysteresis of the analog Auto-Guide, 0.6 / 0.2 deg);
* valve command: the commanded flow, as it is;
* neutral: valve closed (the hitch holds).

Use::

    emu = HitchControllerEmu.on_bus(runner.send, rng=random.Random(2))
    runner.add(emu.node)          # BusRunner hands frames to the node; node.tick ticks emu
    emu.node.start(now)
"""

from __future__ import annotations

import logging
import random
from typing import Any, Callable

import can

from ecu.control.j1939_hitch import (COMMAND, HitchFault, HitchMode, build_hitch_status,
                                     hitch_db, parse_hitch_command)
from ecu.errors import ProtocolError
from ecu.isobus.name import Name
from ecu.isobus.node import Node
from ecu.sim.actuator import ServoCylinder

log = logging.getLogger(__name__)

HITCH_FUNCTION = 130


def hitch_controller_name(identity: int = 0x4A17) -> Name:
    """A self-configurable NAME of a rear hitch control function (industry group 2)."""
    return Name(identity_number=identity, manufacturer_code=1407, function=HITCH_FUNCTION,
                device_class=1, industry_group=2, self_configurable=True)


class HitchControllerEmu:
    """The controller logic; frames in via :meth:`on_frame`, out via ``node.transmit``.

    ``rate_pct_per_s``: actuator speed at 100 % valve (% of half stroke per s);
    ``gain_per_s``: position loop gain of the lateral mode (1/s: the error decays with time
    constant ``1 / gain_per_s`` once the valve is out of saturation); ``deadband_pct``: the
    lateral mode's valve opens beyond this position error (%) and closes within a tenth of it;
    ``period_s``: status period; ``timeout_s``: command loss -> neutral.
    """

    def __init__(self, node: Node, rate_pct_per_s: float = 40.0, period_s: float = 1 / 16,
                 timeout_s: float = 0.25, gain_per_s: float = 40.0,
                 deadband_pct: float = 0.5) -> None:
        self.node = node
        self.db = hitch_db()
        self.cylinder = ServoCylinder(rate_pct_per_s, gain_per_s, deadband_pct)
        self.period_s = period_s
        self.timeout_s = timeout_s
        self.target_pct = 0.0
        self._valve_cmd_pct = 0.0
        self.mode = HitchMode.NEUTRAL
        self.fault = HitchFault.NONE
        self.commands = 0
        self.bad_commands = 0
        self.timeouts = 0
        self.fail_hardware = False
        self._last_cmd_at: float | None = None
        self._last_counter: int | None = None
        self._last_tick: float | None = None
        self._next_status: float | None = None
        self._counter = 0
        node.subscribe(self.db.pgn(COMMAND), self.on_frame)
        node.add_app(self)

    @classmethod
    def on_bus(cls, send: Callable[[can.Message, float], Any], rng: random.Random | None = None,
               preferred_address: int = 0x90, name: Name | None = None,
               **kw: Any) -> "HitchControllerEmu":
        """A controller with its own Node sending through ``send`` (e.g. ``BusRunner.send``)."""
        node = Node(name or hitch_controller_name(), preferred_address, send, rng=rng,
                    heartbeat=False, label="hitch-emu")
        return cls(node, **kw)

    def on_frame(self, frame: can.Message, now: float) -> None:
        try:
            cmd = parse_hitch_command(self.db, frame)
        except ProtocolError as e:
            self.bad_commands += 1
            log.debug("hitch emu: bad command: %s", e)
            return
        if cmd is None or self.node.address is None or cmd.destination != self.node.address:
            return
        if cmd.counter == self._last_counter or cmd.mode is HitchMode.NOT_AVAILABLE:
            self.bad_commands += 1
            return
        self._last_counter = cmd.counter
        self._last_cmd_at = now
        self.commands += 1
        self.mode = cmd.mode
        self.fault = HitchFault.HARDWARE if self.fail_hardware else HitchFault.NONE
        if cmd.mode is HitchMode.LATERAL_SETPOINT:
            self.target_pct = cmd.setpoint_pct
        elif cmd.mode is HitchMode.VALVE_COMMAND:
            self.valve_pct = cmd.setpoint_pct

    @property
    def position_pct(self) -> float:
        """Actuator position (% of half stroke)."""
        return self.cylinder.position_pct

    @position_pct.setter
    def position_pct(self, value: float) -> None:
        self.cylinder.position_pct = max(-100.0, min(100.0, value))

    @property
    def valve_pct(self) -> float:
        """Valve opening (% of full flow)."""
        return self.cylinder.valve_pct

    @valve_pct.setter
    def valve_pct(self, value: float) -> None:
        """Set the valve command of the valve mode (% of full flow)."""
        self._valve_cmd_pct = value
        self.cylinder.valve_pct = max(-100.0, min(100.0, value))

    def _move(self, dt: float) -> None:
        """Set the valve for the mode and move the actuator for ``dt`` s (held at +-100 %)."""
        if self.mode is HitchMode.LATERAL_SETPOINT:
            self.cylinder.servo(self.target_pct, dt)
        elif self.mode is HitchMode.VALVE_COMMAND:
            self.cylinder.flow(self._valve_cmd_pct, dt)
        else:
            self.cylinder.hold()

    def tick(self, now: float) -> None:
        """Watchdog, movement and the status broadcast."""
        dt = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        if (self.mode is not HitchMode.NEUTRAL and self._last_cmd_at is not None
                and now - self._last_cmd_at > self.timeout_s):
            self.mode = HitchMode.NEUTRAL
            self.fault = HitchFault.COMMAND_TIMEOUT
            self.timeouts += 1
            log.info("hitch emu: command lost -> neutral")
        self._move(dt)
        if not self.node.claimed:
            return
        if self._next_status is None or now + 1e-9 >= self._next_status:
            self._next_status = now + self.period_s
            frame = build_hitch_status(self.db, self.position_pct, self.mode, self.fault,
                                       self.valve_pct, self._counter, self.node.address)
            self._counter = (self._counter + 1) & 0xF
            self.node.transmit(frame, now)
