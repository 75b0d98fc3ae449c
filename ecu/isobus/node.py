"""A J1939 / ISO 11783 node: address claim (ISO 11783-5), requests, NACK, heartbeat.

Time is an argument everywhere: :meth:`Node.on_frame` and :meth:`Node.tick` take ``now``
(seconds, any monotonic origin) and frames go out through the injected ``send(frame, now)``
callable with the ``now`` of the call that sent them (one timestamp per send, never a second
clock read), so
tests and the simulator drive a node on a fake clock and the real runtime drives it from
``time.monotonic`` through :class:`ecu.isobus.runner.BusRunner`.

Address claim sequence:

1. ``start(now)``: wait a random delay of 0.6 ms x rand(0..255) (0..153 ms, from ``rng``);
2. send a Request for Address Claimed (PGN 60928) from the null address 254 to global;
3. wait 250 ms, recording every Address Claimed heard in an address table;
4. claim the preferred address unless a node with a lower NAME holds it; otherwise (when
   self-configurable) the first free address of ``address_range`` (default 128..247); with no
   address left, send Cannot Claim (Address Claimed from 254) and stop transmitting;
5. 250 ms after the claim the address is ours (:attr:`claimed`); only then are application
   messages (:meth:`transmit`) and the heartbeat sent.  The 250 ms are measured on the clock
   the bus sees (``bus_clock``, default: ``now``), from the moment the bus accepted the claim.

A claim step advances only when its frame was accepted by the bus: a send that fails is tried
again once (:data:`CLAIM_SEND_ATTEMPTS`); when it still fails the procedure goes back to the
random delay and starts over (counted in :attr:`NodeStats.claim_send_failed`), so a node whose
frames never reach the bus never believes it holds an address.

A claim of our address by another NAME is contested: the lower NAME wins; we re-send our claim
when we win and move (or give up) when we lose.  A Request for PGN 60928 is answered with our
claim (or Cannot Claim), a global one we sent ourselves included (J1939-81: a node that holds
an address answers every global Request for Address Claimed).  Malformed frames are counted in :attr:`stats` and never raise.
"""

from __future__ import annotations

import enum
import logging
import random
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping, MutableMapping

import can

from ecu import dbc as dbcmod
from ecu.dbc import GLOBAL_ADDRESS, NULL_ADDRESS, J1939Db, pgn_of
from ecu.errors import BusError, EcuError, InputError, ProtocolError
from ecu.isobus.name import Name
from ecu.isobus.states import AckControl
from ecu.ratelog import RepeatLimiter

log = logging.getLogger(__name__)

PGN_ADDRESS_CLAIMED = 60928
PGN_REQUEST = 59904
PGN_ACKNOWLEDGEMENT = 59392
PGN_HEARTBEAT = 61668

CONTENTION_S = 0.25
DELAY_STEP_S = 0.0006  # x rand 0..255 -> 0..153 ms
HEARTBEAT_PERIOD_S = 0.1
CLAIM_SEND_ATTEMPTS = 2  # a network-management frame the bus refused is sent once more

#: answers to requests: per PGN a token bucket of ANSWER_BURST answers refilled at
#: ANSWER_RATE_HZ; a request that finds no token is answered once the next token is there
#: (<= 100 ms later, inside the 200 ms response time of ISO 11783-3 / J1939-21), and every
#: request that arrives meanwhile is covered by that same broadcast answer.
ANSWER_BURST = 3
ANSWER_RATE_HZ = 10.0
#: NACKs (destination specific, one per requester) share one bucket; beyond it they are
#: dropped and counted (``NodeStats.nacks_suppressed``): a request storm never becomes a flood
NACK_BURST = 5
NACK_RATE_HZ = 20.0
MAX_PGN = 0x3FFFF

HB_INITIAL = 251
HB_MAX = 250
HB_ERROR = 254
HB_SHUTDOWN = 255


