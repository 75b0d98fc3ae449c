"""Per-PGN bus statistics (count, mean period, jitter) and DBC decoding for tools and the
simulator summary."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable

import can

from ecu import dbc as dbcmod
from ecu.dbc import J1939Db, pgn_of
from ecu.isobus.states import Range, classify_raw


def all_dbs() -> list[J1939Db]:
    """Every ``dbc/*.dbc`` loaded through :func:`ecu.dbc.load`."""
    return [dbcmod.load(p.stem) for p in sorted(dbcmod.dbc_dir().glob("*.dbc"))]


@dataclass
class _Series:
    name: str
    pgn: int
    source: int
    times: list[float] = field(default_factory=list)

    def row(self) -> dict:
        periods = [b - a for a, b in zip(self.times, self.times[1:])]
        row: dict = {"name": self.name, "pgn": self.pgn, "source": self.source,
                     "count": len(self.times)}
        if periods:
            mean = sum(periods) / len(periods)
            row["mean_period_ms"] = mean * 1000.0
            row["jitter_std_ms"] = math.sqrt(sum((p - mean) ** 2 for p in periods)
                                             / len(periods)) * 1000.0
            row["jitter_max_ms"] = max(abs(p - mean) for p in periods) * 1000.0
        return row


class BusStatistics:
    """Counts frames per (PGN, source address); frame times are in seconds."""

    def __init__(self) -> None:
        self._series: dict[tuple[int, int], _Series] = {}
        self.frames = 0
        self.malformed = 0

    def add(self, name: str, pgn: int, source: int, time_s: float) -> None:
        self.frames += 1
        s = self._series.get((pgn, source))
        if s is None:
            s = self._series[(pgn, source)] = _Series(name, pgn, source)
        s.times.append(time_s)

    def rows(self) -> list[dict]:
        """One dict per (PGN, source): name, pgn, source, count, mean_period_ms, jitter_*_ms."""
        return [self._series[k].row() for k in sorted(self._series)]


class Decoder:
    """Decodes frames with every DBC, for display (choice names, units, n/a and error)."""

    def __init__(self, dbs: Iterable[J1939Db] | None = None) -> None:
        self.dbs = list(dbs) if dbs is not None else all_dbs()

    def find(self, frame: can.Message) -> tuple[J1939Db, str] | None:
        if not frame.is_extended_id:
            return None
        pgn = pgn_of(frame.arbitration_id)
        for db in self.dbs:
            msg = db.by_pgn(pgn)
            if msg is not None:
                return db, msg.name
        return None

    def describe(self, frame: can.Message) -> tuple[str, int, dict[str, str]] | None:
        """(message name, PGN, {signal: "value unit"}) or None when no DBC knows the PGN.

        Raises :class:`ProtocolError` for a known PGN with a wrong length.
        """
        found = self.find(frame)
        if found is None:
            return None
        db, name = found
        db.decode(frame)  # length check
        msg = db.message(name)
        data = bytes(frame.data)
        values = msg.decode(data, decode_choices=True, scaling=True)
        raws = msg.decode(data, decode_choices=False, scaling=False)
        out: dict[str, str] = {}
        for sig in msg.signals:
            v = values[sig.name]
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                out[sig.name] = str(v)
                continue
            if sig.length >= 8 and sig.unit:
                rng = classify_raw(int(raws[sig.name]), sig.length)
                if rng is not Range.VALID:
                    out[sig.name] = rng.value
                    continue
            if isinstance(v, float) and not float(v).is_integer():
                txt = f"{v:.6g}"
            else:
                txt = f"{v:g}" if isinstance(v, float) else str(v)
            out[sig.name] = txt + (f" {sig.unit}" if sig.unit else "")
        return name, pgn_of(frame.arbitration_id), out

