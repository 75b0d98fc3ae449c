"""The pyserial surface the emulated boards share (:class:`ecu.sim.firmware_emu.FakeSerialPort`,
:class:`ecu.sim.simavr_port.SimavrFirmwarePort`): open / unplugged state and the receive
buffer.  A subclass writes to its device and fills :attr:`_rx` with what the device sent."""

from __future__ import annotations

import serial


class EmulatedSerialPort:
    """Base of the emulated serial ports: ``unplug()`` makes every call raise
    ``serial.SerialException`` like a pulled cable; a closed port raises
    ``serial.PortNotOpenError``; :attr:`written` keeps every byte written."""

    def __init__(self, is_open: bool = True) -> None:
        self.is_open = is_open
        self.unplugged = False
        self.written = bytearray()
        self._rx = bytearray()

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
