"""CANopen output: a CiA 408 style proportional valve driven with python ``canopen``.

Setup (in :meth:`tick`, retried every ``RETRY_S`` while it fails): NMT pre-operational, SDO
write device mode ``0x6042 = 1`` (set-point via bus) and control word ``0x6040 = 0x0007``
(D|H|M: enable, release hold, device mode active), then NMT start.  In operation the valve
set-point ``0x6300.1`` (with the control word) goes out by RPDO1 every command; the status
word ``0x6041`` and actual value ``0x6301.1`` come back by TPDO1; the valve's heartbeat is
consumed: none for ``hitch.heartbeat_timeout_s`` -> FAILED and neutral (set-point 0), and the
setup runs again when the valve comes back.  A fault latched in the valve (its status word's
fault bit, e.g. after its own RPDO deadline fired during a bus hiccup) is reset by the output
itself: the next RPDO carries the fault-reset bit (one frame: a rising edge), repeated every
``FAULT_RESET_S`` while the fault stays; health is DEGRADED until the status word is clear.
A tick that comes after a stall of our own (more than half the heartbeat timeout since the last
one) does not declare the heartbeat lost: the next tick does, if no heartbeat came meanwhile.  Scaling: 16384 = 100 % (``dbc/valve.eds``).

What the set-point means (the contract, also in the header of ``dbc/valve.eds``): CiA 408
valve electronics can close a spool position, a flow or an axis position loop.  This output
uses **axis (cylinder) position control**: ``0x6300.1`` is the cylinder position demand in %
of half stroke (+ = right; on the stabilizer rig +-100 % = +-75 deg), and the valve
electronics servo the cylinder to it with their own position loop (proportional valve, small
deadband, the cylinder's full speed at full flow; the rig's 22 deg/s).  ``0x6301.1`` is the
measured cylinder position.  That is what the PID output is: a position demand, like the
analog Auto-Guide's guidance voltage (an angle set-point) and the J1939 lateral set-point.
``u`` maps to it at ``hitch.canopen_percent_per_unit`` (0.67 %/unit = the analog path's
0.505 deg/unit), clamped to +-100 %.  Neutral (set-point 0) therefore means "centre the
cylinder", as the analog path's centre voltage does; the valve's own fault reaction on RPDO
loss does the same.  A spool-position (flow) contract would make the actuator integrate the
command and need other PID gains.

Received frames arrive in the ``canopen`` notifier thread; they are only counted there and
taken over in :meth:`tick` with the caller's ``now``, so all timeouts run on the caller's clock.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Any

import can
import canopen

from ecu.control.config import HitchConfig
from ecu.control.hitch import HitchOutput, OutputCommand
from ecu.dbc import dbc_dir
from ecu.errors import ConfigError
from ecu.health import Health

log = logging.getLogger(__name__)

FULL_SCALE = 16384  # CiA 408: 0x4000 = 100 %
CW_ACTIVE = 0x0007  # D | H | M
CW_RESET_FAULT = 0x0008
SW_FAULT = 0x0008
SW_SETPOINT_ACTIVE = 0x0010
RETRY_S = 1.0
FAULT_RESET_S = 0.5
SDO_TIMEOUT_S = 0.1


def eds_path(cfg: HitchConfig) -> Path:
    """The valve EDS: ``hitch.canopen_eds`` or ``dbc/valve.eds``."""
    return Path(cfg.canopen_eds) if cfg.canopen_eds else dbc_dir() / "valve.eds"


def raw_for_percent(pct: float) -> int:
    """% (-100..100) -> 0x6300 raw (16384 = 100 %)."""
    return int(round(max(-100.0, min(100.0, pct)) / 100.0 * FULL_SCALE))


def percent_for_raw(raw: int) -> float:
    return raw * 100.0 / FULL_SCALE


class CanopenValveOutput(HitchOutput):
    """See the module docstring. ``bus`` is an open python-can bus (the caller shuts it down)."""

    kind = "canopen"
    # the CANopen network has node ids, not claimed addresses, but the valve shares the ISOBUS
    # segment: it is commanded only once our address claim is complete, like the J1939 hitch
    needs_address = True
    own_bus = True        # the canopen.Network reads in its notifier thread

    @classmethod
    def build(cls, cfg: HitchConfig, *, bus: Any = None, transport: Any = None,
              **_: Any) -> "CanopenValveOutput":
        """On the open CAN bus ``transport`` (its own bus object), else ``bus`` (a
        ``canopen.Network`` is made on it)."""
        bus = transport if transport is not None else bus
        if bus is None:
            raise ConfigError("hitch.output: canopen needs a CAN bus (bus=...)")
        return cls(cfg, bus)

    def __init__(self, cfg: HitchConfig, bus: can.BusABC) -> None:
        super().__init__(cfg)
        self.percent_per_unit = cfg.canopen_percent_per_unit   # u -> cylinder set-point %
        self.node_id = cfg.canopen_node_id
        self.network = canopen.Network(bus)
        self.network.notifier = can.Notifier(bus, self.network.listeners, 0.02)
        self.node = self.network.add_node(self.node_id, str(eds_path(cfg)))
        self.node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT_S
        self.node.rpdo.read(from_od=True)
        self.node.tpdo.read(from_od=True)
        self.node.tpdo[1].add_callback(self._on_tpdo)
        self.network.subscribe(0x700 + self.node_id, self._on_heartbeat)
        self._lock = threading.Lock()
        self._hb_count = 0
        self._hb_state: int | None = None
        self._tpdo_count = 0
        self._tpdo: tuple[int, int] | None = None
        self._seen_hb = 0
        self._seen_tpdo = 0
        self.heartbeat_at: float | None = None
        self.status_at: float | None = None
        self.status_word: int | None = None
        self.actual_pct: float | None = None
        self.ready = False
        self.last_error = "not set up yet"
        self._last_setup_try: float | None = None
        self.setups = 0
        self._reset_next = False
        self._serviced_at: float | None = None
        self._loss_deferred = False
        self._hb_lost = False
        self._last_fault_reset: float | None = None
        self.fault_resets = 0

    # -- notifier thread: count only ----------------------------------------------------------
    def _on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self._lock:
            self._hb_count += 1
            self._hb_state = data[0] if data else None

    def _on_tpdo(self, pdo_map: Any) -> None:
        values = [v.raw for v in pdo_map.map]
        with self._lock:
            self._tpdo_count += 1
            self._tpdo = (int(values[0]), int(values[1]))

    # -- setup --------------------------------------------------------------------------------
    def _setup(self, now: float) -> None:
        self._last_setup_try = now
        try:
            self.node.nmt.state = "PRE-OPERATIONAL"
            self.node.sdo[0x6042].raw = 1
            self.node.sdo[0x6040].raw = CW_ACTIVE | CW_RESET_FAULT
            self.node.sdo[0x6040].raw = CW_ACTIVE
            self.node.nmt.state = "OPERATIONAL"
        except (canopen.SdoError, can.CanError, OSError) as e:
            self.ready = False
            self.last_error = f"valve setup failed: {e}"
            log.warning("canopen valve %d: %s", self.node_id, self.last_error)
            return
        self.ready = True
        self.setups += 1
        log.info("canopen valve %d: operational, bus set-point mode", self.node_id)

    # -- HitchOutput --------------------------------------------------------------------------
    def _transmit(self, raw: int) -> bool:
        if not self.ready:
            return False
        rpdo = self.node.rpdo[1]
        rpdo.map[0].raw = CW_ACTIVE | (CW_RESET_FAULT if self._reset_next else 0)
        rpdo.map[1].raw = raw
        try:
            rpdo.transmit()
        except (can.CanError, OSError) as e:
            self.last_error = f"RPDO send failed: {e}"
            return False
        self._reset_next = False
        return True

    def _send_command(self, u: float, now: float) -> OutputCommand:
        pct = self.percent_for(u)
        sent = self._transmit(raw_for_percent(pct))
        return OutputCommand(now, u, False, "", percent=pct, sent=sent)

    def _send_neutral(self, now: float, reason: str) -> OutputCommand:
        return OutputCommand(now, None, True, reason, percent=0.0, sent=self._transmit(0))

    def _service(self, now: float) -> None:
        with self._lock:
            hb, hb_state, tp, tpdo = self._hb_count, self._hb_state, self._tpdo_count, self._tpdo
        if hb != self._seen_hb:
            self._seen_hb = hb
            if self.heartbeat_at is None or self._hb_lost or hb_state == 0:
                self.ready = False       # (re)appeared or booted: set it up again now
                self._last_setup_try = None
            self.heartbeat_at = now
            self._hb_lost = False
        if tp != self._seen_tpdo and tpdo is not None:
            self._seen_tpdo = tp
            self.status_at = now
            self.status_word, raw = tpdo
            self.actual_pct = percent_for_raw(raw)
            if (self.ready and self.status_word & SW_FAULT
                    and (self._last_fault_reset is None
                         or now - self._last_fault_reset >= FAULT_RESET_S)):
                self._last_fault_reset = now
                self._reset_next = True
                self.fault_resets += 1
                log.warning("canopen valve %d: fault in status word 0x%04X, resetting it",
                            self.node_id, self.status_word)
        stalled = (self._serviced_at is not None
                   and now - self._serviced_at > self.cfg.heartbeat_timeout_s / 2)
        self._serviced_at = now
        lost = self.heartbeat_at is None or now - self.heartbeat_at > self.cfg.heartbeat_timeout_s
        if lost and stalled and self.ready and not self._loss_deferred:
            # We were not running (a host stall), so heartbeats may still wait in the notifier:
            # decide on the next tick, once (a slow caller cannot postpone the loss for ever).
            self._loss_deferred = True
            return
        self._loss_deferred = False
        if lost:
            self._hb_lost = True
            if self.ready:
                self.ready = False
                self.last_error = "valve heartbeat lost"
                if not self.in_neutral:
                    self.neutral(now, "valve heartbeat lost")
            return
        if not self.ready and (self._last_setup_try is None
                               or now - self._last_setup_try >= RETRY_S):
            self._setup(now)

    def _transport_health(self, now: float) -> Health:
        if self.heartbeat_at is None:
            return Health.failed(f"canopen valve {self.node_id}: no heartbeat yet")
        if self._loss_deferred:
            return Health.degraded(f"canopen valve {self.node_id}: heartbeat late after a stall "
                                   "of ours")
        if now - self.heartbeat_at > self.cfg.heartbeat_timeout_s:
            return Health.failed(f"canopen valve {self.node_id}: heartbeat lost")
        if not self.ready:
            return Health.failed(f"canopen valve {self.node_id}: {self.last_error}")
        if self.status_at is None or now - self.status_at > self.cfg.status_timeout_s:
            return Health.degraded(f"canopen valve {self.node_id}: no TPDO status")
        if self.status_word is not None and self.status_word & SW_FAULT:
            return Health.degraded(f"canopen valve {self.node_id}: fault in status word "
                                   f"0x{self.status_word:04X}")
        return Health.good()

    def _close(self) -> None:
        try:
            self.network.notifier.stop(0.2)
        finally:
            self.network.notifier = None
