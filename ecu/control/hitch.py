"""The common hitch output interface and its factory.

Every output (PWM over serial, J1939 hitch controller, CANopen valve) is a :class:`HitchOutput`:

* ``command(u, now)`` -- apply a controller output u (PID units) now;
* ``neutral(now, reason)`` -- go to the neutral state (hitch holds / valve closed) now;
* ``tick(now)`` -- service the transport; the **watchdog** lives here: when ``command()`` has not
  been called for ``hitch.command_timeout_s`` the output goes neutral by itself, and while
  neutral it keeps sending its neutral command at the control rate;
* ``health`` -- :class:`~ecu.health.Health` of the output path (as of the last tick);
* ``last_command`` -- what went out last (:class:`OutputCommand`: volts/duty or %);
* ``close()`` -- send neutral once more and release the transport (the caller owns buses).

Each output states its ``unit`` (of what it sends: V or %), whether it ``needs_address`` (a
claimed ISOBUS address before it may command) and whether it is ``on_bus`` (its commands go
over the CAN bus, so a bus-off is its transport down), so the runtime never branches on names.
Outputs are listed by name in :data:`OUTPUTS` and imported when chosen; this module imports
none of them.  Time is an argument everywhere (seconds, any monotonic origin).  The transports
are passed in: :func:`make_hitch_output` takes an open bus / serial opener / isobus node.
"""

from __future__ import annotations

import abc
import importlib
import logging
from dataclasses import dataclass, field
from typing import Any, Callable

from ecu.control.config import HitchConfig
from ecu.errors import ConfigError
from ecu.health import Health, worst

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OutputCommand:
    """The last thing an output sent. Units: V, duty 0..255, % of full command."""

    time: float
    u: float | None  # None for neutral
    neutral: bool
    reason: str = ""
    volts: float | None = None
    duty: int | None = None
    percent: float | None = None
    sent: bool = True  # False when the transport was down


@dataclass
class OutputCounters:
    commands: int = 0
    neutrals: int = 0
    watchdog_trips: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class HitchOutput(abc.ABC):
    """Base class: the watchdog and the neutral state; subclasses implement the transport."""

    kind = "abstract"
    #: unit of the command as sent ("V" for the analog path, "%" for the digital ones)
    unit = "%"
    #: True when the output commands over ISOBUS and needs our claimed address first
    needs_address = False
    #: True when the output's commands go over the CAN bus (a bus-off is its transport down)
    on_bus = False
    #: True when the output reads its bus in a thread of its own (a notifier): it needs a bus
    #: object of its own on the channel, or it and the ISOBUS runner would split the frames
    own_bus = False

    def __init__(self, cfg: HitchConfig) -> None:
        self.cfg = cfg
        self.period_s = 1.0 / cfg.pid.rate_hz
        self.timeout_s = cfg.command_timeout_s
        self.last_command: OutputCommand | None = None
        self.counters = OutputCounters()
        self.in_neutral = True
        self.neutral_reason = "not commanded yet"
        self._last_command_at: float | None = None
        self._last_neutral_sent: float | None = None
        self._now = 0.0

    # -- the interface ----------------------------------------------------------------------
    def command(self, u: float, now: float) -> OutputCommand:
        """Apply controller output ``u`` (PID units) now."""
        self._now = now
        self._last_command_at = now
        if self.in_neutral:
            log.info("%s output: active", self.kind)
        self.in_neutral = False
        self.neutral_reason = ""
        self.counters.commands += 1
        self.last_command = self._send_command(u, now)
        return self.last_command

    def neutral(self, now: float, reason: str) -> OutputCommand:
        """Go to neutral now (and stay there until the next ``command``)."""
        self._now = now
        if not self.in_neutral or reason != self.neutral_reason:
            routine = reason in ("start", "shutdown", "closing")
            log.log(logging.INFO if routine else logging.WARNING, "%s output: neutral (%s)",
                    self.kind, reason)
        self.in_neutral = True
        self.neutral_reason = reason
        self.counters.neutrals += 1
        self._last_neutral_sent = now
        self.last_command = self._send_neutral(now, reason)
        return self.last_command

    def tick(self, now: float) -> None:
        """Service the transport and run the watchdog. Call at least at the control rate."""
        self._now = now
        self._service(now)
        if not self.in_neutral:
            assert self._last_command_at is not None
            if now - self._last_command_at > self.timeout_s:
                self.counters.watchdog_trips += 1
                self.neutral(now, f"no command for {now - self._last_command_at:.3f} s "
                                  f"(timeout {self.timeout_s:g} s)")
        elif self._last_neutral_sent is None or now - self._last_neutral_sent >= self.period_s - 1e-9:
            self._last_neutral_sent = now
            self.last_command = self._send_neutral(now, self.neutral_reason)

    @property
    def health(self) -> Health:
        """Health as of the last call (transport health, and DEGRADED while neutral by watchdog)."""
        h = self._transport_health(self._now)
        if self.in_neutral and self.neutral_reason.startswith("no command"):
            h = worst(h, Health.degraded(f"hitch neutral: {self.neutral_reason}"))
        return h

    def close(self) -> None:
        """Send neutral once more and release what this output opened."""
        try:
            self.neutral(self._now, "closing")
        finally:
            self._close()

    # -- for subclasses ---------------------------------------------------------------------
    @classmethod
    @abc.abstractmethod
    def build(cls, cfg: HitchConfig, *, bus: Any = None, port: Any = None, node: Any = None,
              controller_address: Callable[[], int | None] | None = None,
              transport: Any = None) -> "HitchOutput":
        """Construct this output from the config and the transports (takes what it needs;
        ``transport``, when given, is this output's own: the serial port of ``pwm``, the bus
        object of ``canopen``)."""

    @abc.abstractmethod
    def _send_command(self, u: float, now: float) -> OutputCommand: ...

    @abc.abstractmethod
    def _send_neutral(self, now: float, reason: str) -> OutputCommand: ...

    @abc.abstractmethod
    def _service(self, now: float) -> None: ...

    @abc.abstractmethod
    def _transport_health(self, now: float) -> Health: ...

    def _close(self) -> None:
        pass

    #: digital outputs: % of full command per unit of PID output (from their config key)
    percent_per_unit: float = 0.0

    def percent_for(self, u: float) -> float:
        """Digital outputs: u (PID units) -> % (``u * percent_per_unit``), clamped to +-100."""
        return max(-100.0, min(100.0, u * self.percent_per_unit))


