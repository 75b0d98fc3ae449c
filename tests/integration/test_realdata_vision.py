"""Plant segmentation on real field photographs (``../shared/realdata/carrot-weed``).

The photos stay outside the repository (licence); CI has the folder.  Figures measured on this
machine (320 x 240, vegetation IoU, mean / worst image over 39 photos): default (index method,
sharpened by the camera's PSF) 0.884 / 0.845 (tune 0.890 / 0.845, held out 0.879 / 0.856);
without the sharpening 0.876 / 0.837 (tune 0.882 / 0.837, held out 0.870 / 0.844); ExG + Otsu,
the classic two-line baseline, 0.876 / 0.835; thesis band-pass 0.49 / 0.26.  Anything chosen on these photos was chosen on the ``tune`` half; the degradation check
runs on the ``holdout`` half only.
"""

import cv2
import numpy as np
import pytest

from ecu.sim import degrade
from ecu.sim import realset
from ecu.vision.config import PlantConfig
from ecu.vision.plants import index_u8, plant_mask


@pytest.fixture(scope="module")
def photos():
    try:
        return realset.load_carrot_weed()
    except FileNotFoundError as e:
        pytest.skip(f"real photos not here ({e}); CI has ../shared/realdata")


def _ious(frames_truth, cfg=None):
    cfg = cfg or PlantConfig()
    return np.array([realset.iou(plant_mask(f, cfg), t) for f, t in frames_truth])


def test_default_segmentation_on_real_photos(photos):
    v = _ious([(p.frame, p.plant) for p in photos])
    base = np.array([realset.iou(realset.exg_otsu_baseline(p.frame), p.plant) for p in photos])
    assert len(v) == 39
    assert v.mean() >= 0.88 and v.min() >= 0.84
    assert v.mean() >= base.mean() + 0.005     # the floor costs nothing where plants are


def test_the_camera_blur_is_measured_and_undone_on_the_tune_half_and_holds_out(photos):
    """The premise of PlantConfig.psf_sigma_px: the photos' index is the truth cover blurred
    by the camera (on the tune half it correlates best with the cover blurred by 0.7-0.9 px:
    0.945 unblurred, 0.962 at 0.8 px, 0.957 at 1.2 px).  Sharpening by that PSF then helps the
    held-out half, on the mean and on the worst photo."""
    tune, held = realset.split(photos, "tune"), realset.split(photos, "holdout")
    psf = PlantConfig().psf_sigma_px

    def corr(sigma):
        c = [np.corrcoef(index_u8(p.frame).ravel().astype(np.float64),
                         (cv2.GaussianBlur(p.cover, (0, 0), sigma) if sigma else p.cover).ravel())
             [0, 1] for p in tune]
        return float(np.mean(c))

    assert corr(psf) > corr(0.0) + 0.01 and corr(psf) > corr(1.5 * psf)
    on = _ious([(p.frame, p.plant) for p in held])
    off = _ious([(p.frame, p.plant) for p in held], PlantConfig(psf_sigma_px=0.0))
    assert on.mean() > off.mean() + 0.005 and on.min() > off.min(), (on, off)


def test_thesis_band_pass_fails_on_real_photos_as_measured(photos):
    """The thesis method is kept as it was: on real leaves (hue up to 145 deg) it misses most."""
    v = _ious([(p.frame, p.plant) for p in photos], PlantConfig(method="thesis"))
    d = _ious([(p.frame, p.plant) for p in photos])
    assert v.mean() < 0.6 and v.mean() < d.mean() - 0.3


@pytest.mark.parametrize("name", sorted(degrade.DEGRADATIONS))
def test_holdout_photos_degraded_as_cameras_degrade_them(photos, name):
    """White balance off by 1000 K either way, -2 EV, +1.5 EV, JPEG q50, motion blur: each
    applied at the camera's own resolution (the stored 816 x 612), then the ECU's area resize to
    320 x 240; on the held-out half the mean IoU drops by at most 0.05 (measured at most 0.048,
    JPEG q50), and the sharpening is no worse degraded than without it (0.001-0.011 better)."""
    held = realset.split(photos, "holdout")
    fn = degrade.DEGRADATIONS[name]
    clean = _ious([(p.frame, p.plant) for p in held])
    frames = [cv2.resize(fn(realset.full_resolution(p.name)), (320, 240),
                         interpolation=cv2.INTER_AREA) for p in held]
    v = _ious(list(zip(frames, [p.plant for p in held])))
    assert clean.mean() - v.mean() <= 0.05, (name, clean.mean(), v.mean())
    off = _ious(list(zip(frames, [p.plant for p in held])), PlantConfig(psf_sigma_px=0.0))
    assert v.mean() >= off.mean() - 0.002, (name, v.mean(), off.mean())


