"""Ground scenes: determinism, geometry of the rendered motion, ground truth, bad arguments."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ecu.errors import InputError
from ecu.sim.groundscene import (CONDITIONS, SURFACES, FieldConditions, GroundScene, Profile,
                                SpeedSchedule, ground_sequence)
from ecu.vision.calibration import CameraCalibration


def test_same_seed_same_frames_other_seed_other_frames():
    a = [f for f, _ in ground_sequence("gravel", frames=4, seed=3, texture_px=1024)]
    b = [f for f, _ in ground_sequence("gravel", frames=4, seed=3, texture_px=1024)]
    c = [f for f, _ in ground_sequence("gravel", frames=4, seed=4, texture_px=1024)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[1], c[1])


def test_forward_motion_moves_the_ground_down_the_image_by_distance_over_mm_per_px():
    sc = GroundScene("asphalt", 1, mm_per_px=2.0, implement=False, noise_sigma=0.0,
                     texture_px=1024)
    g0 = cv2.cvtColor(sc.frame(0.0, 0.0, 0.0), cv2.COLOR_BGR2GRAY).astype(np.float32)
    g1 = cv2.cvtColor(sc.frame(0.050, 0.0, 0.0), cv2.COLOR_BGR2GRAY).astype(np.float32)
    (dx, dy), _ = cv2.phaseCorrelate(g0, g1)
    assert dx == pytest.approx(0.0, abs=0.1) and dy == pytest.approx(25.0, abs=0.1)
    g2 = cv2.cvtColor(sc.frame(0.0, 0.030, 0.0), cv2.COLOR_BGR2GRAY).astype(np.float32)
    (dx, dy), _ = cv2.phaseCorrelate(g0, g2)  # moving left: ground moves right
    assert dx == pytest.approx(15.0, abs=0.1) and dy == pytest.approx(0.0, abs=0.1)


def test_truth_follows_the_profile():
    prof = Profile(1.0, 5.0, 0.25)
    seq = list(ground_sequence("turf", prof, 25.0, 2, n_frames=6, texture_px=1024))
    for f, g in seq[1:]:
        assert f.shape == (480, 640, 3) and f.dtype == np.uint8
        mean_v = (prof.distance(g.t_s) - prof.distance(g.t_s - 0.04)) / 0.04
        assert g.speed_mps == pytest.approx(mean_v, rel=1e-6)
        assert 0.98 <= g.scale <= 1.02 and 0 <= g.blur_px < 10
    yaw = np.array([g.yaw_rad for _, g in seq])
    assert np.all(np.abs(np.diff(yaw)) <= np.radians(2.0) + 1e-12)


def test_compressed_profile_spans_the_range():
    seq = list(ground_sequence("seedlings", frames=9, seed=1, texture_px=1024, size=(320, 240)))
    speeds = [g.speed_mps for _, g in seq[1:]]
    assert speeds[0] == pytest.approx(1.25) and speeds[-1] == pytest.approx(4.75)
    assert seq[0][0].shape == (240, 320, 3)


def test_static_implement_parts_do_not_move():
    sc = GroundScene("residue", 1, texture_px=1024, noise_sigma=0.0)
    a, b = sc.frame(0.0, 0.0, 0.0), sc.frame(0.1, 0.0, 0.3)
    still = np.all(a == b, axis=2)
    assert still[-5:, :20].all() and still.mean() < 0.2


def test_distorted_rendering_matches_the_calibration():
    cal = CameraCalibration(640, 480, 500.0, 500.0, 320.0, 240.0, k1=-0.3)
    sc = GroundScene("gravel", 1, texture_px=1024, calibration=cal, noise_sigma=0.0)
    plain = GroundScene("gravel", 1, texture_px=1024, noise_sigma=0.0)
    d = sc.frame(0.0, 0.0, 0.0)
    und = cal.undistorter()(d)
    ref = plain.frame(0.0, 0.0, 0.0)
    centre = (slice(140, 340), slice(220, 420))
    err = np.abs(und[centre].astype(int) - ref[centre].astype(int)).mean()
    assert err < 6.0
    assert np.abs(d[centre].astype(int) - ref[centre].astype(int)).mean() > err


def test_bad_arguments_are_named():
    with pytest.raises(InputError, match="surface: expected one of gravel"):
        GroundScene("snow")
    with pytest.raises(InputError, match="mm_per_px"):
        GroundScene("gravel", mm_per_px=0.0)
    assert len(SURFACES) == 6


# ----------------------------------------------------------------------------- field conditions

def _grey(img):
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)


def _patch_flows(a, b, step=64, win=48):
    """Phase-correlation shift of every win x win patch (dx, dy) px."""
    out = []
    h, w = a.shape
    for y in range(0, h - win + 1, step):
        for x in range(0, w - win + 1, step):
            (dx, dy), _ = cv2.phaseCorrelate(a[y:y + win, x:x + win], b[y:y + win, x:x + win])
            out.append((dx, dy))
    return np.array(out)


def test_relief_gives_consistent_parallax_around_the_ground_plane_shift():
    cond = FieldConditions(relief_mm=25.0, ridge_mm=15.0, camera_height_mm=600.0)
    sc = GroundScene("gravel", 2, implement=False, noise_sigma=0.0, texture_px=1024,
                     conditions=cond)
    flat = GroundScene("gravel", 2, implement=False, noise_sigma=0.0, texture_px=1024)
    a, b = _grey(sc.frame(0.0, 0.0, 0.0)), _grey(sc.frame(0.012, 0.0, 0.0))
    fl = _patch_flows(a, b)
    ratio = fl[:, 1] / 12.0  # 12 mm at 1 mm/px on the mean ground plane
    assert np.median(ratio) == pytest.approx(1.0, abs=0.02)
    assert 0.02 < ratio.max() - ratio.min() < 0.25  # +-25 mm at 600 mm: points 2-8 % off
    assert np.abs(fl[:, 0]).max() < 0.5
    # no relief, same rays: identical to the flat (affine) rendering
    zero = GroundScene("gravel", 2, implement=False, noise_sigma=0.0, texture_px=1024,
                       conditions=FieldConditions(camera_height_mm=600.0))
    d = zero._render_rays(0.0, 0.0, 0.0, 1.0, 0.0, 0.0).astype(int) - flat.frame(0, 0, 0)
    assert np.abs(d).mean() < 1.0


def test_vibration_tilt_shifts_the_image_without_travel():
    cond = FieldConditions(camera_height_mm=600.0)
    sc = GroundScene("asphalt", 1, implement=False, noise_sigma=0.0, texture_px=1024,
                     conditions=cond)
    g0 = _grey(sc.frame(0.0, 0.0, 0.0))
    g1 = _grey(sc.frame(0.0, 0.0, 0.0, pitch_rad=np.radians(0.3), roll_rad=np.radians(-0.2)))
    # the same image as a travel of H tan(tilt): 600 mm x tan(0.3 deg) forward, x tan(0.2 deg) left
    f = 600.0
    g2 = _grey(sc.frame(f * np.tan(np.radians(0.3)) / 1000.0,
                        f * np.tan(np.radians(0.2)) / 1000.0, 0.0))
    (dx, dy), _ = cv2.phaseCorrelate(g0, g1)
    (ex, ey), _ = cv2.phaseCorrelate(g0, g2)
    assert dy == pytest.approx(ey, abs=0.05) and dx == pytest.approx(ex, abs=0.05)
    assert dy == pytest.approx(3.1, abs=0.3) and dx == pytest.approx(2.1, abs=0.3)


def test_vibrating_sequence_has_bounded_tilt_and_zero_truth_at_standstill():
    cond = FieldConditions(vibration_deg=0.3)
    seq = list(ground_sequence("turf", SpeedSchedule(((2.0, 0.0),)), 25.0, 1, n_frames=50,
                               texture_px=1024, size=(160, 120), conditions=cond))
    pitch = np.array([g.pitch_rad for _, g in seq])
    assert np.all(np.abs(pitch) <= np.radians(0.3) + 1e-12)
    assert np.abs(pitch).max() > np.radians(0.15)
    assert all(g.speed_mps == 0.0 and not g.reverse for _, g in seq)
    assert not np.array_equal(seq[3][0], seq[4][0])  # the image moves although we stand still


def test_speed_schedule_standstill_creep_stop_go_and_reverse():
    s = SpeedSchedule(((1.0, 0.0), (1.0, 0.3), (2.0, 2.0), (2.5, -1.0)), accel_mps2=1.5)
    assert s.duration_s() == pytest.approx(6.5)
    assert s.speed(0.5) == 0.0 and s.speed(1.9) == pytest.approx(0.3, abs=1e-9)
    v = np.array([s.speed(t) for t in np.arange(0, 6.5, 0.01)])
    assert np.abs(np.diff(v)).max() <= 1.5 * 0.01 + 1e-6  # acceleration bound
    assert v.min() == pytest.approx(-1.0, abs=1e-6) and v.max() == pytest.approx(2.0, abs=1e-6)
    assert s.distance(6.49) == pytest.approx(np.trapezoid(v, dx=0.01), abs=0.02)
    seq = list(ground_sequence("gravel", s, 25.0, 1, n_frames=150, texture_px=1024,
                               size=(160, 120), yaw_deg_per_frame=0.0))
    back = [g for _, g in seq if g.reverse]
    fwd = [g for _, g in seq if not g.reverse and g.speed_mps > 0.05]
    assert back and fwd and all(g.t_s > 4.0 for g in back)
    assert all(abs(g.heading_deg - 270.0) < 1.0 for g in back)
    assert all(abs(g.heading_deg - 90.0) < 1.0 for g in fwd)
    assert all(g.speed_mps >= 0 for _, g in seq)
    with pytest.raises(InputError, match="segments\\[1\\].target_mps"):
        SpeedSchedule(((1.0, 0.0), (1.0, 99.0)))


def test_shadow_and_dirt_stay_fixed_in_the_image():
    cond = FieldConditions(shadow=True, dirt=6)
    sc = GroundScene("asphalt", 3, implement=False, noise_sigma=0.0, texture_px=1024,
                     conditions=cond)
    plain = GroundScene("asphalt", 3, implement=False, noise_sigma=0.0, texture_px=1024)
    ratios = []
    for x in (0.0, 0.07, 0.21):
        r = (_grey(sc.frame(x, 0.0, 0.0)) + 1.0) / (_grey(plain.frame(x, 0.0, 0.0)) + 1.0)
        ratios.append(r)
    for r in ratios[1:]:
        assert np.abs(r - ratios[0]).mean() < 0.03  # the stain does not move with the ground
    col = np.median(ratios[0], axis=0)
    shaded = (col < 0.6).mean()
    assert 0.25 < shaded < 0.42 and col[-1] > 0.6  # a third of the image, on the left
    row = cv2.GaussianBlur(ratios[0], (0, 0), 2.0)[240]  # dirt-free enough, texture averaged
    assert np.abs(np.diff(row)).max() > 0.08  # a sharp edge: 60 % darker within a few px


def test_sparse_texture_has_less_contrast_and_light():
    sparse = GroundScene("gravel", 1, implement=False, noise_sigma=0.0, texture_px=1024,
                         conditions=FieldConditions(contrast=0.35, light=0.55))
    plain = GroundScene("gravel", 1, implement=False, noise_sigma=0.0, texture_px=1024)
    a, b = _grey(sparse.frame(0, 0, 0)), _grey(plain.frame(0, 0, 0))
    assert a.std() < 0.3 * b.std() and a.mean() < 0.65 * b.mean()


def test_named_conditions_and_bad_condition_values():
    assert {"flat", "relief", "vibration", "standstill", "reverse", "shadow", "dirt", "sparse",
            "field"} <= set(CONDITIONS)
    with pytest.raises(InputError, match="vibration_deg"):
        FieldConditions(vibration_deg=5.0)
    with pytest.raises(InputError, match="relief_mm"):
        FieldConditions(relief_mm=-1.0)
