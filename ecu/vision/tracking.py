"""Optical ground speed from a downward camera: frame-to-frame ground tracking.

Methods (``make_tracker(method, cfg, calibration)``):

``clorb``
    The thesis pipeline, exactly: grey (0.299 R + 0.587 G + 0.114 B) -> CLAHE (clip 2, 8 x 8)
    -> undistort (remap tables) -> ORB (500 features, FAST-9, edge threshold 31, patch 31,
    8 levels, WTA_K 2) -> Hamming matching to the previous frame (1NN cross-check, or 2NN with
    Lowe's ratio 0.7) -> polar displacement vectors -> 360-bin histogram of the integer angles,
    dominant angle = argmax of the second-order gradient of the cumulative histogram, vectors
    within +-1 deg kept (0/360 wrap) -> speed = median(r) x fps x mm/px, heading = circular mean
    of the kept angles.  Output: 5-point moving median.
``orb``, ``sift``, ``surf``
    The same without CLAHE, with ORB / SIFT / SURF features (SURF needs opencv-contrib's
    ``xfeatures2d``; without it :class:`~ecu.errors.UnsupportedError`).
``phase``
    Phase correlation (Hanning window) of the whole frame, cropped to the predicted overlap.
``default`` (= ``flow``)
    Coarse-to-fine: phase correlation on a 4x downscaled frame (cropped to the overlap
    predicted from the previous motion) gives a global shift that seeds pyramidal Lucas-Kanade
    on a grid of points; a similarity (shift, rotation, scale) is fitted robustly to the flow
    vectors, gated by the inlier count (median + MAD residual test) and by agreement with the
    coarse shift.  Frames that fail the gate are reported invalid, never guessed.  The fitted
    frame-to-frame scale is integrated (high-pass, time constant ``bounce_time_constant_s``) to
    compensate camera bounce.

Image conventions: angles in degrees from image +x towards +y, 0..360; a vehicle driving
forward makes the ground move down the image (90 deg).  ``SpeedSample.speed_mps`` is the
smoothed speed (NaN when the frame is invalid), ``raw_speed_mps`` the unsmoothed one.  Speed
uses the real frame interval from the timestamps when they increase (equal to x fps for a
steady stream), else ``1 / cfg.fps``.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from ecu.errors import InputError, UnsupportedError
from ecu.vision.calibration import CameraCalibration, crop_height_factor
from ecu.vision.ground_config import GroundConfig

log = logging.getLogger(__name__)

METHODS: tuple[str, ...] = ("default", "flow", "phase", "clorb", "orb", "sift", "surf")
MATCHERS: tuple[str, ...] = ("crosscheck", "ratio")
NAN = float("nan")


@dataclass(frozen=True)
class SpeedSample:
    """One tracker output: the motion from the previous frame to this one.

    ``speed_mps`` smoothed (NaN when invalid), ``raw_speed_mps`` unsmoothed (NaN when invalid),
    ``heading_deg`` direction of ground motion in the image (0..360, NaN when invalid),
    ``inliers`` consistent vectors used, ``valid`` an estimate was made, ``fault`` the tracker
    could not process the input at all (bad frame, internal error) as opposed to merely having
    no estimate; ``reverse`` the direction (the default method; the others say forward).
    """

    t_s: float
    speed_mps: float
    raw_speed_mps: float
    heading_deg: float
    inliers: int
    valid: bool
    fault: bool = False
    reverse: bool = False
    """The vehicle travels backwards (ground moves against ``forward_image_deg``)."""


@dataclass
class TrackerStats:
    """Counters since the last reset."""

    frames: int = 0
    valid: int = 0
    no_estimate: int = 0
    """Frames with no speed (NaN): no matches, gate rejected, first frame."""
    faults: int = 0


# ------------------------------------------------------------------ thesis histogram filter

def circular_mean_deg(angles_deg: np.ndarray) -> float:
    """Circular mean of angles (deg) in 0..360; NaN for an empty input."""
    a = np.radians(np.asarray(angles_deg, np.float64))
    if a.size == 0:
        return NAN
    return math.degrees(math.atan2(float(np.sin(a).sum()), float(np.cos(a).sum()))) % 360.0


def dominant_angle(theta_deg: np.ndarray) -> int | None:
    """Dominant direction (integer deg) of displacement angles by the thesis rule.

    360-bin histogram of the integer angles (rounded, mod 360); the dominant angle is the
    argmax of the second-order gradient of the cumulative histogram.  The gradients are taken
    circularly (the cumulative histogram continues past 360 as C + N), so a peak at 0/360 is
    found like any other.  None when there are no angles.
    """
    t = np.asarray(theta_deg, np.float64)
    if t.size == 0:
        return None
    bins = np.rint(t).astype(np.int64) % 360
    h = np.bincount(bins, minlength=360).astype(np.float64)
    # np.gradient(cumsum(h)) with circular extension: g1[i] = (C[i+1] - C[i-1]) / 2
    #   = (h[i] + h[i+1]) / 2 ; g2[i] = (g1[i+1] - g1[i-1]) / 2
    g1 = 0.5 * (h + np.roll(h, -1))
    g2 = 0.5 * (np.roll(g1, -1) - np.roll(g1, 1))
    return int(np.argmax(g2))


def histogram_filter(dx: np.ndarray, dy: np.ndarray, tol_deg: float = 1.0
                     ) -> tuple[np.ndarray, int | None]:
    """Keep displacement vectors within ``tol_deg`` of the dominant angle (0/360 wrap).

    ``dx, dy`` in pixels; returns (boolean mask of kept vectors, dominant angle or None).
    """
    dx = np.asarray(dx, np.float64)
    dy = np.asarray(dy, np.float64)
    theta = np.degrees(np.arctan2(dy, dx)) % 360.0
    dom = dominant_angle(theta)
    if dom is None:
        return np.zeros(0, bool), None
    ib = np.rint(theta).astype(np.int64) % 360
    diff = np.abs((ib - dom + 180) % 360 - 180)
    return diff <= tol_deg, dom


def polar_speed(dx: np.ndarray, dy: np.ndarray) -> tuple[float, float, int]:
    """Thesis estimate from matched vectors: (median r px, heading deg, kept count).

    (NaN, NaN, 0) when there are no vectors.
    """
    mask, dom = histogram_filter(dx, dy)
    if dom is None or not mask.any():
        return NAN, NAN, 0
    r = np.hypot(np.asarray(dx)[mask], np.asarray(dy)[mask])
    heading = circular_mean_deg(np.degrees(np.arctan2(np.asarray(dy)[mask], np.asarray(dx)[mask])))
    return float(np.median(r)), heading, int(mask.sum())


# ------------------------------------------------------------------ base class

class Tracker:
    """Common part: input checks, preprocessing hooks, timing, scaling to m/s, smoothing.

    Subclasses implement ``_measure(grey) -> (shift_px, heading_deg, inliers, scale_corr)``
    where ``shift_px`` is the ground displacement in (undistorted) pixels or NaN.
    """

    name = "base"

    def __init__(self, cfg: GroundConfig, calibration: CameraCalibration | None = None) -> None:
        self.cfg = cfg
        self.calibration = calibration
        self.stats = TrackerStats()
        self.stage_ms: dict[str, float] = {}
        self._crop = crop_height_factor(cfg.crop_height_cm, cfg.subject_depth_cm,
                                        cfg.crop_height_exponent)
        self._mm_per_px = float(cfg.mm_per_px)
        self._window: deque[float] = deque(maxlen=int(self._median_window(cfg)))
        self._prev_t: float | None = None
        self._size: tuple[int, int] | None = None

    @staticmethod
    def _median_window(cfg: GroundConfig) -> int:
        return cfg.median_window

    # --------------------------------------------------------------- public API
    def reset(self) -> None:
        """Forget the previous frame, the smoothing window and the counters."""
        self.stats = TrackerStats()
        self._window.clear()
        self._prev_t = None
        self._size = None
        self._reset_state()

    def update(self, frame: np.ndarray, t_s: float) -> SpeedSample:
        """Track one frame (uint8 BGR (h, w, 3) or grey (h, w)) taken at ``t_s`` seconds."""
        self.stats.frames += 1
        try:
            grey = self._to_grey(frame)
        except InputError as e:
            return self._faulted(t_s, "bad frame", e)
        try:
            dt = self._frame_interval(t_s)
            shift_px, heading, inliers, scale_corr = self._measure(grey)
        except (cv2.error, ValueError, FloatingPointError) as e:  # never crash the ECU
            return self._faulted(t_s, "tracker fault", e)
        self._prev_t = float(t_s)
        if not math.isfinite(shift_px):
            self.stats.no_estimate += 1
            return SpeedSample(float(t_s), NAN, NAN, NAN, int(inliers), False, False)
        raw = shift_px * scale_corr * self._mm_per_px / 1000.0 / dt * self._crop
        self._window.append(raw)
        smooth = float(np.median(np.fromiter(self._window, float)))
        self.stats.valid += 1
        return SpeedSample(float(t_s), smooth, float(raw), float(heading), int(inliers), True, False)

    # --------------------------------------------------------------- helpers
    def _faulted(self, t_s: float, what: str, e: Exception) -> SpeedSample:
        """A frame that cannot be tracked (``what``: bad frame / tracker fault): one warning,
        the previous frame dropped (the next one starts afresh), a fault sample."""
        log.warning("%s: %s at t=%.3f s: %s", self.name, what, t_s, e)
        self._drop_previous()
        return self._fault(t_s)

    def _fault(self, t_s: float) -> SpeedSample:
        self.stats.faults += 1
        return SpeedSample(float(t_s), NAN, NAN, NAN, 0, False, True)

    def _frame_interval(self, t_s: float) -> float:
        if not math.isfinite(t_s):
            raise ValueError(f"t_s: expected a finite time, got {t_s!r}")
        if self._prev_t is not None and t_s > self._prev_t:
            dt = t_s - self._prev_t
            if dt < 5.0 / self.cfg.fps:  # a plausible interval (not after a long gap)
                return dt
        return 1.0 / self.cfg.fps

    def _to_grey(self, frame: np.ndarray) -> np.ndarray:
        if not isinstance(frame, np.ndarray):
            raise InputError(f"frame: expected a numpy array, got {type(frame).__name__}")
        if frame.dtype != np.uint8:
            raise InputError(f"frame.dtype: expected uint8, got {frame.dtype}")
        if frame.ndim == 3 and frame.shape[2] == 3:
            t0 = time.perf_counter()
            grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)  # 0.299 R + 0.587 G + 0.114 B
            self._stage("grey", t0)
        elif frame.ndim == 2:
            grey = frame
        else:
            raise InputError(f"frame.shape: expected (h, w) or (h, w, 3), got {frame.shape}")
        h, w = grey.shape
        if not (32 <= w <= 4096 and 32 <= h <= 4096):
            raise InputError(f"frame size: expected 32..4096 x 32..4096 px, got {w}x{h}")
        if self._size is not None and (w, h) != self._size:
            raise InputError(f"frame size: expected {self._size[0]}x{self._size[1]} px "
                             f"(as before), got {w}x{h}")
        if self._size is None:
            self._size = (w, h)
            self._on_size((w, h))
        return grey

    def _stage(self, name: str, t0: float) -> float:
        t1 = time.perf_counter()
        self.stage_ms[name] = (t1 - t0) * 1000.0
        return t1

    def _on_size(self, size: tuple[int, int]) -> None:
        """First frame seen: build size-dependent tables."""

    def _reset_state(self) -> None:
        """Forget the previous frame."""

    def _drop_previous(self) -> None:
        self._reset_state()
        self._prev_t = None

    def _measure(self, grey: np.ndarray) -> tuple[float, float, int, float]:
        raise NotImplementedError


def _textureless(grey: np.ndarray) -> bool:
    """True for a black, saturated or flat frame (nothing to track)."""
    small = grey[::8, ::8]
    return float(small.std()) < 1.0


# ------------------------------------------------------------------ feature methods

class FeatureTracker(Tracker):
    """Thesis feature pipeline (clorb / orb / sift / surf)."""

    def __init__(self, cfg: GroundConfig, calibration: CameraCalibration | None = None, *,
                 detector: str = "orb", clahe: bool = True, match: str = "crosscheck") -> None:
        super().__init__(cfg, calibration)
        if match not in MATCHERS:
            raise InputError(f"match: expected one of {', '.join(MATCHERS)}, got {match!r}")
        self.name = ("cl" if clahe else "") + detector
        self.match = match
        self._clahe = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)) if clahe else None
        if detector == "orb":
            self._det = cv2.ORB_create(nfeatures=500, scaleFactor=1.2, nlevels=8, edgeThreshold=31,
                                       firstLevel=0, WTA_K=2, scoreType=cv2.ORB_HARRIS_SCORE,
                                       patchSize=31, fastThreshold=20)
            norm = cv2.NORM_HAMMING
        elif detector == "sift":
            self._det = cv2.SIFT_create(nfeatures=500)
            norm = cv2.NORM_L2
        elif detector == "surf":
            xf = getattr(cv2, "xfeatures2d", None)
            if xf is None or not hasattr(xf, "SURF_create"):
                raise UnsupportedError(
                    f"method surf: this OpenCV build ({cv2.__version__}) has no xfeatures2d."
                    "SURF_create (SURF is patented/non-free: it needs opencv-contrib built with "
                    "OPENCV_ENABLE_NONFREE); use clorb, orb, sift or default")
            try:
                self._det = xf.SURF_create(400)
            except cv2.error as e:
                raise UnsupportedError(f"method surf: not available in this OpenCV build: {e}") from None
            norm = cv2.NORM_L2
        else:
            raise InputError(f"detector: expected orb, sift or surf, got {detector!r}")
        self._bf = cv2.BFMatcher(norm, crossCheck=(match == "crosscheck"))
        self._und = None
        self._prev: tuple[np.ndarray, np.ndarray] | None = None

    def _on_size(self, size: tuple[int, int]) -> None:
        self._und = self.calibration.undistorter(size) if self.calibration is not None else None

    def _reset_state(self) -> None:
        self._prev = None

    def _measure(self, grey: np.ndarray) -> tuple[float, float, int, float]:
        t = time.perf_counter()
        if self._clahe is not None:
            grey = self._clahe.apply(grey)
            t = self._stage("clahe", t)
        if self._und is not None:
            grey = self._und(grey)
            t = self._stage("undistort", t)
        kps, des = self._det.detectAndCompute(grey, None)
        t = self._stage("features", t)
        pts = np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
        prev = self._prev
        self._prev = (pts, des) if des is not None and len(kps) > 0 else None  # reused next frame
        if prev is None or self._prev is None:
            self.stage_ms["match"] = 0.0
            self.stage_ms["filter"] = 0.0
            return NAN, NAN, 0, 1.0
        ppts, pdes = prev
        if self.match == "crosscheck":
            matches = self._bf.match(pdes, des)
            qi = np.array([m.queryIdx for m in matches], np.int64)
            ti = np.array([m.trainIdx for m in matches], np.int64)
        else:
            knn = self._bf.knnMatch(pdes, des, k=2)
            good = [m[0] for m in knn if len(m) == 2 and m[0].distance < 0.7 * m[1].distance]
            qi = np.array([m.queryIdx for m in good], np.int64)
            ti = np.array([m.trainIdx for m in good], np.int64)
        t = self._stage("match", t)
        if qi.size == 0:
            self.stage_ms["filter"] = 0.0
            return NAN, NAN, 0, 1.0
        d = pts[ti] - ppts[qi]
        r, heading, kept = polar_speed(d[:, 0], d[:, 1])
        self._stage("filter", t)
        return r, heading, kept, 1.0


# ------------------------------------------------------------------ phase correlation helpers

_HANN: dict[tuple[int, int], np.ndarray] = {}


def _hann(w: int, h: int) -> np.ndarray:
    win = _HANN.get((w, h))
    if win is None:
        win = cv2.createHanningWindow((w, h), cv2.CV_32F)
        _HANN[(w, h)] = win
    return win


_NICE = sorted({2 ** a * 3 ** b * 5 ** c for a in range(13) for b in range(4) for c in range(3)
                if 8 <= 2 ** a * 3 ** b * 5 ** c <= 4096})


def _nice(n: int) -> int:
    """Largest 2^a 3^b 5^c <= n (a fast DFT length), at least 8 when n >= 8."""
    best = min(n, 8)
    for v in _NICE:
        if v > n:
            break
        best = v
    return best


def phase_shift(prev: np.ndarray, cur: np.ndarray, predict: tuple[float, float] | None,
                min_overlap: float = 0.3) -> tuple[float, float, float]:
    """Shift (dx, dy) px of ``cur`` relative to ``prev`` (float32 same size) and the response.

    With ``predict`` the two images are first cropped to the overlap that the predicted shift
    leaves, so that large shifts are measured on common content only.
    """
    h, w = prev.shape
    ox = oy = 0
    if predict is not None:
        ox = int(round(predict[0]))
        oy = int(round(predict[1]))
        if abs(ox) > w * (1 - min_overlap) or abs(oy) > h * (1 - min_overlap):
            ox = oy = 0
    a = prev[max(0, -oy):h - max(0, oy), max(0, -ox):w - max(0, ox)]
    b = cur[max(0, oy):h - max(0, -oy), max(0, ox):w - max(0, -ox)]
    # trim to a fast DFT size (few distinct sizes -> cached windows, fast transforms)
    hh, ww = _nice(a.shape[0]), _nice(a.shape[1])
    y0, x0 = (a.shape[0] - hh) // 2, (a.shape[1] - ww) // 2
    a = a[y0:y0 + hh, x0:x0 + ww]
    b = b[y0:y0 + hh, x0:x0 + ww]
    (sx, sy), resp = cv2.phaseCorrelate(a, b, _hann(ww, hh))
    return sx + ox, sy + oy, float(resp)


class PhaseTracker(Tracker):
    """Phase correlation with a Hanning window on the full frame (baseline)."""

    name = "phase"

    @staticmethod
    def _median_window(cfg: GroundConfig) -> int:
        return cfg.flow_median_window

    def __init__(self, cfg: GroundConfig, calibration: CameraCalibration | None = None,
                 downscale: int = 1) -> None:
        super().__init__(cfg, calibration)
        self._ds = int(downscale)
        self._und = None
        self._reset_state()

    def _on_size(self, size: tuple[int, int]) -> None:
        self._und = self.calibration.undistorter(size) if self.calibration is not None else None

    def _reset_state(self) -> None:
        self._prev: np.ndarray | None = None
        self._pred: tuple[float, float] | None = None

    def _measure(self, grey: np.ndarray) -> tuple[float, float, int, float]:
        t = time.perf_counter()
        if self._und is not None:
            grey = self._und(grey)
            t = self._stage("undistort", t)
        if self._ds > 1:
            grey = cv2.resize(grey, None, fx=1 / self._ds, fy=1 / self._ds,
                              interpolation=cv2.INTER_AREA)
        cur = grey.astype(np.float32)
        prev, self._prev = self._prev, cur
        if prev is None or _textureless(grey):
            self._pred = None
            return NAN, NAN, 0, 1.0
        sx, sy, resp = phase_shift(prev, cur, self._pred)
        self._stage("phase", t)
        if resp < 0.03:
            self._pred = None
            return NAN, NAN, 0, 1.0
        self._pred = (sx, sy)
        return math.hypot(sx, sy) * self._ds, math.degrees(math.atan2(sy, sx)) % 360.0, 1, 1.0


def _median(x: np.ndarray) -> float:
    """np.median of a 1-d array without NaNs, by partition (a few times faster on the tens to
    hundreds of values of a frame's flow)."""
    n = x.size
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    p = np.partition(x, (k - 1, k))
    return 0.5 * (float(p[k - 1]) + float(p[k]))


def similarity_fit(pa: np.ndarray, pb: np.ndarray, use: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares similarity ``pb = t + [[s, -r], [r, s]] pa`` over the points ``use``
    selects (px, float64 (n, 2)): returns (tx, ty, s, r) and every point's residual (px).

    Closed form (the problem separates about the centroids): s = sum(a'.b') / sum|a'|^2,
    r = sum(a' x b') / sum|a'|^2, t = mean(b) - [[s, -r], [r, s]] mean(a); least squares on
    the (2n, 4) system where the points coincide (no spread)."""
    a, b = pa[use], pb[use]
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    da, db = a - ma, b - mb
    den = float(np.einsum("ij,ij->", da, da))
    if den > 1e-9:
        sc = float(np.einsum("ij,ij->", da, db)) / den
        r = float(np.dot(da[:, 0], db[:, 1]) - np.dot(da[:, 1], db[:, 0])) / den
        tx = float(mb[0] - sc * ma[0] + r * ma[1])
        ty = float(mb[1] - r * ma[0] - sc * ma[1])
        params = np.array([tx, ty, sc, r])
    else:
        x, y = a[:, 0], a[:, 1]
        m = np.zeros((2 * x.size, 4))
        m[0::2, 0] = 1.0
        m[1::2, 1] = 1.0
        m[0::2, 2] = x
        m[0::2, 3] = -y
        m[1::2, 2] = y
        m[1::2, 3] = x
        params, *_ = np.linalg.lstsq(m, b.reshape(-1), rcond=None)
    tx, ty, sc, r = params
    res = np.hypot(tx + sc * pa[:, 0] - r * pa[:, 1] - pb[:, 0],
                   ty + r * pa[:, 0] + sc * pa[:, 1] - pb[:, 1])
    return params, res


# ------------------------------------------------------------------ flow: the previous default

class FlowTracker(Tracker):
    """Phase-correlation seed + pyramidal Lucas-Kanade on a grid + gated similarity fit
    (the default before the field conditions; kept as ``flow`` for comparison)."""

    name = "flow"

    @staticmethod
    def _median_window(cfg: GroundConfig) -> int:
        return cfg.flow_median_window

    def __init__(self, cfg: GroundConfig, calibration: CameraCalibration | None = None) -> None:
        super().__init__(cfg, calibration)
        self._ds = int(cfg.flow_coarse_downscale)
        self._win = (int(cfg.flow_window_px), int(cfg.flow_window_px))
        self._levels = int(cfg.flow_pyramid_levels)
        self._min_inliers = int(cfg.flow_min_inliers)
        self._agree_px = float(cfg.flow_agree_px)
        self._max_resid = float(cfg.flow_max_residual_px)
        self._tau = float(cfg.bounce_time_constant_s)
        self._bounce = bool(cfg.bounce_compensation)
        self._crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03)
        self._grid: np.ndarray | None = None
        self._grid_ideal: np.ndarray | None = None
        self._centre = np.zeros(2, np.float32)
        self._last_vec = (0.0, 0.0)
        self._reset_state()

    def _reset_state(self) -> None:
        self._prev_small: np.ndarray | None = None
        self._prev_pyr = None
        self._pred: tuple[float, float] | None = None
        self._misses = 0
        self._log_scale = 0.0

    def _on_size(self, size: tuple[int, int]) -> None:
        w, h = size
        nx, ny = int(self.cfg.flow_grid_cols), int(self.cfg.flow_grid_rows)
        m = self._win[0] // 2 + 4
        xs = np.linspace(m, w - 1 - m, nx, dtype=np.float32)
        ys = np.linspace(m, h - 1 - m, ny, dtype=np.float32)
        gx, gy = np.meshgrid(xs, ys)
        self._grid = np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)
        self._cal = self.calibration.scaled(size) if self.calibration is not None else None
        if self._cal is not None:
            self._grid_ideal = self._cal.undistort_points(self._grid)
            self._centre = np.array([self._cal.cx, self._cal.cy], np.float32)
        else:
            self._grid_ideal = self._grid
            self._centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0], np.float32)

    def _measure(self, grey: np.ndarray) -> tuple[float, float, int, float]:
        t = time.perf_counter()
        ds = self._ds
        small = cv2.resize(grey, (grey.shape[1] // ds, grey.shape[0] // ds),
                           interpolation=cv2.INTER_AREA).astype(np.float32)
        t = self._stage("downscale", t)
        pyr = grey  # OpenCV 5's Python binding takes no prebuilt pyramid; LK builds its own
        prev_small, prev_pyr = self._prev_small, self._prev_pyr
        self._prev_small, self._prev_pyr = small, pyr  # reused as the previous frame next time
        flat = _textureless(grey)
        if prev_small is None or flat:
            self._pred = None
            for k in ("phase", "lk", "fit"):
                self.stage_ms[k] = 0.0
            return NAN, NAN, 0, 1.0
        pred = None
        if self._pred is not None:
            pred = (self._pred[0] / ds, self._pred[1] / ds)
        sx, sy, resp = phase_shift(prev_small, small, pred)
        coarse = np.array([sx * ds, sy * ds], np.float32)
        t = self._stage("phase", t)
        p0 = self._grid
        guess = (p0 + coarse[None, :]).astype(np.float32)
        p1, st, _err = cv2.calcOpticalFlowPyrLK(
            prev_pyr, pyr, p0, guess.copy(), winSize=self._win, maxLevel=self._levels,
            criteria=self._crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, minEigThreshold=1e-3)
        t = self._stage("lk", t)
        ok = st.ravel() == 1
        h, w = grey.shape
        inside = (p1[:, 0] >= 0) & (p1[:, 0] < w) & (p1[:, 1] >= 0) & (p1[:, 1] < h)
        ok &= inside
        result = self._fit(ok, p1, coarse)
        self._stage("fit", t)
        if result is None:
            self._misses += 1
            if self._misses > 2:
                self._pred = None
            return NAN, NAN, int(ok.sum()), 1.0
        shift, heading, n_in, ratio = result
        self._misses = 0
        self._pred = self._last_vec
        corr = 1.0
        if self._bounce:
            # scale_k = scale_{k-1} / ratio ; high-pass towards the calibrated height
            alpha = min(1.0, (1.0 / self.cfg.fps) / self._tau)
            self._log_scale = (1.0 - alpha) * (self._log_scale - math.log(ratio))
            corr = math.exp(self._log_scale)
        return shift, heading, n_in, corr

    def _fit(self, ok: np.ndarray, p1: np.ndarray, coarse: np.ndarray
             ) -> tuple[float, float, int, float] | None:
        """Robust similarity fit; None when the gate rejects the frame."""
        if ok.sum() < self._min_inliers:
            return None
        a = self._grid_ideal[ok]
        b = p1[ok]
        if self._cal is not None:
            b = self._cal.undistort_points(b)
        c = self._centre
        pa = (a - c).astype(np.float64)
        pb = (b - c).astype(np.float64)
        flow = pb - pa
        # initial inliers: flow near its median (median + MAD, per component)
        med = np.median(flow, axis=0)
        dev = np.linalg.norm(flow - med, axis=1)
        mad = np.median(dev)
        inl = dev <= min(15.0, max(3.0, 4.0 * 1.4826 * mad))  # rotation spreads the flow
        params = None
        for _ in range(3):
            if inl.sum() < self._min_inliers:
                return None
            params, res = similarity_fit(pa, pb, inl)
            mad = np.median(res[inl])
            new = res <= min(self._max_resid, max(0.5, 3.0 * 1.4826 * mad))
            if np.array_equal(new, inl):
                break
            inl = new
        assert params is not None
        tx, ty, s, r = params
        n_in = int(inl.sum())
        if n_in < self._min_inliers or n_in < 0.5 * len(pa):
            return None
        ratio = math.hypot(s, r)
        if not (0.8 < ratio < 1.25) or abs(math.degrees(math.atan2(r, s))) > 10.0:
            return None
        # agreement with the coarse global shift (allow for rotation about the centre)
        if math.hypot(tx - coarse[0], ty - coarse[1]) > self._agree_px + 0.05 * math.hypot(tx, ty):
            return None
        self._last_vec = (float(tx), float(ty))
        return math.hypot(tx, ty), math.degrees(math.atan2(ty, tx)) % 360.0, n_in, ratio


# ------------------------------------------------------------------ default: field ground tracker

LINE_WINDOW_S = 2.5
"""Vibration line: the residual spectrum is taken over this long (s); a line is steady over
seconds (engine speed, PTO), and 2.5 s resolves lines 0.4 Hz apart."""
LINE_REFRESH_S = 0.2
"""Vibration and bounce lines: their frequency is re-estimated from the spectrum this often (s),
not every frame.  A line is steady over seconds and the spectrum spans :data:`LINE_WINDOW_S`,
so consecutive frames' spectra share 98 % of their samples: one per 0.2 s (every 5th frame at
25 fps) finds the same peak, and a change of engine speed is followed within 0.2 s."""
LINE_MIN_HZ = 2.0
"""Vibration line: lowest (aliased) frequency modelled (Hz).  Below it lie the vehicle's own
speed changes (stop-and-go at 1-2 m/s^2 over a second or more); a line aliased that low is
left to the motion filter, where it costs little (velocity error 2 pi f x amplitude)."""
LINE_BROADBAND = 0.3
"""Vibration line on: position noise as a fraction of the vibration amplitude -- the broadband
rest (soil contact) that no line takes."""
LINE_DRIFT = 0.2
"""Vibration line on: the line's amplitude and phase may change by this fraction of the
vibration amplitude per frame (engine speed changes, the rest of the spectrum)."""


class _MotionFilter:
    """Kalman filter of the accumulated image position, per axis: constant acceleration plus,
    optionally, the camera's vibration line.

    State per axis: position mm, velocity mm/s, acceleration mm/s^2 and the two quadratures
    (mm) of a vibration oscillator; the measurement is the accumulated frame-to-frame
    displacement = position + oscillator + noise.  Vibration is a camera rotation: it shifts
    the image without travel, bounded and not accumulated.  Its strongest part is a line at a
    steady frequency (engine firing, PTO: 8-30 Hz), which the frame rate aliases to a steady
    frequency below fps / 2; with ``line`` on, that frequency is found per axis as the peak of
    the spectrum of the filter's residual (measured minus filtered position) over
    :data:`LINE_WINDOW_S`, and the oscillator (rotating by 2 pi f dt per frame) takes the line
    out of the position, so that the rest of the filter only averages the broadband remainder
    and can follow stop-and-go faster.  Without a line (``line`` off, the first second, or
    the peak below :data:`LINE_MIN_HZ`) the oscillator is held at zero and the position noise is
    the whole vibration (``sigma_mm``).  ``jerk`` is the white-jerk spectral density
    (mm/s^3)^2 s.
    """

    def __init__(self, sigma_mm: float, jerk: float, vib_mm: float = 0.0, line: bool = False
                 ) -> None:
        self.r_off = float(sigma_mm) ** 2
        self.r_on = max(0.3, LINE_BROADBAND * float(vib_mm)) ** 2
        self.q_line = (LINE_DRIFT * float(vib_mm)) ** 2
        self.q = float(jerk)
        self.line = bool(line) and vib_mm > 0
        self.vib_var = float(vib_mm) ** 2
        self.reset()

    def reset(self, pos: np.ndarray | None = None) -> None:
        self.x = np.zeros((5, 2))
        if pos is not None:
            self.x[0] = pos
        self.p = np.zeros((2, 5, 5))
        self.p[:, 0, 0] = self.r_off
        self.p[:, 1, 1] = 1e6
        self.p[:, 2, 2] = 1e7
        self.started = pos is not None
        self.freq_hz = np.full(2, np.nan)
        self._fq: tuple | None = None  # (dt, frequencies) -> transition, process noise
        self._resid: deque[np.ndarray] = deque()
        self._t: deque[float] = deque()
        self._spectrum_t = -math.inf  # when the line's frequency was last estimated (s)

    def predict(self, dt: float) -> None:
        key = (dt, *(float(v) if math.isfinite(v) else -1.0 for v in self.freq_hz))
        if self._fq is None or self._fq[0] != key:
            self._fq = (key, *self._transition(dt))
        _key, f, q = self._fq
        self.x = np.einsum("aij,ja->ia", f, self.x)
        self.p = f @ self.p @ f.transpose(0, 2, 1) + q

    def _transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Transition matrices and process noise per axis for a step of ``dt`` s."""
        f = np.zeros((2, 5, 5))
        f[:, :3, :3] = [[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]]
        q = np.zeros((2, 5, 5))
        q[:, :3, :3] = self.q * np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6],
                                          [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                                          [dt ** 3 / 6, dt ** 2 / 2, dt]])
        for ax in range(2):
            fr = self.freq_hz[ax]
            if math.isfinite(fr):
                c, s = math.cos(2 * math.pi * fr * dt), math.sin(2 * math.pi * fr * dt)
                f[ax, 3:, 3:] = [[c, -s], [s, c]]
                q[ax, 3, 3] = q[ax, 4, 4] = self.q_line
        return f, q

    def correct(self, pos: np.ndarray, t_s: float | None = None) -> None:
        on = np.isfinite(self.freq_hz)
        r = np.where(on, self.r_on, self.r_off)
        hp = self.p[:, 0, :] + self.p[:, 3, :]  # H P with H = [1, 0, 0, 1, 0]
        s = hp[:, 0] + hp[:, 3] + r
        k = hp / s[:, None]  # (axis, state)
        innov = pos - self.x[0] - self.x[3]
        self.x += (k * innov[:, None]).T
        self.p -= k[:, :, None] * hp[:, None, :]
        if self.line and t_s is not None:
            self._find_line(pos - self.x[0], t_s)

    def _find_line(self, resid: np.ndarray, t_s: float) -> None:
        """Peak of the residual spectrum per axis -> the line's frequency (NaN when too few
        frames or below :data:`LINE_MIN_HZ`)."""
        self._resid.append(resid)
        self._t.append(t_s)
        while self._t[-1] - self._t[0] > LINE_WINDOW_S:
            self._resid.popleft()
            self._t.popleft()
        n = len(self._t)
        span = self._t[-1] - self._t[0]
        if span < 0.4 * LINE_WINDOW_S or n < 16 or t_s - self._spectrum_t < LINE_REFRESH_S - 1e-6:
            return
        self._spectrum_t = t_s
        fps = (n - 1) / span
        r = np.array(self._resid)
        r = (r - r.mean(axis=0)) * np.hanning(n)[:, None]
        power = np.abs(np.fft.rfft(r, 512, axis=0)) ** 2
        freq = np.fft.rfftfreq(512, 1.0 / fps)
        power[freq < LINE_MIN_HZ] = 0.0
        peak = freq[np.argmax(power, axis=0)]
        for ax in range(2):
            fr = float(peak[ax]) if peak[ax] >= LINE_MIN_HZ else math.nan
            if math.isfinite(fr) and not math.isfinite(self.freq_hz[ax]):
                self.x[3:, ax] = 0.0  # a new oscillator: start at zero, amplitude unknown
                self.p[ax, 3:, :] = 0.0
                self.p[ax, :, 3:] = 0.0
                self.p[ax, 3, 3] = self.p[ax, 4, 4] = self.vib_var
            elif not math.isfinite(fr):
                self.x[3:, ax] = 0.0
                self.p[ax, 3:, :] = 0.0
                self.p[ax, :, 3:] = 0.0
            self.freq_hz[ax] = fr

    def hold(self) -> None:
        """Standing still: velocity and acceleration are zero (and known to be)."""
        self.x[1:3] = 0.0
        self.p[:, 1:3, :] = 0.0
        self.p[:, :, 1:3] = 0.0
        self.p[:, 1, 1] = 1.0
        self.p[:, 2, 2] = 10.0


