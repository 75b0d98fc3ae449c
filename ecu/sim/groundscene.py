"""Ground scenes with ground truth: what a downward ground camera sees while the implement moves.

A large, seamlessly periodic ground texture (procedural, multi-scale: noise, stones, blades,
residue, seedlings) is rendered through a camera that moves at a known velocity profile.  The
renderer adds the nuisances a real ground camera has: sensor noise, exposure changes, motion blur
from the exposure time, yaw (up to 2 deg/frame), bounce (scale change of up to 2 %), lens
distortion matching a calibration, and static parts of the implement in view.  Everything is
deterministic from a seed.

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
                 texture_px: int = TEXTURE_PX) -> None:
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
        self._tex = _padded_texture(surface, self.seed, self.mm_per_px, int(texture_px))
        self._period = int(texture_px)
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
              rng: np.random.Generator | None = None) -> np.ndarray:
        """Render the view with the camera centre over world point (x_m, y_m).

        ``yaw_rad`` is the vehicle heading (forward = image up), ``scale`` the footprint scale
        (bounce), ``exposure`` a brightness gain, ``blur_px`` the motion-blur length along the
        image y axis in pixels, ``rng`` picks the sensor-noise pattern (None: no noise).
        Returns uint8 BGR of shape (h, w, 3).
        """
        w, h = self.size
        p = self._period
        mm = self.mm_per_px
        # texture column = -y_world, row = -x_world (no mirror): at yaw 0 the image axes are
        # the texture axes, which keeps the warp cache-friendly.
        cx = (-y_m * 1000.0 / mm) % p + _PAD_PX
        cy = (-x_m * 1000.0 / mm) % p + _PAD_PX
        s, c = math.sin(yaw_rad), math.cos(yaw_rad)
        # texture = centre + scale * R(yaw) @ (u - w/2, v - h/2); forward (-v) is world +x.
        a00, a01 = scale * c, scale * s
        a10, a11 = -scale * s, scale * c
        u0, v0 = (w - 1) / 2.0, (h - 1) / 2.0
        if self._ideal is None:
            m = np.array([[a00, a01, cx - a00 * u0 - a01 * v0],
                          [a10, a11, cy - a10 * u0 - a11 * v0]], np.float64)
            out = cv2.warpAffine(self._tex, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_REPLICATE)
        else:
            iu, iv = self._ideal  # ideal (undistorted) pixel of each distorted pixel, float32
            du = iu - np.float32(u0)
            dv = iv - np.float32(v0)
            mx = (du * np.float32(a00) + dv * np.float32(a01)) + np.float32(cx)
            my = (du * np.float32(a10) + dv * np.float32(a11)) + np.float32(cy)
            out = cv2.remap(self._tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        k = int(round(blur_px))
        if k > 1:
            out = cv2.blur(out, (1, k))  # box blur along the direction of travel (image y)
        if self._overlay is not None:
            cv2.copyTo(self._overlay[0], self._overlay[1], out)
        if exposure != 1.0:
            out = cv2.convertScaleAbs(out, alpha=float(exposure))
        if rng is not None and self._noise_pos:
            i = int(rng.integers(len(self._noise_pos)))
            out = cv2.subtract(cv2.add(out, self._noise_pos[i]), self._noise_neg[i])
        return out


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


def ground_sequence(surface: str, profile: Profile = THESIS_PROFILE, fps: float = 25.0,
                    seed: int = 0, *, frames: int | None = None, mm_per_px: float = 1.0,
                    size: tuple[int, int] = (640, 480), yaw_deg_per_frame: float = 2.0,
                    bounce: float = 0.02, exposure_change: float = 0.3,
                    exposure_time_s: float = 0.001, blur: bool = True, calibration=None,
                    implement: bool = True, noise_sigma: float = 2.5,
                    texture_px: int = TEXTURE_PX, n_frames: int | None = None,
                    motion_seed: int | None = None) -> Iterator[tuple[np.ndarray, GroundTruth]]:
    """Yield ``(frame, truth)`` for a vehicle following ``profile``.

    ``frames`` (when given) compresses the profile so that it spans v0..v1 in that many frames;
    ``seed`` makes the texture and (unless ``motion_seed`` is given) the motion and noise.
    ``n_frames`` (when given) is the number of frames at the profile's own acceleration;
    otherwise the sequence lasts ``profile.duration_s()``.  Yaw rate is a smooth random process
    bounded by ``yaw_deg_per_frame``; bounce is a 1.5-3.5 Hz oscillation of the footprint scale
    of amplitude ``bounce``; exposure wanders by +-``exposure_change`` with occasional steps
    (auto-exposure); motion blur length = speed x exposure time x exposure gain.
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
    scene = GroundScene(surface, seed, mm_per_px, size, calibration=calibration,
                        implement=implement, noise_sigma=noise_sigma, texture_px=texture_px)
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
    x = y = yaw = 0.0
    step = 0.0
    prev = None
    for i in range(n):
        t = i * dt
        if i > 0:
            rate = yaw_max * float(np.sum(ya * np.sin(2 * math.pi * yf * t + yph)))
            d = profile.distance(t) - profile.distance(t - dt)
            mid_yaw = yaw + 0.5 * rate
            x += d * math.cos(mid_yaw)
            y += d * math.sin(mid_yaw)
            yaw += rate
        scale = 1.0 + bounce * math.sin(2 * math.pi * bf * t + bph)
        if rng.random() < 0.03:
            step = float(rng.uniform(-0.5, 0.5)) * exposure_change
        exposure = 1.0 + exposure_change * 0.5 * math.sin(2 * math.pi * ef * t + eph) + step
        exposure = max(0.3, exposure)
        v_now = profile.speed(t)
        blur_px = (v_now * exposure_time_s * exposure * 1000.0 / (mm_per_px * scale)) if blur else 0.0
        img = scene.frame(x, y, yaw, scale, exposure, blur_px, rng)
        if prev is None:
            speed = v_now
            heading = 90.0
        else:
            px, py, pyaw = prev
            speed = math.hypot(x - px, y - py) / dt
            # motion direction in the previous frame's image: forward (world) -> ground moves down
            ang = math.atan2(y - py, x - px) - pyaw  # vehicle-frame direction of travel (left +)
            heading = (90.0 - math.degrees(ang)) % 360.0
        prev = (x, y, yaw)
        yield img, GroundTruth(i, t, x, y, yaw, scale, speed, heading, exposure, blur_px)
