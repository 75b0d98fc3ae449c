"""Ground scenes: determinism, geometry of the rendered motion, ground truth, bad arguments."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ecu.errors import InputError
from ecu.sim.groundscene import SURFACES, GroundScene, Profile, ground_sequence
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
