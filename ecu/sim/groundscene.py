"""Ground scenes with ground truth: what a downward ground camera sees while the implement moves.

A large, seamlessly periodic ground texture (procedural, multi-scale: noise, stones, blades,
residue, seedlings) is rendered through a camera that moves at a known velocity profile.  The
renderer adds the nuisances a real ground camera has: sensor noise, exposure changes, motion blur
from the exposure time, yaw (up to 2 deg/frame), bounce (scale change of up to 2 %), lens
distortion matching a calibration, and static parts of the implement in view.  Everything is
deterministic from a seed.

Field conditions (:class:`FieldConditions`, selectable per scene, all off by default): surface
relief (a height field from the texture's own brightness and noise -- clods/residue -- plus
ridges along the direction of travel) rendered with per-pixel parallax for the camera height;
camera vibration (pitch/roll jitter, a rotation that shifts the image without any travel);
the implement's own shadow (a sharp edge fixed in the image over a third of it); lens dirt
(static blurred blotches); sparse texture (low contrast, low light).  Speed profiles with
standstill, creep, stop-and-go and reverse are :class:`SpeedSchedule`; :data:`CONDITIONS`
names the evaluated combinations (:func:`condition_scene`).

Conventions (shared with :mod:`ecu.vision.tracking`):

* frames are ``uint8`` BGR, ``size = (width, height)`` pixels;
* the vehicle's forward direction is image *up*; a vehicle moving forward makes the ground move
  *down* the image, i.e. along image angle 90 deg (angles measured from +x towards +y, 0..360);
* ``scale`` is the ground footprint scale: ``scale > 1`` (camera higher) means a pixel sees
  ``scale * mm_per_px`` millimetres of ground;
* :class:`GroundTruth` ``speed_mps`` is the mean speed over the interval from the previous
  frame to this one, which is what a frame-to-frame tracker measures.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass
from typing import Iterator

import cv2
import numpy as np

from ecu.errors import InputError, check_range

log = logging.getLogger(__name__)

SURFACES: tuple[str, ...] = ("gravel", "asphalt", "turf", "seedlings", "residue", "pasture")
"""The six rendered surfaces: gravel, asphalt, turf grass, seedlings on soil, corn residue, pasture."""

TEXTURE_PX = 2048
"""Period of the ground texture in texels (one texel = ``mm_per_px`` millimetres)."""

_PAD_PX = 640  # wrap padding: covers half the diagonal of a 640x480 frame at 1.3x scale


# ----------------------------------------------------------------------------- textures

def _fractal_noise(rng: np.random.Generator, n: int, beta: float, lo_px: float = 1.5,
                   hi_px: float = 600.0) -> np.ndarray:
    """Periodic 1/f^beta noise, zero mean, unit std, float32 (n, n)."""
    white = rng.standard_normal((n, n)).astype(np.float32)
    f = np.fft.rfft2(white)
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.rfftfreq(n)[None, :]
    r = np.sqrt(fx * fx + fy * fy)
    r[0, 0] = 1.0
    amp = r ** (-beta / 2.0)
    amp[(r < 1.0 / hi_px)] = 0.0
    amp *= np.exp(-(r * lo_px) ** 2)
    out = np.fft.irfft2(f * amp, s=(n, n)).astype(np.float32)
    out -= out.mean()
    out /= out.std() + 1e-9
    return out


def _wrapped_offsets(x: float, y: float, extent: float, n: int) -> list[tuple[int, int]]:
    """Shifts (dx, dy) at which a shape of radius ``extent`` at (x, y) must also be drawn."""
    xs = [0] + ([n] if x < extent else []) + ([-n] if x > n - extent else [])
    ys = [0] + ([n] if y < extent else []) + ([-n] if y > n - extent else [])
    return [(dx, dy) for dx in xs for dy in ys]


_SHIFT = 4  # cv2 drawing sub-pixel bits


def _pt(x: float, y: float) -> tuple[int, int]:
    return int(round(x * (1 << _SHIFT))), int(round(y * (1 << _SHIFT)))


def _draw_stones(img: np.ndarray, rng: np.random.Generator, count: int, r_mm: tuple[float, float],
                 mm: float, colours: np.ndarray, spread: float) -> None:
    """Shaded elliptical stones with a dark contact shadow (in place, BGR float32 0..255)."""
    n = img.shape[0]
    for _ in range(count):
        r = rng.uniform(*r_mm) / mm
        if r < 0.7:
            continue
        x, y = rng.uniform(0, n, 2)
        ax = (r, r * rng.uniform(0.5, 1.0))
        ang = rng.uniform(0, 180)
        base = colours[rng.integers(len(colours))] * rng.uniform(1 - spread, 1 + spread)
        for dx, dy in _wrapped_offsets(x, y, r * 1.3 + 2, n):
            cx, cy = x + dx, y + dy
            cv2.ellipse(img, _pt(cx + r * 0.15, cy + r * 0.2), _pt(ax[0] * 1.1, ax[1] * 1.1),
                        ang, 0, 360, (25.0, 25.0, 28.0), -1, cv2.LINE_AA, _SHIFT)
            cv2.ellipse(img, _pt(cx, cy), _pt(*ax), ang, 0, 360, tuple(float(c) for c in base),
                        -1, cv2.LINE_AA, _SHIFT)
            hl = tuple(float(min(255.0, c * 1.25)) for c in base)
            cv2.ellipse(img, _pt(cx - r * 0.2, cy - r * 0.2), _pt(ax[0] * 0.5, ax[1] * 0.45),
                        ang, 0, 360, hl, -1, cv2.LINE_AA, _SHIFT)


def _draw_blades(img: np.ndarray, rng: np.random.Generator, count: int, len_mm: tuple[float, float],
                 width_mm: float, mm: float, colours: np.ndarray, spread: float,
                 curl: float = 0.4) -> None:
    """Grass blades / stalks as short curved polylines (in place)."""
    n = img.shape[0]
    thick = max(1, int(round(width_mm / mm)))
    for _ in range(count):
        length = rng.uniform(*len_mm) / mm
        x, y = rng.uniform(0, n, 2)
        a = rng.uniform(0, 2 * math.pi)
        bend = rng.uniform(-curl, curl)
        col = colours[rng.integers(len(colours))] * rng.uniform(1 - spread, 1 + spread)
        col_t = tuple(float(min(255.0, c)) for c in col)
        seg = 3
        pts = []
        px, py = x, y
        for k in range(seg + 1):
            pts.append((px, py))
            aa = a + bend * k / seg
            px += math.cos(aa) * length / seg
            py += math.sin(aa) * length / seg
        for dx, dy in _wrapped_offsets(x, y, length + 2, n):
            poly = np.array([_pt(p[0] + dx, p[1] + dy) for p in pts], np.int32)
            cv2.polylines(img, [poly], False, col_t, thick, cv2.LINE_AA, _SHIFT)


def _draw_seedlings(img: np.ndarray, rng: np.random.Generator, count: int, mm: float) -> None:
    """Small plants: 2-6 elliptical leaves around a centre, in rows 250 mm apart."""
    n = img.shape[0]
    spacing = 250.0 / mm
    rows = max(1, int(n // spacing))
    for _ in range(count):
        y = (rng.integers(rows) + 0.5) * (n / rows) + rng.normal(0, 8 / mm)
        x = rng.uniform(0, n)
        leaves = int(rng.integers(2, 7))
        size = rng.uniform(10, 35) / mm
        g = np.array([40.0, 140.0, 70.0]) * rng.uniform(0.7, 1.2)
        for dx, dy in _wrapped_offsets(x, y, size * 2 + 2, n):
            for k in range(leaves):
                a = 360.0 * k / leaves + rng.uniform(-20, 20)
                cx = x + dx + math.cos(math.radians(a)) * size * 0.6
                cy = y + dy + math.sin(math.radians(a)) * size * 0.6
                shade = g * (0.85 + 0.3 * (k % 2))
                cv2.ellipse(img, _pt(cx, cy), _pt(size * 0.6, size * 0.25), a, 0, 360,
                            tuple(float(min(255, c)) for c in shade), -1, cv2.LINE_AA, _SHIFT)


def _colourise(noise: np.ndarray, base_bgr: tuple[float, float, float], contrast: float) -> np.ndarray:
    base = np.array(base_bgr, np.float32)
    return base[None, None, :] * (1.0 + contrast * noise[:, :, None])


def _make_texture(surface: str, seed: int, mm: float, n: int = TEXTURE_PX) -> np.ndarray:
    """One periodic BGR uint8 texture of ``n x n`` texels (``mm`` millimetres per texel)."""
    rng = np.random.default_rng([seed, SURFACES.index(surface)])
    scale_px = 1.0 / mm  # texels per mm
    coarse = _fractal_noise(rng, n, 2.2, lo_px=2.0, hi_px=800 * scale_px)
    fine = _fractal_noise(rng, n, 1.0, lo_px=0.8)
    area_m2 = (n * mm / 1000.0) ** 2
    if surface == "gravel":
        img = _colourise(0.6 * coarse + 0.4 * fine, (95, 110, 125), 0.25)
        stones = np.array([[120, 130, 140], [90, 100, 115], [150, 155, 160], [80, 95, 120],
                           [130, 140, 165]], np.float32)
        _draw_stones(img, rng, int(3500 * area_m2), (6, 22), mm, stones, 0.25)
        _draw_stones(img, rng, int(9000 * area_m2), (2, 6), mm, stones, 0.3)
    elif surface == "asphalt":
        img = _colourise(0.5 * coarse + 0.5 * fine, (62, 64, 66), 0.22)
        aggr = np.array([[95, 95, 98], [40, 40, 42], [120, 118, 115]], np.float32)
        _draw_stones(img, rng, int(20000 * area_m2), (1.0, 3.5), mm, aggr, 0.2)
    elif surface == "turf":
        img = _colourise(0.7 * coarse + 0.3 * fine, (35, 95, 55), 0.35)
        greens = np.array([[40, 140, 70], [30, 110, 60], [60, 170, 100], [35, 90, 80],
                           [70, 160, 130]], np.float32)
        _draw_blades(img, rng, int(20000 * area_m2), (15, 45), 2.0, mm, greens, 0.25, 0.6)
    elif surface == "seedlings":
        img = _colourise(0.6 * coarse + 0.4 * fine, (55, 80, 110), 0.3)
        clods = np.array([[45, 65, 95], [70, 95, 125], [40, 55, 80]], np.float32)
        _draw_stones(img, rng, int(5000 * area_m2), (2, 8), mm, clods, 0.2)
        _draw_seedlings(img, rng, int(120 * area_m2), mm)
    elif surface == "residue":
        img = _colourise(0.6 * coarse + 0.4 * fine, (50, 72, 100), 0.3)
        straw = np.array([[120, 170, 200], [100, 150, 185], [140, 185, 210], [80, 120, 150]],
                         np.float32)
        _draw_blades(img, rng, int(900 * area_m2), (60, 250), 10.0, mm, straw, 0.2, 0.15)
        _draw_blades(img, rng, int(2000 * area_m2), (20, 80), 4.0, mm, straw, 0.25, 0.3)
    elif surface == "pasture":
        img = _colourise(0.7 * coarse + 0.3 * fine, (40, 90, 70), 0.35)
        greens = np.array([[45, 130, 80], [35, 105, 70], [70, 150, 110], [60, 120, 120],
                           [90, 150, 150]], np.float32)
        _draw_blades(img, rng, int(9000 * area_m2), (30, 90), 2.5, mm, greens, 0.3, 0.8)
        clover = np.array([[50, 120, 50], [60, 140, 60]], np.float32)
        _draw_stones(img, rng, int(1500 * area_m2), (3, 7), mm, clover, 0.2)
        soil = np.array([[50, 75, 105]], np.float32)
        _draw_stones(img, rng, int(80 * area_m2), (10, 25), mm, soil, 0.2)
    else:
        raise InputError(f"surface: expected one of {', '.join(SURFACES)}, got {surface!r}")
    # sub-texel grain so that every surface has some fine detail, then light
    img *= (1.0 + 0.06 * fine)[:, :, None]
    return np.clip(img, 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=8)
def _padded_texture(surface: str, seed: int, mm: float, n: int) -> np.ndarray:
    tex = _make_texture(surface, seed, mm, n)
    return np.pad(tex, ((_PAD_PX, _PAD_PX), (_PAD_PX, _PAD_PX), (0, 0)), mode="wrap")



# ----------------------------------------------------------------------------- field conditions

@dataclass(frozen=True)
class FieldConditions:
    """Field nuisances of one scene (all off by default).

    ``relief_mm`` amplitude (+-) of clods/residue, ``ridge_mm`` of ridges or beds running along
    the direction of travel (period ``ridge_period_mm``), ``camera_height_mm`` H over the mean
    ground plane (parallax and tilt); ``vibration_deg`` pitch/roll jitter amplitude at a
    frequency drawn in ``vibration_hz``; ``shadow`` the implement's shadow (a sharp edge fixed
    in the image, over a third of it); ``dirt`` number of static blurred blotches on the lens;
    ``contrast`` texture contrast factor and ``light`` a brightness gain (sparse texture, low
    light).
    """

    relief_mm: float = 0.0
    ridge_mm: float = 0.0
    ridge_period_mm: float = 680.0
    camera_height_mm: float = 600.0
    vibration_deg: float = 0.0
    vibration_hz: tuple[float, float] = (8.0, 30.0)
    shadow: bool = False
    dirt: int = 0
    contrast: float = 1.0
    light: float = 1.0
    canopy_cm: float = 0.0
    """A crop canopy this high: the camera sees a surface nearer by ``canopy_cm``, which
    looks bigger by f = ((D - h) / D) ** (1 / P) (thesis appendix D, P = -1.0918, D the camera
    height): frames are rendered at footprint scale / f; truth stays the ground speed."""

    def canopy_factor(self) -> float:
        """Apparent scale f of the canopy (1.0 without one)."""
        if self.canopy_cm <= 0:
            return 1.0
        from ecu.vision.depth import scale_factor

        return scale_factor(self.canopy_cm, self.camera_height_mm / 10.0)

    def __post_init__(self) -> None:
        check_range("relief_mm", self.relief_mm, 0.0, 100.0, "mm")
        check_range("ridge_mm", self.ridge_mm, 0.0, 100.0, "mm")
        check_range("ridge_period_mm", self.ridge_period_mm, 50.0, 5000.0, "mm")
        check_range("camera_height_mm", self.camera_height_mm, 200.0, 3000.0, "mm")
        check_range("vibration_deg", self.vibration_deg, 0.0, 2.0, "deg")
        lo, hi = self.vibration_hz
        if not 0.1 <= lo <= hi <= 200.0:
            raise InputError(f"vibration_hz: expected 0.1 <= lo <= hi <= 200 Hz, got {lo}, {hi}")
        check_range("dirt", self.dirt, 0, 50, "blotches")
        check_range("contrast", self.contrast, 0.05, 2.0)
        check_range("light", self.light, 0.1, 2.0)
        check_range("canopy_cm", self.canopy_cm, 0.0, 0.8 * self.camera_height_mm / 10.0, "cm")


def _pixel_grid(size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    w, h = size
    return np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))


@functools.lru_cache(maxsize=8)
def _padded_height(surface: str, seed: int, mm: float, n: int, relief_mm: float, ridge_mm: float,
                   ridge_period_mm: float) -> np.ndarray:
    """Height field (mm above the mean plane, float32, padded like the texture).

    Clods and residue: the texture's own (blurred) brightness mixed with coarse noise, scaled
    to +-``relief_mm``; ridges: a sine across the travel direction (texture columns) of
    amplitude ``ridge_mm`` with a period that divides the texture.
    """
    z = np.zeros((n, n), np.float32)
    if relief_mm > 0:
        tex = _make_texture(surface, seed, mm, n)
        lum = cv2.cvtColor(tex, cv2.COLOR_BGR2GRAY).astype(np.float32)
        sig = max(1.0, 6.0 / mm)
        k = int(3 * sig) + 1
        lum = cv2.GaussianBlur(np.pad(lum, k, mode="wrap"), (0, 0), sig)[k:-k, k:-k]
        lum = (lum - lum.mean()) / (lum.std() + 1e-6)
        rng = np.random.default_rng([seed, 4242])
        nz = _fractal_noise(rng, n, 3.0, lo_px=4.0 / mm, hi_px=300.0 / mm)
        r = 0.5 * lum + 0.5 * nz
        r = np.tanh(r / (2.0 * r.std() + 1e-6)) / math.tanh(1.5)  # soft-bounded to about +-1
        z += np.float32(relief_mm) * np.clip(r, -1.0, 1.0).astype(np.float32)
    if ridge_mm > 0:
        cycles = max(1, int(round(n * mm / ridge_period_mm)))
        col = np.arange(n, dtype=np.float32)
        z += np.float32(ridge_mm) * np.sin(2 * np.pi * cycles * col / n)[None, :]
    z -= z.mean()
    return np.pad(z, ((_PAD_PX, _PAD_PX), (_PAD_PX, _PAD_PX)), mode="wrap")


def _static_stain(size: tuple[int, int], seed: int, cond: FieldConditions
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel gain and offset (float32 (h, w, 3)) of the shadow and lens dirt, fixed in the
    image: ``out = in * gain + add``."""
    w, h = size
    rng = np.random.default_rng([seed, 5151])
    gain = np.ones((h, w), np.float32)
    add = np.zeros((h, w), np.float32)
    if cond.shadow:
        # a sharp, slightly slanted shadow edge; the shadow covers about a third of the image
        mask = np.zeros((h, w), np.uint8)
        x0, x1 = int(w * rng.uniform(0.28, 0.38)), int(w * rng.uniform(0.28, 0.38))
        cv2.fillPoly(mask, [np.array([[0, 0], [x0, 0], [x1, h], [0, h]], np.int32)], 255)
        soft = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), 1.0)
        gain *= 1.0 - 0.6 * soft
    if cond.dirt:
        alpha = np.zeros((h, w), np.float32)
        for _ in range(int(cond.dirt)):
            c = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
            ax = (int(rng.uniform(0.02, 0.08) * w), int(rng.uniform(0.02, 0.08) * w))
            cv2.ellipse(alpha, c, ax, float(rng.uniform(0, 180)), 0, 360,
                        float(rng.uniform(0.5, 0.9)), -1, cv2.LINE_AA)
        alpha = np.clip(cv2.GaussianBlur(alpha, (0, 0), 0.02 * w), 0.0, 0.9)
        gain *= 1.0 - alpha
        add += alpha * np.float32(rng.uniform(40.0, 80.0))  # brownish-grey mud, out of focus
    return (np.repeat(gain[:, :, None], 3, axis=2), np.repeat(add[:, :, None], 3, axis=2))


