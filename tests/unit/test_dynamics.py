"""Implement, cylinder, analog controller and the hand-driven tractor path."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecu.errors import ConfigError, InputError
from ecu.sim.config import AnalogControllerConfig, DriverConfig, ImplementConfig
from ecu.sim.dynamics import (AnalogController, Cylinder, HitchRig, Implement,
                              sensitivity_deg_per_v, tracking_deg)
from ecu.sim.field import (GRID_HZ, Field, TractorPath, crop_stage, row_error_cm,
                           wander_lateral_speed_sd)


@pytest.mark.parametrize("knob,deg_per_v", [(1, 7.7), (10, 18.8), (5.5, (7.7 + 18.8) / 2)])
def test_sensitivity_knob_maps_linearly(knob, deg_per_v):
    assert sensitivity_deg_per_v(knob) == pytest.approx(deg_per_v)


@pytest.mark.parametrize("knob,deg", [(-3, -25), (0, 0), (3, 25), (1.5, 12.5)])
def test_tracking_knob_maps_to_bias(knob, deg):
    assert tracking_deg(knob) == pytest.approx(deg)


@pytest.mark.parametrize("bad", [0.99, 10.01, math.nan])
def test_sensitivity_out_of_range_is_rejected(bad):
    with pytest.raises(InputError, match="sensitivity: expected 1..10"):
        sensitivity_deg_per_v(bad)


def test_cylinder_is_rate_and_travel_limited():
    c = Cylinder(75.0, 22.0)
    c.step(1.0, 1.0)
    assert c.angle_deg == pytest.approx(22.0)
    c.step(5.0, 1.0)          # valve saturates at full flow
    assert c.angle_deg == pytest.approx(44.0)
    for _ in range(10):
        c.step(1.0, 1.0)
    assert c.angle_deg == 75.0
    c.step(-1.0, 200.0)
    assert c.angle_deg == -75.0


def test_analog_controller_hysteresis_opens_and_closes_at_the_bands():
    cfg = AnalogControllerConfig(sensitivity=1.0, hysteresis_on_deg=1.0, hysteresis_off_deg=0.3)
    ac = AnalogController(cfg)
    v_for = lambda deg: cfg.centre_voltage + deg / 7.7  # noqa: E731
    assert ac.valve(v_for(0.9), 0.0) == 0          # inside the on band: stays closed
    assert ac.valve(v_for(1.1), 0.0) == 1          # beyond: opens towards +
    assert ac.valve(v_for(1.1), 0.7) == 1          # error 0.4 > off band: keeps moving
    assert ac.valve(v_for(1.1), 0.85) == 0         # error 0.25 <= off band: closes
    assert ac.valve(v_for(1.1), 0.85) == 0         # and stays closed (error < on band)
    assert ac.valve(v_for(-2.0), 0.0) == -1


@pytest.mark.parametrize("volts", [0.05, 8.5, math.nan])
def test_analog_controller_holds_when_signal_is_lost(volts):
    ac = AnalogController()
    assert ac.valve(volts, 0.0) == 0
    assert not ac.signal_ok


def test_hysteresis_off_band_above_on_band_is_a_config_error():
    with pytest.raises(ConfigError, match="hysteresis_off_deg"):
        AnalogControllerConfig(hysteresis_on_deg=0.5, hysteresis_off_deg=1.0)


def test_rig_settles_stabilizer_at_the_voltage_target():
    rig = HitchRig()
    v = 4.05 + 1.0
    for _ in range(400):       # 2 s at 200 Hz
        rig.step(0.005, v, 0.0, 1.67)
    target = sensitivity_deg_per_v(5.0)
    assert abs(rig.cylinder.angle_deg - target) <= 0.6 + 22 * 0.005


def _settle(cfg: ImplementConfig, angle: float, speed: float, seconds: float) -> Implement:
    imp = Implement(cfg)
    for _ in range(int(seconds / 0.005)):
        imp.step(0.005, 0.0, speed, angle)
    return imp


def test_stabilizer_steady_offset_follows_kinematics():
    cfg = ImplementConfig(hitch="stabilizer", steer_gain=0.8, relaxation_m=2.5, sway_limit_cm=100)
    imp = _settle(cfg, 5.0, 2.0, 20.0)
    assert imp.y_m == pytest.approx(0.8 * 2.5 * math.sin(math.radians(5.0)), rel=1e-3)


def test_stabilizer_responds_faster_at_higher_speed():
    cfg = ImplementConfig(hitch="stabilizer")
    slow = _settle(cfg, 5.0, 1.0, 0.5).y_m
    fast = _settle(cfg, 5.0, 3.0, 0.5).y_m
    assert fast > slow > 0


def test_stabilizer_sway_is_limited():
    cfg = ImplementConfig(hitch="stabilizer", sway_limit_cm=10.0)
    assert _settle(cfg, 60.0, 3.0, 10.0).y_m == pytest.approx(0.10)


def test_stabilizer_follows_tractor_with_a_lag():
    imp = Implement(ImplementConfig(hitch="stabilizer", relaxation_m=2.5))
    for _ in range(int(0.5 / 0.005)):        # 0.5 s at 2 m/s: 1 m of 2.5 m relaxation
        imp.step(0.005, 0.10, 2.0, 0.0)
    assert 0.10 * (1 - math.exp(-1.0 / 2.5)) == pytest.approx(imp.y_m, rel=0.02)


def test_pivot_travels_the_way_it_points_and_its_yaw_is_the_hitch_angle():
    """Tool-pivoting guidance: the hitch angle is the implement's yaw, the coulters carry it the
    way it points (steer_gain v sin), the loose arms pull it back: at rest it sits
    steer_gain x L x sin(angle) to the side, like the stabilizer rig per degree."""
    cfg = ImplementConfig(hitch="pivot", steer_gain=0.8, relaxation_m=2.5, sway_limit_cm=100)
    imp = _settle(cfg, 5.0, 2.0, 20.0)
    assert imp.state.yaw_rad == pytest.approx(math.radians(5.0))
    assert imp.y_m == pytest.approx(0.8 * 2.5 * math.sin(math.radians(5.0)), rel=1e-3)
    # the rear is anchored: turning the implement does not move the tool-bar at once, it
    # starts to travel at steer_gain v sin(angle)
    imp = Implement(cfg)
    imp.step(0.005, 0.0, 2.0, 5.0)
    assert abs(imp.y_m) <= 0.8 * 2.0 * math.sin(math.radians(5.0)) * 0.005 * 1.0001
    # the hitch's swing is limited to pivot_travel_deg (not the stabilizer's travel)
    wide = _settle(cfg.replace(pivot_travel_deg=4.0), 30.0, 2.0, 1.0)
    assert wide.state.yaw_rad == pytest.approx(math.radians(4.0))


def test_pivot_rig_swings_at_the_hitch_cylinders_rate():
    rig = HitchRig(ImplementConfig(hitch="pivot", pivot_rate_deg_s=10.0, pivot_travel_deg=8.0),
                   AnalogControllerConfig(valve_lag_s=0.0))
    for _ in range(int(0.5 / 0.005)):                  # full valve for 0.5 s
        rig.cylinder.step(1.0, 0.005)
    assert rig.cylinder.angle_deg == pytest.approx(5.0)
    for _ in range(200):
        rig.cylinder.step(1.0, 0.005)
    assert rig.cylinder.angle_deg == pytest.approx(8.0)


def test_sideshift_moves_at_its_rate_to_the_stroke_fraction():
    cfg = ImplementConfig(hitch="sideshift", sideshift_stroke_cm=30.0, sideshift_rate_cm_s=10.0,
                          travel_deg=75.0)
    imp = _settle(cfg, 37.5, 2.0, 0.5)
    assert imp.y_m == pytest.approx(0.05, abs=1e-6)     # rate-limited: 10 cm/s x 0.5 s
    imp = _settle(cfg, 37.5, 2.0, 5.0)
    assert imp.y_m == pytest.approx(0.15, abs=1e-6)     # half travel = half stroke


def test_tractor_path_is_deterministic_coloured_and_a_few_cm():
    d = DriverConfig(wander_cm=3.0, wander_tau_s=2.0, correction_per_min=0.0)
    a = TractorPath(d, 120.0, seed=3)
    b = TractorPath(d, 120.0, seed=3)
    c = TractorPath(d, 120.0, seed=4)
    assert np.array_equal(a.y, b.y)
    assert not np.array_equal(a.y, c.y)
    assert 1.5 < np.std(a.y) * 100 < 5.0
    # coloured: neighbouring 10 ms samples are strongly correlated
    r = np.corrcoef(a.y[:-1], a.y[1:])[0, 1]
    assert r > 0.99
    assert a.speed_mps(10.0) == pytest.approx(6 / 3.6, rel=0.05)
    assert a.distance_m(60.0) == pytest.approx(60 * 6 / 3.6, rel=0.05)


def test_wander_position_has_its_sd_and_its_lateral_speed_is_the_smooth_integrand():
    """The wander's position sd is ``wander_cm``; its slope (the tractor's lateral speed
    v sin(heading)) has the sd the model gives, a few cm/s, not the tens of cm/s of a position
    drawn as noise; the slope changes little from one 10 ms step to the next (the heading does
    not jump), and the position is the integral of the logged lateral speed."""
    d = DriverConfig(wander_cm=3.0, wander_tau_s=2.0, heading_tau_s=0.5, steering_tau_s=0.2,
                     correction_per_min=0.0)
    paths = [TractorPath(d, 600.0, seed=k) for k in range(8)]
    y = np.concatenate([p.y for p in paths])
    assert np.std(y) * 100 == pytest.approx(3.0, rel=0.1)
    su = wander_lateral_speed_sd(d)
    assert 0.015 < su < 0.035                                  # m/s: a heading of ~1 deg
    slope = np.concatenate([np.diff(p.y) * GRID_HZ for p in paths])
    assert np.std(slope) == pytest.approx(su, rel=0.1)
    assert np.max(np.abs(slope)) < 6.0 * su                    # bounded: a Gaussian's tail
    # smooth: the slope's change per 10 ms step is a small part of the slope's sd (the heading
    # turns at a yaw rate, it does not jump; a heading drawn as noise changes by ~0.4 sd a step)
    accel = np.abs(np.diff(np.diff(paths[0].y) * GRID_HZ))
    assert np.percentile(accel, 99) < 0.15 * su
    # the position is the integral of the lateral speed
    p = paths[0]
    dy = np.diff(p.y)
    want = 0.5 * (p.vy[1:] + p.vy[:-1]) / GRID_HZ
    assert np.max(np.abs(dy - want)) < 0.02 * np.max(np.abs(dy))
    # the heading it implies: small, and the lateral speed over the ground speed
    t = 100.0
    assert math.sin(p.heading_rad(t)) * p.speed_mps(t) == pytest.approx(p.lateral_speed_mps(t))
    assert max(abs(p.heading_rad(k * 0.5)) for k in range(1200)) < math.radians(6.0)


def test_wander_scales_with_its_settings_and_a_shorter_trial_is_the_start_of_a_longer_one():
    base = DriverConfig(correction_per_min=4.0)
    long = TractorPath(base, 60.0, seed=7)
    short = TractorPath(base, 30.0, seed=7)
    n = len(short.y) - 2
    assert np.array_equal(short.y[:n], long.y[:n]) and np.array_equal(short.x[:n], long.x[:n])
    still = TractorPath(base.replace(wander_cm=0.0, correction_per_min=0.0), 30.0, seed=7)
    assert np.all(still.y == 0.0) and np.all(still.u == 0.0)
    # slower corrections of the heading or of the steering at the same position sd: a slower
    # lateral speed
    for slow in (DriverConfig(heading_tau_s=2.0), DriverConfig(steering_tau_s=1.0)):
        assert wander_lateral_speed_sd(slow) < wander_lateral_speed_sd(DriverConfig())


def test_tractor_corrections_happen_and_are_larger():
    d = DriverConfig(wander_cm=0.0, correction_per_min=6.0, correction_cm=10.0)
    p = TractorPath(d, 120.0, seed=1)
    assert len(p.corrections) >= 4
    assert np.max(np.abs(p.y)) > 0.05


def test_tractor_corrections_are_smooth_steps_with_no_jump():
    """Each correction is a raised-cosine step from where the last one left the path: the path's
    slope never exceeds the steepest step's (pi/2 x size over its duration), i.e. no jump back
    by the level of the earlier corrections when a new one starts or ends."""
    d = DriverConfig(wander_cm=0.0, correction_per_min=20.0, correction_cm=8.0, correction_s=1.5)
    p = TractorPath(d, 120.0, seed=2)
    assert len(p.corrections) >= 20
    biggest = max(abs(step) for _, step in p.corrections)
    n_ramp = int(d.correction_s * GRID_HZ)
    max_slope = biggest * (math.pi / 2) / (n_ramp - 1)
    assert np.max(np.abs(np.diff(p.y))) <= 1.05 * max_slope, (np.max(np.abs(np.diff(p.y))), max_slope)


def test_row_error_wraps_to_nearest_row():
    assert row_error_cm(0.02, 0.76) == pytest.approx(2.0)
    assert row_error_cm(0.76 - 0.03, 0.76) == pytest.approx(-3.0)
    assert Field().error_cm(-0.01) == pytest.approx(-1.0)
    assert [crop_stage(h) for h in (5, 10, 15, 20)] == ["<10", "10-15", "10-15", ">15"]


def test_removed_stabilizer_distance_is_named():
    from ecu.sim.config import SimConfig

    with pytest.raises(ConfigError, match=r"implement.stabilizer_distance_m: removed"):
        SimConfig.from_dict({"implement": {"stabilizer_distance_m": 1.65}})
