"""Warnings that can repeat thousands of times a second (a garbage serial line, a bus that
refuses every frame) are logged once, then summarised.

:class:`RepeatLimiter` logs the first warning of a kind at once; further ones of that kind
within ``period_s`` are only counted.  The next one after the period is logged with the count
of those before it, ``MSG (+1234 like it in the last 5.0 s)``; :meth:`flush` (called from the
owner's tick) logs the last of a kind whose period ended, ``MSG (1234 like it in the last
5.0 s)``, this one included, and starts the next period: a flood is one line per period.
Time is an argument (``now``, seconds), so tests drive it with a fake clock.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

#: repeated warnings of one kind: the first at once, then at most one summary line per this
#: many seconds (a human reads a few lines; the counts stay exact in the summaries)
SUMMARY_PERIOD_S = 5.0


@dataclass
class _Kind:
    logged_at: float
    suppressed: int = 0
    last: str = ""


class RepeatLimiter:
    """Rate-limited warnings on ``logger`` (see the module docstring)."""

    def __init__(self, logger: logging.Logger, period_s: float = SUMMARY_PERIOD_S,
                 level: int = logging.WARNING) -> None:
        self.logger = logger
        self.period_s = period_s
        self.level = level
        self.suppressed_total = 0
        self._kinds: dict[str, _Kind] = {}

    @property
    def pending(self) -> bool:
        """Whether any kind is being tracked (else :meth:`flush` has nothing to do)."""
        return bool(self._kinds)

    def warn(self, now: float, kind: str, msg: str) -> None:
        """Log ``msg`` (of ``kind``, e.g. 'bad reply') unless one of that kind was logged less
        than ``period_s`` ago; then it is counted and summarised later."""
        k = self._kinds.get(kind)
        if k is None or now - k.logged_at >= self.period_s:
            self._kinds[kind] = _Kind(now)
            self.logger.log(self.level, "%s%s", msg, self._more(k, now))
            return
        k.suppressed += 1
        k.last = msg
        self.suppressed_total += 1
        if len(self._kinds) > 64:        # many different kinds: report and forget the oldest
            self.flush(now, force=True)

    def flush(self, now: float, force: bool = False) -> None:
        """Log the summary of every kind whose period is over (all with ``force``)."""
        for kind, k in list(self._kinds.items()):
            if force or now - k.logged_at >= self.period_s:
                if k.suppressed:
                    self.logger.log(self.level, "%s (%d like it in the last %.1f s)", k.last,
                                    k.suppressed, now - k.logged_at)
                if k.suppressed and not force:    # still coming: the next summary in a period
                    self._kinds[kind] = _Kind(now)
                else:
                    del self._kinds[kind]

    @staticmethod
    def _more(k: _Kind | None, now: float) -> str:
        if k is None or not k.suppressed:
            return ""
        return f" (+{k.suppressed} like it in the last {now - k.logged_at:.1f} s)"
