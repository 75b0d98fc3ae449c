"""Reading the vcan scenarios' results on the host: candump -L logs, JSON-lines outputs.

Deliberately independent of ``ecu.dbc``: the bus log is decoded here from the raw identifiers
and bytes (J1939-21 identifier layout, ISO 11783 payloads), so the tests do not check the ECU
with its own code.
"""

from __future__ import annotations

import json
import statistics
from dataclasses import dataclass
from pathlib import Path

PGN_REQUEST = 59904
PGN_ACK = 59392
PGN_ADDRESS_CLAIMED = 60928
PGN_HEARTBEAT = 61668
PGN_GROUND_SPEED = 65097
PGN_WHEEL_SPEED = 65096


@dataclass(frozen=True)
class Frame:
    t: float            # kernel receive time of candump's socket (epoch s)
    can_id: int
    ext: bool
    data: bytes

    @property
    def priority(self) -> int:
        return (self.can_id >> 26) & 0x7

    @property
    def pgn(self) -> int:
        """J1939 PGN (PDU1: destination byte cleared)."""
        pf = (self.can_id >> 16) & 0xFF
        dp = (self.can_id >> 24) & 0x3
        ps = (self.can_id >> 8) & 0xFF
        return (dp << 16) | (pf << 8) | (0 if pf < 240 else ps)

    @property
    def sa(self) -> int:
        return self.can_id & 0xFF

    @property
    def da(self) -> int:
        """Destination (PDU1) or 255 (PDU2 broadcast)."""
        pf = (self.can_id >> 16) & 0xFF
        return (self.can_id >> 8) & 0xFF if pf < 240 else 0xFF

    def name(self) -> int:
        """The NAME of an Address Claimed frame (little-endian 64 bits)."""
        return int.from_bytes(self.data[:8], "little")

    def requested_pgn(self) -> int:
        return int.from_bytes(self.data[:3], "little")


def parse_candump(path: str | Path) -> list[Frame]:
    """Frames of a ``candump -L`` log: ``(1700000000.000000) vcan0 18FE4980#E803...``."""
    out = []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if len(parts) != 3 or not parts[0].startswith("("):
            continue
        t = float(parts[0].strip("()"))
        ident, _, payload = parts[2].partition("#")
        if payload.startswith("R"):
            continue  # remote frames: none expected
        out.append(Frame(t, int(ident, 16), len(ident) == 8, bytes.fromhex(payload)))
    return out


def json_lines(path: str | Path) -> list[dict]:
    out = []
    for line in Path(path).read_text().splitlines():
        line = line.strip()
        if line.startswith("{"):
            out.append(json.loads(line))
    return out


def name_fields(value: int) -> dict:
    return {"identity": value & 0x1FFFFF, "manufacturer": (value >> 21) & 0x7FF,
            "ecu_instance": (value >> 32) & 0x7, "function_instance": (value >> 35) & 0x1F,
            "function": (value >> 40) & 0xFF, "device_class": (value >> 49) & 0x7F,
            "industry_group": (value >> 60) & 0x7, "self_configurable": bool(value >> 63)}


def ground_speed(data: bytes) -> tuple[float | None, int]:
    """(speed m/s or None when not available / error, direction 2 bits) of a 65097 payload."""
    raw = data[0] | data[1] << 8
    return (raw * 0.001 if raw <= 0xFAFF else None), data[7] & 0x3


def periods(times: list[float]) -> dict:
    """Mean period (first to last / n-1), median, p90 and max gap, jitter std (s)."""
    gaps = [b - a for a, b in zip(times, times[1:])]
    if not gaps:
        return {"n": len(times)}
    s = sorted(gaps)
    return {"n": len(times), "mean": (times[-1] - times[0]) / len(gaps),
            "median": statistics.median(gaps), "p90": s[int(0.9 * (len(s) - 1))],
            "max": s[-1], "min": s[0], "std": statistics.pstdev(gaps)}


def claims(frames: list[Frame]) -> list[Frame]:
    return [f for f in frames if f.ext and f.pgn == PGN_ADDRESS_CLAIMED]


def log_lines(path: str | Path) -> list[tuple[float, str]]:
    """(epoch s, message) of the ECU's `logging` lines (``%(asctime)s LEVEL name: message``,
    local time; host and guest share the clock and the zone files)."""
    import datetime

    out = []
    p = Path(path)
    if not p.exists():
        return out
    for line in p.read_text(errors="replace").splitlines():
        try:
            stamp = datetime.datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
        except ValueError:
            continue
        out.append((stamp.timestamp(), line[24:]))
    return out


def health_events(path: str | Path, component: str) -> list[tuple[float, str]]:
    """(epoch s, "state reason") of the runtime's health changes of ``component``: JSON lines
    (``{"event": "health", ...}``) on stdout, or ``health <component>: ...`` log lines."""
    p = Path(path)
    if p.suffix == ".out":
        return [(e["wall"], f"{e['state']} {e['reason']}".strip()) for e in json_lines(p)
                if e.get("event") == "health" and e.get("component") == component]
    key = f"health {component}: "
    return [(t, m.split(key, 1)[1]) for t, m in log_lines(p) if key in m]
