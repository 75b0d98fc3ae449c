"""Plant mask: the vegetation-index method (default) and the thesis band-pass, every stage,
the histogram percentile, the channel names, and input validation."""

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ecu.config import EcuConfig
from ecu.errors import ConfigError, InputError
from ecu.vision import plants as P
from ecu.vision.config import PlantConfig, RowConfig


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


@pytest.mark.parametrize("method", ["index", "thesis"])
@pytest.mark.parametrize("order", ["bgr", "rgb"])
def test_plant_mask_finds_leaf(order, method):
    m = P.plant_mask(_soil_with_plant(order), PlantConfig(channels=order, method=method))
    assert m.dtype == np.uint8 and m.shape == (240, 320)
    assert set(np.unique(m)) <= {0, 255}
    ys, xs = np.nonzero(m)
    assert len(ys) > 300
    assert abs(ys.mean() - 80) < 3 and abs(xs.mean() - 160) < 10


def test_thesis_wrong_order_misses_leaf():
    # the leaf read as RGB has a blue-ish hue outside 45..105 deg
    m = P.plant_mask(_soil_with_plant("bgr"), PlantConfig(channels="rgb", method="thesis"))
    assert (m[60:100, 140:180] > 0).mean() < 0.1


def test_excess_green_does_not_care_which_end_is_red():
    """ExG = G - (R + B) / 2 is symmetric in R and B: a frame decoded as RGB instead of BGR
    gives the same index mask (a mislabelled camera still finds its plants)."""
    f = _soil_with_plant("bgr")
    a = P.plant_mask(f, PlantConfig(channels="bgr"))
    b = P.plant_mask(f, PlantConfig(channels="rgb"))
    assert np.array_equal(a, b) and np.count_nonzero(a) > 300


