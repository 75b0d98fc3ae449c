"""Camera views for the operator: JPEG-encoded in a thread of their own, at a bounded rate.

:func:`row_view` tints the plant mask and draws the detected row line on a row camera frame;
:func:`ground_view` draws the tracked motion on the ground camera frame.  :class:`FrameEncoder`
takes the newest frames from the latest :class:`~ecu.ui.bridge.Snapshot` at most ``fps`` times
a second, only while someone watches, and keeps the newest JPEG per camera and width
(latest-wins: a view nobody fetched is replaced, never queued).
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import cv2
import numpy as np

from ecu.vision.config import PlantConfig, RowConfig
from ecu.vision.overlay import draw_overlay
from ecu.vision.plants import plant_mask

log = logging.getLogger(__name__)

CAMERAS = ("left_camera", "right_camera", "ground_camera")
WIDTH_STEP_PX = 40             # requested widths are rounded to this (bounds the variants)
MAX_WIDTHS = 2                 # distinct widths encoded per camera at most
WIDTH_IDLE_S = 5.0             # a width nobody asked for this long is dropped


UI_NICE = 10                   # the UI threads run at this nice value (Linux: per thread)


def background_priority(nice: int = UI_NICE) -> bool:
    """Lower the calling thread's CPU priority (Linux threads have their own nice value), so a
    busy UI thread yields the cores to the control loop; False where not supported."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
        return True
    except (AttributeError, OSError):
        return False


def _display(frame: np.ndarray, channels: str) -> np.ndarray:
    """A frame to show: RGB frames flipped to BGR, every other band order shown as it is."""
    return frame[..., ::-1] if channels == "rgb" else frame


def row_view(frame: np.ndarray, estimate: Any, plants: PlantConfig,
             rows: RowConfig) -> np.ndarray:
    """A BGR ``uint8`` picture of one row camera frame (``uint8`` (H, W, 3), bands as
    ``plants.channels``): :func:`ecu.vision.overlay.draw_overlay` of the plant mask, the
    centre line and the detected row (``estimate.centroid_px``, lateral px)."""
    return draw_overlay(np.ascontiguousarray(_display(frame, plants.channels)),
                        plant_mask(frame, plants), estimate, rows.travel_axis)


