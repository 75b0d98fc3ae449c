"""Camera model and checkerboard calibration of the downward ground camera.

Pinhole matrix plus Brown-Conrady distortion (k1, k2, k3 radial; p1, p2 tangential), fitted
with OpenCV from images of a checkerboard (default 9 x 7 squares = 8 x 6 inner corners, 30 mm
squares) lying on the ground plane, so that the board also gives millimetres per pixel at the
ground.  Saved and loaded as TOML.  Undistortion uses remap tables computed once per image size
(:class:`Undistorter`); nothing is recomputed per frame.

Also the crop-canopy depth compensation of the thesis: speed is scaled by
``(D - h**P) / D`` (:func:`crop_height_factor`).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from ecu.configlib import read_toml_file, to_toml
from ecu.errors import CalibrationError, InputError, check_range
from ecu.progress import SILENT, Progress

log = logging.getLogger(__name__)


def crop_height_factor(crop_height_cm: float, subject_depth_cm: float = 100.0,
                       exponent: float = 1.0918) -> float:
    """Speed scale for a crop canopy of height ``h``: ``(D - h**P) / D`` (dimensionless).

    ``subject_depth_cm`` D is the camera-to-ground distance, ``crop_height_cm`` h the canopy
    height (0 = bare ground -> 1.0), ``exponent`` P (thesis: 1.0918).
    """
    check_range("subject_depth_cm", subject_depth_cm, 1.0, 1000.0, "cm")
    check_range("crop_height_cm", crop_height_cm, 0.0, 300.0, "cm")
    check_range("crop_height_exponent", exponent, 0.1, 3.0)
    hp = crop_height_cm ** exponent
    if hp >= subject_depth_cm:
        raise InputError(f"crop_height_cm: expected h**{exponent:g} < subject depth "
                         f"{subject_depth_cm:g} cm, got h = {crop_height_cm:g} cm")
    return (subject_depth_cm - hp) / subject_depth_cm


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics (pixels) and distortion of one camera at one image size."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    rms_px: float = 0.0
    """RMS reprojection error of the fit (px)."""
    mm_per_px: float = 0.0
    """Ground sampling at the board (ground) plane after undistortion (mm/px), 0 = unknown."""
    images: int = 0
    per_image_rms_px: tuple[float, ...] = field(default=())

    def camera_matrix(self) -> np.ndarray:
        """3 x 3 pinhole matrix K (float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def dist_coeffs(self) -> np.ndarray:
        """OpenCV order (k1, k2, p1, p2, k3)."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3], np.float64)

    # --------------------------------------------------------------- persistence
    def to_dict(self) -> dict:
        d = asdict(self)
        d["per_image_rms_px"] = list(self.per_image_rms_px)
        return {"camera": d}

    def save(self, path: str | Path) -> None:
        """Write as TOML (table ``[camera]``)."""
        from ecu.outputs import atomic_output

        try:
            with atomic_output(path, encoding="utf-8") as fh:
                fh.write(to_toml(self.to_dict()))
        except OSError as e:
            raise CalibrationError(f"{path}: cannot write: {e.strerror or e}") from None

    @classmethod
    def load(cls, path: str | Path) -> "CameraCalibration":
        """Read a TOML file written by :meth:`save`; problems raise CalibrationError."""
        p = Path(path)
        data = read_toml_file(p, "a calibration TOML from `ecu calibrate`", CalibrationError)
        cam = data.get("camera")
        if not isinstance(cam, dict):
            raise CalibrationError(f"{p}: missing [camera] table")
        allowed = set(cls.__dataclass_fields__)
        unknown = set(cam) - allowed
        if unknown:
            raise CalibrationError(f"{p}: camera.{sorted(unknown)[0]}: unknown key")
        for key in ("width", "height", "fx", "fy", "cx", "cy"):
            if key not in cam:
                raise CalibrationError(f"{p}: camera.{key}: missing")
        try:
            cam = dict(cam)
            cam["per_image_rms_px"] = tuple(float(v) for v in cam.get("per_image_rms_px", ()))
            cal = cls(**cam)
        except (TypeError, ValueError) as e:
            raise CalibrationError(f"{p}: bad camera table: {e}") from None
        if not (cal.width > 0 and cal.height > 0 and cal.fx > 0 and cal.fy > 0):
            raise CalibrationError(f"{p}: camera.width/height/fx/fy: expected > 0, got "
                                   f"{cal.width}, {cal.height}, {cal.fx}, {cal.fy}")
        return cal

    # --------------------------------------------------------------- geometry
    def scaled(self, size: tuple[int, int]) -> "CameraCalibration":
        """The same lens at another image size (intrinsics scaled, distortion unchanged)."""
        w, h = size
        if (w, h) == (self.width, self.height):
            return self
        sx, sy = w / self.width, h / self.height
        mm = self.mm_per_px / sx if self.mm_per_px else 0.0
        return CameraCalibration(w, h, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                                 (self.cy + 0.5) * sy - 0.5, self.k1, self.k2, self.p1, self.p2,
                                 self.k3, self.rms_px, mm, self.images, self.per_image_rms_px)

    def ideal_maps(self, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """For every pixel of a *distorted* image, its ideal (undistorted) pixel position.

        Returns two float32 (h, w) arrays (x, y) in pixels of the same camera matrix; the
        renderer uses them to produce distorted frames.
        """
        cal = self.scaled(size)
        w, h = size
        u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        k = cal.camera_matrix()
        und = cv2.undistortPoints(pts, k, cal.dist_coeffs(), None, None, k,
                                      (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6))
        und = und.reshape(h, w, 2)
        return np.ascontiguousarray(und[:, :, 0]), np.ascontiguousarray(und[:, :, 1])

    def undistorter(self, size: tuple[int, int] | None = None) -> "Undistorter":
        """Remap tables for frames of ``size`` (default: the calibrated size)."""
        return Undistorter(self.scaled(size or (self.width, self.height)))

    def undistort_points(self, pts: np.ndarray) -> np.ndarray:
        """Ideal pixel positions (N, 2) float32 of distorted pixel positions (N, 2)."""
        k = self.camera_matrix()
        p = np.asarray(pts, np.float32).reshape(-1, 1, 2)
        return cv2.undistortPoints(p, k, self.dist_coeffs(), None, k).reshape(-1, 2)


class Undistorter:
    """Undistorts frames by remapping through tables computed once (cv2.initUndistortRectifyMap)."""

    def __init__(self, cal: CameraCalibration) -> None:
        self.cal = cal
        k = cal.camera_matrix()
        self.size = (cal.width, cal.height)
        self._m1, self._m2 = cv2.initUndistortRectifyMap(k, cal.dist_coeffs(), None, k, self.size,
                                                         cv2.CV_16SC2)

    def __call__(self, img: np.ndarray) -> np.ndarray:
        """Undistort ``img`` (any dtype/channels, size = the table size)."""
        h, w = img.shape[:2]
        if (w, h) != self.size:
            raise InputError(f"frame size: expected {self.size[0]}x{self.size[1]} px "
                             f"(calibration), got {w}x{h}")
        return cv2.remap(img, self._m1, self._m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


# ------------------------------------------------------------------ fitting

def parse_squares(text: str) -> tuple[int, int]:
    """``"9x7"`` -> (9, 7) squares; each 3..50."""
    try:
        a, b = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError(f"squares: expected COLSxROWS like 9x7, got {text!r}") from None
    for name, n in (("squares columns", a), ("squares rows", b)):
        check_range(name, n, 3, 50)
    return a, b


def board_points(squares: tuple[int, int], square_mm: float) -> np.ndarray:
    """Inner-corner coordinates (N, 3) float32 in mm on the board plane (z = 0), row-major."""
    cols, rows = squares[0] - 1, squares[1] - 1
    g = np.zeros((rows * cols, 3), np.float32)
    g[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_mm
    return g


def find_corners(grey: np.ndarray, squares: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 1, 2) float32 of a board with ``squares``, or None."""
    pattern = (squares[0] - 1, squares[1] - 1)
    ok, corners = cv2.findChessboardCorners(
        grey, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    return cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1), crit).reshape(-1, 1, 2)


