"""`ecu monitor`: decode live bus traffic or a can-utils .log with our DBCs.

One line per message (time, source address, PGN name, physical values) and a per-PGN summary
(count, mean period, jitter) at the end.  ``-i/-c/-b`` follow python-can's tools.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Iterable, TextIO

import can

from ecu.cli import number, positive
from ecu.errors import InputError, ProtocolError
from ecu.isobus.buslog import TolerantLogReader
from ecu.isobus.stats import BusStatistics, Decoder


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("monitor", help="decode J1939 traffic (live or a .log file) with our DBCs")
    p.add_argument("logfile", nargs="?", metavar="LOGFILE",
                   help="a log python-can reads (.log candump format, .asc, .blf, ...)")
    p.add_argument("-i", "--interface", help="python-can interface, e.g. socketcan, virtual")
    p.add_argument("-c", "--channel", help="python-can channel, e.g. can0 or vcan0")
    p.add_argument("-b", "--bitrate", type=number(int, 1, unit="bit/s"), default=None,
                   help="bit/s (e.g. 250000)")
    p.add_argument("--duration", type=positive("s"), default=None, metavar="S",
                   help="live mode: stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--summary-only", action="store_true", help="print only the summary")
    p.set_defaults(func=main)


def format_line(time_s: float, frame: can.Message, described) -> str:
    sa = frame.arbitration_id & 0xFF if frame.is_extended_id else None
    head = f"{time_s:17.6f}  SA={sa:3d}" if sa is not None else f"{time_s:17.6f}  std "
    if described is None:
        return f"{head}  id={frame.arbitration_id:08X} [{len(frame.data)}] {bytes(frame.data).hex()}"
    name, pgn, values = described
    vals = " ".join(f"{k}={v}" for k, v in values.items())
    return f"{head}  {name} ({pgn}): {vals}"


def monitor(frames: Iterable[can.Message], out: TextIO, summary_only: bool = False,
            decoder: Decoder | None = None) -> BusStatistics:
    """Decode and print ``frames``; return the statistics."""
    decoder = decoder or Decoder()
    stats = BusStatistics()
    for frame in frames:
        if frame.is_error_frame:
            if not summary_only:
                print(f"{frame.timestamp:17.6f}  error frame", file=out)
            continue
        try:
            described = decoder.describe(frame)
        except ProtocolError as e:
            stats.malformed += 1
            if not summary_only:
                print(f"{frame.timestamp:17.6f}  malformed: {e}", file=out)
            continue
        if described is not None and frame.is_extended_id:
            stats.add(described[0], described[1], frame.arbitration_id & 0xFF, frame.timestamp)
        if not summary_only:
            print(format_line(frame.timestamp, frame, described), file=out)
    return stats


def print_summary(stats: BusStatistics, out: TextIO) -> None:
    print(f"\n{'message':<30} {'PGN':>6} {'SA':>4} {'count':>7} {'period ms':>10} "
          f"{'jitter std':>10} {'jitter max':>10}", file=out)
    for r in stats.rows():
        per = r.get("mean_period_ms")
        cells = (f"{per:10.2f} {r['jitter_std_ms']:10.2f} {r['jitter_max_ms']:10.2f}"
                 if per is not None else f"{'-':>10} {'-':>10} {'-':>10}")
        print(f"{r['name']:<30} {r['pgn']:>6} {r['source']:>4} {r['count']:>7} {cells}", file=out)
    print(f"frames decoded: {stats.frames}, malformed: {stats.malformed}", file=out)


def _open_log(path: str):
    """A reader of ``path``: a ``.log`` line by line (bad lines skipped and counted, see
    :class:`~ecu.isobus.buslog.TolerantLogReader`), other formats through python-can."""
    try:
        if path.lower().endswith(".log"):
            return TolerantLogReader(path)
        return can.LogReader(path)
    except Exception as e:  # noqa: BLE001 - OSError, a format python-can does not read
        raise InputError(f"cannot read {path!r}: {e}") from None


def _guarded(reader, path: str):
    """The frames of ``reader``; a format python-can cannot read on is one clear error."""
    n = 0
    it = iter(reader)
    while True:
        try:
            frame = next(it)
        except StopIteration:
            return
        except Exception as e:  # noqa: BLE001 - any reader failure on a bad file
            raise InputError(f"{path}: cannot read frame {n + 1} "
                             f"({type(e).__name__}: {e})") from None
        n += 1
        yield frame


def _live(bus: can.BusABC, duration: float | None):
    t_end = None if duration is None else time.monotonic() + duration
    while t_end is None or time.monotonic() < t_end:
        timeout = 0.1 if t_end is None else max(0.0, min(0.1, t_end - time.monotonic()))
        msg = bus.recv(timeout=timeout)
        if msg is not None:
            yield msg


def main(args: argparse.Namespace) -> int:
    if args.logfile and args.interface:
        raise InputError("give either LOGFILE or -i/-c, not both")
    if not args.logfile and not (args.interface and args.channel):
        raise InputError("give a LOGFILE or -i INTERFACE -c CHANNEL")
    out = sys.stdout
    if args.logfile:
        reader = _open_log(args.logfile)
        try:
            stats = monitor(_guarded(reader, args.logfile), out, args.summary_only)
        except BrokenPipeError:  # e.g. piped into head
            return 0
        finally:
            reader.stop()
        bad = getattr(reader, "bad_lines", 0)
        if bad:
            line, text = reader.first_bad
            note = (f"{args.logfile}: {bad} of {reader.lines} lines are not can-utils frames, "
                    f"skipped (first: line {line}{text})")
            if reader.frames == 0:
                raise InputError(f"{note}; no frame in it")
            print_summary(stats, out)
            print(f"lines skipped: {bad} (first at line {line})", file=out)
            print(f"ecu monitor: warning: {note}", file=sys.stderr)
            return 0
    else:
        kw = {"bitrate": args.bitrate} if args.bitrate else {}
        from ecu.isobus.runner import open_bus

        bus = open_bus(args.interface, args.channel, **kw)
        try:
            stats = monitor(_live(bus, args.duration), out, args.summary_only)
        except KeyboardInterrupt:
            stats = None
        finally:
            bus.shutdown()
        if stats is None:
            return 130
    print_summary(stats, out)
    return 0