def test_nir_false_colour_frames_are_segmented_with_rnr(photos):
    """A red / NIR / red camera's frames of the same scenes (realset.nir_false_colour's model).
    The model's NIR band is built from the sharp truth cover, so it is sharper than a camera's
    (best correlation with the cover unblurred): the default sharpening costs 0.005 here
    (0.911 / 0.815 without it, 0.906 / 0.801 with)."""
    cfg = PlantConfig(channels="rnr")
    v = _ious([(realset.nir_false_colour(p), p.plant) for p in photos], cfg)
    assert v.mean() >= 0.89 and v.min() >= 0.8
    # read as true colour (the NIR band taken for green) the thesis hue band finds nothing useful
    t = _ious([(realset.nir_false_colour(p), p.plant) for p in photos[:5]],
              PlantConfig(method="thesis"))
    assert t.mean() < 0.3


def test_bench_rows_reports_real_photo_iou_beside_the_baseline(photos):
    from ecu.bench.rows import real_photos

    r = real_photos(2)
    assert r["available"] and r["default"]["photos"] == 39
    assert r["default"]["iou_mean"] >= r["exg_otsu_baseline"]["iou_mean"] - 0.005
    assert r["thesis"]["iou_mean"] < r["default"]["iou_mean"] - 0.3
    assert r["default"]["mask_ms"] > 0


def _thesis_recall(pairs):
    """Fraction of the full-cover crop pixels the thesis band-pass keeps, over (frame, cover)."""
    cfg = PlantConfig(method="thesis")
    kept = total = 0
    for frame, cover in pairs:
        full = cover > 0.99
        kept += int(((plant_mask(frame, cfg) > 0) & full).sum())
        total += int(full.sum())
    return kept / total


def test_rendered_corn_not_easier_for_thesis_band_pass_than_real_crop(photos):
    """Issue 17: the thesis pipeline on rendered corn > 15 cm went from estimated-error p95 2.0
    to ~4-6 cm (no field disturbances) when the renderer took its colours from the real photos
    (8fa6adf): the old colours let the band-pass keep 0.77 of the rendered corn's full-cover
    leaf pixels, where it keeps 0.55 of the real crop's (39 photos) and now 0.60 of the
    rendered corn's.  Rendered corn > 15 cm (medium weeds, 2.2 m/s blur) must not let the thesis
    band-pass keep more than 0.1 above the real crop.  (Rendered soy > 15 cm: 0.64.)"""
    crop = "corn"
    from ecu.sim.rowscene import RowField

    real = _thesis_recall([(p.frame, (p.labels == 2) * p.cover) for p in photos])
    rng = np.random.default_rng(11)
    pairs = []
    for seed in range(1, 5):
        f = RowField(crop, 20.0, "medium", seed=seed, length_m=3.0, keep_crop_cover=True)
        for _ in range(3):
            lat, along = rng.uniform(-6, 6), rng.uniform(0, f.length_m)
            pairs.append((f.frame(lat, along, 2.2, rng=rng)[0], f.crop_cover(lat, along)))
    rendered = _thesis_recall(pairs)
    assert 0.4 < real < 0.7, real            # the measured premise (0.56)
    assert rendered <= real + 0.1, (crop, rendered, real)


def test_thesis_example_band_pass_is_the_set_up_for_these_photos(photos):
    """Issue 17: examples/thesis-vision.toml carries the thesis band-pass limits as the set-up
    (ecu.vision.thesis_setup, tools/thesis-setup) chooses them on the tune half of the photos:
    no neighbour on the set-up grid scores higher there, and on the held-out half they keep
    far more of the plants than the thesis's own limits (0.77 vs 0.47)."""
    from pathlib import Path

    from ecu.config import load_config
    from ecu.vision import thesis_setup

    cfg = load_config(Path(__file__).resolve().parents[2] / "examples" / "thesis-vision.toml").plants
    assert cfg.method == "thesis"
    limits = {k: getattr(cfg, k) for k in thesis_setup.GRID}
    tune, held = realset.split(photos, "tune"), realset.split(photos, "holdout")
    ranked = thesis_setup.fit_band([p.frame for p in tune], [p.plant for p in tune], cfg,
                                   thesis_setup.neighbours(limits))
    assert dict(ranked[0].limits) == limits, ranked[:3]
    shipped = _ious([(p.frame, p.plant) for p in held], cfg).mean()
    thesis = _ious([(p.frame, p.plant) for p in held], PlantConfig(method="thesis")).mean()
    assert shipped > 0.72 and shipped > thesis + 0.2, (shipped, thesis)
