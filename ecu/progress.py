"""Progress of a long command, on stderr (stdout stays the command's JSON or table).

One helper for every command that can take more than a few seconds (``ecu evaluate``,
``ecu rows --demo``, ``ecu calibrate``, ``ecu simulate``, ``ecu bench``, campaigns):

* on a terminal, one line redrawn in place, at most every :data:`REDRAW_S`:
  ``evaluate speed: [########            ] 96/240  flat/gravel  ETA 3m20s``;
* otherwise (a pipe, a log file, CI) a plain line after :data:`FIRST_LINE_S`, then at most
  every ``period_s`` (:data:`PERIOD_S`), and a last line ``... done in 1m02s``: a log shows that
  the work goes on and how long it will take, without a line per step.

The ETA is the remaining steps times the mean time per step since the first step (the set-up
before it is not a step; steps counted as done at the start, e.g. a campaign's runs kept from
before, do not count either).  Library code
takes a ``progress`` argument and calls :meth:`Progress.advance`; :data:`SILENT` (the default
there) does nothing, so only the CLI prints.
"""

from __future__ import annotations

import sys
import time
from typing import Callable, TextIO

PERIOD_S = 10.0
"""Seconds between plain progress lines when stderr is not a terminal."""
REDRAW_S = 0.1
"""Seconds between redraws of the progress line on a terminal (10 per second reads smoothly)."""
FIRST_LINE_S = 3.0
"""Seconds before the first plain line (a command done sooner prints only its last line; the
first steps, which build scenes and caches, would give a wild ETA)."""


def duration_text(s: float) -> str:
    """``42s``, ``3m05s``, ``1h02m``."""
    s = int(round(s))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


class Progress:
    """Progress of ``total`` steps (None: unknown, a count only) named ``label``.

    :param done: steps already done at the start (not counted in the rate).
    :param unit: what a step is, shown after the count when ``total`` is unknown (``frames``).
    :param stream: where to write (default stderr); a terminal gets the redrawn line.
    :param period_s: plain-line period when ``stream`` is not a terminal (0: every update).
    :param width: characters of the bar.
    """

    def __init__(self, label: str = "", total: int | None = None, *, done: int = 0,
                 unit: str = "", stream: TextIO | None = None, period_s: float = PERIOD_S,
                 width: int = 20, clock: Callable[[], float] = time.monotonic) -> None:
        self.label, self.total, self.unit = label, total, unit
        self.start = self.done = done
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.period_s, self.width, self.clock = period_s, width, clock
        self.t0 = clock()
        self.note = ""
        self.closed = False
        self._last = -float("inf")
        self._next_plain = self.t0 + min(FIRST_LINE_S, period_s)
        self._drawn = False
        self._first: tuple[float, int] | None = None    # (time, steps) of the first update

    # -- what is shown ------------------------------------------------------------------------
    def eta_s(self) -> float | None:
        """Seconds left at the mean rate so far (None before the first step)."""
        if self.total is None:
            return None
        ran = self.done - self.start
        if self.done >= self.total:
            return 0.0
        if ran <= 0:
            return None
        left = self.total - self.done
        if self._first is not None and self.done > self._first[1]:
            # the rate since the first step: the set-up before it (scenes, caches) is done
            t1, d1 = self._first
            return (self.clock() - t1) / (self.done - d1) * left
        return (self.clock() - self.t0) / ran * left

    def text(self, final: bool = False) -> str:
        head = f"{self.label}: " if self.label else ""
        if self.total is None:
            count = f"{self.done} {self.unit}".rstrip() if self.done or self.unit else ""
        else:
            fill = min(self.width, self.done * self.width // max(self.total, 1))
            count = f"[{'#' * fill:<{self.width}}] {self.done}/{self.total}"
        note = f"  {self.note}" if self.note else ""
        if final:
            tail = f"done in {duration_text(self.clock() - self.t0)}"
        elif self.total is None:
            tail = duration_text(self.clock() - self.t0)
        else:
            eta = self.eta_s()
            tail = "ETA " + ("?" if eta is None else duration_text(eta))
        return f"{head}{count}{note}  {tail}" if count else f"{head}{tail}"

    # -- updates ----------------------------------------------------------------------------
    def update(self, done: int | None = None, note: str | None = None,
               final: bool = False) -> None:
        """Set the steps done (and the note); draw when it is time."""
        if self.closed:
            return
        if done is not None:
            self.done = done
        if note is not None:
            self.note = note
        now = self.clock()
        if self._first is None and self.done > self.start:
            self._first = (now, self.done)
        if self.tty:
            if final or now - self._last >= REDRAW_S:
                self._last = now
                self._drawn = True
                print("\r" + self.text(final) + "\033[K", end="\n" if final else "",
                      file=self.stream, flush=True)
        elif final or (self.done > self.start and now >= self._next_plain
                       and (self.total is None or self.done < self.total)):
            self._next_plain = now + self.period_s
            print(self.text(final), file=self.stream, flush=True)

    def advance(self, n: int = 1, note: str | None = None) -> None:
        """``n`` more steps done."""
        self.update(self.done + n, note)

    def close(self, note: str | None = None) -> None:
        """The last line (``done in ...``); further updates are ignored."""
        if not self.closed:
            self.update(note=note, final=True)
            self.closed = True

    def abandon(self) -> None:
        """End a redrawn line without a final report (an error follows on its own line)."""
        if not self.closed:
            self.closed = True
            if self.tty and self._drawn:
                print(file=self.stream, flush=True)

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abandon()


class _Silent(Progress):
    """A progress that shows nothing (the default of library functions)."""

    def update(self, done: int | None = None, note: str | None = None,
               final: bool = False) -> None:
        pass


SILENT: Progress = _Silent()
"""Shows nothing; the default ``progress`` of library functions."""
