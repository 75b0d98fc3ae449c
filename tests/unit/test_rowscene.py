"""Synthetic row scenes: geometry, determinism, ground truth, light cases, tiling."""

import numpy as np
import pytest

from ecu.errors import InputError
from ecu.sim import scene
from ecu.sim.rowscene import LIGHTS, RowField, SceneParams, render_row_scene, row_test_set
from ecu.vision.plants import plant_mask
from ecu.vision.rows import lateral_sums


@pytest.fixture(scope="module")
def field():
    return RowField("corn", "10-15", "low", seed=3, length_m=1.5, meander_cm=0.0)


def test_frame_geometry_and_dtype(field):
    img, truth = field.frame(0.0, 0.2)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert truth == pytest.approx(0.0, abs=0.11)


def test_truth_follows_camera_and_image_moves(field):
    a, ta = field.frame(0.0, 0.4, light="normal", rng=np.random.default_rng(0))
    b, tb = field.frame(5.0, 0.4, light="normal", rng=np.random.default_rng(0))
    assert tb - ta == pytest.approx(-5.0)
    # the camera moved +25 px laterally: image content shifts up by 25 rows
    assert np.abs(a[25:].astype(int) - b[:-25].astype(int)).mean() < 4


def test_mask_peak_near_truth(field):
    img, truth = field.frame(-6.0, 0.7, light="normal")
    s = lateral_sums(plant_mask(img))
    peak_cm = (np.argmax(np.convolve(s, np.ones(15), "same")) - 120) * 0.2
    assert abs(peak_cm - truth) < 3.0


def test_deterministic_from_seed():
    p = SceneParams("soy", "0-5", "high", "shadow", 3.0, 0.5, 2.0)
    a, ta = render_row_scene(p, 11)
    b, tb = render_row_scene(p, 11)
    c, _ = render_row_scene(p, 12)
    assert ta == tb and np.array_equal(a, b) and not np.array_equal(a, c)


def test_travel_axis_y_transposes():
    img, _ = render_row_scene(SceneParams(travel_axis="y"), 1)
    assert img.shape == (320, 240, 3)


def test_tiling_is_seamless(field):
    a, _ = field.frame(0.0, 0.1, light=scene.Light((1, 1, 1), 1.0, 0.0))
    b, _ = field.frame(0.0, 0.1 + field.length_m, light=scene.Light((1, 1, 1), 1.0, 0.0))
    assert np.array_equal(a, b)


def test_light_cases_change_brightness(field):
    lum = {}
    for lt in LIGHTS:
        img, _ = field.frame(0.0, 0.3, light=lt, rng=np.random.default_rng(0))
        lum[lt] = img.mean(axis=(0, 1))
    assert lum["over"].mean() > 1.4 * lum["normal"].mean()
    assert lum["under"].mean() < 0.6 * lum["normal"].mean()
    assert lum["shadow"].mean() < lum["normal"].mean()
    b_ratio = lambda v: v[0] / v[2]  # noqa: E731
    assert b_ratio(lum["blue_low"]) > 1.1 * b_ratio(lum["normal"])
    assert b_ratio(lum["blue_bright"]) > 1.1 * b_ratio(lum["normal"])


def test_motion_blur_smooths_along_travel(field):
    still, _ = field.frame(0.0, 0.3, 0.0, light=scene.Light((1, 1, 1), 1.0, 0.0))
    fast, _ = field.frame(0.0, 0.3, 4.0, light=scene.Light((1, 1, 1), 1.0, 0.0))
    dx = lambda im: np.abs(np.diff(im.astype(int), axis=1)).mean()  # noqa: E731
    dy = lambda im: np.abs(np.diff(im.astype(int), axis=0)).mean()  # noqa: E731
    assert dx(fast) < 0.6 * dx(still)
    assert dy(fast) > 0.6 * dy(still)


def test_stages_grow(field):
    cover = []
    for st in ("0-5", "5-10", "10-15", ">15"):
        f = RowField("soy", st, "none", seed=4, length_m=1.0)
        cover.append((plant_mask(f.frame(0.0, 0.2)[0]) > 0).mean())
    assert cover == sorted(cover)


def test_bad_parameters():
    with pytest.raises(InputError, match="length_m"):
        RowField("soy", length_m=0.5)
    with pytest.raises(InputError, match="crop"):
        RowField("rice")
    with pytest.raises(InputError, match="stage"):
        RowField("soy", "20-30")
    with pytest.raises(InputError, match="camera_lateral_cm"):
        RowField("soy", length_m=1.0).frame(99.0, 0.0)
    with pytest.raises(InputError, match="light"):
        RowField("soy", length_m=1.0).frame(0.0, 0.0, light="disco")


def test_test_set_covers_every_condition():
    seen = {(p.crop, p.stage, p.weeds, p.light) for p, _, _ in
            row_test_set(1, seed=0, stages=("0-5",), weeds=("low", "high"))}
    assert len(seen) == 2 * 1 * 2 * len(LIGHTS)


def test_crop_cover_is_the_crop_without_weeds():
    """crop_cover (keep_crop_cover=True) marks the crop row's plants and no weed: the same field
    without it renders the same frame; covered pixels are green, and with weeds the frame has
    plant pixels the crop cover does not claim."""
    f = RowField("corn", 20.0, "high", seed=3, length_m=2.0, keep_crop_cover=True)
    g = RowField("corn", 20.0, "high", seed=3, length_m=2.0)
    img, _ = f.frame(2.0, 0.7, 0.0, rng=np.random.default_rng(1))
    assert np.array_equal(img, g.frame(2.0, 0.7, 0.0, rng=np.random.default_rng(1))[0])
    cov = f.crop_cover(2.0, 0.7)
    assert cov.shape == img.shape[:2] and 0.02 < (cov > 0.99).mean() < 0.9
    b, gr, r = (img[cov > 0.99].astype(float).mean(0))
    assert gr > r and gr > b                               # leaves, not soil
    n = RowField("corn", 20.0, "none", seed=3, length_m=2.0, keep_crop_cover=True)
    assert np.array_equal(n.crop_cover(2.0, 0.7) > 0.99, cov > 0.99)   # weeds are not in it
    with pytest.raises(InputError, match="keep_crop_cover"):
        g.crop_cover(2.0, 0.7)


def test_row_step_renders_the_full_frames_rows(field):
    """row_step=8: every 8th row exactly as the full frame has it (each light, blurred or not),
    the other rows black, the same random draws; never with a yaw."""
    for i, light in enumerate(LIGHTS * 2):
        speed = (0.0, 2.2, 5.0)[i % 3]
        ra, rb = np.random.default_rng(i), np.random.default_rng(i)
        full, ta = field.frame(3.0 - i, 0.1 * i, speed, light, rng=ra)
        part, tb = field.frame(3.0 - i, 0.1 * i, speed, light, rng=rb, row_step=8)
        assert part.shape == full.shape and part.dtype == np.uint8
        assert np.array_equal(part[::8], full[::8]) and ta == tb
        assert not part[1::8].any() and full[1::8].any()
        assert ra.integers(1 << 30) == rb.integers(1 << 30)
    with pytest.raises(InputError, match="row_step"):
        field.frame(0.0, 0.0, yaw_rad=0.01, row_step=8)
    with pytest.raises(InputError, match="row_step"):
        field.frame(0.0, 0.0, row_step=0)
