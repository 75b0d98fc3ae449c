"""Row offset from a plant mask (weighted column-sum histogram) and two-camera fusion.

Stages (ndarray in, numbers out):

1. :func:`lateral_sums` -- count the plant pixels along the direction of travel: one ``int32``
   value per lateral pixel index (``travel_axis='x'``: travel along image x, lateral = image y,
   so the sum runs over axis 1 and a 320 x 240 frame gives 240 sums).
2. :func:`row_centroid` -- keep the lateral indices whose sum is at or above the
   ``peak_percentile`` (95th) percentile of the sums; the row position is the sum-weighted
   centroid of those indices (method ``'thesis'``).  Method ``'peak'`` (the default) first
   restricts the kept indices to the band of ``peak_band_px`` around the strongest smoothed
   column, which rejects weed clusters and leaf tips far from the row; see :class:`RowConfig`.
3. :func:`offset_cm` -- centroid minus half the lateral size, times ``cm_per_px``, plus the
   camera's ``mount_offset_cm``.  Sign: ``offset_cm > 0`` means the row lies at a larger pixel
   index along the lateral axis than the image centre.
4. :func:`fuse` -- two cameras: if their offsets agree within ``agree_px`` pixels the result is
   their mean (case MEAN); otherwise the camera whose column sum at its centroid is larger wins
   (LEFT or RIGHT).  One camera without plants: LEFT_ONLY / RIGHT_ONLY; none: NONE (no row).

Confidence (0..1) of one camera is ``coverage * contrast``: ``coverage`` is the fraction of the
travel length covered by plants at the centroid column, divided by ``full_coverage`` and capped
at 1; ``contrast`` is ``1 - median(sums) / sum_at_centroid`` (how much the row stands out of the
background of weeds and noise).  Fused confidence: MEAN ``1 - (1 - c_l)(1 - c_r)`` times
``1 - 0.5 d / agree`` (``d`` = disagreement in px); LEFT/RIGHT: the winner's confidence times
0.5 (the cameras disagree); *_ONLY: that camera's confidence; NONE: 0.
"""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass

import cv2
import numpy as np

from ecu.errors import InputError
from ecu.vision.config import PlantConfig, RowCameraConfig, RowConfig
from ecu.vision.plants import plant_mask

log = logging.getLogger(__name__)

__all__ = ["FusionCase", "RowEstimate", "FusedRow", "lateral_sums", "percentile_linear",
           "row_centroid", "offset_cm", "camera_confidence", "estimate_camera", "fuse",
           "RowDetector"]


class FusionCase(enum.Enum):
    """Which branch of the two-camera fusion produced the result."""

    MEAN = "mean"              # both cameras agree within agree_px: their mean
    LEFT = "left"              # they disagree; the left camera's column sum is larger
    RIGHT = "right"            # they disagree; the right camera's column sum is larger
    LEFT_ONLY = "left_only"    # only the left camera sees plants
    RIGHT_ONLY = "right_only"  # only the right camera sees plants
    NONE = "none"              # no plants in view: no row


@dataclass(frozen=True)
class RowEstimate:
    """One camera's row estimate.

    ``centroid_px``: lateral pixel index of the row (None when no row); ``offset_px`` =
    centroid - lateral size / 2; ``offset_cm`` = offset_px * cm_per_px + mount_offset_cm;
    ``peak_sum``: plant pixels in the column at the centroid; ``plant_px``: mask pixels;
    ``confidence`` 0..1 (see module doc).
    """

    valid: bool
    offset_cm: float | None
    offset_px: float | None
    centroid_px: float | None
    peak_sum: int
    plant_px: int
    confidence: float
    cm_per_px: float

    @staticmethod
    def none(cm_per_px: float, plant_px: int = 0) -> "RowEstimate":
        """The 'no row' estimate."""
        return RowEstimate(False, None, None, None, 0, plant_px, 0.0, cm_per_px)


@dataclass(frozen=True)
class FusedRow:
    """Two-camera result. ``offset_cm`` is None (and ``valid`` False) when there is no row."""

    offset_cm: float | None
    left_offset_cm: float | None
    right_offset_cm: float | None
    case: FusionCase
    confidence: float
    valid: bool
    left: RowEstimate | None = None
    right: RowEstimate | None = None