# ----------------------------------------------------------------------------- renderer

def _implement_overlay(size: tuple[int, int], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Static implement parts in view: a tool-bar edge, a hose and a bolt (BGR, mask)."""
    w, h = size
    img = np.zeros((h, w, 3), np.uint8)
    mask = np.zeros((h, w), np.uint8)
    rng = np.random.default_rng([seed, 77])
    bar_h = int(h * 0.07)
    pts = np.array([[0, h], [0, h - bar_h], [int(w * 0.22), h - int(bar_h * 1.6)],
                    [int(w * 0.22), h]], np.int32)
    cv2.fillPoly(img, [pts], (40, 120, 200))  # orange painted steel
    cv2.fillPoly(mask, [pts], 255)
    cv2.line(img, (0, h - bar_h), (int(w * 0.22), h - int(bar_h * 1.6)), (90, 180, 240), 2)
    cx = int(w * 0.1 + rng.uniform(0, w * 0.05))
    cv2.circle(img, (cx, h - bar_h // 2), max(2, bar_h // 4), (60, 60, 60), -1)
    hose = np.array([[w, int(h * 0.05)], [int(w * 0.93), int(h * 0.2)], [int(w * 0.95), int(h * 0.4)],
                     [w, int(h * 0.5)]], np.int32)
    cv2.polylines(img, [hose], False, (20, 20, 20), max(3, w // 60))
    cv2.polylines(mask, [hose], False, 255, max(3, w // 60))
    return img, mask


class GroundScene:
    """Renders frames of one surface seen by a downward camera.

    ``GroundScene(surface, seed, mm_per_px=1.0, size=(640, 480))`` then
    ``frame(x_m, y_m, yaw_rad, ...)`` returns one uint8 BGR frame in about 1-2 ms (640 x 480,
    no distortion).  ``calibration`` (a :class:`~ecu.vision.calibration.CameraCalibration`)
    makes frames distorted like that lens; ``implement=False`` removes the static parts;
    ``texture_px`` is the texture period (smaller builds faster, repeats sooner).
    """

    def __init__(self, surface: str, seed: int = 0, mm_per_px: float = 1.0,
                 size: tuple[int, int] = (640, 480), *, calibration=None,
                 implement: bool = True, noise_sigma: float = 2.5,
                 texture_px: int = TEXTURE_PX,
                 conditions: "FieldConditions | None" = None) -> None:
        if surface not in SURFACES:
            raise InputError(f"surface: expected one of {', '.join(SURFACES)}, got {surface!r}")
        check_range("mm_per_px", mm_per_px, 0.1, 10.0, "mm/px")
        w, h = int(size[0]), int(size[1])
        if not (16 <= w <= 1280 and 16 <= h <= 960):
            raise InputError(f"size: expected 16..1280 x 16..960 px, got {size!r}")
        check_range("noise_sigma", noise_sigma, 0.0, 50.0, "DN")
        self.surface = surface
        self.seed = int(seed)
        self.mm_per_px = float(mm_per_px)
        self.size = (w, h)
        if not (1024 <= texture_px <= 8192):
            raise InputError(f"texture_px: expected 1024..8192 texels, got {texture_px!r}")
        self.conditions = cond = conditions or FieldConditions()
        self._tex = _padded_texture(surface, self.seed, self.mm_per_px, int(texture_px))
        if cond.contrast != 1.0:
            mean = self._tex.reshape(-1, 3).mean(axis=0).astype(np.float32)
            self._tex = np.clip(mean + cond.contrast * (self._tex.astype(np.float32) - mean),
                                0, 255).astype(np.uint8)
        self._period = int(texture_px)
        self._height: np.ndarray | None = None
        if cond.relief_mm > 0 or cond.ridge_mm > 0:
            self._height = _padded_height(surface, self.seed, self.mm_per_px, int(texture_px),
                                          cond.relief_mm, cond.ridge_mm, cond.ridge_period_mm)
        self._focal_px = cond.camera_height_mm / self.mm_per_px
        self._stain = _static_stain((w, h), self.seed, cond) if (cond.shadow or cond.dirt) else None
        rng = np.random.default_rng([self.seed, 991])
        self._noise_pos: list[np.ndarray] = []
        self._noise_neg: list[np.ndarray] = []
        for _ in range(8 if noise_sigma > 0 else 0):
            nz = rng.normal(0.0, noise_sigma, (h, w, 3))
            self._noise_pos.append(np.clip(nz, 0, 255).astype(np.uint8))
            self._noise_neg.append(np.clip(-nz, 0, 255).astype(np.uint8))
        self._overlay = _implement_overlay(self.size, self.seed) if implement else None
        self._ideal: tuple[np.ndarray, np.ndarray] | None = None
        self.calibration = calibration
        if calibration is not None:
            self._ideal = calibration.ideal_maps(self.size)

    def frame(self, x_m: float, y_m: float, yaw_rad: float, scale: float = 1.0,
              exposure: float = 1.0, blur_px: float = 0.0,
              rng: np.random.Generator | None = None, pitch_rad: float = 0.0,
              roll_rad: float = 0.0) -> np.ndarray:
        """Render the view with the camera centre over world point (x_m, y_m).

        ``yaw_rad`` is the vehicle heading (forward = image up), ``scale`` the footprint scale
        (bounce), ``exposure`` a brightness gain, ``blur_px`` the motion-blur length along the
        image y axis in pixels, ``rng`` picks the sensor-noise pattern (None: no noise),
        ``pitch_rad`` / ``roll_rad`` the camera tilt (vibration; positive pitch looks forward,
        i.e. shifts the view towards image -y; positive roll towards image +x).
        With relief each pixel looks at the surface point on its ray (height z above the mean
        ground plane seen ``(H - z) / H`` times nearer the image centre, H the camera height).
        Returns uint8 BGR of shape (h, w, 3).
        """
        if self._height is not None or self._ideal is not None or pitch_rad or roll_rad:
            out = self._render_rays(x_m, y_m, yaw_rad, scale, pitch_rad, roll_rad)
        else:
            out = self._render_affine(x_m, y_m, yaw_rad, scale)
        # ``out`` is this frame's own new array from here on: every step below works in it
        # (same bytes as new arrays per step, without a frame-sized temporary for each)
        k = int(round(blur_px))
        if k > 1:
            cv2.blur(out, (1, k), dst=out)  # box blur along the direction of travel (image y)
        if self._stain is not None:
            gain, add = self._stain
            out = cv2.convertScaleAbs(out.astype(np.float32) * gain + add)
        if self._overlay is not None:
            cv2.copyTo(self._overlay[0], self._overlay[1], out)
        exposure = exposure * self.conditions.light
        if exposure != 1.0:
            cv2.convertScaleAbs(out, dst=out, alpha=float(exposure))
        if rng is not None and self._noise_pos:
            i = int(rng.integers(len(self._noise_pos)))
            cv2.add(out, self._noise_pos[i], dst=out)
            cv2.subtract(out, self._noise_neg[i], dst=out)
        return out

    def _affine(self, x_m: float, y_m: float, yaw_rad: float, scale: float
                ) -> tuple[float, float, float, float, float, float]:
        """Texture = (cx, cy) + A @ (u - u0, v - v0): returns (a00, a01, a10, a11, cx, cy)."""
        p = self._period
        mm = self.mm_per_px
        # texture column = -y_world, row = -x_world (no mirror): at yaw 0 the image axes are
        # the texture axes, which keeps the warp cache-friendly.
        cx = (-y_m * 1000.0 / mm) % p + _PAD_PX
        cy = (-x_m * 1000.0 / mm) % p + _PAD_PX
        s, c = math.sin(yaw_rad), math.cos(yaw_rad)
        # texture = centre + scale * R(yaw) @ (u - w/2, v - h/2); forward (-v) is world +x.
        return scale * c, scale * s, -scale * s, scale * c, cx, cy

    def _render_affine(self, x_m: float, y_m: float, yaw_rad: float, scale: float) -> np.ndarray:
        w, h = self.size
        a00, a01, a10, a11, cx, cy = self._affine(x_m, y_m, yaw_rad, scale)
        u0, v0 = (w - 1) / 2.0, (h - 1) / 2.0
        m = np.array([[a00, a01, cx - a00 * u0 - a01 * v0],
                      [a10, a11, cy - a10 * u0 - a11 * v0]], np.float64)
        return cv2.warpAffine(self._tex, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REPLICATE)

    def _render_rays(self, x_m: float, y_m: float, yaw_rad: float, scale: float,
                     pitch_rad: float, roll_rad: float) -> np.ndarray:
        """Per-pixel rays: lens distortion, camera tilt and relief parallax (remap)."""
        w, h = self.size
        a00, a01, a10, a11, cx, cy = self._affine(x_m, y_m, yaw_rad, scale)
        u0, v0 = (w - 1) / 2.0, (h - 1) / 2.0
        iu, iv = self._ideal if self._ideal is not None else _pixel_grid(self.size)  # ideal (undistorted) pixel of each distorted pixel, float32
        f = self._focal_px
        # a tilted camera: the ray of pixel u makes angle atan(u / f) + tilt with the nadir
        du = iu - np.float32(u0 - f * math.tan(roll_rad))
        dv = iv - np.float32(v0 + f * math.tan(pitch_rad))
        mx = (du * np.float32(a00) + dv * np.float32(a01)) + np.float32(cx)
        my = (du * np.float32(a10) + dv * np.float32(a11)) + np.float32(cy)
        if self._height is not None:
            # the ray meets the surface z(p) where p = centre + (1 - z/H) A d: two fixed-point
            # steps from the mean plane (z changes slowly against the 1 - z/H factor)
            inv_h = np.float32(1.0 / self.conditions.camera_height_mm)
            zx, zy = mx, my
            for _ in range(2):
                z = cv2.remap(self._height, zx, zy, cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)
                k = np.float32(1.0) - z * inv_h
                zx = (mx - np.float32(cx)) * k + np.float32(cx)
                zy = (my - np.float32(cy)) * k + np.float32(cy)
            mx, my = zx, zy
        return cv2.remap(self._tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


# ----------------------------------------------------------------------------- sequences

@dataclass(frozen=True)
class Profile:
    """Speed profile: steady acceleration from ``v0_mps`` to ``v1_mps`` (thesis: 1 -> 5 at 0.25)."""

    v0_mps: float = 1.0
    v1_mps: float = 5.0
    accel_mps2: float = 0.25

    def duration_s(self) -> float:
        """Time to go from v0 to v1 (s)."""
        return abs(self.v1_mps - self.v0_mps) / self.accel_mps2 if self.accel_mps2 > 0 else 0.0

    def speed(self, t_s: float) -> float:
        """Speed at time ``t_s`` (m/s), held at v1 after the ramp."""
        sign = 1.0 if self.v1_mps >= self.v0_mps else -1.0
        v = self.v0_mps + sign * self.accel_mps2 * t_s
        return min(v, self.v1_mps) if sign > 0 else max(v, self.v1_mps)

    def distance(self, t_s: float) -> float:
        """Distance travelled after ``t_s`` (m)."""
        td = min(t_s, self.duration_s())
        sign = 1.0 if self.v1_mps >= self.v0_mps else -1.0
        d = self.v0_mps * td + 0.5 * sign * self.accel_mps2 * td * td
        return d + max(0.0, t_s - td) * self.v1_mps


THESIS_PROFILE = Profile()


class SpeedSchedule:
    """Signed speed profile from segments ``(duration_s, target_mps)``: the speed moves towards
    each target at ``accel_mps2`` (first-order limited, then held) -- standstill, creep,
    stop-and-go and reverse (negative speed).  Same interface as :class:`Profile`."""

    def __init__(self, segments: tuple[tuple[float, float], ...], accel_mps2: float = 1.5,
                 v0_mps: float = 0.0, step_s: float = 0.001) -> None:
        check_range("accel_mps2", accel_mps2, 0.01, 20.0, "m/s^2")
        if not segments:
            raise InputError("segments: expected at least one (duration_s, target_mps)")
        for i, (d, v) in enumerate(segments):
            check_range(f"segments[{i}].duration_s", d, 0.0, 3600.0, "s")
            check_range(f"segments[{i}].target_mps", v, -20.0, 20.0, "m/s")
        self.segments = tuple((float(d), float(v)) for d, v in segments)
        self.accel_mps2 = float(accel_mps2)
        total = sum(d for d, _ in self.segments)
        n = int(math.ceil(total / step_s)) + 2
        t = np.arange(n) * step_s
        v = np.empty(n)
        ends = np.cumsum([d for d, _ in self.segments])
        seg = np.minimum(np.searchsorted(ends, t, side="right"), len(self.segments) - 1)
        cur = float(v0_mps)
        dv = self.accel_mps2 * step_s
        for i in range(n):
            tgt = self.segments[seg[i]][1]
            cur = min(cur + dv, tgt) if tgt > cur else max(cur - dv, tgt)
            v[i] = cur
        self._t, self._v, self._step = t, v, step_s
        self._d = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * step_s)])
        self._total = float(total)

    def duration_s(self) -> float:
        """Total duration of the segments (s)."""
        return self._total

    def speed(self, t_s: float) -> float:
        """Signed speed at ``t_s`` (m/s; negative = reverse)."""
        return float(np.interp(t_s, self._t, self._v))

    def distance(self, t_s: float) -> float:
        """Signed distance travelled after ``t_s`` (m)."""
        return float(np.interp(t_s, self._t, self._d))


FIELD_SCHEDULE = SpeedSchedule((
    (1.5, 0.0), (2.0, 0.3), (3.5, 4.5), (1.0, 4.5), (2.5, 0.0), (1.2, 0.0), (2.0, 2.0),
    (1.2, 0.0), (1.0, 0.0), (1.8, -1.2), (1.2, 0.0), (1.0, 0.5), (1.0, 0.0), (0.8, 0.0),
    (2.0, 3.0)), accel_mps2=1.8)
"""Field driving: standstill with the engine running, creep at 0.3 m/s, 0 -> 4.5 m/s and
back, stop-and-go, reverse at 1.2 m/s, creep again, 3 m/s (1.8 m/s^2; 24 s)."""

STANDSTILL_SCHEDULE = SpeedSchedule((
    (2.0, 0.0), (1.5, 0.3), (1.0, 0.5), (1.0, 0.0), (1.0, 0.0), (1.5, 1.5), (1.0, 0.0),
    (1.0, 0.0)), accel_mps2=1.5)
"""Standstill, creep at 0.3 and 0.5 m/s, stop-and-go (1.5 m/s^2; 10 s)."""

REVERSE_SCHEDULE = SpeedSchedule((
    (1.0, 1.5), (1.5, 0.0), (2.0, -1.5), (1.5, 0.0), (1.5, 1.0), (1.0, -0.8), (1.5, 0.0)),
    accel_mps2=1.5, v0_mps=1.0)
"""Forward, stop, reverse, stop, forward, straight back into reverse (1.5 m/s^2; 10 s)."""

CONDITIONS: dict[str, FieldConditions] = {
    "flat": FieldConditions(),
    "relief": FieldConditions(relief_mm=25.0, ridge_mm=15.0),
    "vibration": FieldConditions(vibration_deg=0.3),
    "standstill": FieldConditions(vibration_deg=0.2),
    "reverse": FieldConditions(),
    "shadow": FieldConditions(shadow=True),
    "dirt": FieldConditions(dirt=8),
    "sparse": FieldConditions(contrast=0.35, light=0.55),
    "field": FieldConditions(relief_mm=25.0, ridge_mm=15.0, vibration_deg=0.3, shadow=True,
                             dirt=6, contrast=0.6, light=0.8),
}
"""Evaluated conditions: each nuisance alone, and ``field`` = all of them together (with
:data:`FIELD_SCHEDULE`); ``standstill`` and ``reverse`` drive their schedules with the engine
vibrating / on flat ground; the others the thesis ramp."""

CONDITION_SCHEDULES: dict[str, SpeedSchedule] = {
    "standstill": STANDSTILL_SCHEDULE, "reverse": REVERSE_SCHEDULE, "field": FIELD_SCHEDULE}


@dataclass(frozen=True)
class GroundTruth:
    """Ground truth of one frame.  ``speed_mps`` and ``heading_deg`` describe the motion from
    the previous frame to this one (frame 0: the instantaneous values); ``heading_deg`` is the
    direction in which the ground moves in the image (90 = straight down the image)."""

    frame: int
    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    scale: float
    speed_mps: float
    heading_deg: float
    exposure: float
    blur_px: float
    reverse: bool = False
    """Travelling backwards over the interval (the ground moves up the image)."""
    pitch_rad: float = 0.0
    roll_rad: float = 0.0


def ground_sequence(surface: str, profile: Profile = THESIS_PROFILE, fps: float = 25.0,
                    seed: int = 0, *, frames: int | None = None, mm_per_px: float = 1.0,
                    size: tuple[int, int] = (640, 480), yaw_deg_per_frame: float = 2.0,
                    bounce: float = 0.02, exposure_change: float = 0.3,
                    exposure_time_s: float = 0.001, blur: bool = True, calibration=None,
                    implement: bool = True, noise_sigma: float = 2.5,
                    texture_px: int = TEXTURE_PX, n_frames: int | None = None,
                    motion_seed: int | None = None,
                    conditions: FieldConditions | None = None
                    ) -> Iterator[tuple[np.ndarray, GroundTruth]]:
    """Yield ``(frame, truth)`` for a vehicle following ``profile``.

    ``frames`` (when given) compresses the profile so that it spans v0..v1 in that many frames;
    ``seed`` makes the texture and (unless ``motion_seed`` is given) the motion and noise.
    ``n_frames`` (when given) is the number of frames at the profile's own acceleration;
    otherwise the sequence lasts ``profile.duration_s()``.  Yaw rate is a smooth random process
    bounded by ``yaw_deg_per_frame``; bounce is a 1.5-3.5 Hz oscillation of the footprint scale
    of amplitude ``bounce``; exposure wanders by +-``exposure_change`` with occasional steps
    (auto-exposure); motion blur length = speed x exposure time x exposure gain.
    ``profile`` may be a :class:`SpeedSchedule` (signed: reverse, standstill); ``conditions``
    adds relief, vibration (pitch and roll: a sinusoid in ``conditions.vibration_hz`` plus
    20 % broadband jitter, amplitude ``conditions.vibration_deg``), shadow, dirt, sparse
    texture.  Truth speed is the vehicle's over the mean ground plane.
    """
    check_range("fps", fps, 1.0, 1000.0, "Hz")
    check_range("yaw_deg_per_frame", yaw_deg_per_frame, 0.0, 10.0, "deg")
    check_range("bounce", bounce, 0.0, 0.2)
    check_range("exposure_change", exposure_change, 0.0, 0.8)
    if frames is not None:
        if frames < 2:
            raise InputError(f"frames: expected >= 2, got {frames}")
        span = abs(profile.v1_mps - profile.v0_mps)
        accel = span * fps / (frames - 1) if span > 0 else profile.accel_mps2
        profile = Profile(profile.v0_mps, profile.v1_mps, accel)
        n = frames
    elif n_frames is not None:
        if n_frames < 2:
            raise InputError(f"n_frames: expected >= 2, got {n_frames}")
        n = int(n_frames)
    else:
        n = int(profile.duration_s() * fps) + 1
    if frames is not None and not isinstance(profile, Profile):
        raise InputError("frames: only for a Profile ramp (use n_frames with a SpeedSchedule)")
    cond = conditions or FieldConditions()
    scene = GroundScene(surface, seed, mm_per_px, size, calibration=calibration,
                        implement=implement, noise_sigma=noise_sigma, texture_px=texture_px,
                        conditions=cond)
    rng = np.random.default_rng([seed if motion_seed is None else motion_seed, 1234,
                                 SURFACES.index(surface)])
    dt = 1.0 / fps
    # yaw rate: sum of three sinusoids normalised to the bound (rad/frame)
    yf = rng.uniform(0.05, 0.6, 3)
    yph = rng.uniform(0, 2 * math.pi, 3)
    ya = rng.uniform(0.5, 1.0, 3)
    ya /= ya.sum()
    yaw_max = math.radians(yaw_deg_per_frame)
    bf = rng.uniform(1.5, 3.5)
    bph = rng.uniform(0, 2 * math.pi)
    ef = rng.uniform(0.1, 0.4)
    eph = rng.uniform(0, 2 * math.pi)
    vib = math.radians(cond.vibration_deg)
    canopy_f = cond.canopy_factor()
    vrng = np.random.default_rng([seed if motion_seed is None else motion_seed, 4321])
    vf = vrng.uniform(*cond.vibration_hz, 2)
    vph = vrng.uniform(0, 2 * math.pi, 2)
    x = y = yaw = 0.0
    step = 0.0
    prev = None
    for i in range(n):
        t = i * dt
        if i > 0:
            rate = yaw_max * float(np.sum(ya * np.sin(2 * math.pi * yf * t + yph)))
            d = profile.distance(t) - profile.distance(t - dt)  # signed: < 0 in reverse
            mid_yaw = yaw + 0.5 * rate
            x += d * math.cos(mid_yaw)
            y += d * math.sin(mid_yaw)
            yaw += rate
        scale = (1.0 + bounce * math.sin(2 * math.pi * bf * t + bph)) / canopy_f
        if rng.random() < 0.03:
            step = float(rng.uniform(-0.5, 0.5)) * exposure_change
        exposure = 1.0 + exposure_change * 0.5 * math.sin(2 * math.pi * ef * t + eph) + step
        exposure = max(0.3, exposure)
        v_now = abs(profile.speed(t))
        blur_px = (v_now * exposure_time_s * exposure * 1000.0 / (mm_per_px * scale)) if blur else 0.0
        pitch = roll = 0.0
        if vib > 0:
            pitch = vib * (0.8 * math.sin(2 * math.pi * vf[0] * t + vph[0])
                           + 0.2 * float(vrng.uniform(-1.0, 1.0)))
            roll = vib * (0.8 * math.sin(2 * math.pi * vf[1] * t + vph[1])
                          + 0.2 * float(vrng.uniform(-1.0, 1.0)))
        img = scene.frame(x, y, yaw, scale, exposure, blur_px, rng, pitch, roll)
        back = profile.speed(t) < 0
        if prev is None:
            speed = v_now
            heading = 270.0 if back else 90.0
        else:
            px, py, pyaw = prev
            speed = math.hypot(x - px, y - py) / dt
            # motion direction in the previous frame's image: forward (world) -> ground moves down
            ang = math.atan2(y - py, x - px) - pyaw  # vehicle-frame direction of travel (left +)
            heading = (90.0 - math.degrees(ang)) % 360.0
            back = speed > 0 and math.cos(ang) < 0
        prev = (x, y, yaw)
        yield img, GroundTruth(i, t, x, y, yaw, scale, speed, heading, exposure, blur_px, back,
                               pitch, roll)
