"""The row stage on crop rows composed from real photographs (:mod:`ecu.sim.photorows`), and
what its confidence means there and on rendered scenes.

Scenes come from the ``holdout`` half of carrot-weed only (the default was chosen on the
``tune`` half and the rendered scenes): 120 frames, 10 / 30 / 60 patchy weeds, the row at a
random lateral position, travel along image y.  Errors are in % of the frame width (320 px).
Measured here (seed 8): default (occupancy + band) mean 1.53 %, p95 4.5 %, 1 gross miss
(> 10 %); occupancy + median 2.81 % / 8.1 % / 3; thesis centroid 3.20 % / 8.9 % / 5; a plain
column-histogram argmax ~4 %.  Confidence: rank correlation with |error| -0.20 here, -0.39 on
rendered pairs; gross misses carry a median confidence of 0.01 against 0.25 for the rest.
"""

import numpy as np
import pytest
from scipy.stats import spearmanr

from ecu.sim import realset
from ecu.sim.photorows import PhotoRowScenes
from ecu.sim.rowscene import row_pair_test_set
from ecu.vision.config import PlantConfig, RowCameraConfig, RowConfig
from ecu.vision.plants import plant_mask
from ecu.vision.rows import RowDetector, estimate_camera, lateral_sums

CAM = RowCameraConfig(cm_per_px=0.14)   # the carrot photos: ~45 cm over 320 px
GROSS_PCT = 10.0


@pytest.fixture(scope="module")
def composer():
    try:
        photos = realset.load_carrot_weed()
    except FileNotFoundError as e:
        pytest.skip(f"real photos not here ({e}); CI has ../shared/realdata")
    return PhotoRowScenes(realset.split(photos, "holdout"))


@pytest.fixture(scope="module")
def scenes(composer):
    comp = composer
    rng = np.random.default_rng(8)
    out = []
    for weeds in (10, 30, 60):
        for _ in range(40):
            s = comp.scene(rng, 160 + rng.uniform(-70, 70), weeds)
            out.append((s, plant_mask(s.frame, PlantConfig())))
    return out


def _errors(scenes, cfg):
    err, conf = [], []
    for s, m in scenes:
        e = estimate_camera(m, CAM, cfg)
        err.append(abs(e.centroid_px - s.row_px) / 3.2 if e.valid else 100.0)
        conf.append(e.confidence)
    return np.array(err), np.array(conf)


def test_composed_scenes_have_what_the_photos_have(scenes):
    s, m = scenes[0]
    assert s.frame.shape == (240, 320, 3) and s.plant.shape == (240, 320)
    assert s.crop.any() and (s.plant & ~s.crop).any()         # crop and weeds
    assert realset.iou(m, s.plant) > 0.8                       # segmentable like the photos


def test_default_row_stage_beats_the_alternatives_on_held_out_real_plants(scenes):
    cfg = RowConfig(travel_axis="y")
    err, _ = _errors(scenes, cfg)
    assert err.mean() <= 2.5 and np.percentile(err, 95) <= 6.0
    assert int((err > GROSS_PCT).sum()) <= 3
    for alt in (RowConfig(travel_axis="y", centroid="thesis"),
                RowConfig(travel_axis="y", line_estimator="median")):
        assert err.mean() < _errors(scenes, alt)[0].mean()
    argmax = np.array([abs(np.argmax(lateral_sums(m, "y")) - s.row_px) / 3.2 for s, m in scenes])
    assert err.mean() < argmax.mean()


def _ranks_errors(err, conf, gross):
    rho = spearmanr(conf, err).correlation
    g = err > gross
    return rho, (np.median(conf[g]) if g.any() else None), np.median(conf[~g])


def test_confidence_ranks_errors_on_real_plants(scenes):
    err, conf = _errors(scenes, RowConfig(travel_axis="y"))
    rho, gross_med, ok_med = _ranks_errors(err, conf, GROSS_PCT)
    assert rho < -0.1
    assert gross_med is None or gross_med < 0.5 * ok_med


def test_confidence_ranks_errors_on_rendered_pairs():
    det = RowDetector(PlantConfig(), RowConfig())
    err, conf = [], []
    for _, left, right, truth in row_pair_test_set(1, seed=1):
        f = det.estimate(left, right)
        err.append(abs(f.offset_cm - truth) if f.valid else 99.0)
        conf.append(f.confidence)
    rho, gross_med, ok_med = _ranks_errors(np.array(err), np.array(conf), 2.0)
    assert rho < -0.25
    assert gross_med is None or gross_med < 0.5 * ok_med


def test_two_cameras_on_real_plants_fuse_better_than_one(composer):
    """Pairs of held-out composites seeing the same row (different plants and weeds): the
    default fusion (joint occupancy peak) has a lower p95 than either camera alone and than the
    thesis pipeline (measured: mean 1.24 %, p95 3.1 %; thesis 2.5 % / 6.2 %)."""
    rng = np.random.default_rng(11)
    cfg = RowConfig(travel_axis="y", left=CAM, right=CAM)
    thesis = RowConfig(travel_axis="y", left=CAM, right=CAM, centroid="thesis",
                       fusion_strength="column_sum")
    det, det_t = RowDetector(PlantConfig(), cfg), RowDetector(PlantConfig(), thesis)
    fused, single, th = [], [], []
    for weeds in (10, 30, 60):
        for _ in range(10):
            x = 160 + rng.uniform(-70, 70)
            a, b = composer.scene(rng, x, weeds), composer.scene(rng, x, weeds)
            f = det.estimate(a.frame, b.frame)
            fused.append(abs(f.offset_cm / 0.14 + 160 - x) / 3.2)
            e = det.estimate_one(a.frame, CAM)
            single.append(abs(e.centroid_px - x) / 3.2 if e.valid else 100.0)
            t = det_t.estimate(a.frame, b.frame)
            th.append(abs(t.offset_cm / 0.14 + 160 - x) / 3.2 if t.valid else 100.0)
    assert np.percentile(fused, 95) < np.percentile(single, 95)
    assert np.mean(fused) < np.mean(th) and np.percentile(fused, 95) <= 5.0
