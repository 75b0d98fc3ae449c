"""Bus logs in the classic can-utils ``candump -l`` line format.

python-can's ``.log`` writer appends a direction flag (`` R`` / `` T``) to every line; the
classic format that ``candump -l`` writes, ``canplayer`` replays and Wireshark 4.0 (Debian 12)
opens is ``(seconds.micro) iface ID#DATA`` with nothing after the data.
:class:`CandumpLogWriter` is python-can's writer (same timestamps, ids, error and remote
frames) without that flag; python-can's ``LogReader`` reads both forms.
"""

from __future__ import annotations

import io
from typing import Any

import can

_DIRECTION_FLAGS = (" R\n", " T\n")


class CandumpLogWriter(can.CanutilsLogWriter):
    """A ``can.Listener`` writing classic can-utils lines (see the module docstring)."""

    def __init__(self, file: Any, channel: str = "can0", append: bool = False) -> None:
        super().__init__(file, channel=channel, append=append)
        self._line = io.StringIO()

    def on_message_received(self, msg: can.Message) -> None:
        out, self.file = self.file, self._line
        try:
            super().on_message_received(msg)
        finally:
            self.file = out
        line = self._line.getvalue()
        self._line.seek(0)
        self._line.truncate()
        if line.endswith(_DIRECTION_FLAGS):
            line = line[:-3] + "\n"
        out.write(line)


#: a can-utils line is at most ~200 characters (CAN FD, 64 data bytes); a longer "line" is
#: not a frame (e.g. a binary file without newlines) and is skipped without being held whole
MAX_LINE_BYTES = 4096


#: a frame time beyond this (s since the epoch, the year 5138) is not a time
MAX_TIMESTAMP_S = 1e11


class TolerantLogReader:
    """Frames of a can-utils ``.log`` file, skipping the lines that are not frames.

    Each line is parsed by python-can's :class:`can.CanutilsLogReader` on its own, so a bad
    line (not UTF-8, cut short, not ``(time) iface ID#DATA``, a time that is not one) is
    counted and skipped instead of ending the file.  After iterating: :attr:`frames` read,
    :attr:`bad_lines` skipped, :attr:`first_bad` = ``(line number, ": TEXT" or ", not text")``
    of the first bad line (or ``None``).
    """

    def __init__(self, path: Any) -> None:
        self.path = path
        self.fh = open(path, "rb")   # noqa: SIM115 - closed by stop() / at the end
        self.lines = 0
        self.frames = 0
        self.bad_lines = 0
        self.first_bad: tuple[int, str] | None = None

    def _bad(self, raw: bytes) -> None:
        self.bad_lines += 1
        if self.first_bad is None:
            text = raw[:60].decode("ascii", "replace").rstrip("\r\n")
            printable = text.isprintable() and "\ufffd" not in text
            self.first_bad = (self.lines, f": {text!r}" if printable else ", not text")

    def __iter__(self):
        while True:
            raw = self.fh.readline(MAX_LINE_BYTES)
            if not raw:
                break
            self.lines += 1
            if len(raw) == MAX_LINE_BYTES and not raw.endswith(b"\n"):
                while (rest := self.fh.readline(MAX_LINE_BYTES)) and not rest.endswith(b"\n"):
                    pass
                self._bad(raw)
                continue
            if not raw.strip():
                continue
            try:
                frames = list(can.CanutilsLogReader(io.StringIO(raw.decode("utf-8"))))
            except (ValueError, IndexError):   # UnicodeDecodeError is a ValueError
                self._bad(raw)
                continue
            if not all(0.0 <= f.timestamp <= MAX_TIMESTAMP_S for f in frames):   # also NaN
                self._bad(raw)
                continue
            self.frames += len(frames)
            yield from frames
        self.stop()

    def stop(self) -> None:
        self.fh.close()
