"""The real hitch firmware ELF in simavr, as the serial port of the host link.

:class:`SimavrFirmwarePort` has the pyserial calls :class:`ecu.control.serial_link.SerialLink`
uses (``write``, ``read``, ``in_waiting``, ``reset_input_buffer``, ``close``, ``is_open``) --
the same surface as :class:`ecu.sim.firmware_emu.FakeSerialPort` -- but behind it runs
``firmware/build/cosim``: libsimavr executing ``firmware/build/rowsight-pwm.elf`` (ATmega328P,
16 MHz) one step at a time.  Every call first runs the MCU up to ``clock()`` (seconds; the
port's construction is the MCU's power-on), so the firmware lives on the caller's (fake or
real) clock: bytes written go onto the simulated USART0 at 115200 baud from that moment, and
replies become readable once the simulated firmware has sent them (about 1.5 ms for a command
line and its reply, so a reply is seen on a later tick, as with a real board).

The co-simulation protocol (``A <t_us> <hex>`` / ``OK t=... tx=... duty=...``) is described
in ``firmware/sim/cosim.c``.  simavr is deterministic: the same clock readings and bytes give
the same replies and pin edges.

Use :func:`available` / :func:`unavailable_reason` to decide whether to use it (toolchain or
built binaries present), and :func:`build` to run ``make -C firmware cosim`` when needed.
"""

from __future__ import annotations

import logging
import shutil
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import serial

from ecu.errors import LinkError
from ecu.sim.serial_port import EmulatedSerialPort

log = logging.getLogger(__name__)

FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware"
DEFAULT_BUILD = FIRMWARE_DIR / "build"
ELF_NAME = "rowsight-pwm.elf"
COSIM_NAME = "cosim"
_SOURCES = ("sim/cosim.c", "src/fw.c", "src/fw.h", "board/avr328p.c", "Makefile")
_TOOLS = ("make", "gcc", "avr-gcc", "pkg-config")


@dataclass(frozen=True)
class PinState:
    """PD3 (OC2B) as the co-simulation measured it at ``t_s`` (simulated s since power-on).

    ``duty``: high fraction 0..1 of the last full PWM period, or the constant level (0 or 1)
    when the pin has not toggled for two periods (4.1 ms), NaN while it toggles but no full
    period was seen yet (the first 4 ms after power-on or a reset); ``freq_hz``: that period's
    frequency (0 when constant); ``level``: the pin now; ``output``: DDRD3 set.
    """

    t_s: float
    duty: float
    freq_hz: float
    level: int
    output: bool


def _paths(build_dir: Path | None) -> tuple[Path, Path]:
    b = Path(build_dir) if build_dir is not None else DEFAULT_BUILD
    return b / COSIM_NAME, b / ELF_NAME


def _missing_tools() -> list[str]:
    missing = [t for t in _TOOLS if shutil.which(t) is None]
    if not Path("/usr/lib/avr/include/avr/io.h").exists():
        missing.append("avr-libc")
    if shutil.which("pkg-config") and subprocess.run(
            ["pkg-config", "--exists", "simavr"], check=False).returncode != 0:
        missing.append("simavr (pkg-config simavr, libsimavr-dev)")
    return missing


def _stale(build_dir: Path | None) -> bool:
    cosim, elf = _paths(build_dir)
    if not (cosim.exists() and elf.exists()):
        return True
    built = min(cosim.stat().st_mtime, elf.stat().st_mtime)
    return any((FIRMWARE_DIR / s).stat().st_mtime > built
               for s in _SOURCES if (FIRMWARE_DIR / s).exists())


def unavailable_reason(build_dir: Path | None = None) -> str | None:
    """None when the co-simulation can run (built, or buildable here); else why not."""
    cosim, elf = _paths(build_dir)
    if cosim.exists() and elf.exists():
        return None
    missing = _missing_tools()
    if missing:
        return ("simavr co-simulation unavailable: AVR toolchain missing ("
                + ", ".join(missing) + "); run tools/install-avr-toolchain as root")
    return None


def available(build_dir: Path | None = None) -> bool:
    """True when ``firmware/build/cosim`` and the ELF exist, or the toolchain can build them."""
    return unavailable_reason(build_dir) is None


_build_lock = threading.Lock()


def build(build_dir: Path | None = None, timeout_s: float = 120.0) -> tuple[Path, Path]:
    """Run ``make -C firmware cosim`` (with ``BUILD=build_dir``) when the binaries are missing
    or older than their sources; return ``(cosim, elf)``.  Raises LinkError on failure."""
    cosim, elf = _paths(build_dir)
    with _build_lock:
        if not _stale(build_dir):
            return cosim, elf
        if (cosim.exists() and elf.exists()) and _missing_tools():
            return cosim, elf  # prebuilt, cannot rebuild here: use what is there
        why = unavailable_reason(build_dir)
        if why:
            raise LinkError(why)
        cmd = ["make", "-C", str(FIRMWARE_DIR), "cosim"]
        if build_dir is not None:
            cmd.append(f"BUILD={Path(build_dir).resolve()}")
        log.info("building the co-simulation: %s", " ".join(cmd))
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, check=False)
        if p.returncode != 0 or not (cosim.exists() and elf.exists()):
            raise LinkError(f"make cosim failed (exit {p.returncode}): "
                            f"{(p.stderr or p.stdout)[-2000:]}")
    return cosim, elf


