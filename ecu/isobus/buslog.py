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