BOUNCE_HZ = (0.8, 6.0)
"""Bounce line: the band (Hz) searched for the implement's bounce, a resonance of tyres,
suspension and the hitch (1-5 Hz): the camera height oscillates about its ride height."""
BOUNCE_DRIFT = 1e-3
"""Bounce filter: per frame, the ride-height offset (and any bias of the frame-to-frame
scale, which integrates) may move by this much in log scale, and so may the line's
amplitude and phase; the integrated scale is measured to this (log scale, per frame)."""


class _BounceFilter:
    """Camera height from the frame-to-frame zoom: the integrated log scale L = ride-height
    offset b (with its drift per frame) + bounce oscillator (c, s) at the line's frequency, a
    Kalman filter.

    Integrating frame-to-frame scale ratios drifts (their small errors add up, and a bias of
    a fraction of a percent per frame at high speed adds up to several percent in a second); the
    bounce itself is an oscillation about the ride height at the implement's resonance.  So the
    offset b and its drift rate (a bias of the ratios) take the drift, and the oscillator at the peak of the
    spectrum of L - b over :data:`LINE_WINDOW_S` in :data:`BOUNCE_HZ` takes the bounce; the
    footprint scale is exp(c).  Until a line is found (the first second) ``fallback`` (the
    high-pass estimate) is used.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.level = 0.0
        self.x = np.zeros(4)
        self.p = np.diag([BOUNCE_DRIFT ** 2, 1e-4, 0.0, 0.0])
        self.freq_hz = math.nan
        self._fq: tuple | None = None  # (dt, frequency) -> transition, process noise
        self._resid: deque[float] = deque()
        self._t: deque[float] = deque()
        self._spectrum_t = -math.inf  # when the line's frequency was last estimated (s)

    def update(self, ratio: float, dt: float, t_s: float, fallback: float = 0.0) -> float | None:
        """Add one frame's scale ratio (previous / current footprint); returns the log
        footprint scale of the current frame relative to the ride height, or None while no
        bounce line is known.  ``fallback`` is the caller's own estimate of it (the high-pass),
        which starts the oscillator when the line is first found."""
        self.level -= math.log(ratio)
        key = (dt, self.freq_hz if math.isfinite(self.freq_hz) else -1.0)
        if self._fq is None or self._fq[0] != key:
            f = np.eye(4)
            f[0, 1] = 1.0  # the offset moves by its drift per frame
            q = np.diag([BOUNCE_DRIFT ** 2, (0.1 * BOUNCE_DRIFT) ** 2, 0.0, 0.0])
            if math.isfinite(self.freq_hz):
                w = 2 * math.pi * self.freq_hz * dt
                f[2:, 2:] = [[math.cos(w), -math.sin(w)], [math.sin(w), math.cos(w)]]
                q[2, 2] = q[3, 3] = BOUNCE_DRIFT ** 2
            else:
                f[2:, 2:] = 0.0
            self._fq = (key, f, q)  # cached: dt and the line change rarely
        _key, f, q = self._fq
        self.x = f @ self.x
        self.p = f @ self.p @ f.T + q
        hp = self.p[0] + self.p[2]  # H P with H = [1, 0, 1, 0]
        k = hp / (hp[0] + hp[2] + BOUNCE_DRIFT ** 2)
        self.x = self.x + k * (self.level - self.x[0] - self.x[2])
        self.p = self.p - np.outer(k, hp)
        self._find_line(self.level - self.x[0], t_s, fallback)
        return float(self.x[2]) if math.isfinite(self.freq_hz) else None

    def _find_line(self, resid: float, t_s: float, fallback: float) -> None:
        self._resid.append(resid)
        self._t.append(t_s)
        while self._t[-1] - self._t[0] > LINE_WINDOW_S:
            self._resid.popleft()
            self._t.popleft()
        n = len(self._t)
        span = self._t[-1] - self._t[0]
        if span < 0.4 * LINE_WINDOW_S or n < 16 or t_s - self._spectrum_t < LINE_REFRESH_S - 1e-6:
            return
        self._spectrum_t = t_s
        r = np.array(self._resid)
        r = (r - r.mean()) * np.hanning(n)
        power = np.abs(np.fft.rfft(r, 512)) ** 2
        freq = np.fft.rfftfreq(512, span / (n - 1))
        power[(freq < BOUNCE_HZ[0]) | (freq > BOUNCE_HZ[1])] = 0.0
        if not math.isfinite(self.freq_hz):  # a new oscillator: from the fallback, phase unknown
            self.x[0] = self.level - fallback
            self.x[2:] = (fallback, 0.0)
            self.p[2:, :] = 0.0
            self.p[:, 2:] = 0.0
            self.p[2, 2] = BOUNCE_DRIFT ** 2
            self.p[3, 3] = 1e-4
        self.freq_hz = float(freq[int(np.argmax(power))])


MATCH_MIN_RESPONSE = 0.15
"""Default method: least phase-correlation response (the share of the two frames' spectral
energy that agrees on one shift, 0-1) for a frame pair to be matched at all.  Two views of the
same ground give 0.2-0.45 on every rendered surface and condition (blur at 4.5 m/s, vibration,
shadow, dirt, low light), two unrelated textures 0.04-0.10 (the peak of uncorrelated spectra);
below it the pair is rejected like a failed gate, so the LK consensus cannot agree on noise."""
RELIEF_MIN_PX = 10.0
"""Relief chaining: the per-point relative heights are measured (and chained) only when the
along-travel shift is at least this (px of the tracked frame): LK's precision, about 0.05 px,
is then under 0.5 % of the shift, well below the relief it measures (+-2-8 %); below it the
ground in view hardly changes from frame to frame and the relief's error is under 0.01 m/s."""
RELIEF_VIEW_SD = 0.5
"""Relief chaining: the mean height of the ground in view varies about the mean ground plane
by about this fraction of the spread (standard deviation) of the heights within the view
(ridges and beds are about as long as the view, 0.5-1.5 m, so the view averages out about half
of their spread; clods average out more).  It is the prior of the chained estimate: how far
the chain may wander before the mean plane pulls it back."""


