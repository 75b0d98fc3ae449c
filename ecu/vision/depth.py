"""Depth of the viewed surface from apparent size (thesis appendix D).

A surface nearer the camera looks bigger.  With D the camera height over bare ground and
d = D - h the distance to a crop canopy of height h, the apparent scale f (dot spacing, or
optical speed, relative to bare ground) follows ``d / D = f ** P`` (thesis: P = -1.0918,
R^2 = 0.9999; a pinhole would give P = -1).  So an optical speed reads ``v_cv = v * f`` and,
with a true speed v from GNSS or the wheels, ``h = D * (1 - (v_cv / v) ** P)`` (eq. D.1).

:func:`fit_depth_exponent` fits P (D fixed, or D and P) by Levenberg-Marquardt
(``scipy.optimize.least_squares(method="lm")``) to laser-dot spacings measured at known depths;
:func:`measure_dot_spacing` measures the spacing of the two laser dots in one image.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ecu.errors import CalibrationError, InputError, check_range

THESIS_P = -1.0918
"""The thesis fit of Table D.1."""

TABLE_D1: tuple[tuple[float, float], ...] = (
    (100, 80.0), (95, 84.0), (90, 88.6), (85, 93.4), (80, 98.1), (75, 103.4), (70, 111.5),
    (65, 119.1), (60, 127.0), (55, 137.0), (50, 150.1), (45, 166.3), (40, 185.0), (35, 209.6),
    (30, 241.0), (25, 286.4), (20, 352.6), (15, 451.9))
"""Thesis Table D.1: depth (cm) -> mean spacing (px) of two laser dots 80 mm apart."""


def scale_factor(height_cm: float, depth_cm: float, exponent: float = THESIS_P) -> float:
    """Apparent scale f of a canopy ``height_cm`` under a camera ``depth_cm`` over bare ground:
    ``f = ((D - h) / D) ** (1 / P)`` (>= 1 for P < 0; 1.0 at h = 0)."""
    check_range("depth_cm", depth_cm, 1.0, 1000.0, "cm")
    if not 0.0 <= height_cm < depth_cm:
        raise InputError(f"height_cm: expected 0..{depth_cm:g} cm (below the camera), "
                         f"got {height_cm!r}")
    if not exponent < 0:
        raise InputError(f"exponent: expected P < 0, got {exponent!r}")
    return ((depth_cm - height_cm) / depth_cm) ** (1.0 / exponent)


def height_from_speeds(v_cv_mps: float, v_true_mps: float, depth_cm: float,
                       exponent: float = THESIS_P) -> float:
    """Thesis eq. D.1: canopy height ``h = D (1 - (v_cv / v) ** P)`` (cm), from the optical
    speed (uncorrected, over the canopy) and the true speed (GNSS / wheels), both > 0."""
    if not (v_cv_mps > 0 and v_true_mps > 0):
        raise InputError(f"speeds: expected > 0 m/s, got v_cv {v_cv_mps!r}, v {v_true_mps!r}")
    return depth_cm * (1.0 - (v_cv_mps / v_true_mps) ** exponent)


@dataclass(frozen=True)
class DepthFit:
    """Result of :func:`fit_depth_exponent`: exponent P, depth D (cm) where f = 1, reference
    spacing (px, at the deepest row), R^2 of the fitted spacing and its RMS residual (px)."""

    exponent: float
    depth_cm: float
    reference_px: float
    r2: float
    rms_px: float
    fitted_depth: bool
    points: int


def fit_depth_exponent(depth_cm, spacing_px, fit_depth: bool = False) -> DepthFit:
    """Fit ``d / D = f ** P`` with ``f = s / s_ref`` (s_ref = spacing at the deepest depth, the
    bare ground) by Levenberg-Marquardt on the measured quantity, the spacing:
    ``s = s_ref (d / D) ** (1 / P)``.  ``fit_depth`` False: D is the deepest depth (fixed), P
    is fitted; True: D and P are fitted.  Needs >= 3 points (>= 4 with D) at >= 3 depths."""
    from scipy.optimize import least_squares

    d = np.asarray(depth_cm, np.float64).ravel()
    s = np.asarray(spacing_px, np.float64).ravel()
    if d.size != s.size:
        raise InputError(f"depth/spacing: expected as many depths as spacings, got {d.size} "
                         f"and {s.size}")
    need = 4 if fit_depth else 3
    if d.size < need or np.unique(d).size < 3:
        raise CalibrationError(f"depth points: expected >= {need} at >= 3 depths, got {d.size}")
    for name, a in (("depth_cm", d), ("spacing_px", s)):
        bad = ~np.isfinite(a) | (a <= 0)
        if bad.any():
            raise InputError(f"{name}: expected > 0, got {a[bad][0]!r}")
    i_ref = int(np.argmax(d))
    d_ref = float(d[i_ref])
    s_ref = float(np.mean(s[d == d_ref]))

    def resid(p: np.ndarray) -> np.ndarray:
        big_d = p[1] if fit_depth else d_ref
        return s_ref * (d / big_d) ** (1.0 / p[0]) - s

    x0 = np.array([-1.0, d_ref]) if fit_depth else np.array([-1.0])
    sol = least_squares(resid, x0, method="lm")
    if not sol.success or not np.all(np.isfinite(sol.x)):
        raise CalibrationError(f"depth fit: did not converge ({sol.message})")
    r = sol.fun
    ss_tot = float(np.sum((s - s.mean()) ** 2))
    r2 = 1.0 - float(np.sum(r * r)) / ss_tot if ss_tot > 0 else math.nan
    return DepthFit(float(sol.x[0]), float(sol.x[1]) if fit_depth else d_ref, s_ref, r2,
                    float(np.sqrt(np.mean(r * r))), fit_depth, int(d.size))


# ----------------------------------------------------------------------------- laser dots

RED_LOW_HUE = (0, 10)
RED_HIGH_HUE = (170, 180)


def measure_dot_spacing(image_bgr: np.ndarray, calibration=None, axis_band_px: float = 50.0,
                        line_tol_px: float = 2.0, min_area_px: int = 4) -> float:
    """Spacing (px) of the two red laser dots in one uint8 BGR image.

    Red band-pass in HSV (hue 0-10 or 170-180, saturation and value >= 100), undistort (when
    a :class:`~ecu.vision.calibration.CameraCalibration` is given), opening with an elliptical
    3 x 3 element, contours -> centroids; candidates within ``axis_band_px`` of the image's
    horizontal axis; the two dots are the largest pair whose centroids lie within
    ``line_tol_px`` of their common centre line (the dots are projected side by side).
    Raises CalibrationError naming what is missing.
    """
    if not isinstance(image_bgr, np.ndarray) or image_bgr.dtype != np.uint8 or \
            image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
        raise InputError("image: expected uint8 BGR (h, w, 3)")
    img = image_bgr
    if calibration is not None:
        img = calibration.undistorter((img.shape[1], img.shape[0]))(img)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    lo = cv2.inRange(hsv, (RED_LOW_HUE[0], 100, 100), (RED_LOW_HUE[1], 255, 255))
    hi = cv2.inRange(hsv, (RED_HIGH_HUE[0], 100, 100), (RED_HIGH_HUE[1], 255, 255))
    mask = cv2.morphologyEx(cv2.bitwise_or(lo, hi), cv2.MORPH_OPEN,
                            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cy_img = (img.shape[0] - 1) / 2.0
    cand = []
    for c in contours:
        m = cv2.moments(c)
        if m["m00"] < min_area_px:
            continue
        x, y = m["m10"] / m["m00"], m["m01"] / m["m00"]
        if abs(y - cy_img) <= axis_band_px:
            cand.append((m["m00"], x, y))
    cand.sort(reverse=True)
    for i in range(len(cand)):
        for j in range(i + 1, len(cand)):
            (_, x1, y1), (_, x2, y2) = cand[i], cand[j]
            if abs(y1 - y2) <= 2.0 * line_tol_px:
                return float(math.hypot(x2 - x1, y2 - y1))
    raise CalibrationError(f"laser dots: expected two red dots within {axis_band_px:g} px of "
                           f"the horizontal axis on one line (+-{line_tol_px:g} px), found "
                           f"{len(cand)} candidate(s)")


def read_dots_csv(path: str | Path, calibration=None) -> tuple[np.ndarray, np.ndarray]:
    """Depths (cm) and spacings (px) from a CSV with a header: ``depth_cm`` and either
    ``spacing_px`` or ``image`` (a path, relative to the CSV; the spacing is then measured
    by :func:`measure_dot_spacing`).  Several rows per depth are averaged."""
    from ecu.configlib import read_text_file

    p = Path(path)
    text = read_text_file(p, "a CSV of depth_cm and spacing_px or image", CalibrationError)
    try:
        rows = list(csv.DictReader(io.StringIO(text)))
    except csv.Error as e:
        raise CalibrationError(f"{p}: not a CSV: {e}") from None
    if not rows or "depth_cm" not in rows[0] or not ({"spacing_px", "image"} & set(rows[0])):
        raise CalibrationError(f"{p}: expected a header with depth_cm and spacing_px or image")
    by_depth: dict[float, list[float]] = {}
    for k, row in enumerate(rows, start=2):
        try:
            d = float(row["depth_cm"])
        except (TypeError, ValueError):
            raise CalibrationError(f"{p}:{k}: depth_cm: expected a number, got "
                                   f"{row.get('depth_cm')!r}") from None
        if row.get("spacing_px") not in (None, ""):
            try:
                s = float(row["spacing_px"])
            except ValueError:
                raise CalibrationError(f"{p}:{k}: spacing_px: expected a number, got "
                                       f"{row['spacing_px']!r}") from None
        else:
            img_path = p.parent / row["image"]
            img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
            if img is None:
                raise CalibrationError(f"{p}:{k}: {img_path}: cannot read image")
            try:
                s = measure_dot_spacing(img, calibration)
            except CalibrationError as e:
                raise CalibrationError(f"{p}:{k}: {img_path}: {e}") from None
        by_depth.setdefault(d, []).append(s)
    depths = np.array(sorted(by_depth, reverse=True))
    return depths, np.array([float(np.mean(by_depth[d])) for d in depths])
