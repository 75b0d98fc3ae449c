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

Time is an argument everywhere (seconds, any monotonic origin).  The transports are passed in:
:func:`make_hitch_output` takes an open bus / serial opener / isobus node.
"""

from __future__ import annotations

import abc
import logging
from dataclasses import dataclass, field
from typing import Any, Callable

from ecu.control import pwm
from ecu.control.config import HitchConfig
from ecu.control.serial_link import SerialLink, url_opener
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


STATUS_PERIOD_S = 5.0   # PWM board: $STA (duty, watchdog timeouts, bad lines) this often


class PwmSerialOutput(HitchOutput):
    """Analog controllers (Sukup Auto-Guide) through the AVR firmware on a serial link."""

    kind = "pwm"

    def __init__(self, cfg: HitchConfig, link: SerialLink) -> None:
        super().__init__(cfg)
        self.link = link
        self._pinged_connect = 0           # the connection we asked for the version on
        self._status_at: float | None = None

    def _send_command(self, u: float, now: float) -> OutputCommand:
        m = pwm.map_output(u, self.cfg.pwm)
        sent = self.link.send_duty(m.duty, now)
        return OutputCommand(now, u, False, "", m.volts, m.duty, None, sent)

    def _send_neutral(self, now: float, reason: str) -> OutputCommand:
        sent = self.link.send_neutral(now)
        duty = self.link.neutral_duty
        return OutputCommand(now, None, True, reason, pwm.volts_for_duty(duty, self.cfg.pwm),
                             duty, None, sent)

    def _service(self, now: float) -> None:
        """Tick the link; on each new connection ask the board its version ($PNG), then its
        duty and counters ($STA) every STATUS_PERIOD_S (for the status page and logs)."""
        link = self.link
        link.tick(now)
        if not link.up:
            return
        if self._pinged_connect != link.counters.connects:
            self._pinged_connect = link.counters.connects
            link.ping(now)
        if self._status_at is None or now - self._status_at >= STATUS_PERIOD_S:
            self._status_at = now
            link.request_status(now)

    def _transport_health(self, now: float) -> Health:
        return self.link.health(now)

    def _close(self) -> None:
        self.link.close()


def serial_neutral_duty(cfg: HitchConfig) -> int:
    """Firmware neutral duty: ``serial.neutral_duty`` or the duty of ``pwm.centre_voltage``."""
    if cfg.serial.neutral_duty >= 0:
        return cfg.serial.neutral_duty
    return pwm.neutral_duty(cfg.pwm)


def make_hitch_output(cfg: HitchConfig, bus: Any = None, port: Any = None,
                      node: Any = None,
                      controller_address: Callable[[], int | None] | None = None) -> HitchOutput:
    """Build the output chosen by ``cfg.output``; the transport is passed in.

    * ``pwm``: ``port`` is a pyserial URL string, an opener ``() -> serial port``, or None
      (``cfg.serial.port``).  Opening happens in ``tick()``, never here.
    * ``j1939``: ``node`` is our claimed :class:`ecu.isobus.node.Node` (frames go out through it
      and it must hand received frames to the output: the factory subscribes); the controller's
      address comes from ``controller_address()`` or the node's address-claim table.
    * ``canopen``: ``bus`` is an open ``can.BusABC``; a ``canopen.Network`` is made on it.
    """
    if cfg.output == "pwm":
        if port is None or isinstance(port, str):
            opener = url_opener(port or cfg.serial.port, cfg.serial.baudrate)
        elif callable(port):
            opener = port
        else:
            obj = port
            opener = lambda: obj  # noqa: E731  (an already open port object)
        return PwmSerialOutput(cfg, SerialLink(cfg.serial, serial_neutral_duty(cfg), opener))
    if cfg.output == "j1939":
        from ecu.control.j1939_hitch import J1939HitchOutput

        if node is None:
            raise ConfigError("hitch.output: j1939 needs an isobus node (node=...)")
        return J1939HitchOutput(cfg, node, controller_address=controller_address)
    if cfg.output == "canopen":
        from ecu.control.canopen_valve import CanopenValveOutput

        if bus is None:
            raise ConfigError("hitch.output: canopen needs a CAN bus (bus=...)")
        return CanopenValveOutput(cfg, bus)
    raise ConfigError(f"hitch.output: expected one of pwm, j1939, canopen, got {cfg.output!r}")
