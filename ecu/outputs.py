"""Output files that survive crashes, full disks and bad paths.

* :func:`check_output_file` / :func:`check_output_dir`: check an output path before any work
  starts (one-line :class:`~ecu.errors.InputError` naming the option and the path).
* :class:`StreamingCsv`: a CSV written row by row, line-complete, flushed at least every
  ``flush_s`` seconds (wall clock), bounded memory; a write failure (disk full) is recorded in
  :attr:`StreamingCsv.error` and the rows after it are counted as lost, never raised.
* :class:`FlushingLogger`: a can-utils ``.log`` bus log (a python-can listener), written the
  same way (line-complete, at least every ``flush_s`` s); a write failure becomes its
  :attr:`error` (the bus never sees it).
* :func:`atomic_output`: write a whole file to a temporary name and rename it on success, so an
  existing file is never left truncated by a run that fails.
"""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import os
import tempfile
import time
from pathlib import Path
from typing import IO, Any, Callable, Iterator, Sequence

import can

from ecu.errors import InputError

log = logging.getLogger(__name__)

FLUSH_S = 1.0


def check_output_file(path: str | os.PathLike, option: str) -> Path:
    """Raise :class:`InputError` unless ``path`` can be created or overwritten."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise InputError(f"{option}: {str(p)!r} is a directory, expected a file")
    if not parent.is_dir():
        raise InputError(f"{option}: cannot write {str(p)!r}: directory {str(parent)!r} "
                         f"does not exist")
    if (p.exists() and not os.access(p, os.W_OK)) or not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{option}: cannot write {str(p)!r}: permission denied")
    return p


def check_output_dir(path: str | os.PathLike, option: str) -> Path:
    """Create directory ``path`` (and parents) if needed; raise :class:`InputError` unless
    files can be written in it."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{option}: cannot create directory {str(p)!r}: "
                         f"{e.strerror or e}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise InputError(f"{option}: cannot write in {str(p)!r}: permission denied")
    return p


class _Flusher:
    """Flush ``fh`` at most every ``flush_s`` s; record the first write failure."""

    def __init__(self, flush_s: float, clock: Callable[[], float]) -> None:
        self.flush_s = flush_s
        self.clock = clock
        self._last = clock()
        self.error: str | None = None
        self.lost = 0

    def _fail(self, what: str, e: OSError) -> None:
        if self.error is None:
            self.error = f"{what}: {e.strerror or e}"
            log.error("%s: write failed, not writing any more: %s", what, e.strerror or e)
        self.lost += 1

    def due(self) -> bool:
        now = self.clock()
        if now - self._last >= self.flush_s:
            self._last = now
            return True
        return False


class _LineFile(_Flusher):
    """Complete lines collected in memory and written with one ``os.write`` per flush (at
    least every ``flush_s`` s); a short or failed write is cut back to the last complete line,
    so the file always parses, and the failure is recorded in :attr:`error`."""

    def __init__(self, path: str | os.PathLike, flush_s: float,
                 clock: Callable[[], float]) -> None:
        super().__init__(flush_s, clock)
        self.path = Path(path)
        self._pending: list[str] = []
        self._size = 0
        try:
            self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC,
                                           0o666)
        except OSError as e:
            raise InputError(f"{self.path}: cannot write: {e.strerror or e}") from None

    def _append(self, text: str) -> None:
        if self.error is not None:
            self.lost += 1
            return
        self._pending.append(text)
        if self.due():
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        if self._fd is None or self.error is not None:
            self.lost += len(self._pending)
            self._pending.clear()
            return
        data = "".join(self._pending).encode("utf-8")
        n_items = len(self._pending)
        self._pending.clear()
        try:
            done = 0
            while done < len(data):
                done += os.write(self._fd, data[done:])
            self._size += len(data)
        except OSError as e:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, self._size)   # no half line at the end
            self._fail(str(self.path), e)
            self.lost += n_items - 1

    def close(self) -> None:
        """Write out the rest and close (a failure is recorded in :attr:`error`)."""
        if self._fd is None:
            return
        self._flush()
        with contextlib.suppress(OSError):
            os.close(self._fd)
        self._fd = None


class StreamingCsv(_LineFile):
    """A CSV file written row by row (see the module docstring and :class:`_LineFile`).

    :param path: the output file (created or truncated at once).
    :param columns: header; rows are mappings, missing keys are empty.
    :param fmt: formats one value for the file.
    """

    def __init__(self, path: str | os.PathLike, columns: Sequence[str],
                 fmt: Callable[[Any], str] = lambda v: "" if v is None else str(v),
                 flush_s: float = FLUSH_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(path, flush_s, clock)
        self.columns = list(columns)
        self.fmt = fmt
        self.rows = 0
        self._buf = io.StringIO()
        self._w = csv.writer(self._buf)
        self._pending.append(self._line(self.columns))
        self._flush()

    def _line(self, values: Sequence[Any]) -> str:
        self._buf.seek(0)
        self._buf.truncate()
        self._w.writerow(values)
        return self._buf.getvalue()

    def write(self, row: dict) -> None:
        """Append one row (written out with the next flush)."""
        if self.error is None:
            self.rows += 1
        self._append(self._line([self.fmt(row.get(c)) for c in self.columns]))

    def __call__(self, row: dict) -> None:
        self.write(row)


class FlushingLogger(can.Listener, _LineFile):
    """A can-utils ``.log`` bus log (:class:`ecu.isobus.buslog.CandumpLogWriter` formats each
    line)
    written line-complete, at least every ``flush_s`` s; write failures recorded, never
    raised (the bus does not see them)."""

    def __init__(self, path: str | os.PathLike, flush_s: float = FLUSH_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if Path(path).suffix.lower() != ".log":
            raise ValueError(f"expected a can-utils .log file name, got {str(path)!r}")
        _LineFile.__init__(self, path, flush_s, clock)
        self._buf = io.StringIO()
        from ecu.isobus.buslog import CandumpLogWriter

        self._writer = CandumpLogWriter(self._buf)
        self.frames = 0

    def on_message_received(self, msg: can.Message) -> None:
        if self.error is not None:
            self.lost += 1
            return
        self._buf.seek(0)
        self._buf.truncate()
        self._writer.on_message_received(msg)
        self.frames += 1
        self._append(self._buf.getvalue())

    def stop(self) -> None:
        self.close()


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "w", **kw: Any) -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path``; rename it to ``path`` when the block ends
    without an exception, delete it otherwise (``path`` keeps its old content)."""
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent or ".")
    try:
        with os.fdopen(fd, mode, **kw) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