def calibrate(images: Sequence[np.ndarray], squares: tuple[int, int] = (9, 7),
              square_mm: float = 30.0, names: Sequence[str] | None = None,
              progress: Progress = SILENT) -> CameraCalibration:
    """Fit K and (k1, k2, p1, p2, k3) from checkerboard images (uint8 grey or BGR).

    Every image must show the whole board; the first one without corners raises
    :class:`CalibrationError` naming it.  ``mm_per_px`` is the median over images of the
    square size divided by the mean adjacent-corner spacing of the undistorted corners, i.e.
    the ground sampling when the board lies on the ground plane.  ``progress`` advances once
    per image searched and once for the fit.
    """
    check_range("square_mm", square_mm, 1.0, 1000.0, "mm")
    if len(images) < 1:
        raise CalibrationError("calibrate: expected at least 1 image, got 0")
    names = list(names) if names is not None else [f"image {i}" for i in range(len(images))]
    obj = board_points(squares, square_mm)
    objs, imgs = [], []
    size = None
    progress.total = len(images) + 1
    for img, name in zip(images, names):
        progress.advance(note=f"corners in {name}")
        if img is None or img.ndim not in (2, 3) or img.dtype != np.uint8:
            raise CalibrationError(f"{name}: expected a uint8 grey or BGR image")
        grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        s = (grey.shape[1], grey.shape[0])
        if size is None:
            size = s
        elif s != size:
            raise CalibrationError(f"{name}: image size {s[0]}x{s[1]} differs from the first "
                                   f"image's {size[0]}x{size[1]}")
        c = find_corners(grey, squares)
        if c is None:
            raise CalibrationError(f"{name}: checkerboard corners not found "
                                   f"({squares[0]}x{squares[1]} squares = "
                                   f"{squares[0] - 1}x{squares[1] - 1} inner corners)")
        objs.append(obj)
        imgs.append(c)
    assert size is not None
    flags = 0
    if len(imgs) < 3:  # too few views for the full model: fix what cannot be observed
        flags |= cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    progress.update(note="fitting")
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(objs, imgs, size, None, None, flags=flags)
    progress.advance()
    dist = np.asarray(dist, np.float64).ravel()
    dist = np.concatenate([dist, np.zeros(max(0, 5 - dist.size))])[:5]
    per = []
    spacing_mm_px = []
    cols, rows = squares[0] - 1, squares[1] - 1
    for o, c, r, t in zip(objs, imgs, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, r, t, k, dist)
        err = proj.reshape(-1, 2) - c.reshape(-1, 2)
        per.append(float(np.sqrt(np.mean(np.sum(err * err, axis=1)))))
        und = cv2.undistortPoints(c, k, dist, None, k).reshape(rows, cols, 2)
        d = np.concatenate([np.linalg.norm(np.diff(und, axis=1), axis=2).ravel(),
                            np.linalg.norm(np.diff(und, axis=0), axis=2).ravel()])
        spacing_mm_px.append(square_mm / float(np.mean(d)))
    cal = CameraCalibration(size[0], size[1], float(k[0, 0]), float(k[1, 1]), float(k[0, 2]),
                            float(k[1, 2]), float(dist[0]), float(dist[1]), float(dist[2]),
                            float(dist[3]), float(dist[4]), float(rms),
                            float(np.median(spacing_mm_px)), len(imgs), tuple(per))
    log.info("calibrated %d images: rms %.3f px, %.3f mm/px", len(imgs), rms, cal.mm_per_px)
    return cal


