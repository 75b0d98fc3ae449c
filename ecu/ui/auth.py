"""The tuning token and the limit on failed tokens.

Reading the UI is open on its bind address; every change needs the token: generated on first
start, stored with mode 0600 next to the config file, sent as ``Authorization: Bearer TOKEN``.
Failed tokens are counted per client address: after ``limit`` failures within ``window_s`` that
address gets 429 until the oldest failure leaves the window.
"""

from __future__ import annotations

import hmac
import logging
import os
import secrets
import stat
from collections import deque
from pathlib import Path
from typing import Callable

from ecu.errors import ConfigError

log = logging.getLogger(__name__)

TOKEN_FILE_NAME = "ui-token"
TOKEN_BYTES = 18               # 24 URL-safe characters


def token_path(token_file: str, config_path: str | Path | None) -> Path:
    """Where the token lives: ``ui.token_file``, else ``ui-token`` next to the config file,
    else in the working directory."""
    if token_file:
        return Path(token_file)
    if config_path:
        return Path(config_path).resolve().parent / TOKEN_FILE_NAME
    return Path.cwd() / TOKEN_FILE_NAME


def load_or_create_token(path: Path) -> tuple[str, bool]:
    """The token in ``path`` and whether it was just created (mode 0600, never group- or
    world-readable: a looser file is tightened).  Raises ConfigError naming the file when it
    cannot be read or written, or is empty."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return _read_token(path), False
    except OSError as e:
        raise ConfigError(f"ui.token_file: cannot create {path}: {e}") from None
    token = secrets.token_urlsafe(TOKEN_BYTES)
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(token + "\n")
    return token, True


def _read_token(path: Path) -> str:
    try:
        mode = stat.S_IMODE(path.stat().st_mode)
        if mode & 0o077:
            log.warning("%s: mode %o is readable by others: setting 0600", path, mode)
            path.chmod(0o600)
        token = path.read_text(encoding="utf-8").strip()
    except OSError as e:
        raise ConfigError(f"ui.token_file: cannot read {path}: {e}") from None
    if len(token) < 16:
        raise ConfigError(f"ui.token_file: expected a token of at least 16 characters in "
                          f"{path}, got {len(token)}")
    return token


def token_matches(expected: str, header: str | None) -> bool:
    """True when ``header`` is ``Bearer <expected>`` (constant-time comparison)."""
    if not header or not header.startswith("Bearer "):
        return False
    return hmac.compare_digest(header[7:].strip().encode(), expected.encode())


class FailureLimiter:
    """At most ``limit`` failed tokens per client address within ``window_s`` (s)."""

    def __init__(self, limit: int, window_s: float, clock: Callable[[], float]) -> None:
        self.limit = limit
        self.window_s = window_s
        self.clock = clock
        self._fails: dict[str, deque[float]] = {}

    def _recent(self, who: str) -> deque[float]:
        now = self.clock()
        q = self._fails.setdefault(who, deque())
        while q and now - q[0] > self.window_s:
            q.popleft()
        return q

    def blocked(self, who: str) -> float:
        """0 when ``who`` may try a token, else the seconds until it may again."""
        q = self._recent(who)
        if len(q) < self.limit:
            return 0.0
        return max(0.0, self.window_s - (self.clock() - q[0]))

    def failed(self, who: str) -> None:
        """Count one failed token from ``who``."""
        self._recent(who).append(self.clock())
        if len(self._fails) > 1024:        # bound the table: forget addresses with no failures
            for k in [k for k, q in self._fails.items() if not q]:
                del self._fails[k]


def qr_text(data: str) -> str | None:
    """``data`` as a QR code drawn with terminal characters (None when segno is missing)."""
    try:
        import io

        import segno
    except ImportError:
        return None
    buf = io.StringIO()
    segno.make(data, error="m").terminal(out=buf, compact=True)
    return buf.getvalue()
