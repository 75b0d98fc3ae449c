"""The thesis method stays selectable and unchanged: ``RowDetector`` with ``centroid='thesis'``,
``fusion_strength='column_sum'`` and the issue's plant bounds (sat 33..99 %, value 15..95 %)
agrees on rendered frames with a plain reference written here from the issue text (sorted
percentiles with numpy, a Python loop centroid, the 30 px fusion rule)."""

import cv2
import numpy as np
import pytest

from ecu.sim.rowscene import row_pair_test_set
from ecu.vision.config import PlantConfig, RowConfig
from ecu.vision.rows import FusionCase, RowDetector

THESIS_PLANTS = PlantConfig(method="thesis", sat_lo_pct=33.0, sat_hi_pct=99.0, val_lo_pct=15.0, val_hi_pct=95.0,
                            opening_kernel_px=3)
THESIS_ROWS = RowConfig(centroid="thesis", fusion_strength="column_sum", peak_percentile=95.0,
                        agree_px=30.0)


def _ref_mask(bgr):
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    h, s, v = hsv[..., 0].astype(int), hsv[..., 1], hsv[..., 2]
    s_lo, s_hi = np.percentile(s, [33.0, 99.0])
    v_lo, v_hi = np.percentile(v, [15.0, 95.0])
    keep = ((h >= 23) & (h <= 52) & (s >= s_lo) & (s <= s_hi) & (v >= v_lo) & (v <= v_hi))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    return cv2.morphologyEx(keep.astype(np.uint8) * 255, cv2.MORPH_OPEN, kernel)


def _ref_camera(mask, min_px):
    sums = (mask > 0).sum(axis=1)               # travel along x: one sum per image row
    if sums.sum() < min_px:
        return None
    thr = np.percentile(sums, 95.0)
    num = den = 0.0
    for i, s in enumerate(sums):
        if s >= thr:
            num += i * float(s)
            den += float(s)
    if den <= 0:
        return None
    c = num / den
    return (c - sums.size / 2.0) * 0.2, int(sums[int(round(c))])


def _ref_fused(left, right, min_px):
    a, b = _ref_camera(_ref_mask(left), min_px), _ref_camera(_ref_mask(right), min_px)
    if a and b:
        if abs(a[0] - b[0]) / 0.2 <= 30.0:
            return (a[0] + b[0]) / 2.0, FusionCase.MEAN
        return (a[0], FusionCase.LEFT) if a[1] >= b[1] else (b[0], FusionCase.RIGHT)
    if a:
        return a[0], FusionCase.LEFT_ONLY
    if b:
        return b[0], FusionCase.RIGHT_ONLY
    return None, FusionCase.NONE


@pytest.fixture(scope="module")
def pairs():
    return [(l, r) for _, l, r, _ in row_pair_test_set(1, seed=11, stages=("0-5", ">15"),
                                                       weeds=("high",),
                                                       lights=("normal", "shadow", "over"))]


def test_thesis_mode_matches_plain_reference(pairs):
    det = RowDetector(THESIS_PLANTS, THESIS_ROWS)
    cases = set()
    for left, right in pairs:
        f = det.estimate(left, right)
        ref, case = _ref_fused(left, right, THESIS_ROWS.min_plant_px)
        assert f.case == case
        cases.add(case)
        if ref is None:
            assert not f.valid
        else:
            assert f.offset_cm == pytest.approx(ref, abs=1e-9)
    assert FusionCase.MEAN in cases          # the set exercises the fusion rule


def test_thesis_example_config_selects_the_thesis_pipeline():
    """examples/thesis-vision.toml (named in the README) sets what this reference checks."""
    from pathlib import Path

    from ecu.config import load_config

    cfg = load_config(Path(__file__).resolve().parents[2] / "examples" / "thesis-vision.toml")
    # the thesis method; its band-pass limits are the set-up's for our camera (issue 17,
    # ecu.vision.thesis_setup; checked on the real photos in test_realdata_vision.py)
    limits = ("hue_min_deg", "hue_max_deg", "sat_lo_pct", "val_lo_pct", "val_hi_pct")
    assert cfg.plants.replace(**{k: getattr(THESIS_PLANTS, k) for k in limits}) == THESIS_PLANTS
    for name in ("centroid", "fusion_strength", "peak_percentile", "agree_px"):
        assert getattr(cfg.rows, name) == getattr(THESIS_ROWS, name), name