def render_checkerboard(cal: CameraCalibration, rvec: Sequence[float], tvec_mm: Sequence[float],
                        squares: tuple[int, int] = (9, 7), square_mm: float = 30.0,
                        px_per_mm: float = 4.0) -> np.ndarray:
    """Synthetic uint8 grey image of a checkerboard seen through ``cal`` (with its distortion).

    The board (with a one-square white margin) lies in its plane z = 0, its first inner corner
    at the origin; ``rvec`` (Rodrigues, rad) and ``tvec_mm`` place it in the camera frame.
    Used to test calibration by recovering a known lens.
    """
    cols, rows = squares
    bw, bh = (cols + 2) * square_mm, (rows + 2) * square_mm
    board = np.full((int(bh * px_per_mm), int(bw * px_per_mm)), 255, np.uint8)
    q = square_mm * px_per_mm
    for j in range(rows):
        for i in range(cols):
            if (i + j) % 2 == 0:
                x0, y0 = int(round((i + 1) * q)), int(round((j + 1) * q))
                board[y0:int(round((j + 2) * q)), x0:int(round((i + 2) * q))] = 0
    r, _ = cv2.Rodrigues(np.asarray(rvec, np.float64))
    t = np.asarray(tvec_mm, np.float64).reshape(3)
    k = cal.camera_matrix()
    # ideal pixel <- board mm (plane z=0): H = K [r1 r2 t]; board mm origin = first inner corner
    h_mm = k @ np.column_stack([r[:, 0], r[:, 1], t])
    # board image px -> board mm: x_mm = x_px / px_per_mm - square_mm (margin + first square)
    # board image px -> board mm: the first inner corner sits two squares in (margin + 1)
    s = np.array([[1 / px_per_mm, 0, -2.0 * square_mm],
                  [0, 1 / px_per_mm, -2.0 * square_mm], [0, 0, 1]])
    hinv = np.linalg.inv(h_mm @ s)
    iu, iv = cal.ideal_maps((cal.width, cal.height))
    den = hinv[2, 0] * iu + hinv[2, 1] * iv + hinv[2, 2]
    mx = ((hinv[0, 0] * iu + hinv[0, 1] * iv + hinv[0, 2]) / den).astype(np.float32)
    my = ((hinv[1, 0] * iu + hinv[1, 1] * iv + hinv[1, 2]) / den).astype(np.float32)
    board = cv2.GaussianBlur(board, (0, 0), max(0.5, px_per_mm * 0.15))
    img = cv2.remap(board, mx, my, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=200)
    return img
