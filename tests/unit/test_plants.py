"""BPPD plant mask: every stage, the histogram percentile, and input validation."""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ecu.errors import InputError
from ecu.vision import plants as P
from ecu.vision.config import PlantConfig


@settings(max_examples=200, deadline=None)
@given(hnp.arrays(np.uint8, st.integers(1, 400)), st.floats(0.0, 100.0))
def test_percentile_matches_numpy_linear(values, q):
    assert P.percentile_u8(values, q) == pytest.approx(np.percentile(values, q), abs=1e-9)


def test_percentile_vector_and_2d():
    rng = np.random.default_rng(0)
    ch = rng.integers(0, 256, (240, 320), dtype=np.uint8)
    qs = [0, 15, 33, 50, 95, 99, 100]
    np.testing.assert_allclose(P.percentile_u8(ch, qs), np.percentile(ch, qs), atol=1e-9)


def test_percentile_bad_input():
    with pytest.raises(InputError, match="uint8"):
        P.percentile_u8(np.zeros(4, np.float32), 50)
    with pytest.raises(InputError, match="non-empty"):
        P.percentile_u8(np.zeros(0, np.uint8), 50)
    with pytest.raises(InputError, match="0..100"):
        P.percentile_u8(np.zeros(3, np.uint8), 101)


def test_hue_bounds_opencv_scale():
    assert P.hue_bounds(45, 105) == (23, 52)
    assert P.hue_bounds(0, 360) == (0, 179)


def test_to_hsv_colour_order():
    green_rgb = np.zeros((2, 2, 3), np.uint8)
    green_rgb[..., 1] = 200
    blue_bgr = green_rgb.copy()  # same bytes: green in either order
    assert P.to_hsv(green_rgb, "rgb")[0, 0, 0] == 60
    red_as_bgr = np.zeros((1, 1, 3), np.uint8)
    red_as_bgr[..., 2] = 200
    assert P.to_hsv(red_as_bgr, "bgr")[0, 0, 0] == 0
    assert P.to_hsv(red_as_bgr, "rgb")[0, 0, 0] == 120  # read as blue
    assert P.to_hsv(blue_bgr, "bgr")[0, 0, 0] == 60


def test_hsv_bounds_are_frame_percentiles():
    rng = np.random.default_rng(1)
    hsv = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    cfg = PlantConfig(sat_lo_pct=33.0, sat_hi_pct=99.0, val_lo_pct=15.0, val_hi_pct=95.0)  # thesis
    lo, hi = P.hsv_bounds(hsv, cfg)
    assert lo[0] == 23 and hi[0] == 52
    assert lo[1] == np.ceil(np.percentile(hsv[..., 1], 33))
    assert hi[1] == np.floor(np.percentile(hsv[..., 1], 99))
    assert lo[2] == np.ceil(np.percentile(hsv[..., 2], 15))
    assert hi[2] == np.floor(np.percentile(hsv[..., 2], 95))


def test_threshold_inclusive_bounds():
    hsv = np.array([[[23, 100, 100], [22, 100, 100], [52, 100, 100], [53, 100, 100]]], np.uint8)
    m = P.threshold(hsv, (23, 0, 0), (52, 255, 255))
    assert m.tolist() == [[255, 0, 255, 0]]


def test_opening_removes_specks_keeps_blobs():
    m = np.zeros((40, 40), np.uint8)
    m[5, 5] = 255
    m[20:30, 20:30] = 255
    o = P.open_mask(m, 3)
    assert o[5, 5] == 0 and o[25, 25] == 255
    assert P.open_mask(m, 1) is m


def _soil_with_plant(order="bgr"):
    rng = np.random.default_rng(2)
    # brown soil (BGR) whose brightness varies 0.6..1.3 across the frame
    shade = np.linspace(0.6, 1.3, 320)[None, :, None]
    img = np.clip(np.array([90, 118, 150])[None, None, :] * shade, 0, 255).astype(np.uint8)
    img = np.ascontiguousarray(np.broadcast_to(img, (240, 320, 3)))
    img = cv2.add(img, rng.integers(0, 30, img.shape, dtype=np.uint8))
    for x in (100, 140, 180, 220):  # green leaves (BGR), hue ~ 96 deg: 5 % of the frame
        cv2.circle(img, (x, 80), 18, (50, 125, 80), -1)
    img = cv2.add(img, rng.integers(0, 10, img.shape, dtype=np.uint8))
    return img if order == "bgr" else img[..., ::-1].copy()


@pytest.mark.parametrize("order", ["bgr", "rgb"])
def test_plant_mask_finds_leaf(order):
    m = P.plant_mask(_soil_with_plant(order), PlantConfig(color_order=order))
    assert m.dtype == np.uint8 and m.shape == (240, 320)
    assert set(np.unique(m)) <= {0, 255}
    ys, xs = np.nonzero(m)
    assert len(ys) > 300
    assert abs(ys.mean() - 80) < 3 and abs(xs.mean() - 160) < 10


