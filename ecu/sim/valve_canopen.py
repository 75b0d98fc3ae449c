"""Emulated CiA 408 style proportional valve: a ``canopen`` LocalNode with ``dbc/valve.eds``.

The contract (see ``dbc/valve.eds`` and :mod:`ecu.control.canopen_valve`): the valve
electronics run *axis (cylinder) position* closed-loop control.  The set-point ``0x6300.1``
is the cylinder position demand in % of half stroke (16384 = 100 %, + = right; on the thesis
rig +-100 % = +-75 deg of stabilizer angle), the actual value ``0x6301.1`` the measured
cylinder position.  The cylinder is :class:`ecu.sim.actuator.ServoCylinder`: a proportional
position loop (``gain_per_s``, with a ``deadband_pct`` against hunting) on a valve whose full
flow moves the cylinder at ``rate_pct_per_s`` (default the rig's 22 deg/s = 29.3 %/s).

It answers SDO and NMT (in the ``canopen`` notifier thread), takes RPDO1 (control word +
set-point; per canopen-python #145 the RPDO callback sees the new values but the object
dictionary is not updated for us, so the callback writes them into the OD itself), and on
``tick(now)``: goes neutral (fault bit; the fault reaction drives the cylinder to the centre,
set-point 0, like the analog path's centre voltage) when no RPDO arrived for the RPDO1 event
timer (0x1400.5, 250 ms), moves the cylinder, sends TPDO1 (status word + actual value) every
0x1800.5 ms and its heartbeat every 0x1017 ms.  The set-point acts only when the device is
ACTIVE (control word D|H|M) and device mode 0x6042 = 1; otherwise (pre-operational, disabled,
hold) the valve is closed and the cylinder holds where it is.  ``silent = True`` stops every
transmission (a lost valve).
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
from ecu.sim.actuator import ServoCylinder

log = logging.getLogger(__name__)

RIG_RATE_PCT_PER_S = 100.0 * 22.0 / 75.0   # thesis rig: 22 deg/s over +-75 deg of travel

NMT_CODE = {name: code for code, name in canopen.nmt.NMT_STATES.items()}


class ValveEmu:
    """The emulated valve on ``bus`` (the caller owns the bus; call :meth:`close`).

    ``rate_pct_per_s``: cylinder speed at full valve flow (% of half stroke per s; default
    the thesis rig's 22 deg/s over 75 deg); ``gain_per_s``: the valve's position loop gain
    (1/s); ``deadband_pct``: the loop opens the valve beyond this position error (%) and
    closes it within a tenth of it.
    """

    def __init__(self, bus: can.BusABC, node_id: int = 16, eds: str | Path | None = None,
                 rate_pct_per_s: float = RIG_RATE_PCT_PER_S, gain_per_s: float = 40.0,
                 deadband_pct: float = 0.5) -> None:
        self.cylinder = ServoCylinder(rate_pct_per_s, gain_per_s, deadband_pct)
        self.node_id = node_id
        self.network = canopen.Network(bus)
        self.network.notifier = can.Notifier(bus, self.network.listeners, 0.02)
        self.local = canopen.LocalNode(node_id, str(eds or dbc_dir() / "valve.eds"))
        self.network.add_node(self.local)
        self.local.rpdo.read(from_od=True)
        self.local.tpdo.read(from_od=True)
        self.local.rpdo[1].add_callback(self._on_rpdo)
        # Heartbeats come only from tick(now), on the caller's clock and boot-up first: canopen's
        # own heartbeat thread (started by the INITIALISING -> PRE-OPERATIONAL transition and by
        # writes to 0x1017) would send a pre-operational heartbeat before the boot-up message.
        self.local._write_callbacks.remove(self.local.nmt.on_write)
        self.local.nmt.start_heartbeat = lambda heartbeat_time_ms: None  # type: ignore[method-assign]
        self.local.nmt.send_command(128)       # INITIALISING -> PRE-OPERATIONAL
        self._lock = threading.Lock()
        self._rpdo_count = 0
        self._reset_req = False
        self._seen = 0
        self.rpdo_at: float | None = None
        self.fault = False
        self.rpdo_timeouts = 0
        self.silent = False
        self._booted = False
        self._last_tick: float | None = None
        self._next_hb = 0.0
        self._next_tpdo = 0.0

    def _on_rpdo(self, pdo_map) -> None:
        cw, sp = (int(v.raw) for v in pdo_map.map)
        self.apply_rpdo(cw, sp)

    def apply_rpdo(self, control_word: int, setpoint_raw: int) -> None:
        """Take one RPDO1 (control word, set-point raw 16384 = 100 %); any thread.  It acts
        (and re-arms the RPDO deadline) at the next :meth:`tick`."""
        cw, sp = int(control_word), int(setpoint_raw)
        with self._lock:
            self.local.sdo[0x6040].raw = cw     # canopen #145: write the OD ourselves
            self.local.sdo[0x6300][1].raw = sp
            self._rpdo_count += 1
            if cw & CW_RESET_FAULT:
                self._reset_req = True          # an edge: acts even if later RPDOs lack the bit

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
        """Cylinder position (% of half stroke), the actual value 0x6301.1."""
        return self.cylinder.position_pct

    @property
    def actual_raw(self) -> int:
        """The actual value as sent in 0x6301.1 (16384 = 100 %)."""
        return int(round(self.cylinder.position_pct / 100.0 * FULL_SCALE))

    @property
    def valve_pct(self) -> float:
        """The position loop's valve opening (% of full flow, + = moving right)."""
        return self.cylinder.valve_pct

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
            count, reset, self._reset_req = self._rpdo_count, self._reset_req, False
        if count != self._seen:
            self._seen = count
            self.rpdo_at = now
            if reset:
                self.fault = False
        deadline_s = int(self.local.sdo[0x1400][5].raw) / 1000.0
        if (self.active and not self.fault and deadline_s > 0 and self.rpdo_at is not None
                and now - self.rpdo_at > deadline_s):
            self.fault = True
            self.rpdo_timeouts += 1
            log.info("valve emu: RPDO lost -> neutral")
        if self.active and not self.fault:
            self.cylinder.servo(self.setpoint * 100.0 / FULL_SCALE, dt)
        elif self.fault:
            self.cylinder.servo(0.0, dt)         # fault reaction: drive to the centre
        else:
            self.cylinder.hold()                 # not enabled: valve closed, cylinder holds
        with self._lock:
            self.local.sdo[0x6301][1].raw = self.actual_raw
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
            tpdo.map[1].raw = self.actual_raw
            tpdo.transmit()

    def close(self) -> None:
        self.network.notifier.stop(0.2)
        self.network.notifier = None