class GroundTracker(Tracker):
    """The default: robust grid flow, a motion filter over frames, standstill and direction.

    Per frame (grey, reduced to half size -- or decoded reduced, see ``px_scale``):
    phase correlation on a further 2x reduced frame (cropped to the overlap predicted from the
    filtered motion) seeds pyramidal Lucas-Kanade on a grid of points; a similarity (shift,
    rotation, scale) is fitted by iterated trimmed least squares whose inlier band grows with
    the shift (``flow_parallax`` x |shift|), because relief makes the flow non-rigid but
    consistent: points on a clod move a few % faster, in a furrow slower.  Static content
    (shadow edge, lens dirt, implement parts) falls out as outliers.  On the inliers, zoom and
    rotation are measured from the flow across the travel only, which parallax does not touch,
    and the shift along it is the mean of the surface in view (:func:`_cross_travel_fit`),
    brought to the mean ground plane by the mean height in view chained over points tracked
    across frames (:meth:`_relief`);
    the zoom, integrated, gives the camera height (:class:`_BounceFilter`: ride-height offset
    and bounce line) by which the shift is scaled.  The accumulated shift is filtered by :class:`_MotionFilter`
    (vibration averages out; acceleration is tracked), and a standstill detector declares 0.00
    m/s when the image position has stayed within the vibration band over
    ``standstill_window`` frames.  The sign comes from the configured ``forward_image_deg``
    (direction the ground moves in the image when the vehicle drives forward).
    """

    name = "default"

    @staticmethod
    def _median_window(cfg: GroundConfig) -> int:
        return 1

    def __init__(self, cfg: GroundConfig, calibration: CameraCalibration | None = None) -> None:
        super().__init__(cfg, calibration)
        self._win = (int(cfg.ground_window_px), int(cfg.ground_window_px))
        self._crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.005)
        self._min_inliers = int(cfg.ground_min_inliers)
        self._parallax = float(cfg.flow_parallax)
        f_px = cfg.subject_depth_cm * 10.0 / cfg.mm_per_px  # focal length, px (full size)
        self._vib_mm = f_px * math.tan(math.radians(cfg.vibration_deg)) * cfg.mm_per_px
        self._filter = _MotionFilter(max(0.3, 0.6 * self._vib_mm), float(cfg.ground_jerk),
                                     self._vib_mm, bool(cfg.vibration_line))
        self._fwd = math.radians(cfg.forward_image_deg)
        self._cal_at: dict[tuple[int, int], object] = {}
        self._bounce_line = _BounceFilter()
        self._reset_state()

    def _reset_state(self) -> None:
        self._prev_small: np.ndarray | None = None
        self._prev_half: np.ndarray | None = None
        self._pos = np.zeros(2)
        self._hist: deque[np.ndarray] = deque(maxlen=int(self.cfg.standstill_window))
        self._filter.reset()
        self._log_scale = 0.0
        self._bounce_line.reset()
        self._misses = 0
        self._reverse = False
        self._still = False
        self._zeta = 0.0  # mean height of the ground in view over the mean plane / H
        self._zeta_var = 0.0  # its variance
        self._relief_prev: tuple[np.ndarray, np.ndarray] | None = None  # points, their r

    def _grid(self, w: int, h: int, shift: np.ndarray) -> tuple[np.ndarray, np.ndarray, object,
                                                                   np.ndarray]:
        """Grid points of the previous frame inside the overlap that ``shift`` (px) leaves:
        (points, their undistorted offsets from the centre, scaled calibration, centre)."""
        cal = self._cal_at.get((w, h), False)
        if cal is False:
            cal = self.calibration.scaled((w, h)) if self.calibration is not None else None
            self._cal_at[(w, h)] = cal
        nx, ny = int(self.cfg.ground_grid_cols), int(self.cfg.ground_grid_rows)
        m = self._win[0] // 2 + 2
        sx = min(abs(float(shift[0])), 0.6 * w)
        sy = min(abs(float(shift[1])), 0.6 * h)
        x0, x1 = m + (sx if shift[0] < 0 else 0.0), w - 1 - m - (sx if shift[0] > 0 else 0.0)
        y0, y1 = m + (sy if shift[1] < 0 else 0.0), h - 1 - m - (sy if shift[1] > 0 else 0.0)
        gx, gy = np.meshgrid(np.linspace(x0, x1, nx, dtype=np.float32),
                             np.linspace(y0, y1, ny, dtype=np.float32))
        pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
        ideal = cal.undistort_points(pts) if cal is not None else pts
        centre = (np.array([cal.cx, cal.cy]) if cal is not None
                  else np.array([(w - 1) / 2.0, (h - 1) / 2.0]))
        return pts, (ideal - centre).astype(np.float64), cal, centre

    def update(self, frame: np.ndarray, t_s: float, px_scale: int = 1) -> SpeedSample:
        """Track one frame taken at ``t_s`` s.  ``px_scale`` is 2 (or 4) when the frame was
        decoded reduced (e.g. ``cv2.IMREAD_REDUCED_GRAYSCALE_2``): one pixel is then
        ``px_scale x mm_per_px``.  Output ``speed_mps`` >= 0, ``reverse`` from the sign."""
        self.stats.frames += 1
        if px_scale not in (1, 2, 4):
            raise InputError(f"px_scale: expected 1, 2 or 4, got {px_scale!r}")
        try:
            grey = self._to_grey(frame)
        except InputError as e:
            return self._faulted(t_s, "bad frame", e)
        try:
            dt = self._frame_interval(t_s)
            return self._track(grey, float(t_s), dt, px_scale)
        except (cv2.error, ValueError, FloatingPointError, np.linalg.LinAlgError) as e:
            return self._faulted(t_s, "tracker fault", e)

    def _track(self, grey: np.ndarray, t_s: float, dt: float, px_scale: int) -> SpeedSample:
        t = time.perf_counter()
        red = 2 // px_scale if px_scale < 2 else 1
        half = grey if red == 1 else cv2.resize(grey, (grey.shape[1] // 2, grey.shape[0] // 2),
                                                interpolation=cv2.INTER_AREA)
        mm = self._mm_per_px * px_scale * red  # mm per pixel of ``half``
        small = cv2.resize(half, (half.shape[1] // 2, half.shape[0] // 2),
                           interpolation=cv2.INTER_AREA).astype(np.float32)
        t = self._stage("downscale", t)
        prev_small, prev_half = self._prev_small, self._prev_half
        self._prev_small, self._prev_half = small, half
        self._prev_t = t_s
        if prev_small is None or _textureless(half):
            self._misses = 0
            self._filter.reset()
            self._hist.clear()
            self.stats.no_estimate += 1
            return SpeedSample(t_s, NAN, NAN, NAN, 0, False, False)
        f = self._filter
        if f.started:
            f.predict(dt)
            pred = f.x[1] * dt / mm  # px of ``half`` this frame
        else:
            pred = np.zeros(2)
        sx, sy, resp = phase_shift(prev_small, small, (pred[0] / 2.0, pred[1] / 2.0))
        coarse = np.array([2.0 * sx, 2.0 * sy])
        t = self._stage("phase", t)
        # no common ground (a swapped or corrupted frame): LK started at the coarse guess would
        # settle near it on unrelated texture and agree with itself; the phase peak says so
        shift = self._fine(prev_half, half, coarse) if resp >= MATCH_MIN_RESPONSE else None
        t = self._stage("lk", t)
        if shift is None:
            self._misses += 1
            self._relief_prev = None
            if not f.started or self._misses > int(self.cfg.ground_coast_frames):
                f.reset()
                self._hist.clear()
                self.stats.no_estimate += 1
                return SpeedSample(t_s, NAN, NAN, NAN, 0, False, False)
            self._pos = f.x[0] + f.x[3]  # coast on the prediction (vibration line included)
            n_in = 0
        else:
            d_px, ratio, n_in, relief = shift
            d_px = self._relief(d_px, relief, mm)
            self._misses = 0
            corr = 1.0
            if self.cfg.bounce_compensation:
                alpha = min(1.0, dt / self.cfg.ground_bounce_time_constant_s)
                self._log_scale = (1.0 - alpha) * (self._log_scale - math.log(ratio))
                line = self._bounce_line.update(ratio, dt, t_s, self._log_scale)
                corr = math.exp(self._log_scale if line is None else line)
            step = d_px * mm * corr * self._crop  # ground travel this frame (mm)
            self._pos = self._pos + step
            if not f.started:
                f.reset(self._pos - d_px * mm)
                f.x[1] = d_px * mm / dt
                f.predict(dt)
            f.correct(self._pos, t_s)
        self._hist.append(self._pos.copy())
        v = f.x[1] - 0.5 * dt * f.x[2]  # mean velocity over the last frame interval (mm/s)
        speed = float(math.hypot(v[0], v[1])) / 1000.0
        span = np.ptp(np.array(self._hist), axis=0).max() if len(self._hist) else 0.0
        band = 2.0 * self._vib_mm + 1.5 * mm
        self._still = (len(self._hist) >= 2 and span <= band
                       and speed < float(self.cfg.standstill_mps))
        if self._still:
            if self.cfg.standstill_hold:
                f.hold()
            speed = 0.0
            heading = NAN
        else:
            heading = math.degrees(math.atan2(v[1], v[0])) % 360.0
            if speed > float(self.cfg.standstill_mps):
                self._reverse = math.cos(math.radians(heading) - self._fwd) < 0.0
        self._stage("filter", t)
        self.stats.valid += 1
        raw = math.hypot(*step) / 1000.0 / dt if shift is not None else NAN
        return SpeedSample(t_s, speed, raw, heading, int(n_in), True, False, self._reverse)

    def _relief(self, d_px: np.ndarray, relief: tuple, mm: float) -> np.ndarray:
        """The along-travel shift over the mean ground plane: ``d_px`` divided, along the
        travel, by 1 + zeta, zeta = (mean height of the ground in view) / H.

        Relief parallax makes the measured along-travel shift that of the mean of the surface
        in view (:func:`_cross_travel_fit`), which changes as the view moves on (a ridge
        crossed at an angle, clods coming into view): tp = T (1 + zeta).  Each point's
        along-travel flow relative to the mean, r_i = flow_i / tp - 1 = (z_i - zbar) / H, is its
        height in the view.  :meth:`_fine` tracks the previous pair's points again where they
        landed (the same ground, so the same height): zeta_k - zeta_{k-1} = mean(r_{k-1} - r_k)
        over them, with the variance of that mean (``var_d``).  zeta is chained so from frame
        to frame, a scalar Kalman filter whose prior is the mean plane: zeta ~ 0 with variance
        (:data:`RELIEF_VIEW_SD` x spread of r in view)^2 (``var_v`` the spread^2), so the chain's
        noise cannot accumulate.  Without chaining (first frame, slow, a rejected frame) zeta
        restarts at 0; below :data:`RELIEF_MIN_PX` it is held (the view hardly moved on)."""
        e, tp, delta, var_d, var_v = relief
        if abs(tp) >= RELIEF_MIN_PX:
            var_v *= RELIEF_VIEW_SD ** 2
            if delta is None:
                self._zeta, self._zeta_var = 0.0, var_v
            else:
                pred, pv = self._zeta + delta, self._zeta_var + var_d
                g = var_v / (var_v + pv)
                self._zeta, self._zeta_var = g * pred, g * pv
        return d_px - e * (tp * self._zeta / (1.0 + self._zeta))

    def _fine(self, prev: np.ndarray, cur: np.ndarray, coarse: np.ndarray
              ) -> tuple[np.ndarray, float, int, tuple] | None:
        """LK on the grid from the coarse shift + trimmed similarity fit -> (shift px, scale
        ratio, inliers, relief) in ``cur`` pixels, or None when the gate rejects the frame;
        ``relief`` = (travel direction, along-travel shift px, change of the relative mean
        height in view or None, its variance, variance of the relative heights in view) for
        :meth:`_relief`; the inliers' landed points and relative heights are kept for the next
        frame, which tracks them again."""
        h, w = cur.shape
        p0, pa, cal, centre = self._grid(w, h, coarse)
        track = self._relief_prev
        self._relief_prev = None
        n_track = 0
        if track is not None:
            # the previous pair's points where they landed, inside this pair's overlap: the
            # same ground tracked again (for the relief chaining); grid points on it are dropped
            q1, qr = track
            lo, hi = p0.min(axis=0), p0.max(axis=0)
            inside = np.all((q1 >= lo) & (q1 <= hi), axis=1)
            if inside.sum() >= 3:
                q1, qr = q1[inside], qr[inside]
                nx, ny = int(self.cfg.ground_grid_cols), int(self.cfg.ground_grid_rows)
                spacing = float(max((hi[0] - lo[0]) / max(1, nx - 1),
                                    (hi[1] - lo[1]) / max(1, ny - 1)))
                d2 = ((p0[:, None, :] - q1[None, :, :]) ** 2).sum(axis=2).min(axis=1)
                keep = d2 > (0.5 * spacing) ** 2
                qi = cal.undistort_points(q1) if cal is not None else q1
                p0 = np.concatenate([p0[keep], q1]).astype(np.float32)
                pa = np.concatenate([pa[keep], (qi - centre).astype(np.float64)])
                n_track = len(q1)
        guess = (p0 + coarse[None, :].astype(np.float32)).astype(np.float32)
        p1, st, _err = cv2.calcOpticalFlowPyrLK(
            prev, cur, p0, guess, winSize=self._win, maxLevel=int(self.cfg.ground_pyramid_levels),
            criteria=self._crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW, minEigThreshold=1e-4)
        ok = (st.ravel() == 1) & (p1[:, 0] >= 0) & (p1[:, 0] < w) & (p1[:, 1] >= 0) & (p1[:, 1] < h)
        if ok.sum() < self._min_inliers:
            return None
        b = p1[ok]
        if cal is not None:
            b = cal.undistort_points(b)
        pb = b.astype(np.float64) - centre
        pa = pa[ok]
        flow = pb - pa
        med = np.array([_median(flow[:, 0]), _median(flow[:, 1])])
        mag = float(np.hypot(*med))
        band = max(1.0, self._parallax * mag)
        dev = np.hypot(*(flow - med).T)
        inl = dev <= band + 2.0
        for _ in range(3):
            if inl.sum() < self._min_inliers:
                return None
            _params, res = similarity_fit(pa, pb, inl)
            mad = _median(res[inl])
            new = res <= max(band, 3.0 * 1.4826 * mad, 0.75)
            if np.array_equal(new, inl):
                break
            inl = new
        n_in = int(inl.sum())
        if n_in < self._min_inliers or n_in < 0.3 * len(ok):
            return None
        a, b = pa[inl], pb[inl]
        t, ratio, rot = _cross_travel_fit(a, b, med)
        if not (0.85 < ratio < 1.18) or abs(math.degrees(rot)) > 10.0:
            return None
        e = med / mag if mag > 1e-6 else np.array([0.0, 1.0])
        tp = float(t @ e)
        delta = None
        var_d = var_v = 0.0
        if abs(tp) >= RELIEF_MIN_PX:
            q = np.array([-e[1], e[0]])
            sc, sr = ratio * math.cos(rot), ratio * math.sin(rot)
            along = b @ e - sc * (a @ e) + sr * (a @ q)  # each point's along-travel shift
            r = along / tp - 1.0
            idx = np.flatnonzero(ok)[inl]  # index into p0 of each inlier
            tracked = idx >= len(p0) - n_track
            if n_track and tracked.sum() >= 3:
                dd = qr[idx[tracked] - (len(p0) - n_track)] - r[tracked]
                delta = float(np.mean(dd))
                var_d = float(np.var(dd)) / len(dd)
            var_v = float(np.var(r))
            self._relief_prev = (p1[idx].astype(np.float32), r)
        return t, ratio, n_in, (e, tp, delta, var_d, var_v)


def _cross_travel_fit(a: np.ndarray, b: np.ndarray, travel: np.ndarray
                      ) -> tuple[np.ndarray, float, float]:
    """Similarity ``b = t + s R(rot) a`` of matched points (px, (n, 2), relative to the optical
    centre) split by the direction of travel ``travel`` (px, the median flow): returns
    (t px, s, rot rad).

    Relief parallax moves a point only along the travel (its flow is T f / (H - z): the same
    direction, a length that depends on its height z), so the flow component *across* the travel
    carries only the zoom (bounce: a change of camera height), the rotation (yaw) and the
    cross-travel shift.  Those three are fitted there, free of parallax; the along-travel shift
    is then the mean along-travel flow with zoom and rotation taken out -- the motion of the mean
    surface in view.  Fitting the zoom on both components instead lets relief (a slope, a ridge
    crossed at an angle) pass for zoom, and an error in the zoom integrates into the bounce
    correction.  The cross fit is Tukey-biweighted (c = 4.685 robust sigma, the usual 95 %
    efficiency constant; sigma from the MAD, at least 0.05 px, LK's precision) so that points the
    trim left on static content (a lens blotch the flow half follows) do not tilt it.
    """
    n = math.hypot(float(travel[0]), float(travel[1]))
    e = (np.array([float(travel[0]), float(travel[1])]) / n if n > 1e-6 else np.array([0.0, 1.0]))
    q = np.array([-e[1], e[0]])
    ap, aq, bp, bq = a @ e, a @ q, b @ e, b @ q
    m = np.stack([np.ones_like(ap), ap, aq], axis=1)  # bq = tq + s sin(rot) ap + s cos(rot) aq
    w = np.ones(len(ap))
    for _ in range(4):
        mw = m * w[:, None]  # weighted normal equations (3 x 3)
        try:
            tq, sr, sc = np.linalg.solve(mw.T @ m, mw.T @ bq)
        except np.linalg.LinAlgError:
            sw = np.sqrt(w)
            (tq, sr, sc), *_ = np.linalg.lstsq(m * sw[:, None], bq * sw, rcond=None)
        res = bq - (tq + sr * ap + sc * aq)
        c = 4.685 * max(1.4826 * _median(np.abs(res)), 0.05)
        w = np.clip(1.0 - (res / c) ** 2, 0.0, None) ** 2
    tp = float(np.mean(bp - sc * ap + sr * aq))  # bp = tp + s cos(rot) ap - s sin(rot) aq
    return tp * e + tq * q, math.hypot(sc, sr), math.atan2(sr, sc)


# ------------------------------------------------------------------ factory

def make_tracker(method: str, cfg: GroundConfig | None = None,
                 calibration: CameraCalibration | None = None, match: str | None = None
                 ) -> Tracker:
    """Build a tracker by name (see :data:`METHODS`); ``match`` overrides ``cfg.match``."""
    cfg = cfg or GroundConfig()
    m = match or cfg.match
    if m not in MATCHERS:
        raise InputError(f"match: expected one of {', '.join(MATCHERS)}, got {m!r}")
    if method == "default":
        return GroundTracker(cfg, calibration)
    if method == "flow":
        return FlowTracker(cfg, calibration)
    if method == "phase":
        return PhaseTracker(cfg, calibration)
    if method == "clorb":
        return FeatureTracker(cfg, calibration, detector="orb", clahe=True, match=m)
    if method in ("orb", "sift", "surf"):
        return FeatureTracker(cfg, calibration, detector=method, clahe=False, match=m)
    raise InputError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