def test_plant_mask_wrong_order_misses_leaf():
    # the leaf read as RGB has a blue-ish hue outside 45..105 deg
    m = P.plant_mask(_soil_with_plant("bgr"), PlantConfig(color_order="rgb"))
    assert (m[60:100, 140:180] > 0).mean() < 0.1


@pytest.mark.parametrize("frame,match", [
    (np.zeros((240, 320, 3), np.float32), r"frame.dtype: expected uint8, got float32"),
    (np.zeros((240, 320), np.uint8), r"frame.shape: expected \(H, W, 3\)"),
    (np.zeros((240, 320, 4), np.uint8), r"3 colour channels, got \(240, 320, 4\)"),
    (np.zeros((0, 320, 3), np.uint8), r"non-empty"),
    ([[1, 2, 3]], r"numpy uint8"),
])
def test_plant_mask_bad_input(frame, match):
    with pytest.raises(InputError, match=match):
        P.plant_mask(frame)


def test_default_sat_upper_bound_keeps_sparse_plants():
    """With plants under 1 % of the frame the thesis 99th saturation percentile lies inside the
    plant pixels and drops them; the default (100) keeps them."""
    rng = np.random.default_rng(2)
    img = np.clip(rng.normal((88, 117, 148), 6, (240, 320, 3)), 0, 255).astype(np.uint8)
    img[100:106, 50:60] = (55, 150, 105)  # 60 px of leaf = 0.08 % of the frame
    thesis = P.plant_mask(img, PlantConfig(sat_hi_pct=99.0))
    default = P.plant_mask(img, PlantConfig())
    assert int(np.count_nonzero(thesis[100:106, 50:60])) == 0
    assert int(np.count_nonzero(default[100:106, 50:60])) >= 40


@pytest.mark.parametrize("leaf_bgr, soil_bgr", [
    ((96, 230, 170), (245, 250, 255)),   # over-exposed: soil clipped near white, leaves darker
    ((60, 245, 150), (80, 110, 140)),    # large bright canopy over darker soil
])
def test_default_value_bounds_keep_a_large_canopy(leaf_bgr, soil_bgr):
    """With leaves over 15 % of the frame, darker than the soil (first case) or over 5 % and
    brighter (second), the thesis 15th / 95th value percentiles lie inside the leaf pixels and
    cut them; the default bounds (1 .. 100 %) keep the canopy."""
    rng = np.random.default_rng(3)
    img = np.clip(rng.normal(soil_bgr, 4, (240, 320, 3)), 0, 255).astype(np.uint8)
    leaf = np.clip(rng.normal(leaf_bgr, 6, (60, 320, 3)), 0, 255).astype(np.uint8)
    img[90:150] = leaf                    # 25 % of the frame
    region = (slice(92, 148), slice(2, 318))
    thesis = P.plant_mask(img, PlantConfig(sat_lo_pct=33, sat_hi_pct=99, val_lo_pct=15,
                                           val_hi_pct=95))
    default = P.plant_mask(img, PlantConfig())
    n = 56 * 316
    assert np.count_nonzero(default[region]) >= 0.95 * n
    assert np.count_nonzero(thesis[region]) <= 0.9 * n
    assert np.count_nonzero(default[:80]) <= 0.005 * 80 * 320   # the soil stays out


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([(0.0, 100.0), (33.0, 99.0), (1.0, 100.0),
                                                 (45.0, 100.0), (15.0, 95.0), (50.0, 50.0)]),
       st.sampled_from([(1, 1), (3, 7), (40, 30)]), st.integers(1, 256))
def test_one_pass_hsv_bounds_equal_per_channel_numpy_percentiles(seed, q, shape, levels):
    """hsv_bounds computes both channels in one pass; it must equal np.percentile per channel
    (including tiny frames and histograms concentrated on a few values)."""
    rng = np.random.default_rng(seed)
    hsv = (rng.integers(0, levels, (*shape, 3)) * (255 // max(1, levels - 1) if levels > 1 else 1)
           ).clip(0, 255).astype(np.uint8)
    cfg = PlantConfig(sat_lo_pct=q[0], sat_hi_pct=q[1], val_lo_pct=q[0], val_hi_pct=q[1])
    lo, hi = P.hsv_bounds(hsv, cfg)
    for ch in (1, 2):
        assert lo[ch] == np.ceil(np.percentile(hsv[..., ch], q[0]) - 1e-9)
        assert hi[ch] == np.floor(np.percentile(hsv[..., ch], q[1]) + 1e-9)
