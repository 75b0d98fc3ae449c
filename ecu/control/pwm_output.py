"""PWM over serial: analog hitch controllers (Sukup Auto-Guide) through the AVR firmware.

The controller output u becomes a guidance voltage (:mod:`ecu.control.pwm`), sent as a duty
over the serial link (:mod:`ecu.control.serial_link`, ``firmware/PROTOCOL.md``).
"""

from __future__ import annotations

from typing import Any

from ecu.control import pwm
from ecu.control.config import HitchConfig
from ecu.control.hitch import HitchOutput, OutputCommand
from ecu.control.serial_link import SerialLink, url_opener
from ecu.health import Health


STATUS_PERIOD_S = 5.0   # PWM board: $STA (duty, watchdog timeouts, bad lines) this often


class PwmSerialOutput(HitchOutput):
    """Analog controllers (Sukup Auto-Guide) through the AVR firmware on a serial link."""

    kind = "pwm"
    unit = "V"

    @classmethod
    def build(cls, cfg: HitchConfig, *, port: Any = None, transport: Any = None,
              **_: Any) -> "PwmSerialOutput":
        """``port`` (or ``transport``): a pyserial URL, an opener ``() -> serial port``, an
        open port object or None (``hitch.serial.port``).  Opening happens in ``tick()``."""
        port = transport if transport is not None else port
        if port is None or isinstance(port, str):
            opener = url_opener(port or cfg.serial.port, cfg.serial.baudrate)
        elif callable(port):
            opener = port
        else:
            obj = port
            opener = lambda: obj  # noqa: E731  (an already open port object)
        return cls(cfg, SerialLink(cfg.serial, serial_neutral_duty(cfg), opener))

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
