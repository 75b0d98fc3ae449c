"""Ground tracking: thesis histogram filter, every method on short rendered sequences, bad input."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from ecu.errors import InputError, UnsupportedError
from ecu.sim.groundscene import GroundScene, Profile, ground_sequence
from ecu.vision.ground_config import GroundConfig
from ecu.vision.tracking import (SpeedSample, circular_mean_deg, dominant_angle,
                                 histogram_filter, make_tracker, polar_speed)


def _vec(angles_deg, r=10.0):
    a = np.radians(np.asarray(angles_deg, float))
    return r * np.cos(a), r * np.sin(a)


def test_dominant_angle_is_argmax_of_second_gradient_of_cumulative_histogram():
    # bins 43:2 44:4 45:6 46:4 47:2 -> the rule picks the steepest rise of the histogram (43),
    # which is what np.gradient(np.gradient(cumsum(h))) gives; computed here independently
    angles = [43] * 2 + [44] * 4 + [45] * 6 + [46] * 4 + [47] * 2 + [200]
    h = np.bincount(np.array(angles), minlength=360).astype(float)
    expect = int(np.argmax(np.gradient(np.gradient(np.cumsum(h)))))
    assert dominant_angle(np.array(angles, float)) == expect == 43
    dx, dy = _vec(np.array(angles, float))
    mask, dom = histogram_filter(dx, dy)
    assert dom == 43
    theta = np.rint(np.degrees(np.arctan2(dy, dx)) % 360)
    assert set(theta[mask]) == {43.0, 44.0} and mask.sum() == 6


def test_histogram_wraps_around_0_and_360():
    # steepest rise at bin 0 -> keep 359, 0 and 1 (the 359 vector is one degree away)
    angles = [359.2, 0.1] + [1.0] * 8 + [2.0] * 8 + [180.0]
    dx, dy = _vec(angles)
    mask, dom = histogram_filter(dx, dy)
    assert dom == 0
    assert mask[0] and mask[1] and mask[2:10].all()
    assert not mask[10:].any()
    r, heading, kept = polar_speed(dx, dy)
    assert kept == 10 and r == pytest.approx(10.0)
    assert 0.5 < heading < 1.0  # circular mean across the wrap, not ~180
    # a cluster straddling 0/360 is found like one in the middle
    shifted = dominant_angle((np.array(angles) + 180.0) % 360.0)
    assert shifted == 180


def test_histogram_empty_case_gives_nan_not_an_error():
    mask, dom = histogram_filter(np.zeros(0), np.zeros(0))
    assert dom is None and mask.size == 0
    assert dominant_angle(np.zeros(0)) is None
    r, heading, kept = polar_speed(np.zeros(0), np.zeros(0))
    assert math.isnan(r) and math.isnan(heading) and kept == 0
    assert math.isnan(circular_mean_deg(np.zeros(0)))


def test_speed_is_median_radius_of_kept_vectors():
    # rule picks 88 (steepest rise) -> keeps the 89 deg vectors only
    ang = np.array([89, 89, 90, 90, 90, 90, 91, 91, 200], float)
    rad = np.array([8, 12, 10, 10, 10, 10, 30, 30, 50], float)
    dx, dy = _vec(ang, 1.0)
    r, heading, kept = polar_speed(dx * rad, dy * rad)
    assert kept == 2 and r == pytest.approx(10.0) and heading == pytest.approx(89.0, abs=1e-6)


@pytest.fixture(scope="module")
def seq():
    """12 frames of turf at ~1.5 m/s, 25 fps, 1 mm/px, 640x480, yaw/bounce/blur/exposure on."""
    return list(ground_sequence("turf", Profile(1.5, 6.0, 0.25), 25.0, 3, n_frames=12,
                                texture_px=2048))


@pytest.mark.parametrize("method,match", [("default", None), ("phase", None),
                                          ("clorb", "crosscheck"), ("clorb", "ratio"),
                                          ("orb", "crosscheck"), ("sift", "ratio")])
def test_each_method_tracks_a_rendered_sequence(seq, method, match):
    tr = make_tracker(method, GroundConfig(), match=match)
    out = [tr.update(f, g.t_s) for f, g in seq]
    assert not out[0].valid and not out[0].fault and math.isnan(out[0].speed_mps)
    errs = [abs(s.raw_speed_mps - g.speed_mps) for s, (_, g) in zip(out[1:], seq[1:]) if s.valid]
    assert len(errs) >= 9
    tol = 0.05 if method == "default" else 0.15
    assert np.median(errs) < tol
    valid = [s for s in out if s.valid]
    assert all(60 < s.heading_deg < 120 for s in valid)  # ground moves down the image
    assert tr.stats.frames == 12 and tr.stats.valid == len(valid)


def test_surf_is_unsupported_without_contrib():
    if hasattr(cv2, "xfeatures2d"):
        pytest.skip("this OpenCV build has xfeatures2d; SURF may be available")
    with pytest.raises(UnsupportedError, match="surf.*xfeatures2d"):
        make_tracker("surf", GroundConfig())


def test_unknown_method_and_matcher_are_named():
    with pytest.raises(InputError, match="method: expected one of .*got 'fast'"):
        make_tracker("fast", GroundConfig())
    with pytest.raises(InputError, match="match: expected"):
        make_tracker("clorb", GroundConfig(), match="knn")


@pytest.mark.parametrize("method", ["default", "clorb", "phase"])
def test_bad_input_gives_invalid_samples_without_crashing(seq, method):
    tr = make_tracker(method, GroundConfig())
    f0, f1 = seq[0][0], seq[1][0]
    assert not tr.update(f0, 0.0).valid
    s = tr.update(f1.astype(np.float32), 0.04)
    assert s.fault and not s.valid and math.isnan(s.speed_mps)
    s = tr.update(f1[:, :, :2].copy(), 0.08)
    assert s.fault
    s = tr.update(cv2.resize(f1, (320, 240)), 0.12)  # size changed mid-stream
    assert s.fault
    black = np.zeros_like(f1)
    tr.update(f0, 0.16)
    s = tr.update(black, 0.20)
    assert not s.valid and not s.fault  # no estimate, but not a tracker fault
    assert tr.stats.faults == 3 and tr.stats.no_estimate >= 2
    tr.reset()
    assert tr.stats.frames == 0


def test_default_gate_rejects_frames_that_do_not_match():
    a = GroundScene("gravel", 1, texture_px=2048)
    b = GroundScene("pasture", 2, texture_px=2048)
    tr = make_tracker("default", GroundConfig())
    out = []
    for i in range(8):
        sc = a if i % 2 == 0 else b
        out.append(tr.update(sc.frame(0.04 * i, 0.0, 0.0), i / 25.0))
    assert not any(s.valid for s in out), "unrelated frames must be invalid, never guessed"


def test_crop_height_scales_the_speed(seq):
    base = make_tracker("default", GroundConfig())
    crop = make_tracker("default", GroundConfig(crop_height_cm=20.0))
    for f, g in seq[:4]:
        s0 = base.update(f, g.t_s)
        s1 = crop.update(f, g.t_s)
    factor = (100.0 - 20.0 ** 1.0918) / 100.0
    # (the default predicts the next search window from its own, scaled, motion: the grid
    # lands a fraction of a pixel elsewhere, hence not bit-exact)
    assert s1.raw_speed_mps == pytest.approx(s0.raw_speed_mps * factor, rel=1e-3)


def test_speed_sample_is_frozen():
    s = SpeedSample(0.0, 1.0, 1.0, 90.0, 10, True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.speed_mps = 2.0  # type: ignore[misc]


# ------------------------------------------------------------------ default method, field conditions

def _run(method, cond, schedule, n, seed=4, cfg=None, surface="gravel"):
    from ecu.sim.groundscene import CONDITIONS

    cfg = cfg or GroundConfig(subject_depth_cm=60.0)
    tr = make_tracker(method, cfg)
    out = []
    for img, g in ground_sequence(surface, schedule, 25.0, seed, n_frames=n, texture_px=1024,
                                  conditions=CONDITIONS[cond]):
        out.append((tr.update(img, g.t_s), g))
    return out


def test_default_measures_relief_parallax_instead_of_rejecting_it():
    res = _run("default", "relief", Profile(1.5, 5.0, 1.5), 30)[5:]
    valid = [s.valid for s, _ in res]
    err = np.array([abs(s.speed_mps - g.speed_mps) for s, g in res if s.valid])
    assert np.mean(valid) == 1.0
    assert np.percentile(err, 95) < 0.06


def test_default_reads_zero_at_standstill_despite_vibration_and_follows_creep():
    from ecu.sim.groundscene import SpeedSchedule

    sched = SpeedSchedule(((1.2, 0.0), (1.2, 0.3)), accel_mps2=1.5)
    res = _run("default", "standstill", sched, 60)
    still = [s for s, g in res[6:28] if g.speed_mps == 0.0]
    assert still and all(s.valid and s.speed_mps == 0.0 for s in still)
    creep = [(s, g) for s, g in res[45:] if g.speed_mps > 0.25]
    assert creep and all(s.valid and abs(s.speed_mps - g.speed_mps) < 0.05 for s, g in creep)


def test_default_detects_reverse_from_the_configured_forward_direction():
    from ecu.sim.groundscene import SpeedSchedule

    sched = SpeedSchedule(((0.8, 1.0), (1.6, -1.0)), accel_mps2=2.0, v0_mps=1.0)
    res = _run("default", "reverse", sched, 60)
    t_rev = min(g.t_s for _, g in res if g.reverse)
    for s, g in res[3:]:
        if g.reverse and g.t_s > t_rev + 0.3:
            assert s.reverse and abs(s.speed_mps - g.speed_mps) < 0.06
        elif not g.reverse and g.speed_mps > 0.3:
            assert not s.reverse
    # the camera mounted the other way round: the same images read as reverse
    flipped = _run("default", "reverse", sched, 12,
                   cfg=GroundConfig(subject_depth_cm=60.0, forward_image_deg=270.0))
    assert all(s.reverse for s, _ in flipped[3:])


def test_default_on_a_reduced_decode_gives_the_same_speed():
    seq = list(ground_sequence("turf", Profile(2.0, 3.0, 1.0), 25.0, 2, n_frames=12,
                               texture_px=2048))
    full, red = make_tracker("default"), make_tracker("default")
    for img, g in seq:
        a = full.update(img, g.t_s)
        grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        b = red.update(cv2.resize(grey, (320, 240), interpolation=cv2.INTER_AREA), g.t_s,
                       px_scale=2)
    assert a.valid and b.valid and b.speed_mps == pytest.approx(a.speed_mps, rel=0.01)
    assert a.speed_mps == pytest.approx(seq[-1][1].speed_mps, abs=0.05)
    with pytest.raises(InputError, match="px_scale"):
        red.update(grey, 1.0, px_scale=3)


def test_cross_travel_fit_reads_zoom_and_rotation_free_of_relief_parallax():
    from ecu.vision.tracking import _cross_travel_fit

    rng = np.random.default_rng(1)
    a = rng.uniform(-150, 150, (80, 2))
    th = np.radians(1.5)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    travel = np.array([3.0, 80.0])
    e = travel / np.linalg.norm(travel)
    # a ground slope along the travel: points further along are higher, move up to 3 % faster
    # (parallax, along the travel only) -- read as zoom by a fit on both components
    along = (a @ e) / 150.0 * 0.03 * np.linalg.norm(travel)
    b = travel + 1.01 * a @ rot.T + along[:, None] * e + rng.normal(0, 0.1, a.shape)
    b[:6, 0] += 3.0  # a few points half-following a lens blotch
    t, s, r = _cross_travel_fit(a, b, travel)
    assert s == pytest.approx(1.01, abs=0.001)
    assert np.degrees(r) == pytest.approx(1.5, abs=0.05)
    assert t @ e == pytest.approx(np.linalg.norm(travel) + along.mean(), abs=0.15)
    # no travel (standstill): still a similarity fit
    t0, s0, _ = _cross_travel_fit(a, 1.01 * a @ rot.T, np.zeros(2))
    assert s0 == pytest.approx(1.01, abs=1e-6) and np.allclose(t0, 0.0, atol=1e-6)


def _filter_run(line, accel=2.0, vib_mm=3.14, f_hz=18.0, seconds=4.0, seed=3):
    """Feed the motion filter the accumulated position of a vehicle accelerating at ``accel``
    (m/s^2) from 0.5 m/s, plus a vibration line at ``f_hz`` (aliased by 25 fps) and broadband
    jitter; returns (time s, true speed m/s, filtered speed m/s) per frame."""
    from ecu.vision.tracking import _MotionFilter

    rng = np.random.default_rng(seed)
    dt = 0.04
    f = _MotionFilter(0.6 * vib_mm, 1e7, vib_mm, line)
    out = []
    for k in range(int(seconds / dt)):
        t = k * dt
        pos_mm = 1000.0 * (0.5 * t + 0.5 * accel * t * t)
        vib = vib_mm * (0.8 * np.sin(2 * np.pi * f_hz * t + 0.3) + 0.2 * rng.uniform(-1, 1))
        z = np.array([0.3 * vib, pos_mm + vib])
        if not f.started:
            f.reset(z)
            f.x[1] = [0.0, 500.0]
            continue
        f.predict(dt)
        f.correct(z, t)
        v = f.x[1] - 0.5 * dt * f.x[2]
        out.append((t, 0.5 + accel * (t - 0.5 * dt), float(np.hypot(*v)) / 1000.0))
    return np.array(out)


def test_vibration_line_is_taken_out_and_a_2_mps2_ramp_is_followed():
    on, off = _filter_run(True), _filter_run(False)
    late = on[:, 0] > 2.0  # the line is found within the first ~1-2 s
    err_on = np.abs(on[late, 2] - on[late, 1])
    err_off = np.abs(off[late, 2] - off[late, 1])
    assert np.percentile(err_on, 95) < 0.02  # m/s, while accelerating at 2 m/s^2
    assert np.percentile(err_on, 95) < 0.5 * np.percentile(err_off, 95)
    # no line in the signal (broadband only): modelling one costs nothing much
    flat = _filter_run(True, f_hz=0.0)
    assert np.percentile(np.abs(flat[late, 2] - flat[late, 1]), 95) < 0.015


def test_bounce_filter_follows_the_bounce_and_ignores_a_biased_scale():
    from ecu.vision.tracking import _BounceFilter

    rng = np.random.default_rng(2)
    dt = 0.04
    for amp, bias in ((0.02, 0.005), (0.0, 0.0)):
        f = _BounceFilter()
        err = []
        prev = 0.0
        for k in range(1, 150):
            t = k * dt
            log_s = amp * np.sin(2 * np.pi * 2.2 * t)  # camera height about its ride height
            # measured ratio previous / current footprint, with a bias of ``bias`` per frame
            # (it would integrate to 12 % over the run) and noise
            ratio = np.exp(prev - log_s + bias + rng.normal(0.0, 0.001))
            prev = log_s
            est = f.update(float(ratio), dt, t)
            if t > 1.5:
                assert est is not None
                err.append(est - log_s)
        assert np.percentile(np.abs(err), 95) < 0.005  # 0.5 % of the speed


def test_line_spectra_are_taken_once_per_refresh_interval_and_the_line_is_still_found(monkeypatch):
    """The vibration and bounce lines' frequencies come from a spectrum over LINE_WINDOW_S; it
    is re-estimated every LINE_REFRESH_S, not every frame (cost), and still finds the line."""
    from ecu.vision import tracking

    calls = []
    rfft = np.fft.rfft

    def counting(*a, **k):
        calls.append(1)
        return rfft(*a, **k)

    monkeypatch.setattr(np.fft, "rfft", counting)
    seconds = 4.0
    res = _filter_run(True, seconds=seconds)
    frames = int(seconds / 0.04)
    # the first spectrum needs 0.4 x LINE_WINDOW_S of samples; then one per refresh interval
    expect = (seconds - 0.4 * tracking.LINE_WINDOW_S) / tracking.LINE_REFRESH_S + 1
    assert 0 < len(calls) <= expect + 1 < frames / 3
    late = res[:, 0] > 2.0
    assert np.percentile(np.abs(res[late, 2] - res[late, 1]), 95) < 0.02  # m/s, as per frame


def test_default_measures_over_the_mean_plane_when_ridges_are_crossed_at_an_angle(monkeypatch):
    """Ridges (+-15 mm, 680 mm period) crossed at 50 deg at 4 m/s: the mean height of the ground
    in view changes from frame to frame by about 1 % of the camera height, and so would the
    along-travel shift; chaining the mean height over points tracked across frames
    (GroundTracker._relief) takes it out.  Without the chaining (RELIEF_MIN_PX = inf) the
    per-frame speed error is several times larger."""
    from ecu.sim.groundscene import FieldConditions
    from ecu.vision import tracking

    cond = FieldConditions(ridge_mm=15.0)
    scene = GroundScene("gravel", 3, 1.0, (640, 480), conditions=cond, implement=False,
                        texture_px=2048)
    th, v, fps = math.radians(50.0), 4.0, 25.0
    frames = [scene.frame(v * k / fps * math.cos(th), v * k / fps * math.sin(th), th)
              for k in range(30)]
    cfg = GroundConfig(fps=fps, subject_depth_cm=cond.camera_height_mm / 10.0)

    def p95(chained: bool) -> tuple[float, float]:
        monkeypatch.setattr(tracking, "RELIEF_MIN_PX", 10.0 if chained else math.inf)
        tr = make_tracker("default", cfg)
        out = [tr.update(f, k / fps) for k, f in enumerate(frames)][5:]
        assert all(s.valid for s in out)
        raw = np.abs(np.array([s.raw_speed_mps for s in out]) - v)
        return float(np.percentile(raw, 95)), float(np.percentile(
            np.abs(np.array([s.speed_mps for s in out]) - v), 95))

    on, off = p95(True), p95(False)
    assert off[0] > 0.02  # the ridges are there: 0.5 % of 4 m/s
    assert on[0] < 0.35 * off[0] and on[0] < 0.012  # m/s per frame
    assert on[1] < 0.012 < off[1]  # and the output (m/s)


def test_motion_and_bounce_filters_rebuild_their_cached_transition_when_the_line_or_dt_changes():
    """predict() reuses its transition matrices while dt and the line frequency stay; a change
    of either gives the same state as a filter that builds them afresh."""
    import copy

    from ecu.vision.tracking import _BounceFilter, _MotionFilter

    a = _MotionFilter(1.9, 1e7, 3.14, True)
    a.reset(np.array([0.0, 0.0]))
    a.x[1] = [10.0, 500.0]
    b = copy.deepcopy(a)
    for dt, fr in ((0.04, (np.nan, np.nan)), (0.04, (5.0, np.nan)), (0.04, (5.0, 7.0)),
                   (0.05, (5.0, 7.0)), (0.04, (6.0, 7.0)), (0.04, (6.0, 7.0))):
        a.freq_hz[:] = b.freq_hz[:] = fr
        b._fq = None  # built afresh
        a.predict(dt)
        b.predict(dt)
        assert np.array_equal(a.x, b.x) and np.array_equal(a.p, b.p)
    c, d = _BounceFilter(), _BounceFilter()
    for k, (dt, fr) in enumerate(((0.04, np.nan), (0.04, 2.0), (0.05, 2.0), (0.04, 2.5))):
        c.freq_hz = d.freq_hz = fr
        d._fq = None
        assert c.update(1.001, dt, k * dt) == d.update(1.001, dt, k * dt)
        assert np.array_equal(c.x, d.x) and np.array_equal(c.p, d.p)


def test_fast_median_and_closed_form_similarity_equal_numpy_and_least_squares():
    from ecu.vision.tracking import _median, similarity_fit

    rng = np.random.default_rng(4)
    for n in (1, 2, 3, 10, 75, 80):
        x = rng.normal(size=n)
        assert _median(x) == float(np.median(x))
    a = rng.uniform(-150.0, 150.0, (60, 2))
    th = math.radians(1.5)
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    b = np.array([3.0, 80.0]) + 1.01 * a @ rot.T + rng.normal(0.0, 0.2, a.shape)
    use = np.ones(60, bool)
    use[:7] = False
    m = np.zeros((2 * use.sum(), 4))
    m[0::2, 0] = m[1::2, 1] = 1.0
    m[0::2, 2], m[0::2, 3] = a[use, 0], -a[use, 1]
    m[1::2, 2], m[1::2, 3] = a[use, 1], a[use, 0]
    expect, *_ = np.linalg.lstsq(m, b[use].reshape(-1), rcond=None)
    params, res = similarity_fit(a, b, use)
    assert np.allclose(params, expect, rtol=0, atol=1e-9)
    assert res.shape == (60,) and np.percentile(res[use], 50) < 0.3
    # all points at one place: no zoom or rotation to see; still a (least-squares) answer
    p1, _ = similarity_fit(np.ones((5, 2)), np.ones((5, 2)) + 2.0, np.ones(5, bool))
    assert np.all(np.isfinite(p1))
