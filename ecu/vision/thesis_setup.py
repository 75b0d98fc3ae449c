"""The thesis band-pass set-up, redone for our camera's colours.

The thesis segments plants by a band-pass in HSV (``plants.method = "thesis"``): hue 45-105 deg,
saturation between the frame's 33rd and 99th percentile, value between its 15th and 95th.  Those
limits are not constants of the plants: the thesis chose them for its own camera (white balance,
the sensor's colour filters, exposure) on its own fields (soil colour, how much of a frame the
crop covers).  Another camera shows the same leaves at other hues and saturations: on our real
field photos (``../shared/realdata/carrot-weed``, the colour statistics the row renderer draws
from) leaves reach hue 115-145 deg and their saturation overlaps the soil's (plant 27 / 47 / 73 %,
soil 11 / 30 / 49 % at p5 / p50 / p95), so the thesis's own limits keep about half of the leaf
pixels (vegetation IoU 0.50) and the simulated thesis system is a worse system than the thesis's.

:func:`fit_band` repeats the set-up the way a user of the thesis system sets it up for a camera:
on set-up photos with a plant mask, it chooses the limits (from :data:`GRID`) whose band-pass
mask, after the thesis's 3x3 opening, best matches the plants (mean vegetation IoU).  The method
stays the thesis's (a fixed hue band, frame-percentile saturation and value bands, the opening);
only its limits are the set-up's.  ``tools/thesis-setup`` runs it on the tune half of the real
photos and prints the ``[plants]`` lines of ``examples/thesis-vision.toml``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from ecu.sim.realset import iou
from ecu.vision.config import PlantConfig
from ecu.vision.plants import hsv_bounds, open_mask, threshold, to_hsv

__all__ = ["GRID", "BandScore", "band_iou", "fit_band", "neighbours"]

#: the limits :func:`fit_band` chooses from (deg for hue, % of the frame for saturation / value);
#: every thesis value is on the grid, so the thesis's own set-up is one of the candidates
GRID: dict[str, tuple[float, ...]] = {
    "hue_min_deg": (35.0, 40.0, 45.0, 50.0, 55.0, 60.0, 65.0, 70.0, 75.0),
    "hue_max_deg": (100.0, 105.0, 110.0, 120.0, 130.0, 140.0, 150.0, 160.0, 170.0, 180.0),
    "sat_lo_pct": (0.0, 5.0, 10.0, 20.0, 33.0),
    "val_lo_pct": (5.0, 10.0, 15.0, 20.0, 25.0),
    "val_hi_pct": (95.0, 99.0, 100.0),
}


@dataclass(frozen=True)
class BandScore:
    """One candidate: its limits (``PlantConfig`` keys) and the mean vegetation IoU."""

    limits: tuple[tuple[str, float], ...]
    iou: float

    def config(self, base: PlantConfig) -> PlantConfig:
        return base.replace(**dict(self.limits))


def band_iou(hsv_frames: Sequence[np.ndarray], truths: Sequence[np.ndarray],
             cfg: PlantConfig) -> float:
    """Mean vegetation IoU of the band-pass ``cfg`` (thesis method) on frames already in HSV
    (:func:`ecu.vision.plants.to_hsv`) against their plant masks."""
    vals = []
    for hsv, truth in zip(hsv_frames, truths):
        lower, upper = hsv_bounds(hsv, cfg)
        vals.append(iou(open_mask(threshold(hsv, lower, upper), cfg.opening_kernel_px), truth))
    return float(np.mean(vals))


def _candidates(grid: dict[str, Iterable[float]]) -> Iterable[dict[str, float]]:
    keys = list(grid)
    for vals in itertools.product(*(tuple(grid[k]) for k in keys)):
        d = dict(zip(keys, vals))
        if d.get("hue_min_deg", 0.0) < d.get("hue_max_deg", 360.0):
            yield d


def fit_band(frames_bgr: Sequence[np.ndarray], truths: Sequence[np.ndarray],
             base: PlantConfig | None = None,
             grid: dict[str, Iterable[float]] | None = None) -> list[BandScore]:
    """Every candidate of ``grid`` (default :data:`GRID`; keys are ``PlantConfig`` fields, the
    others stay ``base``'s) scored on the set-up frames (BGR ``uint8``) against their plant
    masks, best first (ties: the earlier candidate of the grid's order)."""
    base = (base or PlantConfig()).replace(method="thesis")
    hsv = [to_hsv(f) for f in frames_bgr]
    scored = []
    for i, d in enumerate(_candidates(grid or GRID)):
        s = band_iou(hsv, truths, base.replace(**d))
        scored.append((-s, i, BandScore(tuple(d.items()), s)))
    scored.sort(key=lambda x: (x[0], x[1]))
    return [b for _, _, b in scored]


def neighbours(limits: dict[str, float], grid: dict[str, tuple[float, ...]] | None = None
               ) -> dict[str, tuple[float, ...]]:
    """The sub-grid of each limit and its neighbours on ``grid`` (one step each way): a grid
    on which ``limits`` must win if it is the optimum of the full grid."""
    grid = grid or GRID
    out = {}
    for k, v in limits.items():
        vals = grid[k]
        i = vals.index(v)
        out[k] = vals[max(0, i - 1): i + 2]
    return out
