"""Emulated CiA 408 style proportional valve: a ``canopen`` LocalNode with ``dbc/valve.eds``.

It answers SDO and NMT (in the ``canopen`` notifier thread), takes RPDO1 (control word +
set-point; per canopen-python #145 the RPDO callback sees the new values but the object
dictionary is not updated for us, so the callback writes them into the OD itself), and on
``tick(now)``: goes neutral (set-point 0, fault bit) when no RPDO arrived for the RPDO1 event
timer (0x1400.5, 250 ms), moves its actual value toward the set-point with a slew limit, sends
TPDO1 (status word + actual value) every 0x1800.5 ms and its heartbeat every 0x1017 ms.
The set-point acts only when the device is ACTIVE (control word D|H|M) and device mode
0x6042 = 1.  ``silent = True`` stops every transmission (a lost valve).
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import can
import canopen

from ecu.control.canopen_valve import (CW_ACTIVE, CW_RESET_FAULT, FULL_SCALE, SW_FAULT,
                                       SW_SETPOINT_ACTIVE)
from ecu.dbc import dbc_dir

log = logging.getLogger(__name__)

NMT_CODE = {name: code for code, name in canopen.nmt.NMT_STATES.items()}


class ValveEmu:
    """The emulated valve on ``bus`` (the caller owns the bus; call :meth:`close`).

    ``slew_pct_per_s``: fastest change of the actual value (% per s).
    """

    def __init__(self, bus: can.BusABC, node_id: int = 16, eds: str | Path | None = None,
                 slew_pct_per_s: float = 400.0) -> None:
        self.node_id = node_id
        self.network = canopen.Network(bus)
        self.network.notifier = can.Notifier(bus, self.network.listeners, 0.02)
        self.local = canopen.LocalNode(node_id, str(eds or dbc_dir() / "valve.eds"))
        self.network.add_node(self.local)
        self.local.rpdo.read(from_od=True)
        self.local.tpdo.read(from_od=True)
        self.local.rpdo[1].add_callback(self._on_rpdo)
        self.local.nmt.send_command(128)       # INITIALISING -> PRE-OPERATIONAL
        self.local.nmt.stop_heartbeat()        # heartbeats come from tick(now), not a thread
        self.slew = slew_pct_per_s * FULL_SCALE / 100.0
        self._lock = threading.Lock()
        self._rpdo_count = 0
        self._seen = 0
        self.rpdo_at: float | None = None
        self.actual = 0.0                      # raw, 16384 = 100 %
        self.fault = False
        self.rpdo_timeouts = 0
        self.silent = False
        self._booted = False
        self._last_tick: float | None = None
        self._next_hb = 0.0
        self._next_tpdo = 0.0

    def _on_rpdo(self, pdo_map) -> None:
        cw, sp = (int(v.raw) for v in pdo_map.map)
        with self._lock:
            self.local.sdo[0x6040].raw = cw     # canopen #145: write the OD ourselves
            self.local.sdo[0x6300][1].raw = sp
            self._rpdo_count += 1

    # -- state ----------------------------------------------------------------------------------
    @property
    def nmt_state(self) -> str:
        return self.local.nmt.state

    @property
    def control_word(self) -> int:
        return int(self.local.sdo[0x6040].raw)

    @property
    def setpoint(self) -> int:
        return int(self.local.sdo[0x6300][1].raw)

    @property
    def active(self) -> bool:
        return (self.nmt_state == "OPERATIONAL" and self.control_word & CW_ACTIVE == CW_ACTIVE
                and int(self.local.sdo[0x6042].raw) == 1)

    @property
    def actual_pct(self) -> float:
        return self.actual * 100.0 / FULL_SCALE

    def status_word(self) -> int:
        sw = self.control_word & CW_ACTIVE
        if self.fault:
            sw |= SW_FAULT
        if self.active and not self.fault:
            sw |= SW_SETPOINT_ACTIVE
        return sw

    def tick(self, now: float) -> None:
        dt = 0.0 if self._last_tick is None else max(0.0, now - self._last_tick)
        self._last_tick = now
        with self._lock:
            count = self._rpdo_count
        if count != self._seen:
            self._seen = count
            self.rpdo_at = now
            if self.control_word & CW_RESET_FAULT:
                self.fault = False
        deadline_s = int(self.local.sdo[0x1400][5].raw) / 1000.0
        if (self.active and not self.fault and deadline_s > 0 and self.rpdo_at is not None
                and now - self.rpdo_at > deadline_s):
            self.fault = True
            self.rpdo_timeouts += 1
            log.info("valve emu: RPDO lost -> neutral")
        target = self.setpoint if self.active and not self.fault else 0
        step = self.slew * dt
        self.actual += max(-step, min(step, target - self.actual))
        with self._lock:
            self.local.sdo[0x6301][1].raw = int(round(self.actual))
            self.local.sdo[0x6041].raw = self.status_word()
        if self.silent:
            return
        if not self._booted:
            self._booted = True
            self.network.send_message(0x700 + self.node_id, [0])  # boot-up
        hb_s = int(self.local.sdo[0x1017].raw) / 1000.0
        if hb_s > 0 and now + 1e-9 >= self._next_hb:
            self._next_hb = now + hb_s
            self.network.send_message(0x700 + self.node_id, [NMT_CODE[self.nmt_state]])
        tp_s = int(self.local.sdo[0x1800][5].raw) / 1000.0
        if self.nmt_state == "OPERATIONAL" and tp_s > 0 and now + 1e-9 >= self._next_tpdo:
            self._next_tpdo = now + tp_s
            tpdo = self.local.tpdo[1]
            tpdo.map[0].raw = self.status_word()
            tpdo.map[1].raw = int(round(self.actual))
            tpdo.transmit()

    def close(self) -> None:
        self.network.notifier.stop(0.2)
        self.network.notifier = None
