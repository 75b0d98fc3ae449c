"""BPPD plant segmentation: a binary plant mask from one colour frame.

Pipeline (every stage is a public ndarray-in, ndarray-out function):

1. :func:`to_hsv` -- BGR or RGB ``uint8`` (H, W, 3) -> OpenCV HSV ``uint8`` (hue 0..179 = deg / 2,
   saturation and value 0..255).
2. :func:`percentile_u8` -- percentiles of one ``uint8`` channel from a 256-bin histogram, with
   numpy's default ("linear") interpolation; 5x faster than a sort.
3. :func:`hsv_bounds` -- the inclusive integer bounds: hue ``hue_min_deg..hue_max_deg``,
   saturation between its own ``sat_lo_pct`` and ``sat_hi_pct`` percentile in this frame, value
   between its own ``val_lo_pct`` and ``val_hi_pct`` percentile.
4. :func:`threshold` -- ``cv2.inRange`` on the three channels at once (mask ``uint8`` 0/255).
5. :func:`open_mask` -- morphological opening with a k x k elliptical kernel (3 x 3 default).

:func:`plant_mask` runs them all and returns a ``uint8`` mask, 255 = plant, 0 = background, with
the frame's height and width.
"""

from __future__ import annotations

import logging
import math
from functools import lru_cache
from typing import Sequence

import cv2
import numpy as np

from ecu.errors import InputError
from ecu.vision.config import PlantConfig

log = logging.getLogger(__name__)

__all__ = ["validate_frame", "to_hsv", "histogram_u8", "percentile_u8", "percentiles_from_hist",
           "hsv_bounds", "threshold", "open_mask", "plant_mask", "hue_bounds"]


def validate_frame(frame: object, name: str = "frame") -> np.ndarray:
    """Return ``frame`` if it is a non-empty ``uint8`` (H, W, 3) array, else raise InputError."""
    if not isinstance(frame, np.ndarray):
        raise InputError(f"{name}: expected a numpy uint8 (H, W, 3) image, got {type(frame).__name__}")
    if frame.dtype != np.uint8:
        raise InputError(f"{name}.dtype: expected uint8, got {frame.dtype}")
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise InputError(f"{name}.shape: expected (H, W, 3) with 3 colour channels, "
                         f"got {tuple(frame.shape)}")
    if frame.shape[0] == 0 or frame.shape[1] == 0:
        raise InputError(f"{name}.shape: expected a non-empty image (H >= 1, W >= 1), "
                         f"got {tuple(frame.shape)}")
    return frame


def to_hsv(frame: np.ndarray, color_order: str = "bgr") -> np.ndarray:
    """Colour frame (``uint8`` H x W x 3, ``color_order`` 'bgr' or 'rgb') -> OpenCV HSV ``uint8``.

    Hue is 0..179 (degrees / 2), saturation and value 0..255.
    """
    if color_order == "bgr":
        return cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    if color_order == "rgb":
        return cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)
    raise InputError(f"color_order: expected one of bgr, rgb, got {color_order!r}")


def histogram_u8(image: np.ndarray, channel: int = 0) -> np.ndarray:
    """256-bin histogram (``float32`` counts) of one channel of a ``uint8`` image."""
    return cv2.calcHist([image], [channel], None, [256], (0, 256)).ravel()


def percentiles_from_hist(hist: np.ndarray, q: Sequence[float] | np.ndarray) -> np.ndarray:
    """Percentiles ``q`` (0..100) of the values counted in a 256-bin histogram.

    Same definition as ``np.percentile(values, q)`` (method 'linear'): with ``n`` values sorted,
    ``h = (n - 1) q / 100`` and the result is ``x[floor(h)] + frac(h) (x[floor(h)+1] - x[floor(h)])``.
    The k-th sorted value is the first bin whose cumulative count exceeds k.
    """
    cum = np.cumsum(np.asarray(hist, dtype=np.float64))
    n = cum[-1]
    if n <= 0:
        raise InputError("percentile_u8: expected at least one value, got an empty channel")
    qa = np.asarray(q, dtype=np.float64)
    if np.any(~(qa >= 0.0)) or np.any(qa > 100.0):
        raise InputError(f"percentile q: expected 0..100 %, got {q!r}")
    h = (n - 1.0) * qa / 100.0
    lo = np.floor(h)
    frac = h - lo
    x_lo = np.searchsorted(cum, lo, side="right").astype(np.float64)
    x_hi = np.searchsorted(cum, np.minimum(lo + 1.0, n - 1.0), side="right").astype(np.float64)
    return x_lo + frac * (x_hi - x_lo)


