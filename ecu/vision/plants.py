"""Plant segmentation: a binary plant mask from one camera frame.

Two methods (``PlantConfig.method``):

``"index"`` (default) -- a vegetation index with a per-frame automatic threshold.
    Leaves absorb red and blue light (chlorophyll) and reflect green, and reflect near-infrared
    strongly (leaf cell structure); soil and residue have smooth, slowly rising spectra, so a
    soil pixel's green lies near the mean of its red and blue, and its NIR near its red.
    The index is ``target - reference`` per pixel, from the frame's bands
    (``PlantConfig.channels``): with a NIR band, target = NIR and reference = red (the difference
    vegetation index NIR - R); without, target = green and reference = the mean of the other
    bands (excess green, ExG / 2 = G - (R + B) / 2).  Both are *linear* in the pixel values, so a pixel that is half
    leaf and half soil has the index half-way between the two (the threshold between the two
    classes is then the half-cover boundary, what a hand-drawn mask at this resolution marks).
    The threshold is Otsu's (the one that best separates the index histogram into two
    classes) but never below a physical floor (:data:`INDEX_FLOOR`): the target band must
    exceed the reference by a fraction of the frame's mean brightness, so that a frame of bare
    soil gives an empty mask instead of Otsu's split of the soil into two halves.
    The camera blurs: optics, sensor, demosaicing and compression spread each point over its
    neighbours (a Gaussian point spread function of ``PlantConfig.psf_sigma_px``), so a thin
    leaf's pixels read below half cover and the soil pixels beside a leaf above it.  Before the
    threshold the index is sharpened by the first-order inverse of that blur (unsharp masking
    with gain 1, :func:`sharpen_index`); a pixel is then a plant when its sharpened index is
    above the threshold *and* its measured index is above the floor (sharpening amplifies
    noise about 1.7x; the floor's noise margin holds for the measured index, so bare soil
    and camera noise still give an empty mask).

``"thesis"`` -- the thesis band-pass (BPPD): hue in ``hue_min_deg..hue_max_deg``, saturation
    and value between per-frame percentiles (thesis values 45-105 deg, saturation 33-99 %,
    value 15-95 %), then a ``opening_kernel_px`` elliptical opening.  Kept to reproduce the
    thesis; it needs a true-colour camera.

Every stage is a public ndarray-in, ndarray-out function: :func:`band_means` (target and
reference band of a frame), :func:`index_u8` (the index as ``uint8``, 128 + index),
:func:`index_floor` (the floor), :func:`index_threshold` (Otsu with the floor),
:func:`sharpen_index` (the inverse of the camera blur), and for the thesis method :func:`to_hsv`,
:func:`hsv_bounds`, :func:`threshold`, :func:`open_mask`.  :func:`plant_mask` runs the chosen
method and returns a ``uint8`` mask, 255 = plant, 0 = background, with the frame's height and
width.
"""

from __future__ import annotations

import logging
import math
from functools import lru_cache
from typing import Sequence

import cv2
import numpy as np

from ecu.errors import InputError
from ecu.vision.config import BANDS, PlantConfig, parse_channels  # noqa: F401 (re-exported)

log = logging.getLogger(__name__)

