"""A byte-exact Python emulator of the hitch PWM firmware (``firmware/src/fw.c``).

:class:`FirmwareEmu` is the device logic: bytes in, reply bytes out, with the time passed in
(seconds of a fake or real clock; the firmware counts whole milliseconds).  It follows
``firmware/PROTOCOL.md`` and is tested against the same golden lines as the C firmware
(``firmware/protocol-golden.txt``).

Two transports around it:

* :class:`FakeSerialPort` -- an in-process object with the pyserial calls the host link uses
  (``write``, ``read``, ``in_waiting``, ``close``), driven by a clock callable; ``unplug()``
  makes every call fail as a pulled USB cable does.
* :class:`PtyFirmware` -- a pseudo terminal served by a thread, reachable by a stable symlink
  path (like ``/dev/serial/by-id/...``); ``unplug()`` closes the pty, ``replug()`` makes a new
  one behind the same path.  For tests of the real pyserial code path.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
import tty
from pathlib import Path
from typing import Callable

from ecu.control import linecodec
from ecu.sim.serial_port import EmulatedSerialPort

log = logging.getLogger(__name__)

VERSION = "0.1.0"
LINE_MAX = linecodec.LINE_MAX
NEUTRAL_DEFAULT = 128
TIMEOUT_DEFAULT_MS = 250
TIMEOUT_MIN_MS = 50
TIMEOUT_MAX_MS = 2000
_COUNTER_MAX = 0xFFFF
_FIELDS = {"PWM": 1, "NEU": 0, "CFG": 2, "PNG": 0, "STA": 0}
_HEX = "0123456789ABCDEF"


def _parse_int(text: str) -> int | None:
    """Optional '-' then 1..5 decimal digits (the firmware's number syntax)."""
    digits = text[1:] if text.startswith("-") else text
    if not 1 <= len(digits) <= 5 or not all("0" <= c <= "9" for c in digits):
        return None
    v = int(digits)
    return -v if text.startswith("-") else v


class FirmwareEmu:
    """The firmware state machine. ``now_s``: seconds (any epoch; ms are floor(now_s*1000))."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Power-on state: duty = neutral = 128, timeout 250 ms, counters 0, watchdog off."""
        self.duty = NEUTRAL_DEFAULT
        self.neutral = NEUTRAL_DEFAULT
        self.timeout_ms = TIMEOUT_DEFAULT_MS
        self.armed = False
        self.last_cmd_ms = 0
        self.timeouts = 0
        self.bad_lines = 0
        self._line = bytearray()
        self._overflow = False
        self._epoch_ms: int | None = None

    # -- time -------------------------------------------------------------------------------
    def _ms(self, now_s: float) -> int:
        """Milliseconds since power-on (the first call defines power-on)."""
        ms = int(now_s * 1000.0 // 1)
        if self._epoch_ms is None:
            self._epoch_ms = ms
        return (ms - self._epoch_ms) & 0xFFFFFFFF

    def tick(self, now_s: float) -> bool:
        """Command watchdog: True when it expired now (duty -> neutral, one timeout counted)."""
        now = self._ms(now_s)
        if self.armed and ((now - self.last_cmd_ms) & 0xFFFFFFFF) > self.timeout_ms:
            self.duty = self.neutral
            self.timeouts = min(_COUNTER_MAX, self.timeouts + 1)
            self.armed = False
            log.debug("firmware emu: command timeout -> neutral %d", self.neutral)
            return True
        return False

    # -- bytes ------------------------------------------------------------------------------
    def feed(self, data: bytes, now_s: float) -> bytes:
        """Feed received bytes; return every reply they complete (with CR LF)."""
        out = bytearray()
        for b in data:
            self.tick(now_s)
            if b in (0x0D, 0x0A):
                if self._overflow:
                    out += self._handle(bytes(self._line) + b"!", now_s)  # > LINE_MAX
                elif self._line:
                    out += self._handle(bytes(self._line), now_s)
                self._line.clear()
                self._overflow = False
            elif len(self._line) < LINE_MAX:
                self._line.append(b)
            else:
                self._overflow = True
        return bytes(out)

    def handle_line(self, line: str, now_s: float) -> str:
        """Process one line (without CR LF); return the reply (without CR LF)."""
        return self._handle(line.encode("latin-1"), now_s).decode("ascii").rstrip("\r\n")

    # -- logic (mirrors fw_handle_line) -----------------------------------------------------
    def _reply(self, payload: str) -> bytes:
        return (linecodec.frame(payload) + "\r\n").encode("ascii")

    def _nak(self, reason: str) -> bytes:
        self.bad_lines = min(_COUNTER_MAX, self.bad_lines + 1)
        return self._reply(f"NAK,{reason}")

    def _feed_watchdog(self, now_ms: int) -> None:
        self.last_cmd_ms = now_ms
        self.armed = True

    def _handle(self, raw: bytes, now_s: float) -> bytes:
        now_ms = self._ms(now_s)
        if len(raw) > LINE_MAX:
            return self._nak("LONG")
        line = raw.decode("latin-1")
        if len(line) < 4 or line[0] != "$":
            return self._nak("FMT")
        star = line.find("*")
        if star != len(line) - 3:
            return self._nak("FMT")
        hh = line[-2:]
        if any(c not in _HEX for c in hh):
            return self._nak("FMT")
        body = line[1:star]
        ck = 0
        for b in raw[1:star]:
            ck ^= b
        if ck != int(hh, 16):
            return self._nak("CHK")
        toks = body.split(",")
        if len(toks) > 1 + 2:
            return self._nak("FMT")
        kind = toks[0]
        if kind not in _FIELDS:
            return self._nak("TYPE")
        if len(toks) - 1 != _FIELDS[kind]:
            return self._nak("FMT")
        vals = [_parse_int(t) for t in toks[1:]]
        if any(v is None for v in vals):
            return self._nak("FMT")
        if kind == "PWM":
            if not 0 <= vals[0] <= 255:
                return self._nak("RANGE")
            self.duty = vals[0]
            self._feed_watchdog(now_ms)
            return self._reply(f"ACK,{self.duty}")
        if kind == "NEU":
            self.duty = self.neutral
            self._feed_watchdog(now_ms)
            return self._reply(f"ACK,{self.duty}")
        if kind == "CFG":
            if not (0 <= vals[0] <= 255 and TIMEOUT_MIN_MS <= vals[1] <= TIMEOUT_MAX_MS):
                return self._nak("RANGE")
            self.neutral, self.timeout_ms = vals[0], vals[1]
            self._feed_watchdog(now_ms)
            return self._reply("ACK,CFG")
        if kind == "PNG":
            return self._reply(f"PON,{VERSION},{now_ms}")
        return self._reply(f"STA,{self.duty},{self.timeouts},{self.bad_lines}")


class FakeSerialPort(EmulatedSerialPort):
    """A pyserial-like port wired to a :class:`FirmwareEmu` (replies appear at once).

    ``clock()`` gives the time in seconds.  ``unplug()`` makes every call raise
    ``serial.SerialException`` like a pulled cable; ``drop_replies`` swallows replies (a device
    that stopped answering).
    """

    def __init__(self, emu: FirmwareEmu | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        self.emu = emu or FirmwareEmu()
        self.clock = clock
        self.drop_replies = False

    def write(self, data: bytes) -> int:
        self._check()
        self._record(data)
        reply = self.emu.feed(bytes(data), self.clock())
        if not self.drop_replies:
            self._rx += reply
        return len(data)

    @property
    def in_waiting(self) -> int:
        self._check()
        self.emu.tick(self.clock())
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        self._check()
        return self._take(size)

    def close(self) -> None:
        self.is_open = False


class PtyFirmware:
    """The emulator behind a pseudo terminal, at a stable symlink ``path``.

    A thread copies bytes between the pty and the emulator (real time, ``time.monotonic``) and
    runs its watchdog every millisecond or so.  Use as a context manager; ``close()`` stops it.
    """

    def __init__(self, path: str | os.PathLike, emu: FirmwareEmu | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path = Path(path)
        self.emu = emu or FirmwareEmu()
        self.clock = clock
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None
        self._stop = threading.Event()
        self._plug()
        self._thread = threading.Thread(target=self._run, name="pty-firmware", daemon=True)
        self._thread.start()

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        tmp = self.path.with_name(self.path.name + ".tmp")
        if tmp.is_symlink():
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.path)
        with self._lock:
            self._master, self._slave = master, slave

    def unplug(self) -> None:
        """Close the pty and remove the path (the host's reads and writes now fail)."""
        with self._lock:
            fds = (self._master, self._slave)
            self._master = self._slave = None
        for fd in fds:
            if fd is not None:
                os.close(fd)
        if self.path.is_symlink():
            self.path.unlink()

    def replug(self) -> None:
        """A new pty behind the same path; the device restarts from power-on."""
        self.unplug()
        self.emu.reset()
        self._plug()

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                master = self._master
            self.emu.tick(self.clock())
            if master is None:
                time.sleep(0.001)
                continue
            try:
                ready, _, _ = select.select([master], [], [], 0.001)
                if not ready:
                    continue
                data = os.read(master, 256)
            except OSError:  # closed by unplug() meanwhile, or no slave open (EIO)
                time.sleep(0.001)
                continue
            reply = self.emu.feed(data, self.clock())
            if reply:
                try:
                    os.write(master, reply)
                except OSError:
                    pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.unplug()

    def __enter__(self) -> "PtyFirmware":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def golden_path() -> Path:
    """``firmware/protocol-golden.txt`` of this repository."""
    return Path(__file__).resolve().parents[2] / "firmware" / "protocol-golden.txt"


def read_golden(path: str | os.PathLike | None = None) -> list[tuple[str, str]]:
    """The golden steps: ``("reset", "")`` or ``("send", line)`` followed by
    ``("reply", line)`` / ``("prefix", start)`` (a '<' line ending in '...')."""
    steps: list[tuple[str, str]] = []
    for n, raw in enumerate(Path(path or golden_path()).read_text().splitlines(), 1):
        text = raw.rstrip("\r")
        if not text.strip() or text.startswith("#"):
            continue
        if text == "= reset":
            steps.append(("reset", ""))
        elif text.startswith("> "):
            steps.append(("send", text[2:]))
        elif text.startswith("< "):
            body = text[2:]
            steps.append(("prefix", body[:-3]) if body.endswith("...") else ("reply", body))
        else:
            raise ValueError(f"{path}:{n}: unknown golden line {text!r}")
    return steps
