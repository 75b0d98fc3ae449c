"""The NMEA-style line codec of the hitch firmware protocol (``firmware/PROTOCOL.md``).

A line is ``$<TYPE>,<field>,...*<HH>`` followed by CR LF, where HH is the XOR of the characters
between ``$`` and ``*`` in upper-case hex.  This module is shared by the host side
(:mod:`ecu.control.serial_link`) and the firmware emulator (:mod:`ecu.sim.firmware_emu`).
"""

from __future__ import annotations

from dataclasses import dataclass

from ecu.errors import ProtocolError

LINE_MAX = 32  # characters from '$' to the last checksum digit (firmware FW_LINE_MAX)
_HEX = "0123456789ABCDEF"


def checksum(body: str) -> int:
    """XOR of the characters of ``body`` (the text between ``$`` and ``*``)."""
    x = 0
    for ch in body.encode("ascii"):
        x ^= ch
    return x


def frame(body: str) -> str:
    """``$<body>*HH`` (no CR LF)."""
    ck = checksum(body)
    return f"${body}*{_HEX[ck >> 4]}{_HEX[ck & 0xF]}"


def encode(kind: str, *fields: int | str) -> bytes:
    """The bytes of one line to send: ``$KIND,f1,f2*HH\\r\\n``."""
    body = ",".join([kind, *(str(f) for f in fields)])
    return (frame(body) + "\r\n").encode("ascii")


@dataclass(frozen=True)
class Line:
    """A parsed, checksum-verified line: its type and its fields (as text)."""

    kind: str
    fields: tuple[str, ...]

    def int_field(self, i: int, lo: int, hi: int) -> int:
        """Field ``i`` as an integer in ``lo..hi``; ProtocolError otherwise."""
        try:
            text = self.fields[i]
            v = int(text)
            if not text.lstrip("-").isdigit():
                raise ValueError
        except (IndexError, ValueError):
            raise ProtocolError(f"${self.kind} field {i}: expected an integer {lo}..{hi}, "
                                f"got {self.fields!r}") from None
        if not lo <= v <= hi:
            raise ProtocolError(f"${self.kind} field {i}: expected {lo}..{hi}, got {v}")
        return v


def parse(line: str | bytes) -> Line:
    """Parse one line (CR/LF stripped or not); ProtocolError on bad framing or checksum."""
    if isinstance(line, bytes):
        try:
            line = line.decode("ascii")
        except UnicodeDecodeError:
            raise ProtocolError(f"line is not ASCII: {line!r}") from None
    line = line.rstrip("\r\n")
    if len(line) < 4 or line[0] != "$" or line[-3] != "*":
        raise ProtocolError(f"line: expected '$<TYPE>,...*HH', got {line!r}")
    body, hh = line[1:-3], line[-2:]
    if "*" in body or any(c not in _HEX for c in hh):
        raise ProtocolError(f"line: expected '$<TYPE>,...*HH' (upper-case hex), got {line!r}")
    if int(hh, 16) != checksum(body):
        raise ProtocolError(f"line: checksum {hh} does not match {checksum(body):02X} in {line!r}")
    kind, *fields = body.split(",")
    return Line(kind, tuple(fields))