def percentile_u8(channel: np.ndarray, q: float | Sequence[float]) -> float | np.ndarray:
    """Percentile(s) ``q`` (0..100 %) of a ``uint8`` array via a 256-bin histogram.

    Equal to ``np.percentile(channel, q)`` (linear interpolation). Returns a float for a scalar
    ``q``, else an array of floats.
    """
    if not isinstance(channel, np.ndarray) or channel.dtype != np.uint8:
        raise InputError(f"channel.dtype: expected a uint8 array, got "
                         f"{getattr(channel, 'dtype', type(channel).__name__)}")
    if channel.size == 0:
        raise InputError("channel.shape: expected a non-empty array, got size 0")
    flat = np.ascontiguousarray(channel).reshape(-1)
    hist = np.bincount(flat, minlength=256)
    out = percentiles_from_hist(hist, np.atleast_1d(np.asarray(q, dtype=np.float64)))
    return float(out[0]) if np.ndim(q) == 0 else out


def hue_bounds(hue_min_deg: float, hue_max_deg: float) -> tuple[int, int]:
    """Inclusive OpenCV hue bounds (0..179) for a band in degrees: ceil(min/2)..floor(max/2)."""
    return max(0, math.ceil(hue_min_deg / 2.0)), min(179, math.floor(hue_max_deg / 2.0))


def hsv_bounds(hsv: np.ndarray, cfg: PlantConfig) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """Inclusive (lower, upper) HSV bounds for this frame, as integers for ``cv2.inRange``.

    Saturation/value bounds are this frame's percentiles; a pixel value ``v`` lies between
    percentiles ``p_lo <= v <= p_hi`` exactly when ``ceil(p_lo) <= v <= floor(p_hi)``.
    """
    h_lo, h_hi = hue_bounds(cfg.hue_min_deg, cfg.hue_max_deg)
    # both channels in one pass: cumulative counts of [sat hist, val hist] (val targets + n);
    # the same values as percentiles_from_hist on each histogram
    cum = np.cumsum(np.concatenate((histogram_u8(hsv, 1), histogram_u8(hsv, 2))), dtype=np.float64)
    n = cum[255]
    hq = (n - 1.0) * np.array((cfg.sat_lo_pct, cfg.sat_hi_pct, cfg.val_lo_pct, cfg.val_hi_pct)) / 100.0
    lo = np.floor(hq)
    shift = np.array((0.0, 0.0, n, n))
    base = np.array((0.0, 0.0, 256.0, 256.0))
    x_lo = np.searchsorted(cum, lo + shift, side="right") - base
    x_hi = np.searchsorted(cum, np.minimum(lo + 1.0, n - 1.0) + shift, side="right") - base
    sv = x_lo + (hq - lo) * (x_hi - x_lo)
    s, v = sv[:2], sv[2:]
    lower = (h_lo, math.ceil(s[0] - 1e-9), math.ceil(v[0] - 1e-9))
    upper = (h_hi, math.floor(s[1] + 1e-9), math.floor(v[1] + 1e-9))
    return lower, upper


def threshold(hsv: np.ndarray, lower: Sequence[int], upper: Sequence[int]) -> np.ndarray:
    """``uint8`` mask (255 where ``lower <= hsv <= upper`` on all three channels, else 0)."""
    return cv2.inRange(hsv, tuple(int(v) for v in lower), tuple(int(v) for v in upper))


@lru_cache(maxsize=16)
def _ellipse(k: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


def open_mask(mask: np.ndarray, kernel_px: int = 3) -> np.ndarray:
    """Morphological opening of a ``uint8`` 0/255 mask with a ``kernel_px`` elliptical kernel.

    ``kernel_px`` 1 returns the mask unchanged (no opening).
    """
    if kernel_px <= 1:
        return mask
    return cv2.morphologyEx(mask, cv2.MORPH_OPEN, _ellipse(int(kernel_px)))


def plant_mask(frame: np.ndarray, cfg: PlantConfig | None = None) -> np.ndarray:
    """BPPD plant mask of one frame.

    ``frame``: ``uint8`` (H, W, 3), channel order ``cfg.color_order`` ('bgr' default, as
    ``cv2.VideoCapture`` delivers). Returns a ``uint8`` (H, W) mask, 255 = plant, 0 = not.
    Raises :class:`~ecu.errors.InputError` on a wrong dtype, channel count or an empty frame.
    """
    cfg = cfg or PlantConfig()
    validate_frame(frame)
    hsv = to_hsv(frame, cfg.color_order)
    lower, upper = hsv_bounds(hsv, cfg)
    return open_mask(threshold(hsv, lower, upper), cfg.opening_kernel_px)
