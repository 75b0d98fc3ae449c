"""CANopen output: a CiA 408 style proportional valve driven with python ``canopen``.

Set-up: NMT pre-operational, SDO write device mode ``0x6042 = 1`` (set-point via bus) and
control word ``0x6040 = 0x0007`` (D|H|M: enable, release hold, device mode active), then NMT
start.  The SDO round trips (up to ``SDO_TIMEOUT_S`` each) run in a thread of their own,
started from :meth:`tick` when the valve's heartbeat first comes (or comes back, or the valve
booted); :meth:`tick` only starts it and takes its result, so the control step never waits
for an SDO.  While the set-up runs or after it failed (retried ``RETRY_S`` after each start)
the output is not ready: its commands do not go out (``sent=False``), health is FAILED, the
runtime holds neutral, and it recovers by itself.  Where the output is with the valve is one
:class:`ValveState` (:attr:`CanopenValveOutput.state`).

In operation the valve set-point ``0x6300.1`` (with the control word) goes out by RPDO1 every
command; the status word ``0x6041`` and actual value ``0x6301.1`` come back by TPDO1; the
valve's heartbeat is consumed: none for ``hitch.heartbeat_timeout_s`` -> LOST (FAILED,
neutral), and the set-up runs again when the valve comes back.  A fault latched in the valve
(its status word's fault bit, e.g. after its own RPDO deadline fired during a bus hiccup) is
reset by the output itself: the next RPDO carries the fault-reset bit (one frame: a rising
edge), repeated every ``FAULT_RESET_S`` while the fault stays; health is DEGRADED until the
status word is clear.  A tick that comes after a stall of our own (more than half the
heartbeat timeout since the last one) does not declare the heartbeat lost (STALL_CHECK): the
next tick does, if no heartbeat came meanwhile.  Scaling: 16384 = 100 % (``dbc/valve.eds``).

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

import enum
import logging
import threading
from pathlib import Path
from typing import Any, Callable

import can
import canopen
from canopen.sdo.exceptions import SdoError   # canopen exports only its two subclasses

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


class ValveState(enum.Enum):
    """Where the output is with the valve (its value is the health reason)."""

    WAITING = "no heartbeat yet"                          # never heard the valve
    SETTING_UP = "setting up (SDO)"                       # set-up thread running
    SETUP_FAILED = "set-up failed"                        # retried RETRY_S after its start
    OPERATIONAL = "operational"                           # commands go out by RPDO1
    STALL_CHECK = "heartbeat late after a stall of ours"  # operational; decided next tick
    LOST = "heartbeat lost"                               # none for heartbeat_timeout_s


#: the states in which commands go out
READY = frozenset({ValveState.OPERATIONAL, ValveState.STALL_CHECK})


def eds_path(cfg: HitchConfig) -> Path:
    """The valve EDS: ``hitch.canopen_eds`` or ``dbc/valve.eds``."""
    return Path(cfg.canopen_eds) if cfg.canopen_eds else dbc_dir() / "valve.eds"


def raw_for_percent(pct: float) -> int:
    """% (-100..100) -> 0x6300 raw (16384 = 100 %)."""
    return int(round(max(-100.0, min(100.0, pct)) / 100.0 * FULL_SCALE))


def percent_for_raw(raw: int) -> float:
    return raw * 100.0 / FULL_SCALE


class SetupJob:
    """One valve set-up in a daemon thread of its own: ``steps`` are called in turn until one
    raises or :meth:`cancel` was called; :attr:`done` is set at the end, :attr:`error` names
    what failed (None = set up)."""

    def __init__(self, steps: list[Callable[[], None]], name: str) -> None:
        self.error: str | None = None
        self.done = threading.Event()
        self._cancelled = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(steps,), name=name, daemon=True)
        self.thread.start()

    def _run(self, steps: list[Callable[[], None]]) -> None:
        try:
            for step in steps:
                if self._cancelled.is_set():
                    self.error = "cancelled"
                    return
                step()
        except (SdoError, can.CanError, OSError) as e:
            self.error = f"valve setup failed: {e}"
        except Exception as e:  # a bug in a step must not end silently in a thread
            log.exception("canopen valve set-up: unexpected error")
            self.error = f"valve setup failed: {type(e).__name__}: {e}"
        finally:
            self.done.set()

    def cancel(self) -> None:
        """Skip the steps not started yet (the result is then ignored)."""
        self._cancelled.set()

    @property
    def cancelled(self) -> bool:
        return self._cancelled.is_set()


class CanopenValveOutput(HitchOutput):
    """See the module docstring. ``bus`` is an open python-can bus (the caller shuts it down)."""

    kind = "canopen"
    # the CANopen network has node ids, not claimed addresses, but the valve shares the ISOBUS
    # segment: it is commanded only once our address claim is complete, like the J1939 hitch
    needs_address = True
    on_bus = True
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
        self.state = ValveState.WAITING
        self.heartbeat_at: float | None = None
        self.status_at: float | None = None
        self.status_word: int | None = None
        self.actual_pct: float | None = None
        self.last_error = "not set up yet"
        self.setups = 0                    # set-ups that succeeded
        self.setup_attempts = 0            # set-up threads started
        self._job: SetupJob | None = None
        self._restart = False              # a set-up is wanted once the running one ended
        self._setup_started_at: float | None = None
        self._reset_next = False           # the next RPDO carries the fault-reset bit
        self._serviced_at: float | None = None
        self._last_fault_reset: float | None = None
        self.fault_resets = 0

    @property
    def ready(self) -> bool:
        """Set up and heard: commands go out."""
        return self.state in READY

    def _set_state(self, state: ValveState) -> None:
        if state is not self.state:
            log.debug("canopen valve %d: %s -> %s", self.node_id, self.state.name, state.name)
            self.state = state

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

    # -- set-up (its steps run in the SetupJob thread) ----------------------------------------
    def _setup_steps(self) -> list[Callable[[], None]]:
        node = self.node

        def nmt(state: str) -> Callable[[], None]:
            return lambda: setattr(node.nmt, "state", state)

        def sdo(index: int, value: int) -> Callable[[], None]:
            return lambda: setattr(node.sdo[index], "raw", value)

        return [nmt("PRE-OPERATIONAL"), sdo(0x6042, 1), sdo(0x6040, CW_ACTIVE | CW_RESET_FAULT),
                sdo(0x6040, CW_ACTIVE), nmt("OPERATIONAL")]

    def _start_setup(self, now: float) -> None:
        """SETTING_UP; the set-up thread starts now, or when the one still running ended."""
        self._set_state(ValveState.SETTING_UP)
        self._setup_started_at = now
        if self._job is not None and not self._job.done.is_set():
            self._job.cancel()
            self._restart = True
            return
        self._job = SetupJob(self._setup_steps(), f"canopen-setup-{self.node_id}")
        self.setup_attempts += 1

    def _take_setup_result(self, now: float) -> None:
        """A set-up thread that ended: OPERATIONAL or SETUP_FAILED (never waits)."""
        job = self._job
        if job is None or not job.done.is_set():
            return
        self._job = None
        if self._restart:
            self._restart = False
            if self.state is ValveState.SETTING_UP:
                self._start_setup(now)
            return
        if self.state is not ValveState.SETTING_UP or job.cancelled:
            return      # an abandoned set-up (the valve was lost meanwhile)
        if job.error:
            self.last_error = job.error
            self._set_state(ValveState.SETUP_FAILED)
            log.warning("canopen valve %d: %s", self.node_id, job.error)
            return
        self.setups += 1
        self.last_error = ""
        self._set_state(ValveState.OPERATIONAL)
        log.info("canopen valve %d: operational, bus set-point mode", self.node_id)

    def wait_setup(self, timeout_s: float) -> bool:
        """Block until no set-up thread is running (True) or ``timeout_s`` passed: for the
        simulator's barrier and tests, which want set-ups done in zero simulated time.  The
        control path never calls it."""
        job = self._job
        return job is None or job.done.wait(timeout_s)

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
        self._take_setup_result(now)
        if hb != self._seen_hb:
            self._seen_hb = hb
            if self.state in (ValveState.WAITING, ValveState.LOST) or hb_state == 0:
                self._start_setup(now)   # (re)appeared or booted: set it up again
            self.heartbeat_at = now
        if tp != self._seen_tpdo and tpdo is not None:
            self._seen_tpdo = tp
            self._on_status(now, *tpdo)
        self._check_heartbeat(now)

    def _on_status(self, now: float, status_word: int, raw: int) -> None:
        self.status_at = now
        self.status_word = status_word
        self.actual_pct = percent_for_raw(raw)
        if (self.ready and status_word & SW_FAULT
                and (self._last_fault_reset is None
                     or now - self._last_fault_reset >= FAULT_RESET_S)):
            self._last_fault_reset = now
            self._reset_next = True
            self.fault_resets += 1
            log.warning("canopen valve %d: fault in status word 0x%04X, resetting it",
                        self.node_id, status_word)

    def _check_heartbeat(self, now: float) -> None:
        """The heartbeat timeout (with the stall check) and the set-up retry."""
        stalled = (self._serviced_at is not None
                   and now - self._serviced_at > self.cfg.heartbeat_timeout_s / 2)
        self._serviced_at = now
        st = self.state
        lost = self.heartbeat_at is None or now - self.heartbeat_at > self.cfg.heartbeat_timeout_s
        if not lost:
            if st is ValveState.STALL_CHECK:
                self._set_state(ValveState.OPERATIONAL)
            elif st is ValveState.SETUP_FAILED and (self._setup_started_at is None
                                                    or now - self._setup_started_at >= RETRY_S):
                self._start_setup(now)
            return
        if st is ValveState.OPERATIONAL and stalled:
            # We were not running (a host stall), so heartbeats may still wait in the notifier:
            # decide on the next tick, once (a slow caller cannot postpone the loss for ever).
            self._set_state(ValveState.STALL_CHECK)
            return
        if st in (ValveState.WAITING, ValveState.LOST):
            return
        if self._job is not None:
            self._job.cancel()
        self._restart = False
        self.last_error = "valve heartbeat lost"
        self._set_state(ValveState.LOST)
        if st in READY and not self.in_neutral:
            self.neutral(now, "valve heartbeat lost")

    def _transport_health(self, now: float) -> Health:
        name = f"canopen valve {self.node_id}"
        st = self.state
        if st is ValveState.WAITING or self.heartbeat_at is None:
            return Health.failed(f"{name}: {ValveState.WAITING.value}")
        if st is ValveState.STALL_CHECK:
            return Health.degraded(f"{name}: {st.value}")
        if st is ValveState.LOST or now - self.heartbeat_at > self.cfg.heartbeat_timeout_s:
            return Health.failed(f"{name}: {ValveState.LOST.value}")
        if st is ValveState.SETTING_UP:
            return Health.failed(f"{name}: {st.value}")
        if st is ValveState.SETUP_FAILED:
            return Health.failed(f"{name}: {self.last_error}")
        if self.status_at is None or now - self.status_at > self.cfg.status_timeout_s:
            return Health.degraded(f"{name}: no TPDO status")
        if self.status_word is not None and self.status_word & SW_FAULT:
            return Health.degraded(f"{name}: fault in status word 0x{self.status_word:04X}")
        return Health.good()

    def _close(self) -> None:
        job = self._job
        if job is not None:
            job.cancel()
            job.thread.join(0.5)    # its SDO waits end within SDO_TIMEOUT_S
        try:
            self.network.notifier.stop(0.2)
        finally:
            self.network.notifier = None