class SimavrFirmwarePort(EmulatedSerialPort):
    """A pyserial-like port whose device is the real firmware ELF running in simavr.

    ``elf`` / ``cosim``: paths (default ``firmware/build/``; built with :func:`build` when
    missing).  ``clock()``: seconds, monotonic; the value at construction is the MCU's
    power-on, and each call runs the MCU up to the current ``clock()``.  Simulated time never
    runs backwards: a clock reading earlier than the last one runs nothing.
    ``unplug()`` makes every call raise ``serial.SerialException`` like a pulled cable.
    """

    def __init__(self, elf: str | Path | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 cosim: str | Path | None = None, boot_s: float = 0.01) -> None:
        if elf is None or cosim is None:
            d_cosim, d_elf = build() if _stale(None) else _paths(None)
            elf = d_elf if elf is None else elf
            cosim = d_cosim if cosim is None else cosim
        self.elf = Path(elf)
        self.cosim = Path(cosim)
        for what, p in (("elf", self.elf), ("cosim", self.cosim)):
            if not p.exists():
                raise LinkError(f"{what}: no such file {p}")
        super().__init__(is_open=False)
        self.clock = clock
        self.resets = 0
        self.watchdog_resets = 0
        self.pin = PinState(0.0, 0.0, 0.0, 0, False)
        self.sim_time_us = 0
        if not 0.0 <= boot_s <= 10.0:
            raise LinkError(f"boot_s: expected 0..10 s, got {boot_s}")
        self._epoch = clock() - boot_s
        self._err = tempfile.TemporaryFile()  # simavr's log; a pipe could fill and block it
        self._proc = subprocess.Popen(
            [str(self.cosim), str(self.elf)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=self._err, bufsize=0)
        assert self._proc.stdout is not None
        self._out = self._proc.stdout
        banner = self._out.readline().decode("ascii", "replace").strip()
        if not banner.startswith("READY"):
            err = self._stderr_tail()
            self._kill()
            raise LinkError(f"cosim {self.cosim} did not start: {banner!r} {err}")
        self.is_open = True
        log.debug("simavr port: %s", banner)
        if boot_s:
            self.advance()

    # -- co-simulation ----------------------------------------------------------------------
    def _stderr_tail(self) -> str:
        try:
            self._err.seek(0)
            return self._err.read().decode("utf-8", "replace")[-1000:]
        except (OSError, ValueError):  # best effort for an error message
            return ""

    def _kill(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
        try:
            self._proc.wait(timeout=2)
        except subprocess.TimeoutExpired:  # killed: cannot hang; logged just in case
            log.warning("simavr port: co-simulation pid %d did not exit", self._proc.pid)
        for f in (self._proc.stdin, self._proc.stdout, self._err):
            try:
                if f is not None:
                    f.close()
            except OSError:
                pass

    def _request(self, line: str) -> dict[str, str]:
        assert self._proc.stdin is not None
        try:
            self._proc.stdin.write(line.encode("ascii") + b"\n")
            reply = self._out.readline().decode("ascii", "replace").strip()
        except (BrokenPipeError, OSError) as e:
            raise serial.SerialException(f"co-simulation died: {e}") from e
        if not reply.startswith("OK "):
            why = reply or f"no reply (exited): {self._stderr_tail()}"
            raise serial.SerialException(f"co-simulation: {why}")
        fields = dict(tok.split("=", 1) for tok in reply[3:].split())
        self.sim_time_us = int(fields["t"])
        if fields["tx"] != "-":
            self._rx += bytes.fromhex(fields["tx"])
        self.pin = PinState(self.sim_time_us / 1e6, float(fields["duty"]), float(fields["hz"]),
                            int(fields["level"]), fields["out"] == "1")
        self.resets = int(fields["resets"])
        self.watchdog_resets = int(fields["wdt"])
        return fields

    def _target_us(self) -> int:
        return max(self.sim_time_us, int(round((self.clock() - self._epoch) * 1e6)))

    def advance(self, data: bytes = b"") -> None:
        """Run the MCU up to ``clock()``, then queue ``data`` on its RX line."""
        self._check()
        self._request(f"A {self._target_us()} {data.hex() if data else '-'}")

    def reset_device(self) -> None:
        """Pulse the MCU's RESET (what DTR does on an Uno) at the current clock."""
        self.advance()
        self._request("R")

    # -- pyserial surface ---------------------------------------------------------------------
    def write(self, data: bytes) -> int:
        self._record(data)
        self.advance(bytes(data))
        return len(data)

    @property
    def in_waiting(self) -> int:
        self.advance()
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        self.advance()
        return self._take(size)

    def reset_input_buffer(self) -> None:
        self._check()
        super().reset_input_buffer()

    def flush(self) -> None:
        """Nothing to wait for: written bytes are queued in the co-simulation."""

    @property
    def pin_duty(self) -> float:
        """PD3 duty 0..1 as last measured (see :class:`PinState`), after advancing to now."""
        if self.is_open and not self.unplugged:
            self.advance()
        return self.pin.duty

    def close(self) -> None:
        """Stop the co-simulation process (the MCU is gone; a new port is a power-on)."""
        self.is_open = False
        if self._proc.poll() is None:
            try:
                assert self._proc.stdin is not None
                self._proc.stdin.write(b"Q\n")
                self._proc.stdin.close()
                self._proc.wait(timeout=2)
            except (OSError, ValueError, subprocess.TimeoutExpired):
                pass
        self._kill()

    def __enter__(self) -> "SimavrFirmwarePort":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        proc = getattr(self, "_proc", None)
        if proc is not None and proc.poll() is None:
            proc.kill()
