"""Pivot-hitch orientation: C.1 / C.2 math, compensation, config, the ground-motion estimator
on rendered turned frames, and the detector hook before fusion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecu.config import EcuConfig
from ecu.errors import ConfigError
from ecu.sim.rowscene import RowField
from ecu.vision.config import OrientationConfig, RowCameraConfig, RowConfig
from ecu.vision.orientation import (TOO_SLOW, MotionOrientation, RowOrientation, apply_c1,
                                    compensate_cm, false_lateral_cm, lateral_shift_cm,
                                    make_row_orientation, rotation_c1)
from ecu.vision.rows import RowDetector, RowEstimate


def test_c2_closed_form_equals_c1_rotation_of_the_centroid():
    rng = np.random.default_rng(4)
    for _ in range(200):
        xp, yp = rng.uniform(-400, 400, 2)
        th = math.radians(rng.uniform(-15, 15))
        x_new, _ = apply_c1(rotation_c1(th, xp, yp), 0.0, 0.0)
        assert lateral_shift_cm(th, xp, yp) == pytest.approx(x_new, abs=1e-9)
        # small-angle form theta^2/2 x_p - theta y_p
        small = th * th / 2 * xp - th * yp
        bound = math.hypot(xp, yp) * (abs(th) ** 3 / 6 + th ** 4 / 24) + 1e-9   # Taylor remainder
        assert abs(lateral_shift_cm(th, xp, yp) - small) <= bound


def test_c1_is_a_rigid_rotation_about_the_pivot():
    m = rotation_c1(math.radians(7.0), 30.0, -80.0)
    assert apply_c1(m, 30.0, -80.0) == pytest.approx((30.0, -80.0))
    a, b = apply_c1(m, 0.0, 0.0), apply_c1(m, 100.0, 20.0)
    assert math.dist(a, b) == pytest.approx(math.hypot(100.0, 20.0))


def test_issue_example_200_lateral_50_longitudinal():
    # camera 200 cm lateral, 50 cm along travel from the pivot (pivot at -200, -50 from it)
    v5 = lateral_shift_cm(math.radians(5.0), -200.0, -50.0)
    assert v5 == pytest.approx(200 * (math.cos(math.radians(5)) - 1) + 50 * math.sin(math.radians(5)))
    assert v5 == pytest.approx(3.60, abs=0.01)       # 4.36 from the 50 cm arm, -0.76 from 200 cm
    assert lateral_shift_cm(math.radians(2.5), -200.0, -50.0) == pytest.approx(1.99, abs=0.01)
    # relative to a guided line through the pivot it is the same
    assert false_lateral_cm(math.radians(5.0), 200.0, 50.0, 0.0) == pytest.approx(v5)


@pytest.mark.parametrize("yaw_deg", [-10.0, -5.0, 0.0, 3.0, 10.0])
def test_compensation_recovers_the_offset_of_the_guided_line(yaw_deg):
    th = math.radians(yaw_deg)
    cam = RowCameraConfig(pivot_lateral_cm=38.0, pivot_forward_cm=-70.0, mount_offset_cm=1.5)
    tool_fwd = -120.0
    pin, row = 4.0, 0.0          # pin lateral; the camera's row at 38 cm from the guided line's
    tool_lat = pin + tool_fwd * math.sin(th)
    cam_lat = pin + cam.pivot_lateral_cm * math.cos(th) + cam.pivot_forward_cm * math.sin(th)
    # the camera measures along its turned lateral axis, plus its mount offset
    measured = (row + cam.pivot_lateral_cm - cam_lat) / math.cos(th) + cam.mount_offset_cm
    got = compensate_cm(measured, th, cam, tool_fwd)
    assert got == pytest.approx(row - tool_lat + cam.mount_offset_cm, abs=1e-9)
    if yaw_deg:
        assert abs(measured - got) > 0.5    # the uncompensated offset is wrong by > 5 mm


def test_config_defaults_off_and_bounds():
    assert EcuConfig().orientation.source == "none"
    assert make_row_orientation(OrientationConfig(), RowCameraConfig(), RowCameraConfig()) is None
    with pytest.raises(ConfigError, match=r"orientation.source: expected one of none, "
                                          r"row_cameras, ground_camera, bus, got 'gyro'"):
        EcuConfig.from_dict({"orientation": {"source": "gyro"}})
    with pytest.raises(ConfigError, match=r"rows.left.pivot_forward_cm: expected "
                                          r"-1000..1000 cm, got 5000"):
        EcuConfig.from_dict({"rows": {"left": {"pivot_forward_cm": 5000}}})
    with pytest.raises(ConfigError, match=r"orientation.max_deg: expected 1..45 deg"):
        EcuConfig.from_dict({"orientation": {"max_deg": 90}})


def _frames(yaw_deg: float, kmh: float, n: int = 20, seed: int = 3):
    f = RowField("soy", 8.0, "medium", seed=seed, length_m=4.0)
    v = kmh / 3.6
    return [f.frame(0.0, i * v / 25.0, v, yaw_rad=math.radians(yaw_deg))[0] for i in range(n)]


@pytest.mark.parametrize("yaw_deg,kmh", [(0.0, 6.0), (5.0, 6.0), (-10.0, 12.0), (3.0, 9.0)])
def test_motion_orientation_of_rendered_turned_frames(yaw_deg, kmh):
    est = MotionOrientation(OrientationConfig())
    out = [est.update(img, i / 25.0) for i, img in enumerate(_frames(yaw_deg, kmh))]
    assert not out[0].valid
    good = [s for s in out[1:] if s.valid]
    assert len(good) == len(out) - 1
    err = np.array([s.theta_deg - yaw_deg for s in good])
    assert np.max(np.abs(err)) < 0.3, err
    assert all(s.shift_px == pytest.approx(kmh / 3.6 / 25 * 500, rel=0.1) for s in good)


def test_motion_orientation_too_slow_and_recovers():
    frames = _frames(4.0, 6.0, n=12)
    est = MotionOrientation(OrientationConfig(hold_frames=3))
    for i, img in enumerate(frames[:6]):
        est.update(img, i)
    assert est.last.valid
    for i in range(4):                       # standing still: the same frame again
        s = est.update(frames[5], 6 + i)
    assert not s.valid and s.reason == TOO_SLOW
    for i, img in enumerate(frames[6:]):
        s = est.update(img, 10 + i)
    assert s.valid and s.theta_deg == pytest.approx(4.0, abs=0.3)


def test_motion_orientation_travel_axis_y_matches_x():
    frames = _frames(-6.0, 8.0, n=8)
    ex = MotionOrientation(OrientationConfig(), "x")
    ey = MotionOrientation(OrientationConfig(), "y")
    for i, img in enumerate(frames):
        sx = ex.update(img, i)
        sy = ey.update(np.ascontiguousarray(img.transpose(1, 0, 2)), i)
    assert sx.theta_deg == pytest.approx(sy.theta_deg, abs=1e-6)


def test_detector_applies_the_correction_before_fusion():
    rows = RowConfig()
    det = RowDetector(rows=rows)
    f = RowField("soy", 8.0, "medium", seed=5, length_m=2.0)
    img, _ = f.frame(2.0, 0.5, 1.5)
    plain = det.estimate(img, img)
    seen = []

    def corr(name: str, est: RowEstimate | None) -> RowEstimate | None:
        seen.append(name)
        return None if est is None else RowEstimate(**{**est.__dict__,
                                                       "offset_cm": est.offset_cm + 1.0})

    det.correct = corr
    moved = det.estimate(img, img)
    assert seen == ["left", "right"]
    assert moved.left_offset_cm == pytest.approx(plain.left_offset_cm + 1.0)
    assert moved.offset_cm == pytest.approx(plain.offset_cm + 1.0)


def test_row_orientation_compensates_only_with_a_valid_orientation():
    cfg = OrientationConfig(source="row_cameras")
    cam = RowCameraConfig(pivot_lateral_cm=0.0, pivot_forward_cm=-70.0)
    ro = RowOrientation(cfg, cam, cam)
    est = RowEstimate(True, 2.0, 10.0, 130.0, 100, 1000, 0.8, 0.2)
    assert ro.correct("left", est) is est           # no frames yet: unchanged
    assert "not valid" in ro.health().reason
    for i, img in enumerate(_frames(5.0, 8.0, n=6)):
        ro.observe("left", img, i / 25.0)
        ro.observe("right", img, i / 25.0)
    assert ro.health().ok
    out = ro.correct("left", est)
    th = math.radians(ro.theta_deg())
    assert ro.theta_deg() == pytest.approx(5.0, abs=0.3)
    assert out.offset_cm == pytest.approx(compensate_cm(2.0, th, cam, cfg.tool_forward_cm))
    assert out.offset_cm - 2.0 == pytest.approx(50 * math.sin(th), abs=0.05)


def test_truth_orientation_is_the_yaw_when_the_frames_were_taken(monkeypatch):
    """--orientation truth compensates with the yaw the corrected frames were rendered with,
    not the yaw at the control step (the hitch swings up to 20 deg/s meanwhile)."""
    from ecu.sim.config import ImplementConfig, SimConfig
    from ecu.sim.simulator import Simulation

    seen = []
    true_yaw = Simulation._true_yaw_deg

    def spy(self, at_s=None):
        used = true_yaw(self, at_s)
        rendered = min(self._yaw_at, key=lambda ty: abs(ty[0] - at_s))
        seen.append((at_s, used, rendered, math.degrees(self.rig.implement.state.yaw_rad)))
        return used

    monkeypatch.setattr(Simulation, "_true_yaw_deg", spy)
    cfg = EcuConfig().replace(orientation=OrientationConfig(source="row_cameras"))
    sim = SimConfig().replace(duration_s=2.0, implement=ImplementConfig(hitch="pivot"))
    Simulation(sim, cfg, orientation_truth=True).run()      # rendered: the hook corrects
    assert len(seen) > 20 and all(at is not None for at, *_ in seen)
    for at, used, (t_frame, yaw), _now in seen:
        assert t_frame == pytest.approx(at)                  # the frames' own capture
        assert used == pytest.approx(math.degrees(yaw))
    assert any(abs(used - now) > 1e-3 for _, used, _, now in seen)


def test_analyze_reports_the_orientation_error(tmp_path):
    from ecu.analysis import analyze, format_report, load_trial, scored, write_trial

    t = np.arange(100) / 16.0
    true = 5.0 * np.sin(t)
    keep = scored(t)                    # after the warm-up, like the lateral error
    assert 10 < np.argmax(keep) < 60

    def est(i: int, y: float):
        if i < 10 or 70 <= i < 75:
            return None                 # not valid (one stretch in the warm-up, one after)
        if i == 12:
            return y + 30.0             # the warm-up's start-up error: not scored
        return y + (1.0 if i % 10 == 0 else 0.1)

    rows = [{"t_s": ti, "true_error_cm": 0.5, "true_yaw_deg": y, "est_yaw_deg": est(i, y),
             "yaw_correction_cm": 0.8} for i, (ti, y) in enumerate(zip(t, true))]
    write_trial(tmp_path / "p.csv", rows)
    write_trial(tmp_path / "s.csv", [{"t_s": ti, "true_error_cm": 0.5, "true_yaw_deg": 0.0}
                                     for ti in t])
    rep = analyze([load_trial(tmp_path / "p.csv"), load_trial(tmp_path / "s.csv")])
    p, s = rep.trials
    idx = np.flatnonzero(keep)
    valid = [i for i in idx if est(i, 0.0) is not None]
    assert p.yaw_valid_pct == pytest.approx(100.0 * len(valid) / idx.size)
    errs = [1.0 if i % 10 == 0 else 0.1 for i in valid]
    assert p.yaw_err_p95_deg == pytest.approx(np.percentile(errs, 95), abs=1e-3)
    assert p.yaw_err_p95_deg < 30
    assert p.yaw_max_deg == pytest.approx(np.max(np.abs(true[keep])), abs=1e-3)
    assert math.isnan(s.yaw_max_deg)
    text = format_report(rep)
    assert "Pivot hitch orientation" in text and "\ns " not in text.split("Pivot hitch")[1]


@pytest.mark.parametrize("yaw_deg", [0.0, 5.0, -10.0])
def test_row_angle_of_rendered_turned_frames_is_minus_the_turn(yaw_deg):
    # the row line's angle in the image; 1 deg of scatter a frame (leaves), so a mean of 8
    # independent frames (0.37 m apart) on rows without meander
    f = RowField("soy", 8.0, "medium", seed=13, length_m=4.0, meander_cm=0.0)
    det = RowDetector(rows=RowConfig(crop="soy"))
    det.row_angle = True
    ang = [det.estimate_one(f.frame(0.0, 0.37 * i, 2.5, yaw_rad=math.radians(yaw_deg))[0],
                            det.rows.left).angle_deg for i in range(8)]
    assert np.all(np.isfinite(ang))
    assert -np.mean(ang) == pytest.approx(yaw_deg, abs=0.6)


def test_frame_rotation_measures_the_turn_between_frames():
    # a camera turning by 0.4 deg a frame: the two halves' lateral shifts differ by it
    f = RowField("soy", 8.0, "medium", seed=3, length_m=4.0)
    est = MotionOrientation(OrientationConfig())
    v = 2.5
    turns = []
    for i in range(8):
        img = f.frame(0.0, i * v / 25.0, v, yaw_rad=math.radians(0.4 * i - 1.0))[0]
        g = est._grey(img)
        col = g.sum(axis=0, dtype=np.float64)
        if est._prev is not None:
            turns.append(math.degrees(est.shift(est._prev, g, col)[2]))
        est._prev = (g, col)
    assert np.allclose(turns, 0.4, atol=0.1), turns


def test_swing_is_tracked_by_rotation_and_row_angle():
    # rendered +-10 deg swing about the pin at 12 km/h, 3 s: the rotation carries the
    # orientation, the row angle anchors it (the bench's done-when is p95 <= 0.5 deg)
    from ecu.bench.orientation import swing_error
    r = swing_error(10.0, 12.0, 3.0, 3.0, seed=4)
    assert r["valid_pct"] > 95
    assert r["err_p95_deg"] < 0.6


def test_removed_crab_keys_are_named():
    with pytest.raises(ConfigError, match="crab_steps: removed"):
        EcuConfig.from_dict({"orientation": {"crab_steps": 6}})


def test_anchored_orientation_rides_through_a_sideways_jerk():
    # a frame 6 cm sideways at 6 km/h (raw direction ~40 deg, beyond max_deg): before a row
    # angle anchors the orientation it is implausible; after, its rotation still counts
    f = RowField("soy", 8.0, "medium", seed=3, length_m=4.0)
    v = 6.0 / 3.6

    def run(anchor: bool):
        est = MotionOrientation(OrientationConfig(hold_frames=1))   # no hold over a miss
        out = []
        for i in range(10):
            lat = 6.0 if i >= 5 else 0.0
            img = f.frame(lat, i * v / 25.0, v, yaw_rad=math.radians(3.0))[0]
            out.append(est.update(img, i / 25.0))
            if anchor and i == 2:
                est.row_angle(-3.0)
        return out

    free, anchored = run(False), run(True)
    assert not free[5].valid and free[5].reason == "implausible direction"
    assert anchored[5].valid
    assert all(s.theta_deg == pytest.approx(3.0, abs=0.3) for s in anchored[3:])


def test_anchored_rotation_counts_when_a_jerk_lowers_the_travel_correlation():
    # 5.8 cm sideways and 2 deg turned in one frame at 9 km/h: new ground at the side lowers
    # the travel profiles' correlation (0.65 here), not the two halves' (0.94)
    f = RowField("soy", 8.0, "medium", seed=3, length_m=8.0)
    v = 2.5

    def run(anchor: bool):
        est = MotionOrientation(OrientationConfig(min_response=0.8, hold_frames=1))
        out = []
        for i in range(8):
            jerked = i >= 4
            img = f.frame(5.8 if jerked else 0.0, 5.0 + (i - 3) * v / 25.0, v,
                          yaw_rad=math.radians(0.0 if jerked else 2.0))[0]
            out.append(est.update(img, i / 25.0))
            if anchor and i == 1:
                est.row_angle(-2.0)
        return out

    free, anchored = run(False), run(True)
    assert not free[4].valid and free[4].reason == "low correlation response"
    assert anchored[4].valid
    assert anchored[3].theta_deg == pytest.approx(2.0, abs=0.2)
    assert all(s.theta_deg == pytest.approx(0.0, abs=0.4) for s in anchored[4:])