class ClaimState(enum.Enum):
    IDLE = "idle"                  # start() not called yet
    DELAY = "delay"                # random delay before the request for address claimed
    CONTENTION = "contention"      # 250 ms after the request, collecting claims
    CLAIMING = "claiming"          # claim sent, 250 ms before the address is ours
    CLAIMED = "claimed"            # address held: application messages allowed
    CANNOT_CLAIM = "cannot claim"  # no address: nothing but Cannot Claim is sent
    STOPPED = "stopped"            # shut down


@dataclass
class NodeStats:
    """Counters of one node (all monotonically increasing)."""

    sent: int = 0
    send_failed: int = 0
    dropped_unclaimed: int = 0
    malformed: int = 0
    claims_lost: int = 0
    claim_send_failed: int = 0   # claim steps whose frame the bus refused (procedure restarted)
    requests_answered: int = 0
    requests_coalesced: int = 0
    nacks_sent: int = 0
    nacks_suppressed: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    by_reason: dict[str, int] = field(default_factory=dict)

    def count(self, reason: str) -> None:
        self.by_reason[reason] = self.by_reason.get(reason, 0) + 1


class Periodic:
    """A fixed-rate schedule: due at start, then every ``period_s`` without drift."""

    def __init__(self, period_s: float) -> None:
        if not period_s > 0:
            raise InputError(f"period_s: expected > 0 s, got {period_s!r}")
        self.period_s = period_s
        self.next_s: float | None = None

    def reset(self) -> None:
        self.next_s = None

    def due(self, now: float) -> bool:
        """True (and schedule the next slot) when a send is due at ``now``."""
        if self.next_s is None:
            self.next_s = now + self.period_s
            return True
        if now + 1e-9 < self.next_s:
            return False
        self.next_s += self.period_s
        if self.next_s <= now:  # fell behind by more than a period: resynchronise
            self.next_s = now + self.period_s
        return True


class PeriodicSender:
    """A node application that broadcasts :meth:`frame` every ``period_s`` while ``node`` holds a
    claimed address (the schedule restarts after a loss); ``sent`` counts the frames the bus
    accepted.  Subclasses give :meth:`frame` and may add :meth:`after_slot`."""

    def __init__(self, node: "Node", period_s: float) -> None:
        self.node = node
        self._sched = Periodic(period_s)
        self.sent = 0

    def frame(self, now: float) -> can.Message | None:
        raise NotImplementedError

    def after_slot(self, now: float) -> None:
        """Called once per broadcast slot, after the frame."""

    def tick(self, now: float) -> None:
        if not self.node.claimed:
            self._sched.reset()
            return
        if self._sched.due(now):
            frame = self.frame(now)
            if frame is not None and self.node.transmit(frame, now):
                self.sent += 1
            self.after_slot(now)


class TokenBucket:
    """``burst`` tokens refilled at ``rate_hz``; :meth:`take` spends one if there is one."""

    def __init__(self, burst: int, rate_hz: float) -> None:
        self.burst = float(burst)
        self.rate_hz = rate_hz
        self.tokens = float(burst)
        self.t: float | None = None

    def _refill(self, now: float) -> None:
        if self.t is not None and now > self.t:
            self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate_hz)
        if self.t is None or now > self.t:
            self.t = now

    def take(self, now: float) -> bool:
        self._refill(now)
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False

    def ready_at(self, now: float) -> float:
        """When the next token is there (``now`` if one is)."""
        self._refill(now)
        return now if self.tokens >= 1.0 else now + (1.0 - self.tokens) / self.rate_hz


