"""Row offset from a plant mask (weighted column-sum histogram) and two-camera fusion.

Stages (ndarray in, numbers out):

1. :func:`lateral_sums` -- count the plant pixels along the direction of travel: one ``int32``
   value per lateral pixel index (``travel_axis='x'``: travel along image x, lateral = image y,
   so the sum runs over axis 1 and a 320 x 240 frame gives 240 sums).
2. :func:`row_centroid` -- method ``'thesis'``: keep the lateral indices whose sum is at or above
   the ``peak_percentile`` (95th) percentile of the sums; the row position is the sum-weighted
   centroid of those indices.  Method ``'band'``: the contiguous band around the strongest
   smoothed index.  Method ``'occupancy'`` (the default): :func:`occupancy_line` on the
   per-segment counts; see :class:`RowConfig`.
3. :func:`offset_cm` -- centroid minus half the lateral size, times ``cm_per_px``, plus the
   camera's ``mount_offset_cm``.  Sign: ``offset_cm > 0`` means the row lies at a larger pixel
   index along the lateral axis than the image centre.
4. :func:`fuse` -- two cameras: if their offsets agree within ``agree_px`` pixels the result is
   their mean (case MEAN); otherwise the camera whose column sum at its centroid is larger wins
   (LEFT or RIGHT).  One camera without plants: LEFT_ONLY / RIGHT_ONLY; none: NONE (no row).
5. :func:`stem_line` -- only with ``RowConfig.crop == 'corn'`` (where :class:`RowDetector` runs
   stages 1-4 on the frame downsampled by ``CORN_SCALE``, with its pixel settings scaled, and
   converts the result back to full-resolution px): moves each camera's centroid
   (px) onto the stem line where the leaf directions of the mask cross (:func:`stem_votes`,
   :func:`stem_peak`), before step 3; strength, confidence and occupancy stay those of the
   occupancy estimate.  ``crop`` 'generic' and 'soy' skip it.

Confidence (0..1) of one camera is ``coverage * contrast * distinctness``: ``coverage`` is the
fraction of the travel length covered by plants at the centroid column, divided by
``full_coverage`` and capped at 1; ``contrast`` is ``1 - median(sums) / sum_at_centroid`` (how
much the row stands out of the background of weeds and noise); ``distinctness`` is ``1 -
second / first``, ``first`` the (smoothed) occupancy profile at the row line and ``second`` its
highest value more than ``line_band_px`` away from it (how much better the chosen line recurs
along the travel than the best other candidate: a weed strip, a neighbouring row).  Gross misses
are the frames where a weed strip and the row compete, so ``distinctness`` is what makes a low
confidence mean a likely miss (rank correlation with |error| and the gross-miss split are in
``tests/integration/test_realdata_rows.py``).  Fused confidence: MEAN ``1 - (1 - c_l)(1 - c_r)`` times
``1 - 0.5 d / agree`` (``d`` = disagreement in px); LEFT/RIGHT: the winner's confidence times
0.5 (the cameras disagree); *_ONLY: that camera's confidence; NONE: 0.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from ecu.errors import InputError
from ecu.vision.config import PlantConfig, RowCameraConfig, RowConfig
from ecu.vision.plants import plant_mask, validate_frame

log = logging.getLogger(__name__)

__all__ = ["FusionCase", "RowEstimate", "FusedRow", "NO_PLANT", "NO_LINE", "lateral_sums", "percentile_linear",
           "row_centroid", "distinctness", "stem_votes", "stem_peak", "stem_line", "offset_cm", "camera_confidence", "estimate_camera", "fuse", "row_angle_deg",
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
    ``confidence`` 0..1 (see module doc); ``occupancy``: travel segments with plant pixels
    within ``occ_dilate_px / 2`` of the centroid (0 when not computed); ``angle_deg``: the
    row line's direction in the image (:func:`row_angle_deg`; NaN when not computed).
    """

    valid: bool
    offset_cm: float | None
    offset_px: float | None
    centroid_px: float | None
    peak_sum: int
    plant_px: int
    confidence: float
    cm_per_px: float
    occupancy: int = 0
    reason: str = ""
    angle_deg: float = math.nan

    @staticmethod
    def none(cm_per_px: float, plant_px: int = 0, reason: str = "") -> "RowEstimate":
        """The 'no row' estimate; ``reason`` NO_PLANT or NO_LINE (the default)."""
        return RowEstimate(False, None, None, None, 0, plant_px, 0.0, cm_per_px,
                           reason=reason or NO_LINE)