def lateral_sums(mask: np.ndarray, travel_axis: str = "x") -> np.ndarray:
    """Plant pixels per lateral index (``int32``): the mask summed along travel.

    ``mask``: ``uint8`` 0/255 (as :func:`~ecu.vision.plants.plant_mask` returns) or ``bool``.

    ``travel_axis='x'``: sum over image x (axis 1), one value per image row (lateral = y).
    ``travel_axis='y'``: sum over image y (axis 0), one value per image column.
    """
    if mask.ndim != 2 or mask.size == 0:
        raise InputError(f"mask.shape: expected a non-empty (H, W) mask, got {tuple(mask.shape)}")
    if mask.dtype == np.bool_:
        m, scale = mask.view(np.uint8), 1
    elif mask.dtype == np.uint8:
        m, scale = mask, 255
    else:
        raise InputError(f"mask.dtype: expected uint8 (0/255) or bool, got {mask.dtype}")
    if travel_axis == "x":
        s = cv2.reduce(m, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S).ravel()
    elif travel_axis == "y":
        s = cv2.reduce(m, 0, cv2.REDUCE_SUM, dtype=cv2.CV_32S).ravel()
    else:
        raise InputError(f"rows.travel_axis: expected one of x, y, got {travel_axis!r}")
    if scale != 1:
        s //= scale
    return s


def percentile_linear(values: np.ndarray, q: float) -> float:
    """``np.percentile(values, q)`` (linear) for a short 1-D array, without numpy's overhead."""
    v = np.sort(values, kind="stable")
    h = (v.size - 1) * q / 100.0
    lo = int(h)
    if lo >= v.size - 1:
        return float(v[-1])
    return float(v[lo] + (h - lo) * (float(v[lo + 1]) - float(v[lo])))