class AddressTable(MutableMapping[int, Name]):
    """Address -> NAME of every claim heard, with a NAME value -> address index, so that a
    claim (which moves a NAME) updates it in O(1) instead of a walk over every entry.
    :attr:`version` counts the changes (a reader may cache what it looked up until it moves)."""

    def __init__(self) -> None:
        self._by_addr: dict[int, Name] = {}
        self._by_value: dict[int, int] = {}
        self.version = 0

    def __getitem__(self, addr: int) -> Name:
        return self._by_addr[addr]

    def __setitem__(self, addr: int, name: Name) -> None:
        self.pop(addr, None)
        self.discard_name(name.value)
        self._by_addr[addr] = name
        self._by_value[name.value] = addr
        self.version += 1

    def __delitem__(self, addr: int) -> None:
        name = self._by_addr.pop(addr)
        self._by_value.pop(name.value, None)
        self.version += 1

    def __iter__(self) -> Iterator[int]:
        return iter(self._by_addr)

    def __len__(self) -> int:
        return len(self._by_addr)

    def __contains__(self, addr: object) -> bool:
        return addr in self._by_addr

    def discard_name(self, value: int) -> None:
        """Forget the address held by the NAME ``value`` (if any)."""
        addr = self._by_value.pop(value, None)
        if addr is not None:
            self._by_addr.pop(addr, None)
            self.version += 1

    def clear(self) -> None:
        self._by_addr.clear()
        self._by_value.clear()
        self.version += 1


Responder = Callable[[float], "can.Message | None"]
FrameHandler = Callable[[can.Message, float], None]


