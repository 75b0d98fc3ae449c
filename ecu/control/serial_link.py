"""Host side of the USB serial link to the hitch PWM firmware (``firmware/PROTOCOL.md``).

Design: nothing here blocks the control loop.

* The port is opened with ``timeout=0`` (reads never wait) and a 5 ms write timeout; :meth:`SerialLink.tick` reads
  whatever bytes arrived and matches each reply line to the oldest outstanding request.
* Every reply is checked: ``$PWM,d`` wants ``$ACK,d``, ``$NEU`` wants ``$ACK,<neutral>``,
  ``$CFG`` wants ``$ACK,CFG``, ``$PNG`` wants ``$PON,..``, ``$STA`` wants ``$STA,..``.  A
  ``$NAK``, a wrong or corrupt reply, or a reply that does not come within ``reply_timeout_s``
  is counted; ``max_missed_replies`` consecutive missing replies, or any I/O error (a pulled
  cable), closes the port.
* While the port is closed, :meth:`tick` tries to open it again, at most once every
  ``reconnect_s``.  After opening it sends ``$CFG,<neutral>,<timeout_ms>`` until the board
  answers (an Uno resets on DTR and needs ~2 s; ``connect_grace_s``), then the link is UP and
  duty commands go out.  Commands given while the link is not UP are dropped (counted): the
  firmware's own watchdog holds it at neutral.

Time is an argument (``now``, seconds, any monotonic epoch); the opener is passed in (a real
port, ``loop://``, a pty, or a fake port object).
"""

from __future__ import annotations

import collections
import enum
import logging
from dataclasses import dataclass
from typing import Any, Callable

import serial

from ecu.control import linecodec
from ecu.control.config import SerialConfig
from ecu.errors import LinkError, ProtocolError
from ecu.health import Health
from ecu.ratelog import RepeatLimiter

log = logging.getLogger(__name__)

WRITE_TIMEOUT_S = 0.005  # a line is 1.3 ms at 115200 bit/s; a full OS buffer must not stall us
ECHO_REASON = "our own line came back: the port echoes (loop:// or a loopback), not a firmware"
RECENT_ERROR_S = 1.0  # a NAK or bad reply keeps the link DEGRADED for this long


class LinkState(enum.Enum):
    DOWN = "down"
    CONNECTING = "connecting"
    UP = "up"


@dataclass
class LinkCounters:
    """Counts since start (never reset by reconnects)."""

    sent: int = 0
    acked: int = 0
    naks: int = 0
    bad_replies: int = 0
    missed_replies: int = 0
    unexpected_replies: int = 0
    dropped_commands: int = 0
    io_errors: int = 0
    connects: int = 0
    connect_failures: int = 0
    echoes: int = 0           # our own line came back (loop:// or a loopback, not a firmware)

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class FirmwareStatus:
    """The answer to ``$STA``: current duty, watchdog timeouts, bad lines (since power-on)."""

    duty: int
    timeouts: int
    bad_lines: int


@dataclass(frozen=True)
class FirmwarePong:
    """The answer to ``$PNG``: firmware version and uptime (ms)."""

    version: str
    uptime_ms: int


@dataclass
class _Pending:
    kind: str
    arg: Any
    sent_at: float


Opener = Callable[[], Any]


def url_opener(url: str, baudrate: int = 115200) -> Opener:
    """An opener for any pyserial URL (``/dev/ttyUSB0``, ``loop://``, a pty path)."""

    def open_port() -> Any:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=0,
                                     write_timeout=WRITE_TIMEOUT_S)

    return open_port


