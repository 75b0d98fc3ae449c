"""The thesis band-pass set-up (ecu.vision.thesis_setup) on synthetic frames with known plants."""

import cv2
import numpy as np

from ecu.vision.config import PlantConfig
from ecu.vision.thesis_setup import GRID, band_iou, fit_band, neighbours


def _frames(leaf_hue_deg, n=3):
    """Brown textured soil with green discs of hue ``leaf_hue_deg``; (frames, plant masks)."""
    rng = np.random.default_rng(3)
    frames, truths = [], []
    for _ in range(n):
        hsv = np.zeros((120, 160, 3), np.uint8)
        hsv[..., 0] = 10
        hsv[..., 1] = np.clip(rng.normal(80, 15, (120, 160)), 0, 255)
        hsv[..., 2] = np.clip(rng.normal(110, 20, (120, 160)), 0, 255)
        truth = np.zeros((120, 160), np.uint8)
        for _ in range(6):
            cv2.circle(truth, (int(rng.integers(10, 150)), int(rng.integers(10, 110))),
                       int(rng.integers(5, 12)), 255, -1)
        leaf = truth > 0
        hsv[..., 0][leaf] = int(leaf_hue_deg / 2)
        hsv[..., 1][leaf] = np.clip(rng.normal(90, 15, leaf.sum()), 0, 255)   # as saturated as soil
        frames.append(cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR))
        truths.append(truth)
    return frames, truths


def test_set_up_finds_leaves_the_thesis_limits_miss():
    """Leaves at hue 125 deg (outside the thesis's 45-105) with the soil's saturation: the
    thesis's limits find almost none; the set-up's band holds the hue and drops the
    saturation cut, and keeps most."""
    frames, truths = _frames(125.0)
    hsv = [cv2.cvtColor(f, cv2.COLOR_BGR2HSV) for f in frames]
    thesis = PlantConfig(method="thesis")
    before = band_iou(hsv, truths, thesis)
    assert before < 0.1
    grid = {"hue_min_deg": (45.0, 55.0), "hue_max_deg": (105.0, 140.0),
            "sat_lo_pct": (0.0, 33.0), "val_lo_pct": (15.0,), "val_hi_pct": (95.0, 100.0)}
    ranked = fit_band(frames, truths, thesis, grid)
    assert len(ranked) == 16
    assert [b.iou for b in ranked] == sorted((b.iou for b in ranked), reverse=True)
    best = dict(ranked[0].limits)
    assert best["hue_max_deg"] == 140.0 and best["sat_lo_pct"] == 0.0
    assert ranked[0].iou > before + 0.5     # (the value band still drops the darkest 15 %)
    assert ranked[0].config(thesis).method == "thesis"


def test_set_up_keeps_the_thesis_band_for_leaves_inside_it():
    """Leaves at hue 75 deg, well inside 45-105: the narrower hue limits win when the soil
    hue is outside both; every thesis limit is a candidate of the grid."""
    for k in GRID:
        assert getattr(PlantConfig(method="thesis"), k) in GRID[k], k
    frames, truths = _frames(75.0)
    ranked = fit_band(frames, truths, PlantConfig(method="thesis"),
                      {"hue_min_deg": (45.0, 80.0), "hue_max_deg": (105.0,)})
    assert dict(ranked[0].limits)["hue_min_deg"] == 45.0     # 80 deg would cut the leaves


def test_neighbours_is_one_grid_step_each_way():
    n = neighbours({"hue_min_deg": 35.0, "val_hi_pct": 99.0})
    assert n == {"hue_min_deg": (35.0, 40.0), "val_hi_pct": (95.0, 99.0, 100.0)}