#: why a camera has no row: too few plant pixels to be a row (bare soil, the camera sees
#: nothing green, a wrong ``plants.channels``), or plants without a row line among them
NO_PLANT = "no plant in view"
NO_LINE = "plants but no row line"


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

    @property
    def reason(self) -> str:
        """'' when valid; NO_PLANT when no camera with a frame saw a plant; else NO_LINE."""
        if self.valid:
            return ""
        cams = [c for c in (self.left, self.right) if c is not None]
        if cams and all(c.reason == NO_PLANT for c in cams):
            return NO_PLANT
        return NO_LINE if cams else "no row frames"


def median(values: np.ndarray) -> float:
    """``np.median`` of a 1-D array (the mean of the two middle values when the size is even),
    by one partial sort: the same value at a fraction of ``np.median``'s overhead on the few
    hundred sums of a frame."""
    n = values.size
    if n == 0:
        raise InputError("median: expected at least one value, got an empty array")
    k = n // 2
    if n % 2:
        return float(np.partition(values, k)[k])
    p = np.partition(values, (k - 1, k))
    return (float(p[k - 1]) + float(p[k])) / 2.0


def _mask_u8(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """A checked 2-D mask as ``uint8`` and the value of one plant pixel in it (255 or 1)."""
    if mask.ndim != 2 or mask.size == 0:
        raise InputError(f"mask.shape: expected a non-empty (H, W) mask, got {tuple(mask.shape)}")
    if mask.dtype == np.bool_:
        return mask.view(np.uint8), 1
    if mask.dtype == np.uint8:
        return mask, 255
    raise InputError(f"mask.dtype: expected uint8 (0/255) or bool, got {mask.dtype}")


def lateral_sums(mask: np.ndarray, travel_axis: str = "x") -> np.ndarray:
    """Plant pixels per lateral index (``int32``): the mask summed along travel.

    ``mask``: ``uint8`` 0/255 (as :func:`~ecu.vision.plants.plant_mask` returns) or ``bool``.

    ``travel_axis='x'``: sum over image x (axis 1), one value per image row (lateral = y).
    ``travel_axis='y'``: sum over image y (axis 0), one value per image column.
    """
    m, scale = _mask_u8(mask)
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
    """Row position (lateral pixel index) from the lateral sums alone, or None when every sum
    is zero.  ``cfg.centroid`` 'band': :func:`_band_centroid`; otherwise (the thesis) the
    sum-weighted centroid of the indices with sum >= the ``peak_percentile`` percentile."""
    cfg = cfg or RowConfig()
    total = int(sums.sum())
    if total <= 0:
        return None
    if cfg.centroid == "band":
        return _band_centroid(sums, cfg)
    thr = percentile_linear(sums, cfg.peak_percentile)
    w = np.where(sums >= thr, sums, 0).astype(np.float64)
    ws = w.sum()
    if ws <= 0:
        return None
    return float(np.dot(w, np.arange(sums.size, dtype=np.float64)) / ws)


def _band_centroid(sums: np.ndarray, cfg: RowConfig, peak: int | None = None,
                   smoothed: np.ndarray | None = None) -> float | None:
    """Centroid of ``sums - median(sums)`` over the contiguous band around the strongest
    smoothed column (or ``peak``) where the smoothed sums stay >= ``band_frac`` of the value
    there.  ``smoothed``: ``_box(sums, cfg.smooth_px)`` if the caller has it already."""
    sm = _box(sums, cfg.smooth_px) if smoothed is None else smoothed
    if peak is None:
        peak = int(np.argmax(sm))
    below = sm < cfg.band_frac * sm[peak]
    left = np.flatnonzero(below[:peak])
    lo = int(left[-1]) + 1 if left.size else 0
    right = np.flatnonzero(below[peak + 1:])
    hi = peak + int(right[0]) if right.size else sums.size - 1
    base = median(sums)
    w = np.maximum(sums[lo:hi + 1].astype(np.float64) - base, 0.0)
    ws = w.sum()
    if ws <= 0:
        return None
    return float(lo + np.dot(w, np.arange(w.size, dtype=np.float64)) / ws)


def segment_counts(mask: np.ndarray, segments: int = 16, travel_axis: str = "x") -> np.ndarray:
    """Plant pixels per (lateral index, travel segment): ``int32`` array (lateral, segments).

    The travel length is cut into ``segments`` equal pieces of ``travel // segments`` px (the
    remainder at the far end is dropped); element ``[i, k]`` counts the plant pixels of lateral
    index ``i`` in piece ``k``.  Summing over the segments gives :func:`lateral_sums` (up to the
    dropped remainder).
    """
    m, scale = _mask_u8(mask)
    if travel_axis == "y":
        m = m.T
    elif travel_axis != "x":
        raise InputError(f"rows.travel_axis: expected one of x, y, got {travel_axis!r}")
    lat, trav = m.shape
    k = max(1, min(int(segments), trav))
    seg = trav // k
    m = np.ascontiguousarray(m[:, :seg * k]).reshape(lat * k, seg)
    c = cv2.reduce(m, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S).reshape(lat, k)
    if scale != 1:
        c //= scale
    return c


def occupancy_profile(counts: np.ndarray, dilate_px: int = 9) -> np.ndarray:
    """Per lateral index, the number of travel segments with a plant pixel within
    ``+-dilate_px // 2`` lateral pixels (``int32``, 0..segments).

    Crop plants recur along the whole window at the row line; a weed, however large, fills only
    the few segments it spans, so it cannot outvote a row that recurs along the window.
    """
    occ = (counts > 0).astype(np.uint8)
    if dilate_px > 1:
        occ = cv2.dilate(occ, np.ones((int(dilate_px), 1), np.uint8))
    return occ.sum(axis=1, dtype=np.int32)


def occupancy_line(counts: np.ndarray, cfg: RowConfig | None = None,
                   prior: np.ndarray | None = None, occ: np.ndarray | None = None
                   ) -> tuple[float, int] | None:
    """(lateral centroid px, occupancy at it) of the row from segment counts, or None.

    1. The peak of the occupancy profile (ties broken by the smoothed plant sums).
    2. Per segment, the plant-pixel centroid inside ``line_band_px`` around the peak (segments
       with fewer than ``line_min_px`` pixels there are skipped).
    3. The row line is the median of those per-segment centroids: a stem-line estimate that a
       long leaf pointing sideways in one plant, or a weed touching the band in one segment,
       moves by at most one rank.  Steps 2-3 are repeated once around the first estimate.

    ``occ``: ``occupancy_profile(counts, cfg.occ_dilate_px)`` if the caller has it already.
    """
    cfg = cfg or RowConfig()
    lat = counts.shape[0]
    if occ is None:
        occ = occupancy_profile(counts, cfg.occ_dilate_px)
    if int(occ.max()) <= 0:
        return None
    sums = counts.sum(axis=1, dtype=np.int64)
    sm = _box(sums, cfg.smooth_px)
    score = _box(occ, cfg.smooth_px) + 0.5 * sm / max(float(sm.max()), 1.0)
    if prior is not None:
        score = score + prior
    centre = float(np.argmax(score))
    idx = np.arange(lat, dtype=np.float64)
    half = cfg.line_band_px / 2.0
    if cfg.line_estimator == "band":
        c = _band_centroid(sums, cfg, int(centre), sm)
        i = min(lat - 1, max(0, int(round(c if c is not None else centre))))
        return (centre if c is None else c), int(occ[i])
    for _ in range(2):
        lo = max(0, int(math.floor(centre - half)))
        hi = min(lat, int(math.ceil(centre + half)) + 1)
        c = counts[lo:hi].astype(np.float64)
        n = c.sum(axis=0)
        ok = n >= cfg.line_min_px
        if not np.any(ok):
            break
        cents = (idx[lo:hi] @ c[:, ok]) / n[ok]
        centre = float(np.median(cents))
    i = min(lat - 1, max(0, int(round(centre))))
    return centre, int(occ[i])


#: row_angle_deg: passes of the tilted band, and the fewest segments with a centroid
ANGLE_PASSES = 3
ANGLE_MIN_SEGMENTS = 4


def row_angle_deg(counts: np.ndarray, centre_px: float, segment_px: int,
                  cfg: RowConfig | None = None) -> float:
    """The row line's direction in the image (deg; NaN when fewer than ANGLE_MIN_SEGMENTS
    travel segments have ``line_min_px`` plant pixels near it): + when the row runs towards
    the larger lateral index along the travel axis (lateral px per travel px = tan).

    From the segment counts (:func:`segment_counts`, pieces of ``segment_px`` px of travel),
    per segment the plant-pixel centroid
    inside a band of ``line_band_px`` about the line, then a least-squares line through them
    weighted by sqrt(pixels); ANGLE_PASSES passes, each with the band tilted along the last
    line (a row turned by 10 deg crosses 56 px of lateral over a 320 px frame, more than the
    band).  Per frame it scatters about 1 deg on rendered soy (the plants' leaves).
    """
    cfg = cfg or RowConfig()
    lat, k = counts.shape
    u = np.arange(k, dtype=np.float64) + 0.5 - k / 2.0        # segment centres, in segments
    us = u.tolist()
    half = cfg.line_band_px / 2.0
    slope, b = 0.0, float(centre_px)
    for _ in range(ANGLE_PASSES):
        # only the lateral indices the tilted band can reach
        lo = max(0, int(math.floor(b - abs(slope) * k / 2.0 - half)))
        hi = min(lat, int(math.ceil(b + abs(slope) * k / 2.0 + half)) + 1)
        if hi <= lo:
            return math.nan
        idx = np.arange(lo, hi, dtype=np.float64)
        w = counts[lo:hi] * (np.abs(idx[:, None] - (b + slope * u)) <= half)
        # per segment: plant pixels in the band, and their index sum (a 16-element fit below)
        ns, ms = w.sum(axis=0).tolist(), (idx @ w).tolist()
        pts = [(uj, mj / nj, nj) for uj, nj, mj in zip(us, ns, ms) if nj >= cfg.line_min_px]
        if len(pts) < ANGLE_MIN_SEGMENTS:
            return math.nan
        # least squares of centroid on u, weights sqrt(n) squared
        sw = su = sc = suu = suc = 0.0
        for uj, cj, nj in pts:
            sw += nj
            su += nj * uj
            sc += nj * cj
            suu += nj * uj * uj
            suc += nj * uj * cj
        den = sw * suu - su * su
        if den <= 0:
            return math.nan
        slope = (sw * suc - su * sc) / den
        b = (sc - slope * su) / sw
    return math.degrees(math.atan(slope / max(1, int(segment_px))))


# Stem vote (``RowConfig.crop == 'corn'``): parameters measured on the rendered scenes
STEM_DS = 4            # downsampling factor of the mask (4: 320 x 240 -> 80 x 60)
STEM_T = 6             # each voter votes along its leaf line for +-STEM_T downsampled px
STEM_COHERENCE = 0.4   # voters need a coherent orientation: |J anisotropy| > 0.4 * trace
STEM_BAND_PX = 25      # votes are kept within +-25 full-resolution px of the estimate
STEM_SIGMA = 2.0       # structure-tensor smoothing: sigma STEM_SIGMA * 2 / STEM_DS downsampled px
STEM_MIN_VOTERS = 10   # fewer coherent voters than this: keep the estimate


def _lateral_first(mask: np.ndarray, travel_axis: str) -> np.ndarray:
    """The mask as ``uint8`` 0/255 with lateral along axis 0 (a view when possible)."""
    m, scale = _mask_u8(mask)
    if scale == 1:
        m = m * np.uint8(255)
    if travel_axis == "y":
        return np.ascontiguousarray(m.T)
    if travel_axis != "x":
        raise InputError(f"rows.travel_axis: expected one of x, y, got {travel_axis!r}")
    return m


def stem_votes(mask: np.ndarray, centroid_px: float, travel_axis: str = "x"
               ) -> tuple[np.ndarray, int] | None:
    """Leaf-line votes for the stem line near ``centroid_px``: (``float32`` accumulator
    (lateral, travel) at 1/STEM_DS resolution, its first lateral index in downsampled px), or
    None when fewer than STEM_MIN_VOTERS plant pixels have a coherent orientation.

    ``mask``: ``uint8`` 0/255 or ``bool`` plant mask; ``centroid_px``: current row estimate
    (full-resolution lateral px).  Corn leaves are long straps that start at the stem: every
    plant pixel of the downsampled (INTER_AREA) mask within +-2.5 * STEM_BAND_PX full-res px of
    the estimate whose structure tensor (Sobel gradients of the Gaussian-blurred mask, tensor
    smoothed with sigma STEM_SIGMA * 2 / STEM_DS downsampled px) is coherent votes once for
    each downsampled pixel at ``t = -STEM_T..STEM_T`` steps along its leaf direction (the
    tensor's minor eigenvector; the steps ``t d`` rounded half to even).  The accumulator covers the
    lateral indices ``+-STEM_BAND_PX / STEM_DS`` around the estimate.
    """
    return _stem_votes(_lateral_first(mask, travel_axis), centroid_px, 1)


def _stem_votes(m: np.ndarray, centroid_px: float, scale: int) -> tuple[np.ndarray, int] | None:
    """:func:`stem_votes` of a lateral-first ``uint8`` 0/255 mask whose pixels are ``scale``
    full-resolution px (1, 2 or 4: the mask is downsampled by STEM_DS / scale more);
    ``centroid_px`` and the result are in full-resolution / STEM_DS-downsampled px as there."""
    ds = STEM_DS // scale
    H, W = m.shape
    h, w = H // ds, W // ds
    if h < 1 or w < 1:
        return None
    yc = centroid_px / STEM_DS
    reach = int(STEM_BAND_PX / 2 * 2.5 * 2 / STEM_DS) + 1
    pad = 3
    r0 = max(0, int(yc) - reach - pad)
    r1 = min(h, int(yc) + reach + pad + 1)
    if r1 <= r0:
        return None
    sub = m[ds * r0:ds * r1, :ds * w]
    m2 = sub if ds == 1 else cv2.resize(sub, (w, r1 - r0), interpolation=cv2.INTER_AREA)
    b = cv2.GaussianBlur(m2, (5, 5), 2.0 / STEM_DS).astype(np.float32)
    gx = cv2.Sobel(b, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(b, cv2.CV_32F, 0, 1)
    gxx, gyy = gx * gx, gy * gy
    sj = STEM_SIGMA * 2 / STEM_DS
    lo_v = max(0, int(yc) - reach - r0)
    hi_v = min(r1 - r0, int(yc) + reach + 1 - r0)
    # structure tensor (gxx - gyy, 2 gx gy, gxx + gyy), each smoothed, rows of the voters
    a = cv2.GaussianBlur(gxx - gyy, (0, 0), sj)[lo_v:hi_v]
    c = cv2.GaussianBlur(2 * gx * gy, (0, 0), sj)[lo_v:hi_v]
    tr = cv2.GaussianBlur(gxx + gyy, (0, 0), sj)[lo_v:hi_v]
    r = np.sqrt(a * a + c * c)
    keep = (m2[lo_v:hi_v] > 127) & (r > STEM_COHERENCE * tr) & (tr > 1e-3 * 255 * 255)
    ys, xs = np.nonzero(keep)
    if ys.size < STEM_MIN_VOTERS:
        return None
    a, c, r = a[keep], c[keep], r[keep]
    c2 = a / r                                  # cos(2 theta) of the gradient direction
    dx = -np.copysign(np.sqrt(np.maximum(0, (1 - c2) * 0.5)), c)   # leaf direction
    dy = np.sqrt(np.maximum(0, (1 + c2) * 0.5))
    lo = max(0, int(yc - STEM_BAND_PX / STEM_DS))
    hi = min(h, int(yc + STEM_BAND_PX / STEM_DS) + 1)
    nb = hi - lo
    # votes land in a padded accumulator; the band [0, nb) x [0, w) is cut out of it after.
    # Vote t of a voter: its pixel + (rint(t dy), rint(t dx)), and rint(-x) = -rint(x)
    T = STEM_T
    off = lo_v + r0 - lo                        # voter row ys -> band row ys + off
    ypad = max(0, T - off)
    nrow = max(nb, (hi_v - lo_v) + off + T) + ypad + 1
    ncol = w + 2 * T
    t = np.arange(1, T + 1, dtype=np.float32)[:, None]
    step = np.rint(t * dy) * np.float32(ncol) + np.rint(t * dx)
    base = ((ys + (off + ypad)) * ncol + (xs + T)).astype(np.float32)
    idx = np.concatenate((base[None], base + step, base - step)).astype(np.intp).ravel()
    full = np.bincount(idx, minlength=nrow * ncol).reshape(-1, ncol)
    acc = full[ypad:ypad + nb, T:T + w].astype(np.float32)
    return acc, lo


def stem_peak(acc: np.ndarray, lo: int) -> float:
    """Full-resolution lateral px of the stem line from a :func:`stem_votes` accumulator:
    Gaussian-blurred (5 x 5, sigma 1) votes cubed (stems are where many leaf lines cross) and
    summed along travel; the peak, refined by a parabola, mapped back to full resolution."""
    acc = cv2.GaussianBlur(acc, (5, 5), 1.0)
    prof = (acc * acc * acc).sum(axis=1)
    k: float = int(np.argmax(prof))
    if 0 < k < prof.size - 1:
        p0, p1, p2 = prof[int(k) - 1], prof[int(k)], prof[int(k) + 1]
        den = p0 - 2 * p1 + p2
        if den < 0:
            k = k + 0.5 * float(p0 - p2) / float(den)
    return (lo + k) * STEM_DS + (STEM_DS - 1) / 2.0


def stem_line(mask: np.ndarray, centroid_px: float, travel_axis: str = "x") -> float:
    """Corn stem line (full-resolution lateral px) within +-STEM_BAND_PX of ``centroid_px``.

    ``mask``: ``uint8`` 0/255 or ``bool`` (H, W) plant mask; returns ``centroid_px`` unchanged
    when too few leaf pixels vote.  :func:`stem_votes` then :func:`stem_peak`.
    """
    votes = stem_votes(mask, centroid_px, travel_axis)
    if votes is None:
        return float(centroid_px)
    return float(stem_peak(*votes))


def offset_cm(centroid_px: float, lateral_size_px: int, cam: RowCameraConfig) -> float:
    """(centroid - lateral size / 2) * cm_per_px + mount_offset_cm (cm, > 0 = larger index)."""
    return (centroid_px - lateral_size_px / 2.0) * cam.cm_per_px + cam.mount_offset_cm


def distinctness(profile: np.ndarray, centroid_px: float, band_px: float) -> float:
    """``1 - second / first`` (0..1): ``first`` the largest ``profile`` value within 2 px of
    ``centroid_px``, ``second`` the largest more than ``band_px`` away (0 if none)."""
    n = profile.size
    i = min(n - 1, max(0, int(round(centroid_px))))
    first = float(profile[max(0, i - 2):i + 3].max())
    if first <= 0:
        return 0.0
    lo, hi = int(math.floor(centroid_px - band_px)), int(math.ceil(centroid_px + band_px)) + 1
    second = max(float(profile[:max(0, lo)].max(initial=0.0)),
                 float(profile[max(0, hi):].max(initial=0.0)))
    return max(0.0, 1.0 - second / first)


def camera_confidence(sums: np.ndarray, centroid_px: float, travel_len_px: int,
                      cfg: RowConfig | None = None, profile: np.ndarray | None = None
                      ) -> tuple[int, float]:
    """(column sum at the centroid, confidence 0..1 = coverage * contrast * distinctness; see
    module doc).  ``profile``: the smoothed occupancy profile (the smoothed sums if None)."""
    cfg = cfg or RowConfig()
    i = min(sums.size - 1, max(0, int(round(centroid_px))))
    peak = int(sums[i])
    if peak <= 0:
        return peak, 0.0
    coverage = min(1.0, peak / (travel_len_px * cfg.full_coverage))
    contrast = max(0.0, 1.0 - median(sums) / peak)
    prof = _box(sums, cfg.smooth_px) if profile is None else profile
    return peak, float(coverage * contrast * distinctness(prof, centroid_px, cfg.line_band_px))


def estimate_camera(mask: np.ndarray, cam: RowCameraConfig, cfg: RowConfig | None = None,
                    counts: np.ndarray | None = None, prior: np.ndarray | None = None,
                    angle: bool = False) -> RowEstimate:
    """Row estimate of one camera from its 0/255 plant mask.

    Occupancy method only: ``counts`` are this mask's :func:`segment_counts` if already
    computed; ``prior`` is added to the occupancy score that locates the row (the fused
    detector passes the other camera's occupancy profile, moved into this camera's frame).
    ``angle``: also the row line's direction (:func:`row_angle_deg`; else ``angle_deg`` NaN).
    """
    cfg = cfg or RowConfig()
    sums = lateral_sums(mask, cfg.travel_axis)
    plant_px = int(sums.sum())
    if plant_px < cfg.min_plant_px:
        return RowEstimate.none(cam.cm_per_px, plant_px, NO_PLANT)
    if counts is None and (cfg.centroid == "occupancy" or cfg.fusion_strength == "occupancy"):
        counts = segment_counts(mask, cfg.segments, cfg.travel_axis)
    occ_prof = None if counts is None else occupancy_profile(counts, cfg.occ_dilate_px)
    if cfg.centroid == "occupancy":
        assert counts is not None
        line = occupancy_line(counts, cfg, prior, occ_prof)
        c = None if line is None else line[0]
    else:
        c = row_centroid(sums, cfg)
    if c is None:
        return RowEstimate.none(cam.cm_per_px, plant_px)
    occ = 0 if occ_prof is None else int(occ_prof[min(sums.size - 1, max(0, int(round(c))))])
    travel_len = mask.shape[1] if cfg.travel_axis == "x" else mask.shape[0]
    profile = None if occ_prof is None else _box(occ_prof, cfg.smooth_px)
    peak, conf = camera_confidence(sums, c, travel_len, cfg, profile)
    if cfg.crop == "corn":
        # the row was located (strength, confidence) by the occupancy estimate; the stem
        # vote only moves the line onto the stems within +-STEM_BAND_PX
        c = stem_line(mask, c, cfg.travel_axis)
    off_px = c - sums.size / 2.0
    ang = math.nan
    if angle and counts is not None:
        ang = row_angle_deg(counts, c, travel_len // counts.shape[1], cfg)
    return RowEstimate(True, offset_cm(c, sums.size, cam), off_px, c, peak, plant_px, conf,
                       cam.cm_per_px, occ, angle_deg=ang)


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
        if cfg.fusion_strength == "occupancy" and left.occupancy != right.occupancy:
            left_wins = left.occupancy > right.occupancy
        else:
            left_wins = left.peak_sum >= right.peak_sum
        if left_wins:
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
    ``plants.color_order``; either may be None (camera missing).  ``correct``: None, or a
    ``(camera 'left'|'right', RowEstimate) -> RowEstimate`` applied to each camera's estimate
    before fusion (the orientation compensation of pivot hitches,
    :meth:`ecu.vision.orientation.RowOrientation.correct`).
    """

    correct: Callable[[str, RowEstimate | None], RowEstimate | None] | None = None
    #: also measure each row line's angle (``RowEstimate.angle_deg``): set by the row-camera
    #: orientation, its only reader (:func:`ecu.parts.row_orientation`)
    row_angle: bool = False

    def __init__(self, plants: PlantConfig | None = None, rows: RowConfig | None = None) -> None:
        self.plants = plants or PlantConfig()
        self.rows = rows or RowConfig()
        # corn: the whole per-camera pipeline runs on the frame downsampled by CORN_SCALE
        # (tall corn is large; the stem vote works at 1/STEM_DS anyway), px settings scaled
        self._scale = CORN_SCALE if self.rows.crop == "corn" else 1
        self._work = _scaled_rows(self.rows, self._scale) if self._scale > 1 else self.rows

    def mask(self, frame: np.ndarray) -> np.ndarray:
        """The BPPD plant mask (``uint8`` 0/255) of one frame."""
        return plant_mask(frame, self.plants)

    def estimate_one(self, frame: np.ndarray | None, cam: RowCameraConfig,
                     name: str = "frame") -> RowEstimate | None:
        """One camera's estimate (None when ``frame`` is None)."""
        if frame is None:
            return None
        if self._scale == 1:
            return estimate_camera(plant_mask(frame, self.plants), cam, self.rows,
                                   angle=self.row_angle)
        mask = self._small_mask(frame, name)
        work_cam = self._work.left if cam is self.rows.left else (
            self._work.right if cam is self.rows.right else _scaled_cam(cam, self._scale))
        return self._full_res(estimate_camera(mask, work_cam, self._work, angle=self.row_angle),
                              mask, frame, cam)

    def _small_mask(self, frame: np.ndarray, name: str = "frame") -> np.ndarray:
        """Plant mask of ``frame`` downsampled by ``self._scale`` (INTER_AREA)."""
        validate_frame(frame, name)
        s = self._scale
        h, w = frame.shape[0] // s, frame.shape[1] // s
        if h < 1 or w < 1:
            raise InputError(f"{name}.shape: expected at least {s} x {s} px with rows.crop = "
                             f"corn, got {tuple(frame.shape)}")
        return plant_mask(cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA), self.plants)

    def _full_res(self, est: RowEstimate, mask: np.ndarray, frame: np.ndarray,
                  cam: RowCameraConfig) -> RowEstimate:
        """A downsampled-frame estimate in full-resolution units, moved onto the stem line.

        Downsampled index ``j`` covers full-res px ``s j .. s j + s - 1`` (centre
        ``s j + (s - 1) / 2``); plant pixel counts scale by ``s^2``, column sums by ``s``;
        confidence and occupancy are scale-free."""
        s = self._scale
        cfg = self.rows
        lat = frame.shape[0] if cfg.travel_axis == "x" else frame.shape[1]
        if not est.valid or est.centroid_px is None:
            return RowEstimate.none(cam.cm_per_px, est.plant_px * s * s, est.reason)
        c = est.centroid_px * s + (s - 1) / 2.0
        votes = _stem_votes(_lateral_first(mask, cfg.travel_axis), c, s)
        if votes is not None:
            c = float(stem_peak(*votes))
        return RowEstimate(True, offset_cm(c, lat, cam), c - lat / 2.0, c, est.peak_sum * s,
                           est.plant_px * s * s, est.confidence, cam.cm_per_px, est.occupancy,
                           angle_deg=est.angle_deg)

    def estimate(self, left_frame: np.ndarray | None, right_frame: np.ndarray | None) -> FusedRow:
        """Fused row offset of a left/right frame pair."""
        cfg = self.rows
        if (cfg.centroid != "occupancy" or not cfg.joint_peak or left_frame is None
                or right_frame is None):
            left = self.estimate_one(left_frame, cfg.left)
            right = self.estimate_one(right_frame, cfg.right)
            return self._fuse(left, right)
        if self._scale > 1:
            ml, mr = self._small_mask(left_frame, "left"), self._small_mask(right_frame, "right")
            cfg = self._work
        else:
            ml, mr = plant_mask(left_frame, self.plants), plant_mask(right_frame, self.plants)
        cl = segment_counts(ml, cfg.segments, cfg.travel_axis)
        cr = segment_counts(mr, cfg.segments, cfg.travel_axis)
        pl, pr = None, None
        if cl.shape[0] == cr.shape[0] and cfg.left.cm_per_px == cfg.right.cm_per_px:
            # the other camera's occupancy, moved into this camera's pixel frame through the
            # mount offsets: one row offset shows at centroid = lat/2 + (off - mount) / cm_per_px,
            # so right index j sees what left index j + shift sees
            shift = int(round((cfg.right.mount_offset_cm - cfg.left.mount_offset_cm)
                              / cfg.left.cm_per_px))
            ol = _box(occupancy_profile(cl, cfg.occ_dilate_px), cfg.smooth_px)
            orr = _box(occupancy_profile(cr, cfg.occ_dilate_px), cfg.smooth_px)
            pl, pr = _shifted(orr, -shift), _shifted(ol, shift)
        left = estimate_camera(ml, cfg.left, cfg, counts=cl, prior=pl, angle=self.row_angle)
        right = estimate_camera(mr, cfg.right, cfg, counts=cr, prior=pr, angle=self.row_angle)
        if self._scale > 1:
            left = self._full_res(left, ml, left_frame, self.rows.left)
            right = self._full_res(right, mr, right_frame, self.rows.right)
        return self._fuse(left, right)

    def _fuse(self, left: RowEstimate | None, right: RowEstimate | None) -> FusedRow:
        """:func:`fuse` of the two estimates after :attr:`correct` (when set)."""
        if self.correct is not None:
            left, right = self.correct("left", left), self.correct("right", right)
        return fuse(left, right, self.rows)


CORN_SCALE = 2   # rows.crop = corn: frames are downsampled 2x before the mask (320x240 -> 160x120)


def _odd_div(v: int, s: int) -> int:
    """An odd px size about ``v / s`` (>= 1), for centred box and dilation kernels."""
    return max(1, int(v) // s) | 1


def _scaled_cam(cam: RowCameraConfig, s: int) -> RowCameraConfig:
    """``cam`` for frames downsampled ``s`` x: cm_per_px and pixel sizes scaled."""
    return dataclasses.replace(cam, cm_per_px=cam.cm_per_px * s, width_px=max(16, cam.width_px // s),
                               height_px=max(16, cam.height_px // s))


def _scaled_rows(cfg: RowConfig, s: int) -> RowConfig:
    """``cfg`` for frames downsampled ``s`` x (px settings / s, areas / s^2), crop 'generic':
    the stem vote is run by :class:`RowDetector` on the result."""
    return dataclasses.replace(
        cfg, crop="generic", agree_px=cfg.agree_px / s,
        min_plant_px=max(1, int(round(cfg.min_plant_px / (s * s)))),
        smooth_px=_odd_div(cfg.smooth_px, s),
        occ_dilate_px=_odd_div(cfg.occ_dilate_px, s), line_band_px=max(1, cfg.line_band_px // s),
        line_min_px=max(1, int(round(cfg.line_min_px / (s * s)))),
        left=_scaled_cam(cfg.left, s), right=_scaled_cam(cfg.right, s))


def _shifted(profile: np.ndarray, shift: int) -> np.ndarray:
    """``out[i] = profile[i + shift]`` (zero outside)."""
    out = np.zeros_like(profile)
    n = profile.size
    if shift >= 0:
        out[:max(0, n - shift)] = profile[shift:]
    else:
        out[-shift:] = profile[:n + shift]
    return out
