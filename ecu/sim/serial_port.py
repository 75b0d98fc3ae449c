"""The pyserial surface the emulated boards share (:class:`ecu.sim.firmware_emu.FakeSerialPort`,
:class:`ecu.sim.simavr_port.SimavrFirmwarePort`): open / unplugged state and the receive
buffer.  A subclass writes to its device and fills :attr:`_rx` with what the device sent."""

from __future__ import annotations

import serial

#: :attr:`EmulatedSerialPort.written` keeps the most recent bytes written, at least this many
#: (the ECU writes ~1.5 KB/s to the hitch board; a simulated trial runs for hours)
WRITTEN_KEEP_BYTES = 64 * 1024


class EmulatedSerialPort:
    """Base of the emulated serial ports: ``unplug()`` makes every call raise
    ``serial.SerialException`` like a pulled cable; a closed port raises
    ``serial.PortNotOpenError``; :attr:`written` keeps the last bytes written (at least
    :data:`WRITTEN_KEEP_BYTES`), :attr:`written_total` counts them all."""

    def __init__(self, is_open: bool = True) -> None:
        self.is_open = is_open
        self.unplugged = False
        self.written = bytearray()
        self.written_total = 0
        self._rx = bytearray()

    def _record(self, data: bytes) -> None:
        """Note ``data`` as written (bounded: trimmed back to the newest
        :data:`WRITTEN_KEEP_BYTES` once twice that has piled up)."""
        self.written += data
        self.written_total += len(data)
        if len(self.written) > 2 * WRITTEN_KEEP_BYTES:
            del self.written[:-WRITTEN_KEEP_BYTES]

    def _check(self) -> None:
        if self.unplugged:
            raise serial.SerialException("device disconnected (emulated unplug)")
        if not self.is_open:
            raise serial.PortNotOpenError()

    def unplug(self) -> None:
        self.unplugged = True

    def _take(self, size: int) -> bytes:
        """Up to ``size`` received bytes, removed from the buffer."""
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    def reset_input_buffer(self) -> None:
        self._rx.clear()
