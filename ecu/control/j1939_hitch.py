"""J1939 hitch controller output: our own command and status messages (``dbc/hitch.dbc``).

* ``HitchCommand`` -- Proprietary A (PGN 0xEF00) addressed to the hitch controller's claimed
  address: set-point in % (lateral position or valve command, ``hitch.j1939_mode``), mode,
  rolling counter, checksum.  Sent every control period; neutral = mode Neutral, set-point 0.
  What the set-point means (``hitch.j1939_mode``):

  - ``lateral`` (mode 1, default): a *position* set-point, the actuator position in % of half
    stroke (+ = right; on the stabilizer rig the cylinder, +-100 % = +-75 deg).  The controller
    closes its own position loop (valve proportional to the position error, with a deadband)
    and holds there: the same contract as the analog Auto-Guide, whose guidance voltage is an
    angle set-point.  ``u`` maps to it at ``hitch.j1939_percent_per_unit`` (0.67 %/unit =
    the analog path's 0.505 deg/unit), clamped to +-100 %.
  - ``valve`` (mode 2): a *flow* command in % of full valve flow (+ = moving right); the
    controller applies it as it is, so the actuator moves at that fraction of its full speed
    and the ECU's loop must integrate (this needs other gains than the lateral mode).

* ``HitchStatus`` -- Proprietary B (PGN 0xFF48) broadcast by the controller: position, mode,
  fault, valve, counter, checksum.

Checksum (documented in the DBC): ``(sum of payload bytes 0..6 as transmitted + sender's source
address) mod 256``.  Payloads are encoded and decoded only through :mod:`ecu.dbc`.
The controller's address comes from address claim: by default the output looks in its
:class:`ecu.isobus.node.Node`'s address table for a NAME whose function is
``hitch.controller_name_function`` (130, rear hitch control); a ``controller_address`` callable
may be given instead.
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass
from typing import Any, Callable

import can

from ecu import dbc as dbcmod
from ecu.control.config import HitchConfig
from ecu.control.hitch import HitchOutput, OutputCommand
from ecu.dbc import J1939Db, decode_checked, encode_checked
from ecu.errors import ConfigError, ProtocolError
from ecu.health import Health

log = logging.getLogger(__name__)

COMMAND = "HitchCommand"
STATUS = "HitchStatus"


class HitchMode(enum.IntEnum):
    NEUTRAL = 0
    LATERAL_SETPOINT = 1
    VALVE_COMMAND = 2
    NOT_AVAILABLE = 15


class HitchFault(enum.IntEnum):
    NONE = 0
    COMMAND_TIMEOUT = 1
    BAD_COMMAND = 2
    HARDWARE = 3
    NOT_AVAILABLE = 15


def hitch_db() -> J1939Db:
    return dbcmod.load("hitch")


def build_hitch_command(db: J1939Db, setpoint_pct: float, mode: HitchMode, counter: int,
                        source: int, destination: int) -> can.Message:
    """A HitchCommand frame from ``source`` to the controller at ``destination``."""
    return encode_checked(db, COMMAND, {"HitchSetpoint": round(setpoint_pct, 2),
                                "HitchCommandMode": int(mode),
                                "HitchCommandCounter": counter & 0xF},
                  "HitchCommandChecksum", source, destination)


def build_hitch_status(db: J1939Db, position_pct: float, mode: HitchMode, fault: HitchFault,
                       valve_pct: float, counter: int, source: int) -> can.Message:
    """A HitchStatus frame (broadcast) from the controller at ``source``."""
    return encode_checked(db, STATUS, {"HitchPosition": round(position_pct, 2),
                               "HitchStatusMode": int(mode), "HitchFault": int(fault),
                               "HitchValve": round(valve_pct, 2),
                               "HitchStatusCounter": counter & 0xF},
                  "HitchStatusChecksum", source)


@dataclass(frozen=True)
class HitchCommandMsg:
    setpoint_pct: float
    mode: HitchMode
    counter: int
    source: int
    destination: int


@dataclass(frozen=True)
class HitchStatusMsg:
    position_pct: float
    mode: HitchMode
    fault: HitchFault
    valve_pct: float
    counter: int
    source: int


def _enum(cls, v: Any):
    try:
        return cls(int(v))
    except ValueError:
        raise ProtocolError(f"{cls.__name__}: unknown value {v}") from None


def parse_hitch_command(db: J1939Db, frame: can.Message) -> HitchCommandMsg | None:
    """Decode and verify a HitchCommand (None for other PGNs; ProtocolError if corrupt)."""
    d = decode_checked(db, frame, COMMAND, "HitchCommandChecksum")
    if d is None:
        return None
    s = d.signals
    return HitchCommandMsg(float(s["HitchSetpoint"]), _enum(HitchMode, s["HitchCommandMode"]),
                           int(s["HitchCommandCounter"]), d.source, d.destination)


def parse_hitch_status(db: J1939Db, frame: can.Message) -> HitchStatusMsg | None:
    """Decode and verify a HitchStatus (None for other PGNs; ProtocolError if corrupt)."""
    d = decode_checked(db, frame, STATUS, "HitchStatusChecksum")
    if d is None:
        return None
    s = d.signals
    return HitchStatusMsg(float(s["HitchPosition"]), _enum(HitchMode, s["HitchStatusMode"]),
                          _enum(HitchFault, s["HitchFault"]), float(s["HitchValve"]),
                          int(s["HitchStatusCounter"]), d.source)


class J1939HitchOutput(HitchOutput):
    """Commands a J1939 hitch controller through our isobus node (see the module docstring).

    ``node`` needs ``address``, ``claimed``, ``transmit(frame, now)``, ``subscribe(pgn, fn)`` and
    ``address_table: dict[int, Name]`` (:class:`ecu.isobus.node.Node`).
    """

    kind = "j1939"
    needs_address = True
    on_bus = True

    @classmethod
    def build(cls, cfg: HitchConfig, *, node: Any = None,
              controller_address: Callable[[], int | None] | None = None,
              **_: Any) -> "J1939HitchOutput":
        """On our isobus ``node`` (frames out through it; it hands us the status frames)."""
        if node is None:
            raise ConfigError("hitch.output: j1939 needs an isobus node (node=...)")
        return cls(cfg, node, controller_address=controller_address)

    def __init__(self, cfg: HitchConfig, node: Any,
                 controller_address: Callable[[], int | None] | None = None,
                 db: J1939Db | None = None) -> None:
        super().__init__(cfg)
        self.percent_per_unit = cfg.j1939_percent_per_unit   # u -> set-point %
        self.node = node
        self.db = db or hitch_db()
        self._lookup = controller_address or self._from_claims
        self.mode = (HitchMode.LATERAL_SETPOINT if cfg.j1939_mode == "lateral"
                     else HitchMode.VALVE_COMMAND)
        self._counter = 0
        self.status: HitchStatusMsg | None = None
        self.status_at: float | None = None
        self._last_status_counter: int | None = None
        self.bad_status = 0
        self.stale_status = 0
        self.unsent = 0
        self._controller_cache: tuple[Any, int | None] = (None, None)
        node.subscribe(self.db.pgn(STATUS), self.on_frame)

    def _from_claims(self) -> int | None:
        """The lowest address claimed by a NAME of ``hitch.controller_name_function``; looked
        up again only when the node's address table changed (its ``version``)."""
        table = getattr(self.node, "address_table", {})
        version = (id(table), getattr(table, "version", None))
        if version[1] is not None and self._controller_cache[0] == version:
            return self._controller_cache[1]
        sa = next((a for a, name in sorted(table.items())
                   if name.function == self.cfg.controller_name_function), None)
        self._controller_cache = (version, sa)
        return sa

    @property
    def controller_address(self) -> int | None:
        return self._lookup()

    def on_frame(self, frame: can.Message, now: float) -> None:
        """Take a HitchStatus from the controller (other frames are ignored)."""
        try:
            st = parse_hitch_status(self.db, frame)
        except ProtocolError as e:
            self.bad_status += 1
            log.debug("hitch status rejected: %s", e)
            return
        if st is None or st.source != self.controller_address:
            return
        if st.counter == self._last_status_counter:
            self.stale_status += 1
            return
        self._last_status_counter = st.counter
        self.status = st
        self.status_at = now

    def _send(self, pct: float, mode: HitchMode, now: float) -> bool:
        dest = self.controller_address
        src = self.node.address
        if dest is None or src is None or not self.node.claimed:
            self.unsent += 1
            return False
        frame = build_hitch_command(self.db, pct, mode, self._counter, src, dest)
        self._counter = (self._counter + 1) & 0xF
        ok = bool(self.node.transmit(frame, now))
        if not ok:
            self.unsent += 1
        return ok

    def _send_command(self, u: float, now: float) -> OutputCommand:
        pct = self.percent_for(u)
        return OutputCommand(now, u, False, "", percent=pct, sent=self._send(pct, self.mode, now))

    def _send_neutral(self, now: float, reason: str) -> OutputCommand:
        return OutputCommand(now, None, True, reason, percent=0.0,
                             sent=self._send(0.0, HitchMode.NEUTRAL, now))

    def _service(self, now: float) -> None:
        pass  # frames arrive through the node's subscription

    def _transport_health(self, now: float) -> Health:
        if not self.node.claimed:
            return Health.failed("j1939 hitch: our address is not claimed")
        if self.controller_address is None:
            return Health.failed("j1939 hitch: no hitch controller "
                                 f"(NAME function {self.cfg.controller_name_function}) on the bus")
        if self.status_at is None or now - self.status_at > self.cfg.status_timeout_s:
            return Health.degraded("j1939 hitch: no status from the controller")
        if self.status.fault is not HitchFault.NONE:
            return Health.degraded(f"j1939 hitch: controller fault {self.status.fault.name}")
        return Health.good()
