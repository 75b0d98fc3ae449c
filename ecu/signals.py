"""SIGTERM / SIGINT as a request to stop cleanly (``ecu run``, ``ecu simulate``).

Inside :class:`StopOnSignal` a signal does not kill the process: it sets a flag that the main
loop checks (``stop()`` is true), so the loop ends the normal way (hitch neutral, heartbeat 255,
files flushed and closed, summary).  :attr:`StopOnSignal.exit_code` is 0 after SIGTERM (an
orderly stop asked for) and 130 after SIGINT (the shell's code for Ctrl-C).
"""

from __future__ import annotations

import signal
from types import FrameType
from typing import Any


class StopOnSignal:
    """Context manager: SIGTERM/SIGINT set :attr:`signum`; calling the object says "stop"."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is None:
            self.signum = signum

    def __call__(self) -> bool:
        return self.signum is not None

    def __enter__(self) -> "StopOnSignal":
        for s in self.SIGNALS:
            try:
                self._old[s] = signal.signal(s, self._handle)
            except ValueError:   # not the main thread: signals stay as they are
                pass
        return self

    def __exit__(self, *exc: object) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old.clear()

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""

    @property
    def exit_code(self) -> int:
        """0 = ran to the end or SIGTERM, 130 = SIGINT."""
        return 130 if self.signum == signal.SIGINT else 0
