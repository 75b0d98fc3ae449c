"""The DBC files in ``dbc/`` are the one source of truth for CAN payloads.

This module loads them and encodes/decodes J1939 messages through cantools only.  It adds what
cantools leaves out for J1939:

* lookup by PGN (so a frame matches whatever its priority, source and destination address);
* reserved bits (bits no signal covers) go out as 1, as J1939 requires;
* PDU1 messages (PF < 240) take a destination address in the PS byte.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import can
import cantools
from cantools.database.can import Database, Message
from cantools.j1939 import frame_id_pack, frame_id_unpack

from ecu.errors import ProtocolError

GLOBAL_ADDRESS = 0xFF
NULL_ADDRESS = 0xFE


def dbc_dir() -> Path:
    """Folder of the DBC/EDS files (``$ECU_DBC_DIR`` or the repository's ``dbc/``)."""
    env = os.environ.get("ECU_DBC_DIR")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "dbc"


@functools.cache
def load(name: str) -> "J1939Db":
    """Load ``dbc/<name>.dbc`` (cached)."""
    path = dbc_dir() / f"{name}.dbc"
    try:
        db = cantools.database.load_file(str(path), strict=True)
    except FileNotFoundError:
        raise ProtocolError(f"DBC file not found: {path}") from None
    return J1939Db(db)


def pgn_of(frame_id: int) -> int:
    """The PGN of a 29-bit J1939 frame id (PS is part of the PGN only for PDU2).

    The one PGN helper of the package; the same as ``cantools.j1939.pgn_from_frame_id``
    (tests/unit/test_dbc.py checks it against it), without its bit-struct packing, since it
    runs on every received frame."""
    pf = (frame_id >> 16) & 0xFF
    dp = (frame_id >> 24) & 0x3
    ps = (frame_id >> 8) & 0xFF
    return (dp << 16) | (pf << 8) | (ps if pf >= 240 else 0)


@dataclass(frozen=True)
class Decoded:
    """A received J1939 message decoded with the DBC."""

    name: str
    pgn: int
    priority: int
    source: int
    destination: int  # GLOBAL_ADDRESS for PDU2 (broadcast) messages
    signals: dict[str, Any]
    timestamp: float


def _check_layout(msg: Message) -> None:
    """J1939 payloads are little endian."""
    for sig in msg.signals:
        if sig.byte_order != "little_endian":
            raise ProtocolError(f"{msg.name}.{sig.name}: J1939 signals must be little endian")


def _id_template(msg: Message) -> tuple[int, bool]:
    """(frame id without priority, destination and source; PDU1) of a message: the id of
    every frame of it is this template with those three fields or-ed in."""
    fid = frame_id_unpack(msg.frame_id)
    pdu1 = fid.pdu_format < 240
    base = frame_id_pack(0, fid.reserved, fid.data_page, fid.pdu_format,
                         0 if pdu1 else fid.pdu_specific, 0)
    return base, pdu1


class J1939Db:
    """A cantools database of J1939 messages with PGN lookup."""

    def __init__(self, db: Database) -> None:
        self.db = db
        self._by_pgn: dict[int, Message] = {}
        self._by_name: dict[str, Message] = {}
        self._ids: dict[str, tuple[int, bool, int]] = {}   # template, PDU1, default priority
        for msg in db.messages:
            if not msg.is_extended_frame:
                raise ProtocolError(f"{msg.name}: J1939 messages need 29-bit frame ids")
            self._by_pgn[pgn_of(msg.frame_id)] = msg
            self._by_name[msg.name] = msg
            _check_layout(msg)
            self._ids[msg.name] = (*_id_template(msg), frame_id_unpack(msg.frame_id).priority)

    @property
    def messages(self) -> list[Message]:
        return list(self.db.messages)

    def message(self, name: str) -> Message:
        try:
            return self._by_name[name]
        except KeyError:
            raise ProtocolError(f"message {name!r} is not in the DBC") from None

    def by_pgn(self, pgn: int) -> Message | None:
        return self._by_pgn.get(pgn)

    def pgn(self, name: str) -> int:
        return pgn_of(self.message(name).frame_id)

    def encode_data(self, name: str, signals: Mapping[str, Any]) -> bytes:
        """Payload bytes of ``name`` (strict range checks; reserved bits set to 1 by
        cantools' padding)."""
        msg = self.message(name)
        try:
            return msg.encode(dict(signals), strict=True, scaling=True, padding=True)
        except (cantools.database.errors.EncodeError, KeyError, ValueError) as e:
            raise ProtocolError(f"{name}: cannot encode {dict(signals)}: {e}") from None

    def encode(self, name: str, signals: Mapping[str, Any], source: int,
               priority: int | None = None, destination: int = GLOBAL_ADDRESS) -> can.Message:
        """A ``can.Message`` of ``name`` from ``source`` (to ``destination`` for PDU1)."""
        return can.Message(arbitration_id=self.frame_id(name, source, priority, destination),
                           is_extended_id=True, data=self.encode_data(name, signals))

    def frame_id(self, name: str, source: int, priority: int | None = None,
                 destination: int = GLOBAL_ADDRESS) -> int:
        """The 29-bit id of a ``name`` frame from ``source`` (to ``destination`` for PDU1),
        from the message's precomputed id template."""
        try:
            base, pdu1, default_prio = self._ids[name]
        except KeyError:
            raise ProtocolError(f"message {name!r} is not in the DBC") from None
        if not pdu1 and destination != GLOBAL_ADDRESS:
            raise ProtocolError(f"{name}: a PDU2 (broadcast) message has no destination")
        prio = default_prio if priority is None else priority
        if not (0 <= prio <= 7 and 0 <= source <= 255 and 0 <= destination <= 255):
            raise ProtocolError(f"{name}: priority 0..7, source and destination 0..255, got "
                                f"{prio}, {source}, {destination}")
        return base | (prio << 26) | ((destination << 8) if pdu1 else 0) | source

    def decode(self, frame: can.Message, strict_length: bool = True) -> Decoded | None:
        """Decode a received frame, or None when its PGN is not in this DBC.

        Raises :class:`ProtocolError` for a frame of a known PGN with a wrong length.
        """
        if not frame.is_extended_id or frame.is_error_frame or frame.is_remote_frame:
            return None
        fid = frame.arbitration_id
        msg = self._by_pgn.get(pgn_of(fid))
        if msg is None:
            return None
        if strict_length and len(frame.data) != msg.length:
            raise ProtocolError(f"{msg.name}: expected {msg.length} data bytes, "
                                f"got {len(frame.data)}")
        try:
            values = msg.decode(bytes(frame.data), decode_choices=False, scaling=True,
                                allow_truncated=False)
        except Exception as e:  # cantools raises several types
            raise ProtocolError(f"{msg.name}: cannot decode {bytes(frame.data).hex()}: {e}") from None
        pf = (fid >> 16) & 0xFF
        return Decoded(name=msg.name, pgn=pgn_of(fid), priority=(fid >> 26) & 0x7,
                       source=fid & 0xFF,
                       destination=((fid >> 8) & 0xFF) if pf < 240 else GLOBAL_ADDRESS,
                       signals=values, timestamp=frame.timestamp)


def raw_value(db: J1939Db, name: str, signal: str, frame: can.Message) -> int:
    """The raw (unscaled) integer of one signal, for checking J1939 error/n.a. ranges."""
    msg = db.message(name)
    try:
        return msg.decode(bytes(frame.data), decode_choices=False, scaling=False)[signal]
    except Exception as e:  # cantools raises several types
        raise ProtocolError(f"{name}.{signal}: cannot decode {bytes(frame.data).hex()}: {e}") from None


# ------------------------------------------------------------ our messages' counter + checksum
def frame_checksum(data: bytes, source: int) -> int:
    """Our messages' checksum rule (hitch.dbc, hitch_angle.dbc): payload bytes 0..6 and the
    sender's source address, summed mod 256."""
    if len(data) != 8:
        raise ProtocolError(f"checksum: expected 8 data bytes, got {len(data)}")
    return (sum(data[:7]) + source) & 0xFF


def _checksum_byte(db: J1939Db, name: str, checksum_signal: str) -> int:
    """Index of the checksum's byte (the DBC puts it in a whole byte of its own)."""
    sig = db.message(name).get_signal_by_name(checksum_signal)
    if sig.start % 8 or sig.length != 8:
        raise ProtocolError(f"{name}.{checksum_signal}: expected a whole byte, got start bit "
                            f"{sig.start}, {sig.length} bits")
    return sig.start // 8


def encode_checked(db: J1939Db, name: str, signals: dict[str, Any], checksum_signal: str,
                   source: int, destination: int = GLOBAL_ADDRESS) -> can.Message:
    """A frame of ``name`` with its checksum: encode once (checksum 0), then patch the
    checksum byte in (one cantools encode)."""
    data = bytearray(db.encode_data(name, {**signals, checksum_signal: 0}))
    data[_checksum_byte(db, name, checksum_signal)] = frame_checksum(bytes(data), source)
    return can.Message(arbitration_id=db.frame_id(name, source, destination=destination),
                       is_extended_id=True, data=data)


def decode_checked(db: J1939Db, frame: can.Message, name: str,
                   checksum_signal: str) -> "Decoded | None":
    """Decode ``frame`` as ``name`` and verify its checksum (None for other messages;
    ProtocolError when corrupt)."""
    d = db.decode(frame)
    if d is None or d.name != name:
        return None
    want = frame_checksum(bytes(frame.data), d.source)
    if int(d.signals[checksum_signal]) != want:
        raise ProtocolError(f"{name}: checksum {int(d.signals[checksum_signal])} from "
                            f"address {d.source}, expected {want}")
    return d