__all__ = ["validate_frame", "parse_channels", "index_bands", "band_means", "index_u8",
           "index_threshold", "index_floor", "sharpen_index", "noise_sigma", "INDEX_FLOOR", "NOISE_K", "to_hsv", "histogram_u8", "percentile_u8", "percentiles_from_hist",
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



#: Floor of the index threshold, as a fraction of the frame's mean brightness (mean of all its
#: channels), per target band.  Green: soil spectra are smooth, so a soil pixel's green is within
#: a few per cent of the mean of its red and blue (on the carrot-weed photos, 99.9 % of soil
#: pixels lie below 0.10 and 95 % of plant pixels above 0.20).  NIR: soil reflects NIR about
#: 1.1-1.3x its red, a leaf 5-10x, so NIR - R over the mean brightness is ~0.2 for soil and
#: 1-2 for leaves; a pixel half leaf, half soil lies at 0.6-1.1.  0.35 is above soil and below
#: every half-covered pixel (both floors sit between the soil level and the half-cover level,
#: so that the half-cover boundary is Otsu's to find, not the floor's).
INDEX_FLOOR = {"g": 0.10, "n": 0.35}

#: The floor also sits this many noise standard deviations above zero index: a soil pixel
#: passes by noise alone with probability 3e-5 (one-sided Gaussian), about 2 pixels of a
#: 320 x 240 frame, far below ``rows.min_plant_px``.
NOISE_K = 4.0


@lru_cache(maxsize=32)
def index_bands(channels: str) -> tuple[str, tuple[int, ...], tuple[int, ...]]:
    """(target letter, target channel indices, reference channel indices) of the index.

    With ``n``: target NIR, reference the red channels (else every other channel); without:
    target green, reference every other channel."""
    c = parse_channels(channels)
    target = "n" if "n" in c else "g"
    tgt = tuple(i for i, ch in enumerate(c) if ch == target)
    ref = tuple(i for i, ch in enumerate(c) if ch == "r") if target == "n" else ()
    if not ref:
        ref = tuple(i for i, ch in enumerate(c) if ch != target)
    return target, tgt, ref


def _mean_of(chans: Sequence[np.ndarray]) -> np.ndarray:
    """Rounded mean of one to three ``uint8`` planes (``uint8``)."""
    if len(chans) == 1:
        return chans[0]
    if len(chans) == 2:
        return cv2.addWeighted(chans[0], 0.5, chans[1], 0.5, 0.0)
    return cv2.addWeighted(cv2.addWeighted(chans[0], 0.5, chans[1], 0.5, 0.0), 2.0 / 3.0,
                           chans[2], 1.0 / 3.0, 0.0)


def band_means(frame: np.ndarray, channels: str = "bgr") -> tuple[np.ndarray, np.ndarray]:
    """(target, reference) ``uint8`` planes of a frame (see :func:`index_bands`)."""
    _, tgt, ref = index_bands(channels)
    planes = cv2.split(frame)
    return _mean_of([planes[i] for i in tgt]), _mean_of([planes[i] for i in ref])


def index_u8(frame: np.ndarray, channels: str = "bgr") -> np.ndarray:
    """The vegetation index ``target - reference`` of each pixel as ``uint8`` ``128 + index``
    (saturated at 0 and 255: |index| > 127 of 255 is far beyond either class boundary)."""
    t, r = band_means(frame, channels)
    return cv2.addWeighted(t, 1.0, r, -1.0, 128.0)


def noise_sigma(index: np.ndarray) -> float:
    """Robust standard deviation (index units) of the pixel noise of an :func:`index_u8` image.

    From the differences of horizontally adjacent pixels: for independent noise of standard
    deviation ``s`` they have standard deviation ``s sqrt(2)``, and their median absolute value is
    ``0.6745 s sqrt(2)``; plant edges are a small share of the pixel pairs and barely move the
    median (Immerkaer's idea with a median instead of a mean).  Every fourth image row is
    enough for the median (19 k pairs of a 320 x 240 frame: its standard error is under 1 % of
    the noise) and quarters the cost (every second row from 16 rows, every row below)."""
    if index.shape[1] < 2:
        return 0.0
    h = index.shape[0]
    rows = index[::4] if h >= 64 else index[::2] if h >= 16 else index
    d = cv2.absdiff(rows[:, 1:], rows[:, :-1])
    hist = cv2.calcHist([d], [0], None, [256], (0, 256)).ravel()
    med = float(np.searchsorted(np.cumsum(hist), hist.sum() / 2.0))
    return med / (0.6745 * math.sqrt(2.0))


def index_floor(index: np.ndarray, frame: np.ndarray, channels: str = "bgr") -> int:
    """The floor on an :func:`index_u8` image, ``ceil(128 + INDEX_FLOOR[target] * mean
    brightness + NOISE_K * noise)`` (at most 255): above it the target band exceeds the
    reference by a physical margin (:data:`INDEX_FLOOR`) and by more than the camera's noise
    can (:func:`noise_sigma`, :data:`NOISE_K`)."""
    target, _, _ = index_bands(channels)
    mean_b = float(np.mean(cv2.mean(frame)[:3]))
    floor = 128.0 + INDEX_FLOOR[target] * mean_b + NOISE_K * noise_sigma(index)
    return int(min(255, math.ceil(floor)))


def index_threshold(index: np.ndarray, frame: np.ndarray, channels: str = "bgr",
                    floor: int | None = None) -> int:
    """Threshold on an :func:`index_u8` image: a pixel is a plant when its value is above it.

    Otsu's threshold of ``index``, raised to :func:`index_floor` (or ``floor`` when given)
    when it lies below."""
    otsu, _ = cv2.threshold(index, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    if floor is None:
        floor = index_floor(index, frame, channels)
    return int(max(int(otsu), floor))


@lru_cache(maxsize=8)
def _psf_ksize(psf_sigma_px: float) -> int:
    return 2 * int(round(1.5 * psf_sigma_px)) + 1


def sharpen_index(index: np.ndarray, psf_sigma_px: float) -> np.ndarray:
    """The :func:`index_u8` image with the camera's blur undone to first order (``uint8``).

    A Gaussian blur ``G`` of standard deviation ``s`` is ``1 + (s^2 / 2) Laplacian`` to first
    order, so its inverse is ``2 - G``: ``2 index - G(index)`` (unsharp masking with gain 1;
    the 128 offset is kept since ``G`` sums to 1), saturated at 0 and 255.  ``G`` is sampled
    on ``2 round(1.5 s) + 1`` pixels (3 x 3 at 0.8 px).  ``psf_sigma_px`` 0 returns ``index``."""
    if psf_sigma_px <= 0.0:
        return index
    return _unsharp(index, _psf_blur(index, psf_sigma_px))


def _psf_blur(index: np.ndarray, psf_sigma_px: float) -> np.ndarray:
    k = _psf_ksize(float(psf_sigma_px))
    return cv2.GaussianBlur(index, (k, k), float(psf_sigma_px))


def _unsharp(index: np.ndarray, blur: np.ndarray) -> np.ndarray:
    """``index + (index - blur)`` saturated to 0..255, exactly, in ``uint8`` (of the two
    saturated differences one is 0, so the saturated add and subtract give the exact value
    wherever it lies in 0..255; cheaper than a float ``addWeighted``)."""
    return cv2.subtract(cv2.add(index, cv2.subtract(index, blur)), cv2.subtract(blur, index))


def to_hsv(frame: np.ndarray, channels: str = "bgr") -> np.ndarray:
    """Colour frame (``uint8`` H x W x 3, ``channels`` 'bgr' or 'rgb') -> OpenCV HSV ``uint8``.

    Hue is 0..179 (degrees / 2), saturation and value 0..255.  Only true-colour frames have a
    hue: other ``channels`` raise InputError.
    """
    if channels == "bgr":
        return cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    if channels == "rgb":
        return cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)
    raise InputError(f"plants.channels: the thesis method needs a true-colour frame, expected "
                     f"one of bgr, rgb, got {channels!r}")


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
    """Plant mask of one frame by ``cfg.method`` (see module doc).

    ``frame``: ``uint8`` (H, W, 3), channels as ``cfg.channels`` names them ('bgr' default, as
    ``cv2.VideoCapture`` delivers). Returns a ``uint8`` (H, W) mask, 255 = plant, 0 = not.
    Raises :class:`~ecu.errors.InputError` on a wrong dtype, channel count or an empty frame.
    """
    cfg = cfg or PlantConfig()
    validate_frame(frame)
    if cfg.method == "thesis":
        hsv = to_hsv(frame, cfg.channels)
        lower, upper = hsv_bounds(hsv, cfg)
        return open_mask(threshold(hsv, lower, upper), cfg.opening_kernel_px)
    idx = index_u8(frame, cfg.channels)
    floor = index_floor(idx, frame, cfg.channels)
    t = index_threshold(idx, frame, cfg.channels, floor)
    if cfg.psf_sigma_px <= 0.0:
        return cv2.threshold(idx, t, 255, cv2.THRESH_BINARY)[1]
    # the sharpened index of the pixels above the floor; a pixel at or below it reads 0 (its
    # sharpened value is 0 - blur, saturated), never above t >= floor
    above = cv2.threshold(idx, floor, 0, cv2.THRESH_TOZERO)[1]
    sharp = _unsharp(above, _psf_blur(idx, cfg.psf_sigma_px))
    return cv2.threshold(sharp, t, 255, cv2.THRESH_BINARY)[1]