class Node:
    """One control function on the bus (see the module docstring for the claim procedure).

    :param name: our NAME.
    :param preferred_address: the address to claim first (0..253).
    :param send: ``send(frame, now)`` with every frame to transmit and the ``now`` it was sent
        at (e.g. ``BusRunner.send``, which stamps the frame with it); may raise
        :class:`can.CanError` or :class:`BusError`, which are counted, never propagated.
    :param rng: source of the random claim delay (inject a seeded ``random.Random`` in tests).
    :param address_range: inclusive range of addresses to move to when self-configurable.
    :param heartbeat: send the ISO 11783-7 heartbeat every 100 ms while claimed.
    :param bus_clock: the clock the bus sees (s); the 250 ms after our claim are measured on
        it from the moment the claim was accepted (default: the ``now`` of the calls).  Give
        it when the node's ``now`` is not the bus's time (a simulated clock paced to a real
        bus).
    """

    def __init__(self, name: Name, preferred_address: int,
                 send: Callable[[can.Message, float], Any],
                 rng: random.Random | None = None, *, address_range: tuple[int, int] = (128, 247),
                 heartbeat: bool = True, db: J1939Db | None = None, label: str = "node",
                 bus_clock: Callable[[], float] | None = None) -> None:
        if not 0 <= preferred_address <= 253:
            raise InputError(f"preferred_address: expected 0..253, got {preferred_address!r}")
        lo, hi = address_range
        if not 0 <= lo <= hi <= 253:
            raise InputError(f"address_range: expected 0 <= lo <= hi <= 253, got {address_range!r}")
        self.name = name
        self.preferred_address = preferred_address
        self.address_range = (lo, hi)
        self._send = send
        self._rng = rng if rng is not None else random.Random()
        self.db = db if db is not None else dbcmod.load("isobus")
        self.label = label
        self.state = ClaimState.IDLE
        self._address: int | None = None
        self._deadline: float | None = None
        self._cannot_claim_at: float | None = None
        self._bus_clock = bus_clock
        self._claim_on_bus_at: float | None = None   # bus time the claim was accepted
        self.address_table = AddressTable()
        self._answer_buckets: dict[int, TokenBucket] = {}
        self._pending_answers: dict[int, float] = {}   # PGN -> when to send the answer
        self._nack_bucket = TokenBucket(NACK_BURST, NACK_RATE_HZ)
        self.stats = NodeStats()
        self._warn = RepeatLimiter(log)     # a bus refusing every frame: a line per 5 s
        self._responders: dict[int, Responder] = {}
        self._handlers: dict[int | None, list[FrameHandler]] = {}
        self._apps: list[Any] = []
        self.heartbeat_enabled = heartbeat
        self.heartbeat_error = False
        self._hb = Periodic(HEARTBEAT_PERIOD_S)
        self._hb_seq: int | None = None
        self.on_state_change: list[Callable[["Node", ClaimState, float], None]] = []
        self._name_value = name.value
        if heartbeat:
            self._responders[PGN_HEARTBEAT] = self._heartbeat_frame

    # ------------------------------------------------------------------ properties
    @property
    def address(self) -> int | None:
        """Our source address while claiming or claimed, else None."""
        return self._address if self.state in (ClaimState.CLAIMING, ClaimState.CLAIMED) else None

    @property
    def claimed(self) -> bool:
        """True when the address is ours and application messages may be sent."""
        return self.state is ClaimState.CLAIMED

    def is_known_source(self, sa: int) -> bool:
        """True when ``sa`` belongs to a node that claimed it (as far as we heard)."""
        return sa in self.address_table

    # ------------------------------------------------------------------ registration
    def produce(self, pgn: int, responder: Responder) -> None:
        """Declare that we produce ``pgn``; ``responder(now)`` builds the answer to a request."""
        self._responders[pgn] = responder

    def subscribe(self, pgn: int | None, handler: FrameHandler) -> None:
        """Call ``handler(frame, now)`` for each received frame of ``pgn`` (None = all)."""
        self._handlers.setdefault(pgn, []).append(handler)

    def add_app(self, app: Any) -> None:
        """Tick ``app.tick(now)`` after network management on every :meth:`tick`."""
        self._apps.append(app)

    @property
    def produced_pgns(self) -> frozenset[int]:
        return frozenset(self._responders) | {PGN_ADDRESS_CLAIMED}

    # ------------------------------------------------------------------ sending
    def _emit(self, frame: can.Message, now: float) -> bool:
        frame.timestamp = now  # the runner's send() adds its log offset
        try:
            self._send(frame, now)
        except (can.CanError, EcuError, OSError) as e:
            self.stats.send_failed += 1
            self._warn.warn(now, "send failed", f"{self.label}: send failed: {e}")
            return False
        self.stats.sent += 1
        return True

    def _emit_nm(self, frame: can.Message, now: float) -> bool:
        """Send a network-management frame, once more if the bus refused it."""
        for _ in range(CLAIM_SEND_ATTEMPTS):
            if self._emit(frame, now):
                return True
        return False

    def _bus_now(self, now: float) -> float:
        return self._bus_clock() if self._bus_clock is not None else now

    def _quiet_over(self, now: float) -> bool:
        """250 ms have passed on the bus's clock since the bus accepted our claim."""
        at = self._claim_on_bus_at
        return at is None or self._bus_now(now) - at >= CONTENTION_S - 1e-9

    def _claim_failed(self, now: float, what: str) -> None:
        """A claim step's frame did not reach the bus: back to the random delay."""
        self.stats.claim_send_failed += 1
        log.warning("%s: %s not accepted by the bus: claiming again after the delay",
                    self.label, what)
        self._address = None
        self.start(now)

    def _claim_frame(self, source: int) -> can.Message:
        msg = self.db.message("AddressClaimed")
        frame = self.db.encode("AddressClaimed", msg.decode(self.name.to_bytes(), decode_choices=False,
                                                             scaling=False), source=source)
        return frame

    def encode(self, name: str, signals: Mapping[str, Any], db: J1939Db | None = None,
               destination: int = GLOBAL_ADDRESS, priority: int | None = None) -> can.Message:
        """Build a frame of message ``name`` from our current address (raises if we have none)."""
        if self._address is None or self.state is not ClaimState.CLAIMED:
            raise BusError(f"{self.label}: no address claimed (state {self.state.value})")
        return (db or self.db).encode(name, signals, source=self._address, priority=priority,
                                      destination=destination)

    def transmit(self, frame: can.Message, now: float) -> bool:
        """Send an application frame (its source address is replaced by ours).

        Returns False (and counts it) when we hold no address: nothing but network management
        goes out before the claim completes.
        """
        if self.state is not ClaimState.CLAIMED or self._address is None:
            self.stats.dropped_unclaimed += 1
            return False
        frame.arbitration_id = (frame.arbitration_id & ~0xFF) | self._address
        frame.is_extended_id = True
        return self._emit(frame, now)

    def request(self, pgn: int, now: float, destination: int = GLOBAL_ADDRESS) -> bool:
        """Send a Request for ``pgn`` (only while claimed).

        A global Request for Address Claimed is answered by us too (J1939-81): our claim
        follows the request, as every other node's does.
        """
        if not self.claimed:
            self.stats.dropped_unclaimed += 1
            return False
        ok = self.transmit(self.encode("Request", {"RequestedPGN": pgn},
                                       destination=destination), now)
        if ok and pgn == PGN_ADDRESS_CLAIMED and destination == GLOBAL_ADDRESS:
            self.stats.requests_answered += 1
            self._emit_nm(self._claim_frame(self._address), now)  # type: ignore[arg-type]
        return ok

    # ------------------------------------------------------------------ lifecycle
    def start(self, now: float) -> None:
        """Begin the address claim procedure (random delay first)."""
        self._set_state(ClaimState.DELAY, now)
        self._deadline = now + DELAY_STEP_S * self._rng.randint(0, 255)

    def shutdown(self, now: float) -> None:
        """Send the heartbeat's graceful-shutdown value (255) and stop transmitting."""
        if self.claimed and self.heartbeat_enabled:
            self._send_heartbeat(now, HB_SHUTDOWN)
        self._set_state(ClaimState.STOPPED, now)

    def _set_state(self, state: ClaimState, now: float) -> None:
        if state is self.state:
            return
        old, self.state = self.state, state
        log.info("%s: address claim %s -> %s (address %s)", self.label, old.value, state.value,
                 self._address)
        if state is not ClaimState.CLAIMED:
            self._hb.reset()
        for cb in list(self.on_state_change):
            cb(self, state, now)

    def next_due(self) -> float | None:
        """When :meth:`tick` next has something to do (claim timer, Cannot Claim answer,
        heartbeat, an app's ``next_due()``); None = nothing scheduled."""
        st = self.state
        due = []
        if st in (ClaimState.DELAY, ClaimState.CONTENTION, ClaimState.CLAIMING):
            due.append(self._deadline)
        if st is ClaimState.CANNOT_CLAIM:
            due.append(self._cannot_claim_at)
        if st is ClaimState.CLAIMED and self.heartbeat_enabled:
            due.append(self._hb.next_s)
        due += [app.next_due() for app in self._apps if hasattr(app, "next_due")]
        due = [d for d in due if d is not None]
        return min(due) if due else None

    def tick(self, now: float) -> None:
        """Advance timers: claim procedure, Cannot Claim, heartbeat, then the apps."""
        self._warn.flush(now)
        st = self.state
        if st is ClaimState.DELAY and now >= self._deadline:  # type: ignore[operator]
            if self._emit_nm(self.db.encode("Request", {"RequestedPGN": PGN_ADDRESS_CLAIMED},
                                            source=NULL_ADDRESS), now):
                self._set_state(ClaimState.CONTENTION, now)
                self._deadline = now + CONTENTION_S
            else:
                self._claim_failed(now, "request for address claimed")
        elif st is ClaimState.CONTENTION and now >= self._deadline:  # type: ignore[operator]
            self._claim_best(now)
        elif st is ClaimState.CLAIMING and now >= self._deadline and self._quiet_over(now):
            self._set_state(ClaimState.CLAIMED, now)
        if self.state is ClaimState.CANNOT_CLAIM and self._cannot_claim_at is not None \
                and now >= self._cannot_claim_at:
            self._cannot_claim_at = None
            self._emit_nm(self._claim_frame(NULL_ADDRESS), now)
        if self.state is ClaimState.CLAIMED:
            if self.heartbeat_enabled and self._hb.due(now):
                self._send_heartbeat(now)
        if self._pending_answers:
            self._send_pending_answers(now)
        for app in self._apps:
            app.tick(now)

    # ------------------------------------------------------------------ address choice
    def _free(self, addr: int) -> bool:
        holder = self.address_table.get(addr)
        return holder is None or holder.value == self._name_value

    def _claim_best(self, now: float, exclude: int | None = None) -> None:
        pref = self.preferred_address
        holder = self.address_table.get(pref)
        choice: int | None = None
        if pref != exclude and (holder is None or holder.value >= self._name_value):
            choice = pref
        elif self.name.self_configurable:
            lo, hi = self.address_range
            for a in range(lo, hi + 1):
                if a != exclude and a != pref and self._free(a):
                    choice = a
                    break
        if choice is None:
            self._address = None
            self._set_state(ClaimState.CANNOT_CLAIM, now)
            log.warning("%s: cannot claim an address", self.label)
            self._emit_nm(self._claim_frame(NULL_ADDRESS), now)
            return
        if not self._emit_nm(self._claim_frame(choice), now):
            self._claim_failed(now, f"address claim of {choice}")
            return
        self._address = choice
        self._claim_on_bus_at = self._bus_now(now)
        self._deadline = now + CONTENTION_S
        self._set_state(ClaimState.CLAIMING, now)

    # ------------------------------------------------------------------ receive
    def on_frame(self, frame: can.Message, now: float) -> None:
        """Handle one received frame. Never raises (malformed frames are counted)."""
        try:
            self._on_frame(frame, now)
        except ProtocolError as e:
            self.stats.malformed += 1
            self.stats.count("malformed")
            log.debug("%s: malformed frame ignored: %s", self.label, e)
        except Exception:  # a bug must not kill the receive loop
            self.stats.malformed += 1
            self.stats.count("exception")
            log.exception("%s: error handling frame %s", self.label, frame)

    def _on_frame(self, frame: can.Message, now: float) -> None:
        if frame.is_error_frame:
            self.stats.error_frames += 1
            self.stats.count("error frame")
            return
        if frame.is_remote_frame:
            self.stats.remote_frames += 1
            self.stats.count("remote frame")
            return
        if not frame.is_extended_id:
            return
        fid = frame.arbitration_id
        pgn = pgn_of(fid)
        sa = fid & 0xFF
        if pgn == PGN_ADDRESS_CLAIMED:
            self._on_claim(frame, sa, now)
        elif pgn == PGN_REQUEST:
            self._on_request(frame, sa, now)
        for handler in self._handlers.get(pgn, []) + self._handlers.get(None, []):
            handler(frame, now)

    def _on_claim(self, frame: can.Message, sa: int, now: float) -> None:
        other = Name.from_bytes(bytes(frame.data))
        if other.value == self._name_value:
            return  # our own claim echoed back
        self.address_table.discard_name(other.value)  # O(1): the NAME moved or left
        if sa == NULL_ADDRESS:
            return  # someone's Cannot Claim
        ours = self.state in (ClaimState.CLAIMING, ClaimState.CLAIMED) and self._address == sa
        if not ours:
            self.address_table[sa] = other
            return
        if self._name_value < other.value:
            log.info("%s: defending address %d against %s", self.label, sa, other)
            self._emit_nm(self._claim_frame(sa), now)
            return
        log.warning("%s: lost address %d to %s", self.label, sa, other)
        self.address_table[sa] = other
        self.stats.claims_lost += 1
        self._claim_best(now, exclude=sa)

    def _on_request(self, frame: can.Message, sa: int, now: float) -> None:
        if len(frame.data) < 3:
            raise ProtocolError(f"Request: expected 3 data bytes, got {len(frame.data)}")
        dest = (frame.arbitration_id >> 8) & 0xFF
        pgn = int.from_bytes(bytes(frame.data[:3]), "little")  # checked against the DBC below
        dec = self.db.decode(frame, strict_length=False)
        if dec is not None:
            pgn = int(dec.signals["RequestedPGN"])
        if pgn > MAX_PGN:
            raise ProtocolError(f"Request: RequestedPGN {pgn:#x} outside 0..{MAX_PGN:#x}")
        if dest not in (GLOBAL_ADDRESS,) and dest != self._address:
            return
        if self.state in (ClaimState.CLAIMING, ClaimState.CLAIMED) and sa == self._address:
            return  # our own request echoed back
        if pgn == PGN_ADDRESS_CLAIMED:
            if self.state in (ClaimState.CLAIMING, ClaimState.CLAIMED):
                self._answer(pgn, now)
            elif self.state is ClaimState.CANNOT_CLAIM:
                self._cannot_claim_at = now + DELAY_STEP_S * self._rng.randint(0, 255)
            return
        if not self.claimed:
            return
        if pgn in self._responders:
            self._answer(pgn, now)
            return
        if dest == self._address:
            if not self._nack_bucket.take(now):
                self.stats.nacks_suppressed += 1
                return
            if self.transmit(self.encode("Acknowledgement", {
                    "ControlByte": int(AckControl.NACK), "GroupFunctionValue": 255,
                    "AddressAcknowledged": sa, "AcknowledgedPGN": pgn}), now):
                self.stats.nacks_sent += 1

    def _answer(self, pgn: int, now: float) -> None:
        """Answer a request for ``pgn`` now, or once the PGN's answer bucket has a token again
        (one answer, a broadcast, covers every request that arrived meanwhile)."""
        if pgn in self._pending_answers:
            self.stats.requests_coalesced += 1
            return
        bucket = self._answer_buckets.get(pgn)
        if bucket is None:
            bucket = self._answer_buckets[pgn] = TokenBucket(ANSWER_BURST, ANSWER_RATE_HZ)
        if bucket.take(now):
            self._send_answer(pgn, now)
        else:
            self.stats.requests_coalesced += 1
            self._pending_answers[pgn] = bucket.ready_at(now)

    def _send_answer(self, pgn: int, now: float) -> None:
        if pgn == PGN_ADDRESS_CLAIMED:
            if self.state in (ClaimState.CLAIMING, ClaimState.CLAIMED):
                self.stats.requests_answered += 1
                self._emit_nm(self._claim_frame(self._address), now)  # type: ignore[arg-type]
            return
        responder = self._responders.get(pgn)
        if responder is None or not self.claimed:
            return
        reply = responder(now)
        if reply is not None:
            self.stats.requests_answered += 1
            self.transmit(reply, now)

    def _send_pending_answers(self, now: float) -> None:
        for pgn, due in list(self._pending_answers.items()):
            if now + 1e-9 >= due and self._answer_buckets[pgn].take(now + 1e-9):
                del self._pending_answers[pgn]
                self._send_answer(pgn, now)

    # ------------------------------------------------------------------ heartbeat
    def _next_hb_seq(self) -> int:
        if self._hb_seq is None:
            self._hb_seq = HB_INITIAL
        elif self._hb_seq >= HB_MAX:
            self._hb_seq = 0
        else:
            self._hb_seq += 1
        return self._hb_seq

    def _heartbeat_frame(self, now: float) -> can.Message | None:
        seq = HB_ERROR if self.heartbeat_error else self._next_hb_seq()
        return self.encode("Heartbeat", {"HeartbeatSequenceNumber": seq})

    def _send_heartbeat(self, now: float, value: int | None = None) -> None:
        if value is None:
            frame = self._heartbeat_frame(now)
        else:
            frame = self.encode("Heartbeat", {"HeartbeatSequenceNumber": value})
        if frame is not None:
            self.transmit(frame, now)