class SerialLink:
    """The non-blocking link (see the module docstring)."""

    def __init__(self, cfg: SerialConfig, neutral_duty: int, opener: Opener | None = None) -> None:
        if not 0 <= neutral_duty <= 255:
            raise LinkError(f"neutral_duty: expected 0..255, got {neutral_duty}")
        self.cfg = cfg
        self.neutral_duty = neutral_duty
        self.opener = opener or url_opener(cfg.port, cfg.baudrate)
        self.state = LinkState.DOWN
        self.counters = LinkCounters()
        self.port: Any = None
        self.last_status: FirmwareStatus | None = None
        self.last_pong: FirmwarePong | None = None
        self.last_ack_duty: int | None = None
        self.last_error = "not connected yet"
        self._last_error_at: float | None = None
        self._last_attempt: float | None = None
        self._connected_at = 0.0
        self._last_cfg_sent = 0.0
        self._consecutive_missed = 0
        self._pending: collections.deque[_Pending] = collections.deque()
        self._rx = bytearray()
        self._last_tx = b""
        self._warn = RepeatLimiter(log)      # a garbage line: one warning per kind per 5 s

    # -- public -----------------------------------------------------------------------------
    @property
    def up(self) -> bool:
        return self.state is LinkState.UP

    def health(self, now: float) -> Health:
        """FAILED while down, DEGRADED while connecting or for 1 s after an error, else OK."""
        if self.state is LinkState.DOWN:
            return Health.failed(f"serial link down: {self.last_error}")
        if self.state is LinkState.CONNECTING:
            return Health.degraded("serial link connecting")
        if self._last_error_at is not None and now - self._last_error_at < RECENT_ERROR_S:
            return Health.degraded(f"serial link: {self.last_error}")
        return Health.good()

    def send_duty(self, duty: int, now: float) -> bool:
        """Send ``$PWM,duty``; False (and counted as dropped) when the link is not UP."""
        if not 0 <= duty <= 255:
            raise LinkError(f"duty: expected 0..255, got {duty}")
        return self._send_if_up("PWM", duty, now)

    def send_neutral(self, now: float) -> bool:
        """Send ``$NEU`` (the firmware goes to its neutral duty now)."""
        return self._send_if_up("NEU", None, now)

    def request_status(self, now: float) -> bool:
        """Send ``$STA``; the answer lands in :attr:`last_status`."""
        return self._send_if_up("STA", None, now)

    def ping(self, now: float) -> bool:
        """Send ``$PNG``; the answer lands in :attr:`last_pong`."""
        return self._send_if_up("PNG", None, now)

    def tick(self, now: float) -> None:
        """Read replies, check reply timeouts, (re)connect. Call at least at the control rate."""
        self._warn.flush(now)
        if self.state is LinkState.DOWN:
            if self._last_attempt is None or now - self._last_attempt >= self.cfg.reconnect_s:
                self._connect(now)
            return
        self._read(now)
        if self.state is LinkState.DOWN:
            return
        self._expire(now)
        if self.state is LinkState.CONNECTING:
            if now - self._connected_at > self.cfg.connect_grace_s + self.cfg.reply_timeout_s:
                self._fail(now, "no answer to $CFG after connecting")
            elif not self._pending and now - self._last_cfg_sent >= self.cfg.reply_timeout_s:
                self._send_cfg(now)

    def close(self) -> None:
        """Close the port (a final ``$NEU`` is the caller's business)."""
        self._close_port()
        self.state = LinkState.DOWN
        self.last_error = "closed"

    # -- internals --------------------------------------------------------------------------
    def _note_error(self, now: float, msg: str, kind: str | None = None) -> None:
        """Record ``msg`` as the last error; warn (rate-limited per ``kind``, default the
        message itself)."""
        self.last_error = msg
        self._last_error_at = now
        self._warn.warn(now, kind or msg, f"serial link: {msg}")

    def _close_port(self) -> None:
        port, self.port = self.port, None
        self._pending.clear()
        self._rx.clear()
        if port is not None:
            try:
                port.close()
            except Exception:  # closing a dead port may fail; it is gone either way
                pass

    def _fail(self, now: float, msg: str) -> None:
        self._note_error(now, msg)
        self._close_port()
        self.state = LinkState.DOWN

    def _connect(self, now: float) -> None:
        self._last_attempt = now
        try:
            self.port = self.opener()
        except (serial.SerialException, OSError, ValueError) as e:
            self.counters.connect_failures += 1
            self.last_error = f"cannot open {self.cfg.port}: {e}"
            log.info("serial link: %s", self.last_error)
            return
        self.counters.connects += 1
        self.state = LinkState.CONNECTING
        self._connected_at = now
        self._consecutive_missed = 0
        try:
            self.port.reset_input_buffer()
        except (serial.SerialException, OSError, AttributeError):
            pass
        log.info("serial link: port open, configuring")
        self._send_cfg(now)

    def _send_cfg(self, now: float) -> None:
        self._last_cfg_sent = now
        self._write("CFG", (self.neutral_duty, self.cfg.firmware_timeout_ms), now)

    def _send_if_up(self, kind: str, arg: Any, now: float) -> bool:
        if self.state is not LinkState.UP:
            self.counters.dropped_commands += 1
            return False
        args = () if arg is None else (arg,)
        return self._write(kind, args, now, arg)

    def _write(self, kind: str, fields: tuple, now: float, arg: Any = None) -> bool:
        data = linecodec.encode(kind, *fields)
        try:
            n = self.port.write(data)
        except (serial.SerialException, OSError) as e:
            self.counters.io_errors += 1
            self._fail(now, f"write failed: {e}")
            return False
        if n is not None and n != len(data):
            self.counters.io_errors += 1
            self._fail(now, f"write: only {n} of {len(data)} bytes went out")
            return False
        self.counters.sent += 1
        self._last_tx = data.rstrip(b"\r\n")
        self._pending.append(_Pending(kind, arg, now))
        return True

    def _read(self, now: float) -> None:
        try:
            waiting = self.port.in_waiting
            data = self.port.read(waiting) if waiting else b""
        except (serial.SerialException, OSError) as e:
            self.counters.io_errors += 1
            self._fail(now, f"read failed: {e}")
            return
        if not data:
            return
        self._rx += data
        while True:
            i = self._rx.find(b"\n")
            if i < 0:
                if len(self._rx) > 4 * linecodec.LINE_MAX:  # garbage without line ends
                    self.counters.bad_replies += 1
                    self._note_error(now, "reply too long without a line end")
                    self._rx.clear()
                break
            raw = bytes(self._rx[:i]).strip(b"\r")
            del self._rx[:i + 1]
            if raw:
                self._on_line(raw, now)
            if self.state is LinkState.DOWN:
                return

    def _expire(self, now: float) -> None:
        while self._pending and now - self._pending[0].sent_at > self.cfg.reply_timeout_s:
            p = self._pending.popleft()
            if self.state is LinkState.CONNECTING:
                continue  # the board may still be booting: $CFG is simply sent again
            self.counters.missed_replies += 1
            self._consecutive_missed += 1
            self._note_error(now, f"no reply to ${p.kind}", "no reply")
            if self._consecutive_missed >= self.cfg.max_missed_replies:
                self._fail(now, f"{self._consecutive_missed} replies missing")
                return

    def _on_line(self, raw: bytes, now: float) -> None:
        if not self._pending:
            self.counters.unexpected_replies += 1
            self._note_error(now, f"unexpected reply {raw!r}", "unexpected reply")
            return
        p = self._pending.popleft()
        self._consecutive_missed = 0
        try:
            line = linecodec.parse(raw)
            self._check_reply(p, line)
        except ProtocolError as e:
            self.counters.bad_replies += 1
            echo = ""
            if raw == self._last_tx:
                self.counters.echoes += 1
                echo = f" ({ECHO_REASON})"
            self._note_error(now, f"bad reply to ${p.kind}: {e}{echo}", "bad reply")
            return
        except _Nak as e:
            self.counters.naks += 1
            self._note_error(now, f"${p.kind} refused: NAK,{e}", "NAK")
            return
        self.counters.acked += 1
        if p.kind == "CFG" and self.state is LinkState.CONNECTING:
            self.state = LinkState.UP
            self._pending.clear()  # stale $CFG repeats from the boot phase
            log.info("serial link up")

    def _check_reply(self, p: _Pending, line: linecodec.Line) -> None:
        if line.kind == "NAK":
            raise _Nak(",".join(line.fields))
        want = {"PWM": "ACK", "NEU": "ACK", "CFG": "ACK", "PNG": "PON", "STA": "STA"}[p.kind]
        if line.kind != want:
            raise ProtocolError(f"expected ${want}, got ${line.kind}")
        if p.kind == "PWM":
            if line.fields != (str(p.arg),):
                raise ProtocolError(f"expected $ACK,{p.arg}, got {line.fields!r}")
            self.last_ack_duty = p.arg
        elif p.kind == "NEU":
            if line.fields != (str(self.neutral_duty),):
                raise ProtocolError(f"expected $ACK,{self.neutral_duty}, got {line.fields!r}")
            self.last_ack_duty = self.neutral_duty
        elif p.kind == "CFG":
            if line.fields != ("CFG",):
                raise ProtocolError(f"expected $ACK,CFG, got {line.fields!r}")
        elif p.kind == "PNG":
            if len(line.fields) != 2:
                raise ProtocolError(f"expected $PON,<version>,<uptime>, got {line.fields!r}")
            self.last_pong = FirmwarePong(line.fields[0], line.int_field(1, 0, 2**32 - 1))
        else:
            if len(line.fields) != 3:
                raise ProtocolError(f"expected $STA,<duty>,<timeouts>,<bad>, got {line.fields!r}")
            self.last_status = FirmwareStatus(line.int_field(0, 0, 255),
                                              line.int_field(1, 0, 65535),
                                              line.int_field(2, 0, 65535))


class _Nak(Exception):
    pass