def ground_view(frame: np.ndarray, speed: Any, channels: str = "bgr") -> np.ndarray:
    """A BGR picture of the ground camera frame with the tracked motion as an arrow from the
    centre (direction ``speed.heading_deg``, length growing with ``speed.speed_mps``; no arrow
    when the sample is not valid)."""
    img = np.ascontiguousarray(_display(frame, channels)).copy()
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    h, w = img.shape[:2]
    v = getattr(speed, "speed_mps", math.nan)
    hd = getattr(speed, "heading_deg", math.nan)
    if speed is not None and getattr(speed, "valid", False) and math.isfinite(v) \
            and math.isfinite(hd):
        r = min(h, w) * 0.45 * min(1.0, abs(v) / 4.0 + 0.1)
        a = math.radians(hd)
        c = (w // 2, h // 2)
        tip = (int(c[0] + r * math.cos(a)), int(c[1] + r * math.sin(a)))
        cv2.arrowedLine(img, c, tip, (0, 255, 255), max(2, min(h, w) // 80), tipLength=0.25)
    return img


def encode_jpeg(img: np.ndarray, width_px: int, quality: int) -> bytes:
    """``img`` (BGR) scaled to ``width_px`` (never enlarged) as JPEG bytes."""
    h, w = img.shape[:2]
    if w > width_px:
        img = cv2.resize(img, (width_px, max(1, round(h * width_px / w))),
                         interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


@dataclass(frozen=True)
class Jpeg:
    """One encoded view: the camera, its frame's sequence number and capture time (s)."""

    camera: str
    seq: int
    t_s: float
    width_px: int
    data: bytes


class FrameEncoder:
    """Encodes the newest camera views at most ``fps`` times a second in its own thread.

    :param latest: returns the newest :class:`~ecu.ui.bridge.Snapshot` (or None).
    :param fps: encoding rate bound (Hz).
    :param width_px: largest width encoded (px); clients may ask for less.
    :param quality: JPEG quality.
    :param watched: returns True while a client wants views (nothing is encoded otherwise).
    """

    def __init__(self, latest: Callable[[], Any], fps: float, width_px: int, quality: int,
                 watched: Callable[[], bool] = lambda: True) -> None:
        self.latest = latest
        self.period_s = 1.0 / fps
        self.width_px = width_px
        self.quality = quality
        self.watched = watched
        self._lock = threading.Lock()
        self._views: dict[tuple[str, int], Jpeg] = {}
        self._widths: dict[int, float] = {width_px: time.monotonic()}
        self.encoded = 0
        self.failures = 0
        self._stop = threading.Event()
        self._done: dict[tuple[str, int], int] = {}
        self._thread = threading.Thread(target=self._loop, name="ui-jpeg", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def width_for(self, requested: int | None) -> int:
        """The width a client gets for ``requested`` (px): rounded to WIDTH_STEP_PX, within
        80..``width_px``; registers it for encoding (at most MAX_WIDTHS at once)."""
        w = self.width_px if not requested else max(80, min(self.width_px, int(requested)))
        w = max(80, w // WIDTH_STEP_PX * WIDTH_STEP_PX) if w != self.width_px else w
        now = time.monotonic()
        with self._lock:
            for k in [k for k, t in self._widths.items() if now - t > WIDTH_IDLE_S
                      and k != self.width_px]:
                del self._widths[k]
            if w not in self._widths and len(self._widths) >= MAX_WIDTHS:
                w = min(self._widths, key=lambda k: abs(k - w))
            self._widths[w] = now
        return w

    def view(self, camera: str, width_px: int | None = None) -> Jpeg | None:
        """The newest encoded view of ``camera`` at ``width_px`` (None when none yet)."""
        with self._lock:
            return self._views.get((camera, width_px or self.width_px))

    def _loop(self) -> None:
        """One camera per tick, round robin, ticks spread evenly over the period: each camera
        at most ``fps``, and never the cost of all of them at once (a burst the control loop
        would feel)."""
        background_priority()
        next_t = time.monotonic()
        k = 0
        while not self._stop.is_set():
            now = time.monotonic()
            if now < next_t:
                self._stop.wait(next_t - now)
                continue
            next_t = max(next_t + self.period_s / len(CAMERAS), now)   # never catch up
            cam = CAMERAS[k % len(CAMERAS)]
            k += 1
            if not self.watched():
                continue
            try:
                self.encode_once((cam,))
            except Exception:  # a bad frame costs one view, never the thread
                self.failures += 1
                if self.failures <= 5:
                    log.exception("encoding a camera view failed")

    def encode_once(self, cameras: tuple[str, ...] = CAMERAS) -> int:
        """Encode each of ``cameras`` whose frame changed since its last view; returns how
        many views were made."""
        snap = self.latest()
        if snap is None:
            return 0
        with self._lock:
            widths = sorted(self._widths)
        n = 0
        for cam in cameras:
            fv = snap.frames.get(cam)
            if fv is None or fv.image is None or getattr(fv.image, "ndim", 0) < 2:
                continue
            todo = [w for w in widths if self._done.get((cam, w)) != fv.seq]
            if not todo:
                continue
            if cam == "ground_camera":
                img = ground_view(fv.image, fv.speed, snap.cfg.plants.channels)
            elif fv.image.ndim == 3:
                img = row_view(fv.image, fv.estimate, snap.cfg.plants, snap.cfg.rows)
            else:
                continue
            for w in todo:
                jpg = Jpeg(cam, fv.seq, fv.t_s, w, encode_jpeg(img, w, self.quality))
                with self._lock:
                    self._views[(cam, w)] = jpg
                self._done[(cam, w)] = fv.seq
                n += 1
        self.encoded += n
        return n
