"""Frame sources: cameras, video files, image sequences (anything ``cv2.VideoCapture`` opens)
and a synthetic source for the simulator.

Every source's :meth:`FrameSource.read` returns ``(frame, t_capture_s)``: a BGR ``uint8``
(H, W, 3) frame (or None at the end of a file) and the capture time in seconds from the source's
clock (``time.monotonic`` unless a clock is given), taken right after the grab.
"""

from __future__ import annotations

import logging
import os
import time
from typing import Callable, Protocol

import cv2
import numpy as np

from ecu.errors import SourceError

log = logging.getLogger(__name__)

__all__ = ["FrameSource", "CaptureSource", "SyntheticSource", "open_source"]

Clock = Callable[[], float]


class FrameSource(Protocol):
    """What the runtime reads frames from."""

    name: str

    def read(self) -> tuple[np.ndarray | None, float]:
        """(BGR uint8 frame or None at the end, capture time in s)."""
        ...

    def close(self) -> None:
        """Release the device or file."""
        ...


class CaptureSource:
    """A ``cv2.VideoCapture``: a device index ("0"), a video file or an image sequence pattern
    (``left/%05d.png``).  Raises :class:`~ecu.errors.SourceError` when it cannot be opened or
    when its first frame cannot be read.  ``size`` (width, height px) is asked of a camera
    device before the first frame (files keep their own size)."""

    def __init__(self, spec: str | int, clock: Clock = time.monotonic,
                 size: tuple[int, int] | None = None) -> None:
        self.name = str(spec)
        self._clock = clock
        target: str | int = spec
        if isinstance(spec, str) and spec.strip().lstrip("-").isdigit():
            target = int(spec)
        elif isinstance(spec, str):
            if "%" not in spec and not os.path.exists(spec) and "://" not in spec:
                raise SourceError(f"source {spec!r}: no such file (expected a camera index, a "
                                  f"video file or an image sequence pattern like left/%05d.png)")
        self._cap = cv2.VideoCapture(target)
        if not self._cap.isOpened():
            raise SourceError(f"source {spec!r}: cv2.VideoCapture cannot open it (expected a "
                              f"camera index, a video file or an image sequence pattern)")
        if size is not None and isinstance(target, int):
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, size[0])
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, size[1])
        self._first: tuple[np.ndarray | None, float] | None = None
        ok, frame = self._cap.read()
        t = self._clock()
        if not ok or frame is None:
            self._cap.release()
            raise SourceError(f"source {spec!r}: opened but no frame could be read")
        self._first = (frame, t)
        self.frames_read = 0

    def read(self) -> tuple[np.ndarray | None, float]:
        """Next frame (BGR uint8) and its capture time; (None, t) at the end."""
        if self._first is not None:
            out, self._first = self._first, None
            self.frames_read += 1
            return out
        ok, frame = self._cap.read()
        t = self._clock()
        if not ok or frame is None:
            return None, t
        self.frames_read += 1
        return frame, t

    def close(self) -> None:
        self._cap.release()

    def __enter__(self) -> "CaptureSource":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SyntheticSource:
    """Frames from a callable ``render(t_s) -> frame | None`` (the simulator's scene renderer).

    ``clock`` gives the capture time (the simulator passes its field-time clock).
    """

    def __init__(self, render: Callable[[float], np.ndarray | None], clock: Clock,
                 name: str = "synthetic") -> None:
        self.name = name
        self._render = render
        self._clock = clock

    def read(self) -> tuple[np.ndarray | None, float]:
        t = self._clock()
        return self._render(t), t

    def close(self) -> None:
        pass


def open_source(spec: str | int, clock: Clock = time.monotonic,
                size: tuple[int, int] | None = None) -> CaptureSource:
    """Open anything ``cv2.VideoCapture`` opens (a device at ``size`` px when given); raise
    SourceError with a clear message if not."""
    if isinstance(spec, str) and not spec.strip():
        raise SourceError("source: expected a camera index, a video file or an image sequence "
                          "pattern, got an empty string")
    return CaptureSource(spec, clock, size)