def _box(sums: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return sums.astype(np.float64)
    k = np.ones(width) / width
    return np.convolve(sums.astype(np.float64), k, mode="same")


def row_centroid(sums: np.ndarray, cfg: RowConfig | None = None) -> float | None:
    """Sum-weighted centroid (lateral pixel index) of the indices with sum >= the percentile.

    Returns None when every sum is zero.  ``cfg.centroid`` 'thesis' uses all kept indices;
    'peak' only the kept indices within ``cfg.peak_band_px / 2`` of the strongest column of the
    sums smoothed over ``cfg.smooth_px``.
    """
    cfg = cfg or RowConfig()
    total = int(sums.sum())
    if total <= 0:
        return None
    if cfg.centroid == "band":
        return _band_centroid(sums, cfg)
    thr = percentile_linear(sums, cfg.peak_percentile)
    keep = sums >= thr
    if cfg.centroid == "peak":
        peak = int(np.argmax(_box(sums, cfg.smooth_px)))
        half = cfg.peak_band_px // 2
        band = np.zeros_like(keep)
        band[max(0, peak - half):peak + half + 1] = True
        if np.any(keep & band & (sums > 0)):
            keep &= band
    w = np.where(keep, sums, 0).astype(np.float64)
    ws = w.sum()
    if ws <= 0:
        return None
    return float(np.dot(w, np.arange(sums.size, dtype=np.float64)) / ws)


def _band_centroid(sums: np.ndarray, cfg: RowConfig) -> float | None:
    """Centroid of ``sums - median(sums)`` over the contiguous band around the strongest
    smoothed column where the smoothed sums stay >= ``band_frac`` of their peak."""
    sm = _box(sums, cfg.smooth_px)
    peak = int(np.argmax(sm))
    thr = cfg.band_frac * sm[peak]
    above = sm >= thr
    lo = peak
    while lo > 0 and above[lo - 1]:
        lo -= 1
    hi = peak
    while hi < sums.size - 1 and above[hi + 1]:
        hi += 1
    base = float(np.median(sums))
    w = np.maximum(sums[lo:hi + 1].astype(np.float64) - base, 0.0)
    ws = w.sum()
    if ws <= 0:
        return None
    return float(lo + np.dot(w, np.arange(w.size, dtype=np.float64)) / ws)


def offset_cm(centroid_px: float, lateral_size_px: int, cam: RowCameraConfig) -> float:
    """(centroid - lateral size / 2) * cm_per_px + mount_offset_cm (cm, > 0 = larger index)."""
    return (centroid_px - lateral_size_px / 2.0) * cam.cm_per_px + cam.mount_offset_cm


def camera_confidence(sums: np.ndarray, centroid_px: float, travel_len_px: int,
                      cfg: RowConfig | None = None) -> tuple[int, float]:
    """(column sum at the centroid, confidence 0..1 = coverage * contrast; see module doc)."""
    cfg = cfg or RowConfig()
    i = min(sums.size - 1, max(0, int(round(centroid_px))))
    peak = int(sums[i])
    if peak <= 0:
        return peak, 0.0
    coverage = min(1.0, peak / (travel_len_px * cfg.full_coverage))
    contrast = max(0.0, 1.0 - float(np.median(sums)) / peak)
    return peak, float(coverage * contrast)


def estimate_camera(mask: np.ndarray, cam: RowCameraConfig, cfg: RowConfig | None = None) -> RowEstimate:
    """Row estimate of one camera from its 0/255 plant mask."""
    cfg = cfg or RowConfig()
    sums = lateral_sums(mask, cfg.travel_axis)
    plant_px = int(sums.sum())
    if plant_px < cfg.min_plant_px:
        return RowEstimate.none(cam.cm_per_px, plant_px)
    c = row_centroid(sums, cfg)
    if c is None:
        return RowEstimate.none(cam.cm_per_px, plant_px)
    travel_len = mask.shape[1] if cfg.travel_axis == "x" else mask.shape[0]
    peak, conf = camera_confidence(sums, c, travel_len, cfg)
    off_px = c - sums.size / 2.0
    return RowEstimate(True, offset_cm(c, sums.size, cam), off_px, c, peak, plant_px, conf,
                       cam.cm_per_px)


def fuse(left: RowEstimate | None, right: RowEstimate | None, cfg: RowConfig | None = None) -> FusedRow:
    """Two-camera fusion rule (see module doc).  Agreement is judged in pixels: the cm
    difference divided by the mean cm_per_px of the two cameras."""
    cfg = cfg or RowConfig()
    lv = left is not None and left.valid
    rv = right is not None and right.valid
    lo = left.offset_cm if lv else None
    ro = right.offset_cm if rv else None
    if lv and rv:
        assert left is not None and right is not None and lo is not None and ro is not None
        d_px = abs(lo - ro) / ((left.cm_per_px + right.cm_per_px) / 2.0)
        if d_px <= cfg.agree_px:
            agree = 1.0 - 0.5 * d_px / cfg.agree_px if cfg.agree_px > 0 else 1.0
            conf = (1.0 - (1.0 - left.confidence) * (1.0 - right.confidence)) * agree
            return FusedRow((lo + ro) / 2.0, lo, ro, FusionCase.MEAN, conf, True, left, right)
        if left.peak_sum >= right.peak_sum:
            return FusedRow(lo, lo, ro, FusionCase.LEFT, 0.5 * left.confidence, True, left, right)
        return FusedRow(ro, lo, ro, FusionCase.RIGHT, 0.5 * right.confidence, True, left, right)
    if lv:
        assert left is not None
        return FusedRow(lo, lo, None, FusionCase.LEFT_ONLY, left.confidence, True, left, right)
    if rv:
        assert right is not None
        return FusedRow(ro, None, ro, FusionCase.RIGHT_ONLY, right.confidence, True, left, right)
    return FusedRow(None, None, None, FusionCase.NONE, 0.0, False, left, right)


class RowDetector:
    """Two row cameras -> fused lateral row offset.  Stateless between frames.

    ``estimate(left_frame, right_frame)``: frames are ``uint8`` (H, W, 3) in
    ``plants.color_order``; either may be None (camera missing).
    """

    def __init__(self, plants: PlantConfig | None = None, rows: RowConfig | None = None) -> None:
        self.plants = plants or PlantConfig()
        self.rows = rows or RowConfig()

    def mask(self, frame: np.ndarray) -> np.ndarray:
        """The BPPD plant mask (``uint8`` 0/255) of one frame."""
        return plant_mask(frame, self.plants)

    def estimate_one(self, frame: np.ndarray | None, cam: RowCameraConfig,
                     name: str = "frame") -> RowEstimate | None:
        """One camera's estimate (None when ``frame`` is None)."""
        if frame is None:
            return None
        return estimate_camera(plant_mask(frame, self.plants), cam, self.rows)

    def estimate(self, left_frame: np.ndarray | None, right_frame: np.ndarray | None) -> FusedRow:
        """Fused row offset of a left/right frame pair."""
        left = self.estimate_one(left_frame, self.rows.left)
        right = self.estimate_one(right_frame, self.rows.right)
        return fuse(left, right, self.rows)