def test_index_is_linear_in_the_pixel_values():
    """index_u8 = 128 + G - (R + B) / 2, saturated: a half-leaf, half-soil pixel lies half-way."""
    leaf, soil = np.array([60, 160, 90]), np.array([80, 110, 140])   # BGR
    f = np.array([[leaf, soil, (leaf + soil) // 2, (0, 255, 0), (255, 0, 255)]], np.uint8)
    u = P.index_u8(f).astype(int)[0]
    assert u[0] == 128 + 160 - 75 and u[1] == 128 + 110 - 110
    assert abs(u[2] - (u[0] + u[1]) / 2) <= 1
    assert u[3] == 255 and u[4] == 0


def test_bare_soil_gives_an_empty_mask():
    """Otsu alone splits a frame of bare soil into two halves; the physical floor (green must
    exceed the mean of red and blue by 10 % of the mean brightness) keeps it empty (a few noise
    pixels, far fewer than the row stage needs to call it a row)."""
    rng = np.random.default_rng(5)
    img = np.clip(rng.normal((85, 112, 145), 9, (240, 320, 3)), 0, 255).astype(np.uint8)
    img = cv2.GaussianBlur(img, (3, 3), 0)   # soil texture, not pixel noise
    assert np.count_nonzero(P.plant_mask(img)) <= 10 < RowConfig().min_plant_px
    otsu, _ = cv2.threshold(P.index_u8(img), 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    assert np.count_nonzero(P.index_u8(img) > otsu) > 1000   # what Otsu alone would keep
    assert P.index_threshold(P.index_u8(img), img) > otsu


@pytest.mark.parametrize("sigma", [3.0, 8.0, 20.0])
def test_camera_noise_alone_finds_no_plant(sigma):
    """Independent per-channel noise of up to 20 DN on bare soil: the noise term of the floor
    (4 robust standard deviations of the index) keeps the mask (nearly) empty."""
    rng = np.random.default_rng(6)
    img = np.clip(rng.normal((90, 118, 150), sigma, (240, 320, 3)), 0, 255).astype(np.uint8)
    assert np.count_nonzero(P.plant_mask(img)) < RowConfig().min_plant_px
    ex = P.noise_sigma(P.index_u8(img))
    assert ex == pytest.approx(sigma * math.sqrt(1.5), rel=0.15)   # sd of G - (R + B) / 2


def _blurred_strips(psf_px, scale=8):
    """Soil with leaf strips 0.6-3 px wide at sub-pixel positions, as a camera of Gaussian blur
    ``psf_px`` (at 320 x 240) sees it, and the truth (more than half of the pixel is leaf)."""
    rng = np.random.default_rng(9)
    h, w = 240 * scale, 320 * scale
    leaf = np.zeros((h, w), np.float32)
    y = 10.0
    while y < 225:              # strips along the image rows (the noise estimate runs along them)
        wid = rng.uniform(0.6, 3.0)
        leaf[int(y * scale):int((y + wid) * scale)] = 1.0
        y += wid + rng.uniform(3.0, 9.0)
    soil, green = np.array([85, 112, 145], np.float32), np.array([60, 150, 95], np.float32)
    img = soil + leaf[..., None] * (green - soil)
    if psf_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), psf_px * scale)
    frame = cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA)
    frame = np.clip(frame + rng.normal(0, 2, frame.shape), 0, 255).astype(np.uint8)
    cover = cv2.resize(leaf, (320, 240), interpolation=cv2.INTER_AREA)
    return frame, cover > 0.5


def _iou(mask, truth):
    m = mask > 0
    return np.count_nonzero(m & truth) / np.count_nonzero(m | truth)


def test_sharpening_undoes_the_camera_blur_on_thin_leaves():
    """A camera that blurs by 0.8 px spreads a thin leaf: its pixels read below half cover, the
    soil beside it above.  Cut at the half-cover index, the frame sharpened by the same PSF has
    far fewer pixels on the wrong side; a sharp camera's frame is made worse (the knob is the
    camera's); and the whole mask finds the blurred leaves better with it than without."""
    half = 128 + round(((150 - (60 + 95) / 2) + (112 - (85 + 145) / 2)) / 2)   # leaf, soil
    frame, truth = _blurred_strips(0.8)
    idx = P.index_u8(frame)
    wrong = lambda m: int(np.count_nonzero(m != truth))          # noqa: E731
    assert wrong(P.sharpen_index(idx, 0.8) > half) < 0.7 * wrong(idx > half)
    sharp, truth_s = _blurred_strips(0.0)
    s_idx = P.index_u8(sharp)
    assert (np.count_nonzero((P.sharpen_index(s_idx, 0.8) > half) != truth_s)
            > np.count_nonzero((s_idx > half) != truth_s))
    assert (_iou(P.plant_mask(frame, PlantConfig(psf_sigma_px=0.8)), truth)
            > _iou(P.plant_mask(frame, PlantConfig(psf_sigma_px=0.0)), truth))


def test_sharpen_index_keeps_flat_regions_and_the_offset():
    flat = np.full((20, 30), 140, np.uint8)
    assert np.array_equal(P.sharpen_index(flat, 0.8), flat)
    idx = np.full((20, 30), 128, np.uint8)
    idx[:, 15:] = 168
    s = P.sharpen_index(idx, 0.8).astype(int)
    assert s[5, 14] < 128 < 168 < s[5, 15]            # overshoot on both sides of the edge
    assert s[5, 2] == 128 and s[5, 28] == 168
    assert P.sharpen_index(idx, 0.0) is idx


def test_sharpening_keeps_noise_out_of_the_mask():
    """Sharpening amplifies pixel noise ~1.7x; a pixel must still exceed the floor (4 noise
    standard deviations) in the measured index, so noise alone still gives no plant."""
    rng = np.random.default_rng(8)
    img = np.clip(rng.normal((90, 118, 150), 12.0, (240, 320, 3)), 0, 255).astype(np.uint8)
    idx = P.index_u8(img)
    floor = P.index_floor(idx, img)
    assert P.index_threshold(idx, img) == floor          # bare soil: the floor binds
    assert np.count_nonzero(P.sharpen_index(idx, 0.8) > floor) > 50     # sharpened noise passes
    assert np.count_nonzero(P.plant_mask(img)) <= 10


def test_nir_false_colour_frame_uses_the_nir_band():
    """A red / NIR / red camera ('rnr'): leaves are bright in NIR, soil about like its red.
    With channels = 'rnr' the index is NIR - red and finds the leaves, not the soil."""
    rng = np.random.default_rng(4)
    red = np.clip(rng.normal(120, 8, (240, 320)), 0, 255)
    nir = red * 1.2
    yy, xx = np.mgrid[:240, :320]
    leaf = (yy - 120) ** 2 + (xx - 100) ** 2 < 20 ** 2
    red[leaf], nir[leaf] = 25, 200
    f = np.stack([red, nir, red], -1).astype(np.uint8)
    m = P.plant_mask(f, PlantConfig(channels="rnr"))
    assert np.count_nonzero(m[leaf]) >= 0.98 * leaf.sum()
    assert np.count_nonzero(m[~leaf]) <= 0.001 * (~leaf).sum()
    assert P.index_bands("rnr") == ("n", (1,), (0, 2))
    assert P.index_bands("bgr") == ("g", (1,), (0, 2))
    assert P.index_bands("rgn") == ("n", (2,), (0,))


@pytest.mark.parametrize("channels,match", [
    ("bg", "3 letters"), ("bgx", "3 letters"), ("brb", "green .g. or near-infrared"),
    ("ggg", "reference band"), ("nnn", "reference band"),
])
def test_channels_are_checked(channels, match):
    with pytest.raises(InputError, match=match):
        P.parse_channels(channels)
    with pytest.raises(ConfigError, match="channels"):
        PlantConfig(channels=channels)


def test_thesis_method_needs_true_colour():
    with pytest.raises(ConfigError, match="thesis method needs a true-colour frame"):
        PlantConfig(method="thesis", channels="rnr")


def test_color_order_is_renamed_with_a_clear_error():
    with pytest.raises(ConfigError, match=r"plants.color_order: renamed to plants.channels "
                                          r"\(write channels = 'rgb'\)"):
        EcuConfig.from_dict({"plants": {"color_order": "rgb"}})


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


def test_sparse_plants_kept_by_the_index_cut_by_the_thesis_bounds():
    """With plants under 1 % of the frame the thesis 99th saturation percentile lies inside the
    plant pixels and drops them; the index method keeps them."""
    rng = np.random.default_rng(2)
    img = np.clip(rng.normal((88, 117, 148), 6, (240, 320, 3)), 0, 255).astype(np.uint8)
    img[100:106, 50:60] = (55, 150, 105)  # 60 px of leaf = 0.08 % of the frame
    thesis = P.plant_mask(img, PlantConfig(method="thesis"))
    default = P.plant_mask(img, PlantConfig())
    assert int(np.count_nonzero(thesis[100:106, 50:60])) == 0
    assert int(np.count_nonzero(default[100:106, 50:60])) >= 55
    assert int(np.count_nonzero(default)) <= 70


@pytest.mark.parametrize("leaf_bgr, soil_bgr", [
    ((96, 230, 170), (245, 250, 255)),   # over-exposed: soil clipped near white, leaves darker
    ((60, 245, 150), (80, 110, 140)),    # large bright canopy over darker soil
])
def test_large_canopy_kept_by_the_index_cut_by_the_thesis_bounds(leaf_bgr, soil_bgr):
    """With leaves over 15 % of the frame, darker than the soil (first case) or over 5 % and
    brighter (second), the thesis 15th / 95th value percentiles lie inside the leaf pixels and
    cut them; the index method keeps the canopy."""
    rng = np.random.default_rng(3)
    img = np.clip(rng.normal(soil_bgr, 4, (240, 320, 3)), 0, 255).astype(np.uint8)
    leaf = np.clip(rng.normal(leaf_bgr, 6, (60, 320, 3)), 0, 255).astype(np.uint8)
    img[90:150] = leaf                    # 25 % of the frame
    region = (slice(92, 148), slice(2, 318))
    thesis = P.plant_mask(img, PlantConfig(method="thesis"))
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