#: hitch outputs by name (``hitch.output``) -> "module:class", imported when chosen (as
#: python-can lists its interfaces): the base module never imports a transport.
OUTPUTS: dict[str, str] = {
    "pwm": "ecu.control.pwm_output:PwmSerialOutput",
    "j1939": "ecu.control.j1939_hitch:J1939HitchOutput",
    "canopen": "ecu.control.canopen_valve:CanopenValveOutput",
}


def output_class(name: str) -> type[HitchOutput]:
    """The :class:`HitchOutput` subclass registered as ``name``."""
    try:
        module, _, cls = OUTPUTS[name].partition(":")
    except KeyError:
        raise ConfigError(f"hitch.output: expected one of {', '.join(OUTPUTS)}, "
                          f"got {name!r}") from None
    return getattr(importlib.import_module(module), cls)


def make_hitch_output(cfg: HitchConfig, bus: Any = None, port: Any = None,
                      node: Any = None,
                      controller_address: Callable[[], int | None] | None = None,
                      transport: Any = None) -> HitchOutput:
    """Build the output ``cfg.output`` names (:data:`OUTPUTS`); the transport is passed in
    (each class's :meth:`HitchOutput.build` takes what it needs):

    * ``pwm``: ``port`` is a pyserial URL string, an opener ``() -> serial port``, or None
      (``cfg.serial.port``).  Opening happens in ``tick()``, never here.
    * ``j1939``: ``node`` is our :class:`ecu.isobus.node.Node` (frames go out through it and it
      hands received frames to the output); the controller's address comes from
      ``controller_address()`` or the node's address-claim table.
    * ``canopen``: ``bus`` is an open ``can.BusABC``; a ``canopen.Network`` is made on it.

    ``transport`` is the output's own transport when it has one (the serial port for ``pwm``,
    a bus object of its own for ``canopen``); it takes precedence over ``port`` / ``bus``.
    """
    return output_class(cfg.output).build(cfg, bus=bus, port=port, node=node,
                                          controller_address=controller_address,
                                          transport=transport)
