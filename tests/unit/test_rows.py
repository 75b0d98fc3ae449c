"""Row offset stages, centroid methods, fusion rule (both branches), no-plant case."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ecu.errors import InputError
from ecu.vision import rows as R
from ecu.vision.config import PlantConfig, RowCameraConfig, RowConfig


def _mask_with_band(y0, y1, h=240, w=320):
    m = np.zeros((h, w), np.uint8)
    m[y0:y1, :] = 255
    return m


def test_lateral_sums_axis_x_and_y():
    m = np.zeros((240, 320), np.uint8)
    m[10, :50] = 255
    m[:7, 300] = 255
    sx = R.lateral_sums(m, "x")
    sy = R.lateral_sums(m, "y")
    assert sx.shape == (240,) and sy.shape == (320,)
    assert sx[10] == 50 and sx[0] == 1 and sx.sum() == 57
    assert sy[300] == 7 and sy[:50].sum() == 50
    assert R.lateral_sums(m > 0, "x").tolist() == sx.tolist()


def test_lateral_sums_bad_input():
    with pytest.raises(InputError, match="travel_axis"):
        R.lateral_sums(np.zeros((4, 4), np.uint8), "z")
    with pytest.raises(InputError, match="mask.shape"):
        R.lateral_sums(np.zeros((0, 4), np.uint8))
    with pytest.raises(InputError, match="mask.dtype"):
        R.lateral_sums(np.zeros((4, 4), np.float32))


@pytest.mark.parametrize("q", [0, 5, 50, 95, 100])
def test_percentile_linear_matches_numpy(q):
    v = np.random.default_rng(q).integers(0, 300, 240)
    assert R.percentile_linear(v, q) == pytest.approx(np.percentile(v, q))


def test_thesis_centroid_keeps_only_top_indices():
    sums = np.zeros(240, np.int64)
    sums[100:110] = 50       # the row: 10 strongest indices ...
    sums[110:112] = 50
    sums[200] = 10           # a weed column below the 95th percentile
    cfg = RowConfig(centroid="thesis")
    thr = np.percentile(sums, 95)
    keep = sums >= thr
    expect = np.sum(np.arange(240)[keep] * sums[keep]) / sums[keep].sum()
    assert R.row_centroid(sums, cfg) == pytest.approx(expect)
    assert R.row_centroid(sums, cfg) == pytest.approx(105.5)


def test_band_rejects_far_weed_cluster():
    sums = np.zeros(240, np.int64)
    sums[60:80] = 100                 # row
    sums[200:204] = 120               # a dense weed clump, narrow
    thesis = R.row_centroid(sums, RowConfig(centroid="thesis"))
    assert thesis > 90                # pulled towards the weeds
    assert R.row_centroid(sums, RowConfig(centroid="band")) == pytest.approx(69.5, abs=0.6)


def test_removed_knobs_are_named_when_a_config_still_has_them():
    from ecu.config import EcuConfig
    from ecu.errors import ConfigError

    with pytest.raises(ConfigError, match=r"rows.peak_band_px: removed \(the 'peak' centroid"):
        EcuConfig.from_dict({"rows": {"peak_band_px": 40}})
    with pytest.raises(ConfigError, match="rows.centroid: expected one of thesis, band, "
                                          "occupancy, got 'peak'"):
        EcuConfig.from_dict({"rows": {"centroid": "peak"}})


def test_no_plants_is_no_row():
    assert R.row_centroid(np.zeros(240, np.int64)) is None
    est = R.estimate_camera(np.zeros((240, 320), np.uint8), RowCameraConfig())
    assert not est.valid and est.offset_cm is None and est.confidence == 0.0


@pytest.mark.parametrize("method", ["thesis", "band"])
def test_offset_sign_and_units(method):
    cfg = RowConfig(centroid=method)
    cam = RowCameraConfig(cm_per_px=0.25, mount_offset_cm=1.5)
    est = R.estimate_camera(_mask_with_band(150, 160), cam, cfg)  # centroid 154.5
    assert est.valid
    assert est.offset_px == pytest.approx(154.5 - 120)
    assert est.offset_cm == pytest.approx((154.5 - 120) * 0.25 + 1.5)
    below = R.estimate_camera(_mask_with_band(20, 30), cam, cfg)
    assert below.offset_cm < 0


def test_travel_axis_y_uses_columns():
    m = np.zeros((320, 240), np.uint8)
    m[:, 40:50] = 255
    est = R.estimate_camera(m, RowCameraConfig(), RowConfig(travel_axis="y"))
    assert est.offset_px == pytest.approx(44.5 - 120)


def test_confidence_range_and_ordering():
    strong = R.estimate_camera(_mask_with_band(100, 120), RowCameraConfig())
    m = _mask_with_band(100, 120)
    m[:, 1::2] = 0  # sparser row: 25 % of the travel length
    m[:, ::4] = 0
    m[::3, :] = np.maximum(m[::3, :], 255 * (np.arange(320) % 7 == 0))  # background speckle
    weak = R.estimate_camera(m, RowCameraConfig())
    assert 0.0 <= weak.confidence < strong.confidence <= 1.0


def _est(offset_cm, peak, conf=0.8, cm_per_px=0.2):
    return R.RowEstimate(True, offset_cm, offset_cm / cm_per_px, 120 + offset_cm / cm_per_px,
                         peak, 1000, conf, cm_per_px)


def test_fusion_mean_when_agree():
    cfg = RowConfig()  # 30 px = 6 cm at 0.2 cm/px
    f = R.fuse(_est(1.0, 50), _est(6.9, 10), cfg)
    assert f.case is R.FusionCase.MEAN and f.valid
    assert f.offset_cm == pytest.approx(3.95)
    assert f.left_offset_cm == 1.0 and f.right_offset_cm == 6.9
    assert 0.0 < f.confidence <= 1.0


def test_fusion_boundary_30px():
    cfg = RowConfig()
    assert R.fuse(_est(0.0, 5), _est(6.0, 50), cfg).case is R.FusionCase.MEAN      # exactly 30 px
    assert R.fuse(_est(0.0, 5), _est(6.02, 50), cfg).case is R.FusionCase.RIGHT    # 30.1 px


def test_fusion_disagree_takes_stronger_camera():
    cfg = RowConfig(fusion_strength="column_sum")  # the thesis rule
    f = R.fuse(_est(-8.0, 80), _est(4.0, 20), cfg)
    assert f.case is R.FusionCase.LEFT and f.offset_cm == -8.0
    f = R.fuse(_est(-8.0, 20), _est(4.0, 80), cfg)
    assert f.case is R.FusionCase.RIGHT and f.offset_cm == 4.0
    assert f.confidence == pytest.approx(0.4)


def test_fusion_one_or_no_camera():
    none = R.RowEstimate.none(0.2)
    f = R.fuse(_est(2.0, 30), none)
    assert f.case is R.FusionCase.LEFT_ONLY and f.offset_cm == 2.0 and f.right_offset_cm is None
    f = R.fuse(None, _est(-2.0, 30))
    assert f.case is R.FusionCase.RIGHT_ONLY and f.offset_cm == -2.0
    f = R.fuse(none, None)
    assert f.case is R.FusionCase.NONE and not f.valid and f.offset_cm is None and f.confidence == 0


def test_detector_on_frames_and_no_plant_frames():
    rng = np.random.default_rng(0)
    soil = np.clip(rng.normal((90, 118, 150), 20, (240, 320, 3)), 0, 255).astype(np.uint8)
    det = R.RowDetector(PlantConfig(), RowConfig())
    f = det.estimate(soil, soil)
    assert f.case is R.FusionCase.NONE and not f.valid and f.offset_cm is None
    with pytest.raises(InputError, match="frame.dtype"):
        det.estimate(soil.astype(np.float32), soil)


def test_detector_mount_offsets_are_per_camera():
    from ecu.sim.rowscene import RowField

    field = RowField("soy", "10-15", "low", seed=5, length_m=1.0)
    frame, truth = field.frame(4.0, 0.3)
    rows = RowConfig(joint_peak=False)  # each camera on its own: same frame, same centroid
    rows = dataclasses.replace(rows, right=dataclasses.replace(rows.right, mount_offset_cm=2.0))
    f = R.RowDetector(PlantConfig(), rows).estimate(frame, frame)
    assert f.right_offset_cm - f.left_offset_cm == pytest.approx(2.0)
    assert f.case is R.FusionCase.MEAN
    assert f.offset_cm == pytest.approx(f.left_offset_cm + 1.0)
    assert abs(f.left_offset_cm - truth) < 1.5


def test_fusion_occupancy_strength_and_fallback():
    cfg = RowConfig()  # default: occupancy decides, the column sum breaks ties
    a = dataclasses.replace(_est(-8.0, 80), occupancy=5)
    b = dataclasses.replace(_est(4.0, 20), occupancy=12)
    f = R.fuse(a, b, cfg)
    assert f.case is R.FusionCase.RIGHT and f.offset_cm == 4.0
    assert R.fuse(a, b, RowConfig(fusion_strength="column_sum")).case is R.FusionCase.LEFT
    b = dataclasses.replace(b, occupancy=5)
    assert R.fuse(a, b, cfg).case is R.FusionCase.LEFT


def test_segment_counts_and_occupancy_profile():
    m = np.zeros((240, 320), np.uint8)
    for k in range(16):
        m[100:104, 20 * k + 8:20 * k + 11] = 255   # small row plants recurring in every segment
    m[180:200, 0:60] = 255               # one big weed blob in 3 of 16 segments
    c = R.segment_counts(m, 16)
    assert c.shape == (240, 16) and c.sum(axis=1).tolist() == R.lateral_sums(m).tolist()
    assert c[101].tolist() == [3] * 16 and c[190, :3].tolist() == [20, 20, 20]
    occ = R.occupancy_profile(c, 1)
    assert occ[101] == 16 and occ[190] == 3 and occ[50] == 0
    assert R.lateral_sums(m)[190] > R.lateral_sums(m)[101]   # raw sums: the weed is stronger
    est = R.estimate_camera(m, RowCameraConfig(), RowConfig())
    assert est.centroid_px == pytest.approx(101.5, abs=0.6) and est.occupancy == 16
    thesis = R.estimate_camera(m, RowCameraConfig(), RowConfig(centroid="thesis"))
    assert thesis.centroid_px > 150                           # pulled to the weed blob
    cy = R.segment_counts(np.ascontiguousarray(m.T), 16, "y")
    assert np.array_equal(cy, c)


def test_occupancy_line_robust_to_sideways_leaf():
    m = np.zeros((240, 320), np.uint8)
    m[118:123, :] = 255                  # stem line at 120
    m[123:150, 60:75] = 255              # one long leaf pointing to one side
    est = R.estimate_camera(m, RowCameraConfig(), RowConfig())
    assert abs(est.centroid_px - 120.0) < 1.5


def test_joint_peak_uses_other_camera_and_mount_offsets():
    from ecu.sim.rowscene import RowField

    fl = RowField("corn", "0-5", "high", seed=11, length_m=1.5, meander_phase=0.0)
    fr = RowField("corn", "0-5", "high", seed=12, length_m=1.5, meander_phase=0.0)
    rows = RowConfig()
    rows = dataclasses.replace(rows, right=dataclasses.replace(rows.right, mount_offset_cm=2.0))
    det = R.RowDetector(PlantConfig(), rows)
    worst_alone = []
    for along in (0.1, 0.6, 1.1):
        left, truth = fl.frame(4.0, along, 1.0)
        right, truth_r = fr.frame(6.0, along, 1.0)    # mounted 2 cm further: sees the row 2 cm lower
        assert truth_r == pytest.approx(truth - 2.0, abs=1e-6)
        f = det.estimate(left, right)
        # corn 0-5 cm in high weeds, with real-photo colours: 4 seedlings per frame
        assert f.valid and abs(f.offset_cm - truth) < 2.0
        assert abs(f.right_offset_cm - truth) < 2.0 and abs(f.left_offset_cm - truth) < 2.0
        alone = R.RowDetector(PlantConfig(), dataclasses.replace(rows, joint_peak=False))
        worst_alone.append(max(abs(v - truth) for v in (alone.estimate(left, right).left_offset_cm,
                                                        alone.estimate(left, right).right_offset_cm)))
    assert max(worst_alone) > 5.0      # on its own one camera locks onto weeds at least once


def _band_centroid_loops(sums, cfg, peak=None):
    """The band centroid written plainly with loops (the reference of the vectorised one)."""
    sm = np.convolve(sums.astype(np.float64), np.ones(cfg.smooth_px) / cfg.smooth_px, mode="same") \
        if cfg.smooth_px > 1 else sums.astype(np.float64)
    if peak is None:
        peak = int(np.argmax(sm))
    above = sm >= cfg.band_frac * sm[peak]
    lo = peak
    while lo > 0 and above[lo - 1]:
        lo -= 1
    hi = peak
    while hi < sums.size - 1 and above[hi + 1]:
        hi += 1
    base = float(np.median(sums))
    w = np.maximum(sums[lo:hi + 1].astype(np.float64) - base, 0.0)
    if w.sum() <= 0:
        return None
    return float(lo + np.dot(w, np.arange(w.size)) / w.sum())


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 320), min_size=8, max_size=240), st.integers(0, 10_000))
def test_vectorised_band_centroid_agrees_with_the_loop_version(values, pick):
    from ecu.vision.rows import _band_centroid

    sums = np.array(values, dtype=np.int64)
    cfg = RowConfig()
    peak = None if pick % 3 == 0 else pick % sums.size
    got = _band_centroid(sums, cfg, peak)
    want = _band_centroid_loops(sums, cfg, peak)
    assert (got is None) == (want is None)
    if got is not None:
        assert got == pytest.approx(want, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(0, 100_000), min_size=1, max_size=300))
def test_fast_median_equals_numpy_median(values):
    a = np.array(values, dtype=np.int64)
    assert R.median(a) == float(np.median(a))


def test_fast_median_of_nothing_is_a_clear_error():
    with pytest.raises(InputError, match="median: expected at least one value"):
        R.median(np.array([], dtype=np.int64))


def test_no_plant_and_no_line_are_told_apart():
    """Bare soil: every camera says NO_PLANT and so does the fused result; a single camera
    missing its frame does not turn NO_PLANT into a row."""
    rng = np.random.default_rng(0)
    soil = np.clip(rng.normal((90, 118, 150), 4, (240, 320, 3)), 0, 255).astype(np.uint8)
    det = R.RowDetector(PlantConfig(), RowConfig())
    f = det.estimate(soil, soil)
    assert not f.valid and f.left.reason == R.NO_PLANT and f.reason == R.NO_PLANT
    assert det.estimate(soil, None).reason == R.NO_PLANT
    assert det.estimate(None, None).reason == "no row frames"
    none = R.RowEstimate.none(0.2, 500)
    assert none.reason == R.NO_LINE
    assert R.fuse(none, R.RowEstimate.none(0.2, 3, R.NO_PLANT)).reason == R.NO_LINE
