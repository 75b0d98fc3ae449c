"""Synthetic row-camera scenes with ground truth.

What a downward row camera sees: soil with a multi-scale texture, clods (shaded lumps), stones
and a little straw residue; a crop row of soy (trifoliate leaves) or corn (strap leaves) at one
of four growth stages (crop height 0-5, 5-10, 10-15, >15 cm), with gaps; weeds (broadleaf and
grass) between the rows at low / medium / high density; leaf shadows on the soil; and, per frame,
uneven light (implement shadows, over- and under-exposure, a blue shift in very bright or low
light), camera noise and motion blur at a given speed.

Geometry matches the vision defaults: frames are BGR ``uint8`` 240 x 320 with travel along
image x (column index grows with along-track distance) and the lateral axis along image y
(row index grows with lateral position), 0.2 cm/px.  Ground truth uses the detector's index
convention: a row whose centre line lies on pixel index ``c`` (pixel ``i`` centred at ``i``) has
``true_offset_cm = (c - H / 2) * cm_per_px``.

Speed: :class:`RowField` pre-renders a long ground strip once (plants placed in field
coordinates, tiled with period ``length_m``), and :meth:`RowField.frame` only crops a window and
applies light, noise and blur (about 1 ms).  Everything is deterministic from the seed.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Iterator

import cv2
import numpy as np

from ecu.errors import InputError

log = logging.getLogger(__name__)

__all__ = ["CROPS", "STAGES", "WEEDS", "LIGHTS", "SceneParams", "RowField", "render_row_scene",
           "row_test_set", "row_pair_test_set", "stage_name", "Light"]

CROPS = ("soy", "corn")
STAGES = ("0-5", "5-10", "10-15", ">15")
WEEDS = ("none", "low", "medium", "high")
LIGHTS = ("normal", "shadow", "over", "under", "blue_bright", "blue_low")
#: weeds per square metre between the rows
WEED_DENSITY_PER_M2 = {"none": 0.0, "low": 8.0, "medium": 25.0, "high": 70.0}
FRAME_H, FRAME_W = 240, 320


def stage_name(stage: str | float) -> str:
    """A stage key of :data:`STAGES` from a key or a crop height in cm."""
    if isinstance(stage, str):
        if stage not in STAGES:
            raise InputError(f"stage: expected one of {', '.join(STAGES)} or a height in cm, got {stage!r}")
        return stage
    h = float(stage)
    if not (0.0 <= h <= 200.0):
        raise InputError(f"stage_cm: expected 0..200 cm, got {stage!r}")
    return "0-5" if h < 5 else "5-10" if h < 10 else "10-15" if h < 15 else ">15"


@dataclass(frozen=True)
class Light:
    """Per-frame light: channel gains (B, G, R) for exposure and colour cast, an implement
    shadow (darkening factor in the shadow, 1 = none) and noise (sigma in grey levels)."""

    gain_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    shadow: float = 1.0
    noise_sigma: float = 3.0

    @staticmethod
    def named(name: str) -> "Light":
        """The light case ``name`` of :data:`LIGHTS`."""
        table = {
            "normal": Light((1.0, 1.0, 1.0), 1.0, 3.0),
            "shadow": Light((1.0, 1.0, 1.0), 0.38, 3.0),
            "over": Light((1.75, 1.75, 1.75), 1.0, 3.0),
            "under": Light((0.42, 0.42, 0.42), 1.0, 4.0),
            "blue_bright": Light((1.65, 1.5, 1.38), 1.0, 3.0),
            "blue_low": Light((0.5, 0.45, 0.4), 1.0, 4.0),
        }
        if name not in table:
            raise InputError(f"light: expected one of {', '.join(LIGHTS)}, got {name!r}")
        return table[name]


@dataclass(frozen=True)
class SceneParams:
    """One test scene: field, camera position and light.

    ``camera_lateral_cm``: camera centre relative to the nominal row line (+ = larger lateral
    index); ``along_m``: along-track position; ``speed_mps`` and ``exposure_s`` give the motion
    blur length.
    """

    crop: str = "soy"
    stage: str = "5-10"
    weeds: str = "medium"
    light: str = "normal"
    camera_lateral_cm: float = 0.0
    along_m: float = 0.0
    speed_mps: float = 1.5
    exposure_s: float = 0.003
    travel_axis: str = "x"


#: Colour statistics of real field photos (carrot-weed, the tune half, at 320 x 240), which the
#: renderer draws from so that rendered scenes look like the field to a colour threshold:
#: plant pixels hue p5 / p50 / p95 68 / 88 / 116 deg, saturation 27 / 47 / 73 %, value
#: 36 / 55 / 76 %; soil hue 6..26 deg (median 22), saturation 11 / 30 / 49 %, value
#: 16 / 41 / 68 %, grey-level standard deviation 35 (clods, residue and their shadows).
#: (mean, standard deviation) of each, per plant or per field; hue in deg, the rest 0..1.
PLANT_HUE_DEG = (88.0, 14.0)
PLANT_SAT = (0.48, 0.14)
SOIL_HUE_DEG = (20.0, 5.0)
SOIL_SAT = (0.30, 0.05)
SOIL_VAL = (0.45, 0.05)
SOIL_TEXTURE = 0.6       # relative luminance amplitude of the soil texture (real grey sd ~35)


def _hsv_bgr(hue_deg: float, sat: float, val: float) -> np.ndarray:
    """BGR (float64, 0..255) of one HSV colour (hue in deg, saturation and value 0..1)."""
    px = np.array([[[hue_deg % 360.0, sat, val]]], np.float32)   # float HSV: 0..360, 0..1
    return 255.0 * cv2.cvtColor(px, cv2.COLOR_HSV2BGR).reshape(3).astype(np.float64)


def _plant_colour(rng: np.random.Generator, value: float) -> np.ndarray:
    """A plant's base leaf colour (BGR 0..255): hue and saturation drawn from the real-photo
    statistics (PLANT_HUE_DEG, PLANT_SAT), value ``value`` (0..1) times 0.85..1.15."""
    h = float(np.clip(rng.normal(*PLANT_HUE_DEG), 55.0, 150.0))
    sat = float(np.clip(rng.normal(*PLANT_SAT), 0.12, 0.9))
    return _hsv_bgr(h, sat, float(np.clip(value * rng.uniform(0.85, 1.15), 0.05, 1.0)))


def _noise_field(rng: np.random.Generator, h: int, w: int, scales_px: tuple[float, ...],
                 weights: tuple[float, ...]) -> np.ndarray:
    """Multi-octave smooth noise (float32, about zero mean) of shape (h, w): for each scale, a
    random grid with that spacing (px) resized up with cubic interpolation, times its weight."""
    out = np.zeros((h, w), np.float32)
    for s, wt in zip(scales_px, weights):
        gh, gw = max(2, int(math.ceil(h / s))), max(2, int(math.ceil(w / s)))
        g = rng.standard_normal((gh, gw)).astype(np.float32)
        out += wt * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
    return out


class RowField:
    """A pre-rendered ground strip along one crop row, tiled every ``length_m``.

    ``crop`` soy|corn; ``stage`` a key of :data:`STAGES` or a crop height in cm; ``weeds`` a key
    of :data:`WEEDS`; ``cm_per_px`` ground resolution; ``lateral_range_cm`` the largest
    |camera lateral position| that :meth:`frame` accepts; ``meander_cm`` amplitude of the row's
    slow lateral wander (one period per strip; ``meander_phase`` radians, share it between
    parallel rows); ``plant_jitter_cm`` lateral scatter of plants about the row line;
    ``gap_rate`` gaps (missing plants, 12..40 cm long) per metre of row; ``keep_crop_cover``
    keeps the crop plants' cover of every pixel (weeds excluded) for :meth:`crop_cover`, to
    measure a segmentation on the crop alone (off by default: one more byte per strip pixel).
    """

    def __init__(self, crop: str = "soy", stage: str | float = "5-10", weeds: str = "medium",
                 seed: int = 0, row_spacing_cm: float = 76.0, cm_per_px: float = 0.2,
                 length_m: float = 8.0, lateral_range_cm: float = 30.0, meander_cm: float = 1.5,
                 meander_phase: float | None = None, plant_jitter_cm: float | None = None,
                 gap_rate: float = 0.3, frame_size: tuple[int, int] = (FRAME_H, FRAME_W),
                 keep_crop_cover: bool = False) -> None:
        if crop not in CROPS:
            raise InputError(f"crop: expected one of {', '.join(CROPS)}, got {crop!r}")
        if weeds not in WEEDS:
            raise InputError(f"weeds: expected one of {', '.join(WEEDS)}, got {weeds!r}")
        if not (0.01 <= cm_per_px <= 5.0):
            raise InputError(f"cm_per_px: expected 0.01..5 cm/px, got {cm_per_px!r}")
        min_len = frame_size[1] * cm_per_px / 100.0
        if not (min_len <= length_m <= 200.0):
            raise InputError(f"length_m: expected {min_len:g}..200 m (at least one frame), "
                             f"got {length_m!r}")
        self.crop, self.stage, self.weeds, self.seed = crop, stage_name(stage), weeds, int(seed)
        self.cm_per_px = float(cm_per_px)
        self.row_spacing_cm = float(row_spacing_cm)
        self.lateral_range_cm = float(lateral_range_cm)
        self.h, self.w = frame_size
        rng = np.random.default_rng(self.seed)
        self._rng_frames = np.random.default_rng(self.seed + 7919)
        px = self.cm_per_px
        self.period_px = int(round(length_m * 100.0 / px))
        self.length_m = self.period_px * px / 100.0
        self.margin_px = int(math.ceil(self.lateral_range_cm / px)) + 2
        self.strip_h = self.h + 2 * self.margin_px
        self.strip_w = self.period_px + self.w
        # lateral index (strip) of the nominal row line (lateral 0)
        self.row_index0 = self.strip_h / 2.0
        phase = rng.uniform(0, 2 * math.pi) if meander_phase is None else meander_phase
        x_cm = np.arange(self.strip_w) * px
        self.row_line_cm = meander_cm * np.sin(2 * math.pi * x_cm / (self.period_px * px) + phase)
        if plant_jitter_cm is None:
            plant_jitter_cm = 0.6 if crop == "soy" else 0.4
        self._crop_cover: np.ndarray | None = None
        self._keep_crop_cover = keep_crop_cover
        self._render(rng, plant_jitter_cm, gap_rate)
        self._prepare_frame_effects(rng)

    # ----------------------------------------------------------------- pre-render
    def _render(self, rng: np.random.Generator, jitter_cm: float, gap_rate: float) -> None:
        H, W, P, px = self.strip_h, self.strip_w, self.period_px, self.cm_per_px
        # soil: brown base with multi-scale texture (periodic along x)
        tex = _noise_field(rng, H, P, (60.0, 15.0, 4.0, 1.5), (0.45, 0.35, 0.25, 0.2))
        moist = _noise_field(rng, H, P, (250.0,), (1.0,))
        base = _hsv_bgr(rng.normal(*SOIL_HUE_DEG), float(np.clip(rng.normal(*SOIL_SAT), 0.1, 0.6)),
                        float(np.clip(rng.normal(*SOIL_VAL), 0.25, 0.7))).astype(np.float32)
        lum = np.maximum(0.2, 1.0 + SOIL_TEXTURE * tex + 0.12 * moist)
        soil = base[None, None, :] * lum[..., None]
        soil[..., 0] *= 1.0 + 0.05 * moist  # wetter soil slightly cooler
        soil = np.clip(soil, 0, 255)
        soil = np.concatenate([soil, soil[:, : self.w]], axis=1)
        # clods, stones, straw: drawn on the tiled strip at x and x + P
        n_clods = int(P * H * px * px / 100.0 * rng.uniform(1.5, 3.0))  # per 100 cm^2
        for _ in range(n_clods):
            x, y = rng.uniform(0, P), rng.uniform(0, H)
            r = rng.uniform(0.4, 3.0) / px
            ang = rng.uniform(0, 180)
            c = base * rng.uniform(0.7, 1.15)
            for xx in (x, x + P):
                if xx - 2 * r < W:
                    self._ellipse(soil, xx, y, r, r * rng.uniform(0.5, 0.9), ang, c * 0.55, dy=r * 0.25)
                    self._ellipse(soil, xx, y, r * 0.9, r * 0.7, ang, c * 1.12)
        for _ in range(int(n_clods * 0.08)):
            x, y, r = rng.uniform(0, P), rng.uniform(0, H), rng.uniform(0.3, 1.2) / px
            g = rng.uniform(90, 150)
            c = np.array([g, g * 1.02, g * 1.05])
            for xx in (x, x + P):
                if xx - 2 * r < W:
                    self._ellipse(soil, xx, y, r, r * 0.7, rng.uniform(0, 180), c)
        for _ in range(int(P * px / 100.0 * 6)):  # straw pieces per metre of strip
            x, y = rng.uniform(0, P), rng.uniform(0, H)
            L = rng.uniform(1.0, 5.0) / px
            a = rng.uniform(0, math.pi)
            c = np.array([110, 165, 190], np.float64) * rng.uniform(0.8, 1.1)
            for xx in (x, x + P):
                p0 = (xx - L / 2 * math.cos(a), y - L / 2 * math.sin(a))
                p1 = (xx + L / 2 * math.cos(a), y + L / 2 * math.sin(a))
                cv2.line(soil, _pt(p0), _pt(p1), tuple(float(v) for v in c),
                         max(1, int(round(0.25 / px))), cv2.LINE_AA, 4)

        plants = np.zeros((H, W, 3), np.float32)
        alpha = np.zeros((H, W), np.float32)
        # crop row: plant positions along x (cm), with gaps
        spacing = 4.0 if self.crop == "soy" else 16.0
        xs = []
        x = rng.uniform(0, spacing)
        gaps = []
        L_cm = P * px
        g = rng.exponential(100.0 / max(gap_rate, 1e-6))
        while g < L_cm:
            gaps.append((g, g + rng.uniform(12.0, 40.0)))
            g += rng.exponential(100.0 / max(gap_rate, 1e-6))
        while x < L_cm:
            if not any(a <= x < b for a, b in gaps) and rng.random() > 0.05:
                xs.append(x)
            x += spacing * rng.uniform(0.6, 1.4) if self.crop == "soy" else spacing * rng.uniform(0.85, 1.15)
        self.plant_x_cm = np.array(xs)
        plant_y: list[float] = []
        for rows_off in (-self.row_spacing_cm, 0.0, self.row_spacing_cm):
            for xc in xs:
                kx = int(xc / px)
                yc_cm = rows_off + self.row_line_cm[min(kx, W - 1)] + rng.normal(0, jitter_cm)
                if rows_off == 0.0:
                    plant_y.append(yc_cm)
                yi = self.row_index0 + yc_cm / px
                if yi < -60 / px or yi > H + 60 / px:
                    continue
                for xx in (xc / px, xc / px + P, xc / px - P):
                    if -60 / px < xx < W + 60 / px:
                        state = rng.bit_generator.state
                        self._plant(plants, alpha, xx, yi, rng)
                        rng.bit_generator.state = state
                self._plant(np.zeros((1, 1, 3), np.float32), np.zeros((1, 1), np.float32), -1e6, -1e6, rng)
        if self._keep_crop_cover:   # the crop alone, before the weeds are drawn (255 = full)
            self._crop_cover = np.clip(alpha * 255.0 + 0.5, 0, 255).astype(np.uint8)
            self._crop_cover[:, P:] = self._crop_cover[:, : self.w]
        # weeds: uniform between the rows (and in them)
        #: the centre row's plants: lateral position (cm, strip frame, lateral 0 = nominal row
        #: line) of each plant at ``plant_x_cm``; weeds: along-track and lateral cm (same frame)
        self.plant_y_cm = np.array(plant_y)
        n_weeds = rng.poisson(WEED_DENSITY_PER_M2[self.weeds] * (P * px / 100.0) * (H * px / 100.0))
        weed_xy: list[tuple[float, float]] = []
        for _ in range(n_weeds):
            x, y = rng.uniform(0, P), rng.uniform(0, H)
            weed_xy.append((x * px, (y - self.row_index0) * px))
            state = rng.bit_generator.state
            for xx in (x, x + P, x - P):
                rng.bit_generator.state = state
                self._weed(plants, alpha, xx, y, rng)
        self.weed_xy_cm = np.array(weed_xy).reshape(-1, 2)
        # leaf shadows on the soil (sun from one side), then composite
        sh = cv2.GaussianBlur(alpha, (0, 0), 0.8 / px)
        M = np.float32([[1, 0, 0.9 / px], [0, 1, 0.6 / px]])
        sh = cv2.warpAffine(sh, M, (W, H), borderMode=cv2.BORDER_REPLICATE)
        soil *= (1.0 - 0.45 * sh)[..., None]
        # leaf-scale luminance texture on the plants
        leaf_tex = 1.0 + 0.10 * _noise_field(rng, H, P, (3.0, 1.0), (0.7, 0.5))
        leaf_tex = np.concatenate([leaf_tex, leaf_tex[:, : self.w]], axis=1)
        a = alpha[..., None]
        img = soil * (1.0 - a) + plants * leaf_tex[..., None]
        self.strip = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        self.strip[:, P:] = self.strip[:, : self.w]  # exact tiling

    @staticmethod
    def _ellipse(img: np.ndarray, x: float, y: float, a: float, b: float, ang: float,
                 color: np.ndarray, dy: float = 0.0) -> None:
        s = 4  # sub-pixel shift bits
        cv2.ellipse(img, (int(x * 16), int((y + dy) * 16)), (max(1, int(a * 16)), max(1, int(b * 16))),
                    float(ang), 0, 360, tuple(float(v) for v in color), -1, cv2.LINE_AA, s)

    def _leaf(self, plants: np.ndarray, alpha: np.ndarray, x: float, y: float, length: float,
              width: float, ang: float, color: np.ndarray, kind: str) -> None:
        """One leaf from its base (x, y) outwards at angle ``ang`` (rad), sizes in px."""
        ca, sa = math.cos(ang), math.sin(ang)
        if kind == "oval":
            cx, cy = x + ca * length / 2, y + sa * length / 2
            self._ellipse(plants, cx, cy, length / 2, width / 2, math.degrees(ang), color)
            self._ellipse(alpha, cx, cy, length / 2, width / 2, math.degrees(ang), np.array([1.0]))
            vein = tuple(float(v) for v in color * 1.18)
            cv2.line(plants, _pt((x, y)), _pt((x + ca * length * 0.9, y + sa * length * 0.9)), vein,
                     1, cv2.LINE_AA, 4)
        else:  # strap (corn / grass): tapered, slightly curved polygon
            n = 6
            bend = self._bend
            pts_l, pts_r = [], []
            for i in range(n + 1):
                t = i / n
                w = width / 2 * (1.0 - t ** 2 * 0.85) * (0.6 + 0.4 * min(1.0, t * 4))
                d = length * t
                cb = bend * t * t * length
                px_, py_ = x + ca * d - sa * cb, y + sa * d + ca * cb
                pts_l.append((px_ - sa * w, py_ + ca * w))
                pts_r.append((px_ + sa * w, py_ - ca * w))
            poly = np.array([_pt(p) for p in pts_l + pts_r[::-1]], np.int32)
            cv2.fillPoly(plants, [poly], tuple(float(v) for v in color), cv2.LINE_AA, 4)
            cv2.fillPoly(alpha, [poly], 1.0, cv2.LINE_AA, 4)
            mid = np.array([_pt(((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)) for a, b in zip(pts_l, pts_r)], np.int32)
            cv2.polylines(plants, [mid], False, tuple(float(v) for v in color * 1.15), 1, cv2.LINE_AA, 4)

    def _plant(self, plants: np.ndarray, alpha: np.ndarray, x: float, y: float,
               rng: np.random.Generator) -> None:
        px = self.cm_per_px
        st = STAGES.index(self.stage)
        vigour = rng.uniform(0.7, 1.3)
        if self.crop == "soy":
            base = _plant_colour(rng, 0.49)
            if st == 0:
                # cotyledons and the unifoliate pair: (angle offset rad, length cm, width cm)
                leaves = [(0.0, 1.5, 1.0), (math.pi, 1.5, 1.0), (math.pi / 2, 2.2, 1.5),
                          (-math.pi / 2, 2.2, 1.5)]
            else:
                n_tri = (1, 3, 5)[st - 1]
                size = (2.8, 4.5, 6.5)[st - 1]
                leaves = [(0.0, size * 0.55, size * 0.4), (math.pi, size * 0.55, size * 0.4)]
                for _ in range(n_tri):
                    a0 = rng.uniform(0, 2 * math.pi)
                    for j, da in enumerate((-0.55, 0.0, 0.55)):
                        leaves.append((a0 + da, size * (1.0 if j == 1 else 0.85), size * 0.55))
            a_rot = rng.uniform(0, 2 * math.pi)
            for da, Lc, Wc in leaves:
                c = base * rng.uniform(0.8, 1.2)
                ang = a_rot + da + rng.normal(0, 0.2)
                off = rng.uniform(0.1, 0.6) / px if st > 0 else 0.0
                self._leaf(plants, alpha, x + math.cos(ang) * off, y + math.sin(ang) * off,
                           Lc * vigour / px, Wc * vigour / px, ang, c, "oval")
        else:
            base = _plant_colour(rng, 0.59)
            n = (2, 4, 6, 8)[st]
            length = (4.5, 8.0, 13.0, 22.0)[st]
            width = (1.0, 1.6, 2.4, 3.4)[st]
            a0 = rng.uniform(0, 2 * math.pi)
            for k in range(n):
                ang = a0 + (math.pi if k % 2 else 0.0) + rng.normal(0, 0.35)
                self._bend = rng.normal(0, 0.15)
                Lk = length * vigour * (0.5 + 0.5 * (k + 1) / n)
                c = base * rng.uniform(0.85, 1.15)
                self._leaf(plants, alpha, x, y, Lk / px, width * vigour / px, ang, c, "strap")

    _bend = 0.0

    def _weed(self, plants: np.ndarray, alpha: np.ndarray, x: float, y: float,
              rng: np.random.Generator) -> None:
        px = self.cm_per_px
        if rng.random() < 0.6:  # broadleaf rosette
            size = rng.uniform(0.5, 2.0)
            base = _plant_colour(rng, rng.uniform(0.43, 0.67))
            n = int(rng.integers(2, 7))
            a0 = rng.uniform(0, 2 * math.pi)
            for k in range(n):
                ang = a0 + 2 * math.pi * k / n + rng.normal(0, 0.2)
                self._leaf(plants, alpha, x, y, size / px, size * 0.6 / px, ang,
                           base * rng.uniform(0.85, 1.15), "oval")
        else:  # grass weed
            n = int(rng.integers(1, 5))
            base = _plant_colour(rng, rng.uniform(0.47, 0.67))
            for _ in range(n):
                self._bend = rng.normal(0, 0.2)
                self._leaf(plants, alpha, x, y, rng.uniform(1.5, 6.0) / px, rng.uniform(0.2, 0.5) / px,
                           rng.uniform(0, 2 * math.pi), base * rng.uniform(0.85, 1.15), "strap")

    def _prepare_frame_effects(self, rng: np.random.Generator) -> None:
        h, w = self.h, self.w
        n = rng.standard_normal((h + 64, w + 64, 3)).astype(np.float32)
        self._noise_pos = np.clip(n * 16.0, 0, 255).astype(np.uint8)  # sigma 16 units, scaled later
        self._noise_neg = np.clip(-n * 16.0, 0, 255).astype(np.uint8)
        # implement shadows in image coordinates: soft-edged half planes at several angles
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        self._shadow_masks = []
        self._shadow_cache: dict = {}
        for _ in range(6):
            ang = rng.uniform(0, 2 * math.pi)
            d = (xx - w / 2) * math.cos(ang) + (yy - h / 2) * math.sin(ang) - rng.uniform(-60, 60)
            m = 1.0 / (1.0 + np.exp(-d / rng.uniform(3.0, 12.0)))  # 1 = in shadow
            self._shadow_masks.append(m.astype(np.float32))

    def _shadow_u8(self, k: int, shadow: float) -> np.ndarray:
        """Cached uint8 (x 1/255) multiplier image of shadow mask ``k`` at darkening ``shadow``;
        the shadowed part is lit by skylight, so it is also bluer."""
        key = (k, round(shadow, 4))
        out = self._shadow_cache.get(key)
        if out is None:
            f = 1.0 - (1.0 - shadow) * self._shadow_masks[k]
            tint = np.stack([f * (1.0 + 0.10 * (1 - f)), f, f * (1.0 - 0.08 * (1 - f))], axis=-1)
            out = self._shadow_cache[key] = np.clip(tint * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return out

    # ----------------------------------------------------------------- per frame
    def true_offset_cm(self, camera_lateral_cm: float, along_track_m: float) -> float:
        """The true row offset the frame at this pose shows (cm, detector sign convention)."""
        j0, k0, c_used = self._window(camera_lateral_cm, along_track_m)
        r = float(self.row_line_cm[k0:k0 + self.w].mean())
        return r - c_used

    def _window(self, camera_lateral_cm: float, along_track_m: float) -> tuple[int, int, float]:
        if not (abs(camera_lateral_cm) <= self.lateral_range_cm):
            raise InputError(f"camera_lateral_cm: expected -{self.lateral_range_cm:g}.."
                             f"{self.lateral_range_cm:g} cm, got {camera_lateral_cm!r}")
        px = self.cm_per_px
        s = int(round(camera_lateral_cm / px))
        # strip index of image index i: row_index0 + s + (i - h/2); crop start at i = 0
        j0 = int(round(self.row_index0 - self.h / 2.0)) + s
        k0 = int(round(along_track_m * 100.0 / px)) % self.period_px
        # exact lateral of the image centre: strip index j0 + h/2 -> (j0 + h/2 - row_index0) * px
        c_used = (j0 + self.h / 2.0 - self.row_index0) * px
        return j0, k0, c_used

    def crop_cover(self, camera_lateral_cm: float, along_track_m: float) -> np.ndarray:
        """The crop plants' cover (``float32`` 0..1, weeds excluded) of each pixel of the frame
        :meth:`frame` gives at this pose (no yaw, before blur, light and noise).  Needs
        ``keep_crop_cover=True``."""
        if self._crop_cover is None:
            raise InputError("crop_cover: expected a RowField made with keep_crop_cover=True")
        j0, k0, _ = self._window(camera_lateral_cm, along_track_m)
        return self._crop_cover[j0:j0 + self.h, k0:k0 + self.w].astype(np.float32) / 255.0

    def frame(self, camera_lateral_cm: float, along_track_m: float, speed_mps: float = 0.0,
              light: str | Light = "normal", rng: np.random.Generator | None = None,
              exposure_s: float = 0.003, shadow_index: int | None = None,
              yaw_rad: float = 0.0, row_step: int = 1) -> tuple[np.ndarray, float]:
        """(BGR ``uint8`` frame h x w, true row offset in cm) for a camera at lateral
        ``camera_lateral_cm`` (relative to the nominal row line) and along-track
        ``along_track_m``; motion blur over ``speed_mps * exposure_s``; ``rng`` drives noise and
        the choice of shadow (the field's own generator when None).  ``yaw_rad``: the camera
        turned about its image centre (index ``(w/2, h/2)``), + = its travel axis towards the
        larger lateral index (:mod:`ecu.vision.orientation`); the true offset is then the
        distance to the row along the camera's turned lateral axis.

        ``row_step`` > 1 renders only every ``row_step``-th image row (0, row_step, ...), each
        exactly as the full frame has it (blur, light and noise act along rows or per pixel;
        the same random draws), and leaves the other rows black: for a frame of which only a
        sub-sample is read (the simulator's frames that no control step will see, of which
        only the camera checks' every 8th row and column is).  Not with ``yaw_rad``."""
        rng = self._rng_frames if rng is None else rng
        lt = Light.named(light) if isinstance(light, str) else light
        j0, k0, c_used = self._window(camera_lateral_cm, along_track_m)
        rs = int(row_step)
        if rs < 1 or (rs > 1 and yaw_rad):
            raise InputError(f"row_step: expected 1, or >= 1 without yaw_rad, got {row_step!r}")
        if yaw_rad:
            # turned: the window is resampled anyway, at the exact (sub-pixel) camera position
            fr = camera_lateral_cm / self.cm_per_px - round(camera_lateral_cm / self.cm_per_px)
            fc = along_track_m * 100.0 / self.cm_per_px - round(along_track_m * 100.0 / self.cm_per_px)
            img = self._turned(j0, k0, yaw_rad, fr, fc)
            c_used += fr * self.cm_per_px
            own = True
        else:
            img = self.strip[j0:j0 + self.h:rs, k0:k0 + self.w]
            own = False   # a view of the strip: the first step below makes the frame's array
        # each step works in the frame's own array once there is one (the same bytes as a
        # new array per step, without a frame-sized temporary for each)
        blur_px = int(round(abs(speed_mps) * exposure_s * 100.0 / self.cm_per_px))
        if blur_px >= 2:
            img = cv2.blur(img, (blur_px, 1), dst=img if own else None)
            own = True
        if lt.shadow < 1.0:
            m = (int(rng.integers(len(self._shadow_masks))) if shadow_index is None
                 else shadow_index % len(self._shadow_masks))
            img = cv2.multiply(img, self._shadow_u8(m, lt.shadow)[::rs], dst=img if own else None,
                               scale=1.0 / 255.0)
            own = True
        if lt.gain_bgr != (1.0, 1.0, 1.0):
            img = cv2.multiply(img, lt.gain_bgr + (0.0,), dst=img if own else None)
            own = True
        if not own:
            img = img.copy()
        if lt.noise_sigma > 0:
            oy, ox = int(rng.integers(64)), int(rng.integers(64))
            sc = lt.noise_sigma / 16.0
            pos = self._noise_pos[oy:oy + self.h:rs, ox:ox + self.w]
            neg = self._noise_neg[63 - oy:63 - oy + self.h:rs, 63 - ox:63 - ox + self.w]
            cv2.addWeighted(img, 1.0, pos, sc, 0.0, dst=img)
            cv2.addWeighted(img, 1.0, neg, -sc, 0.0, dst=img)
        if rs > 1:
            full = np.zeros((self.h, self.w, 3), np.uint8)
            full[::rs] = img
            img = full
        r = float(self.row_line_cm[k0:k0 + self.w].mean())
        return img, (r - c_used) / math.cos(yaw_rad)

    def _turned(self, j0: int, k0: int, yaw_rad: float, frac_row: float = 0.0,
                frac_col: float = 0.0) -> np.ndarray:
        """The h x w window at (j0 + frac_row, k0 + frac_col) turned by ``yaw_rad`` about its
        centre: image index (u, v) shows the strip at ``(k0 + frac_col + w/2, j0 + frac_row +
        h/2) + R (u - w/2, v - h/2)`` with ``R = [[cos, -sin], [sin, cos]]`` (columns along
        travel wrap with the strip's period)."""
        h, w = self.h, self.w
        r, s = math.cos(yaw_rad), math.sin(yaw_rad)
        pad = int(math.ceil(max(h, w) / 2.0 * abs(s) + (1.0 - r) * max(h, w) / 2.0)) + 2
        cols = (k0 - pad + np.arange(w + 2 * pad)) % self.period_px
        r0, r1 = max(0, j0 - pad), min(self.strip_h, j0 + h + pad)
        sub = np.take(self.strip[r0:r1], cols, axis=1)
        cx, cy = pad + frac_col + w / 2.0, j0 + frac_row + h / 2.0 - r0   # centre in ``sub``
        m = np.float64([[r, -s, cx - r * w / 2.0 + s * h / 2.0],
                        [s, r, cy - s * w / 2.0 - r * h / 2.0]])
        return cv2.warpAffine(sub, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_REPLICATE)


def _pt(p: tuple[float, float]) -> tuple[int, int]:
    """Point for cv2 drawing with shift=4 (1/16 px)."""
    return int(round(p[0] * 16)), int(round(p[1] * 16))


_FIELD_CACHE: dict[tuple, RowField] = {}


def _field(crop: str, stage: str, weeds: str, seed: int, length_m: float = 3.0,
           meander_phase: float | None = None) -> RowField:
    key = (crop, stage, weeds, seed, length_m, meander_phase)
    f = _FIELD_CACHE.get(key)
    if f is None:
        if len(_FIELD_CACHE) > 64:
            _FIELD_CACHE.clear()
        f = _FIELD_CACHE[key] = RowField(crop, stage, weeds, seed=seed, length_m=length_m,
                                         meander_phase=meander_phase)
    return f


def render_row_scene(params: SceneParams, seed: int) -> tuple[np.ndarray, float]:
    """One scene: (BGR ``uint8`` frame, true offset cm).  Deterministic from ``seed``.

    With ``travel_axis='y'`` the frame is transposed (320 x 240, travel along image y).
    """
    f = _field(params.crop, stage_name(params.stage), params.weeds, seed)
    rng = np.random.default_rng(seed * 1_000_003 + 17)
    img, truth = f.frame(params.camera_lateral_cm, params.along_m, params.speed_mps, params.light,
                         rng=rng, exposure_s=params.exposure_s)
    if params.travel_axis == "y":
        img = np.ascontiguousarray(img.transpose(1, 0, 2))
    elif params.travel_axis != "x":
        raise InputError(f"travel_axis: expected one of x, y, got {params.travel_axis!r}")
    return img, truth


def row_test_set(frames_per_condition: int = 4, seed: int = 0, crops: tuple[str, ...] = CROPS,
                 stages: tuple[str, ...] = STAGES, weeds: tuple[str, ...] = ("low", "medium", "high"),
                 lights: tuple[str, ...] = LIGHTS, max_lateral_cm: float = 12.0,
                 ) -> Iterator[tuple[SceneParams, np.ndarray, float]]:
    """Scenes across every crop, stage, weed density and light: yields (params, frame, truth).

    Camera lateral positions are uniform in +-``max_lateral_cm``, along-track positions uniform
    over the field, speeds 0.5..3.5 m/s; all deterministic from ``seed``.
    """
    rng = np.random.default_rng(seed)
    for crop in crops:
        for st in stages:
            for wd in weeds:
                fseed = int(rng.integers(1 << 30))
                f = _field(crop, st, wd, fseed)
                for lt in lights:
                    for _ in range(frames_per_condition):
                        p = SceneParams(crop, st, wd, lt, float(rng.uniform(-max_lateral_cm, max_lateral_cm)),
                                        float(rng.uniform(0, f.length_m)), float(rng.uniform(0.5, 3.5)))
                        img, truth = f.frame(p.camera_lateral_cm, p.along_m, p.speed_mps, lt,
                                             rng=rng, exposure_s=p.exposure_s)
                        yield p, img, truth


def row_pair_test_set(frames_per_condition: int = 1, seed: int = 0, crops: tuple[str, ...] = CROPS,
                      stages: tuple[str, ...] = STAGES,
                      weeds: tuple[str, ...] = ("low", "medium", "high"),
                      lights: tuple[str, ...] = LIGHTS, max_lateral_cm: float = 12.0,
                      ) -> Iterator[tuple[SceneParams, np.ndarray, np.ndarray, float]]:
    """Two-camera scenes: yields (params, left frame, right frame, true offset cm).

    The left and right cameras look at two different rows (two fields of the same crop, stage
    and weeds with their own seeds, so plants, gaps and weeds differ) from the same implement
    pose; the rows are parallel (shared meander phase), so both frames show the same true
    offset (returned: their mean, equal to within rounding).
    """
    rng = np.random.default_rng(seed)
    for crop in crops:
        for st in stages:
            for wd in weeds:
                s1, s2 = int(rng.integers(1 << 30)), int(rng.integers(1 << 30))
                ph = float(rng.uniform(0.0, 2.0 * math.pi))
                fl, fr = _field(crop, st, wd, s1, meander_phase=ph), _field(crop, st, wd, s2, meander_phase=ph)
                for lt in lights:
                    for _ in range(frames_per_condition):
                        p = SceneParams(crop, st, wd, lt, float(rng.uniform(-max_lateral_cm, max_lateral_cm)),
                                        float(rng.uniform(0, fl.length_m)), float(rng.uniform(0.5, 3.5)))
                        li, tl = fl.frame(p.camera_lateral_cm, p.along_m, p.speed_mps, lt,
                                          rng=rng, exposure_s=p.exposure_s)
                        ri, tr = fr.frame(p.camera_lateral_cm, p.along_m, p.speed_mps, lt,
                                          rng=rng, exposure_s=p.exposure_s)
                        yield p, li, ri, (tl + tr) / 2.0
