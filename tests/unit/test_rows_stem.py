"""Corn stem vote (``RowConfig.crop='corn'``): vectorised vote vs a plain loop reference on
rendered corn masks; crop setting wiring (generic = soy = the occupancy estimate)."""

import math

import cv2
import numpy as np
import pytest

from ecu.errors import ConfigError
from ecu.sim.rowscene import RowField
from ecu.vision import rows as R
from ecu.vision.config import PlantConfig, RowConfig
from ecu.vision.plants import plant_mask


def _reference_votes(mask, centroid_px):
    """Plain per-pixel loop version of :func:`R.stem_votes` (angles via atan2, float64)."""
    ds, T, band = R.STEM_DS, R.STEM_T, R.STEM_BAND_PX
    H, W = mask.shape
    h, w = H // ds, W // ds
    yc = centroid_px / ds
    reach = int(band / 2 * 2.5 * 2 / ds) + 1
    r0, r1 = max(0, int(yc) - reach - 3), min(h, int(yc) + reach + 4)
    small = cv2.resize(mask[ds * r0:ds * r1, :ds * w], (w, r1 - r0), interpolation=cv2.INTER_AREA)
    b = cv2.GaussianBlur(small, (5, 5), 2.0 / ds).astype(np.float32)
    gx = cv2.Sobel(b, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(b, cv2.CV_32F, 0, 1)
    s = R.STEM_SIGMA * 2 / ds
    jxx_m_yy = cv2.GaussianBlur(gx * gx - gy * gy, (0, 0), s)
    j2xy = cv2.GaussianBlur(2 * gx * gy, (0, 0), s)
    jtr = cv2.GaussianBlur(gx * gx + gy * gy, (0, 0), s)
    lo, hi = max(0, int(yc - band / ds)), min(h, int(yc + band / ds) + 1)
    acc = np.zeros((hi - lo, w), np.float64)
    voters = 0
    for y in range(max(0, int(yc) - reach), min(h, int(yc) + reach + 1)):
        for x in range(w):
            if small[y - r0, x] <= 127:
                continue
            a, c, tr = (float(jxx_m_yy[y - r0, x]), float(j2xy[y - r0, x]),
                        float(jtr[y - r0, x]))
            if not (math.hypot(a, c) > R.STEM_COHERENCE * tr and tr > 1e-3 * 255 * 255):
                continue
            voters += 1
            theta = 0.5 * math.atan2(c, a)          # gradient direction
            dx, dy = -math.sin(theta), math.cos(theta)   # along the leaf
            for t in range(-T, T + 1):
                yy, xx = round(y - lo + t * dy), round(x + t * dx)
                if 0 <= yy < hi - lo and 0 <= xx < w:
                    acc[yy, xx] += 1
    if voters < R.STEM_MIN_VOTERS:
        return None
    return acc, lo


def _reference_peak(acc, lo):
    a = cv2.GaussianBlur(acc.astype(np.float32), (5, 5), 1.0).astype(np.float64)
    prof = [sum(v ** 3 for v in row) for row in a]
    k = max(range(len(prof)), key=lambda i: (prof[i], -i))
    kf = float(k)
    if 0 < k < len(prof) - 1:
        den = prof[k - 1] - 2 * prof[k] + prof[k + 1]
        if den < 0:
            kf = k + 0.5 * (prof[k - 1] - prof[k + 1]) / den
    return (lo + kf) * R.STEM_DS + (R.STEM_DS - 1) / 2.0


def _corn_masks():
    out = []
    for i, stage in enumerate(("5-10", "10-15", ">15")):
        field = RowField("corn", stage, "medium", seed=20 + i, length_m=2.0)
        frame, _ = field.frame(4.0 - 3.0 * i, 0.4 + 0.3 * i, 1.5, "normal")
        m = plant_mask(frame, PlantConfig())
        est = R.estimate_camera(m, RowConfig().left, RowConfig())
        assert est.valid
        out.append((stage, m, est.centroid_px))
    return out


CORN = _corn_masks()


@pytest.mark.parametrize("stage,mask,c0", CORN, ids=[c[0] for c in CORN])
def test_vectorised_vote_matches_loop_reference(stage, mask, c0):
    fast = R.stem_votes(mask, c0)
    ref = _reference_votes(mask, c0)
    assert fast is not None and ref is not None
    (acc, lo), (racc, rlo) = fast, ref
    assert lo == rlo and acc.shape == racc.shape
    assert acc.sum() > 500      # enough voters that the comparison means something
    # float32 vs float64 orientation may round a vote half a pixel the other way
    assert np.abs(acc - racc).sum() <= 0.01 * racc.sum()
    assert R.stem_line(mask, c0) == pytest.approx(_reference_peak(racc, rlo), abs=0.25)
    assert R.stem_peak(racc.astype(np.float32), rlo) == pytest.approx(_reference_peak(racc, rlo),
                                                                      abs=1e-3)
    assert abs(R.stem_line(mask, c0) - c0) <= R.STEM_BAND_PX + R.STEM_DS


def test_stem_line_axis_dtype_and_too_few_voters():
    _, m, c0 = CORN[2]
    c = R.stem_line(m, c0)
    assert R.stem_line(m > 0, c0) == pytest.approx(c)
    assert R.stem_line(np.ascontiguousarray(m.T), c0, "y") == pytest.approx(c)
    empty = np.zeros_like(m)
    empty[100:102, 10:12] = 255
    assert R.stem_votes(empty, 101.0) is None
    assert R.stem_line(empty, 101.0) == 101.0


def test_stem_line_finds_crossing_of_leaf_lines():
    """Leaves as straight straps radiating from stems at lateral 150, canopy biased to one
    side (long leaves towards smaller indices): the vote lands near the stems, the sum
    centroid is 20 px off."""
    m = np.zeros((240, 320), np.uint8)
    for x0 in (40, 120, 200, 280):
        for ang, length in ((-60, 70), (-120, 70), (-30, 60), (-150, 60), (60, 20), (120, 20)):
            dx, dy = math.cos(math.radians(ang)), math.sin(math.radians(ang))
            cv2.line(m, (x0, 150), (int(x0 + length * dx), int(150 + length * dy)), 255, 3)
    sums = R.lateral_sums(m)
    centroid = float(np.dot(sums, np.arange(240)) / sums.sum())
    assert centroid < 135
    # within one downsampled pixel (STEM_DS = 4 px) of the stems, from 20 px off
    assert R.stem_line(m, centroid) == pytest.approx(150, abs=R.STEM_DS)


def test_crop_setting_generic_and_soy_unchanged_corn_refines():
    field = RowField("corn", ">15", "medium", seed=5, length_m=2.0)
    fl, _ = field.frame(2.0, 0.5, 1.5, "normal")
    fr, _ = RowField("corn", ">15", "medium", seed=6, length_m=2.0).frame(2.0, 0.5, 1.5, "normal")
    gen = R.RowDetector(rows=RowConfig()).estimate(fl, fr)
    soy = R.RowDetector(rows=RowConfig(crop="soy")).estimate(fl, fr)
    corn = R.RowDetector(rows=RowConfig(crop="corn")).estimate(fl, fr)
    assert soy == gen
    assert corn.valid and gen.valid
    m = plant_mask(fl, PlantConfig())
    e = R.estimate_camera(m, RowConfig().left, RowConfig())
    ec = R.estimate_camera(m, RowConfig().left, RowConfig(crop="corn"))
    assert ec.centroid_px == pytest.approx(R.stem_line(m, e.centroid_px))
    assert (ec.peak_sum, ec.confidence, ec.occupancy) == (e.peak_sum, e.confidence, e.occupancy)


def test_crop_setting_rejects_unknown():
    assert RowConfig().crop == "generic"
    with pytest.raises(ConfigError, match="crop"):
        RowConfig.from_dict({"crop": "wheat"})
