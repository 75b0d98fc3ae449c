"""Field disturbance models (ecu.sim.disturbance), the valve lag, the guiding rods (ecu.sim.rods)
and the field-difficulty presets: each does what its physics says."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from ecu.errors import ConfigError, InputError
from ecu.sim.config import AnalogControllerConfig, DisturbanceConfig, RodsConfig, SimConfig
from ecu.sim.disturbance import (BOUNCE_HZ, CAMERA_TILT_DEG, DT_S, DX_M, FieldDisturbances,
                                 band_noise, plant_scatter_cm)
from ecu.sim.dynamics import Cylinder, Implement
from ecu.sim.rods import CONTACT_LENGTH_CM, GuidingRods


def _peak(x: np.ndarray, step: float) -> float:
    """Frequency of the largest smoothed periodogram bin of ``x`` (1/step units)."""
    f = np.fft.rfftfreq(x.size, step)
    p = np.abs(np.fft.rfft(x)) ** 2
    p = np.convolve(p, np.ones(9) / 9, mode="same")
    return float(f[1:][np.argmax(p[1:])])


def test_band_noise_has_its_energy_at_the_stated_frequency_and_rms():
    rng = np.random.default_rng(3)
    x = band_noise(rng, 40_000, 0.02, 1.0 / 3.0, 0.01)
    assert math.sqrt(np.mean(x * x)) == pytest.approx(0.01, rel=1e-9)
    assert _peak(x, 0.02) == pytest.approx(1.0 / 3.0, rel=0.2)
    # almost nothing at ten times (or a tenth of) the peak
    f = np.fft.rfftfreq(x.size, 0.02)
    p = np.abs(np.fft.rfft(x)) ** 2
    band = (f > 0.25) & (f < 0.45)
    assert p[f > 3.3].sum() < 1e-3 * p[band].sum()
    assert p[(f > 0) & (f < 0.033)].sum() < 1e-3 * p[band].sum()
    assert not band_noise(rng, 100, 0.02, 1.0, 0.0).any()


def test_soil_force_is_spatial_so_its_frequency_grows_with_speed():
    cfg = DisturbanceConfig(soil_wavelength_m=4.0)
    d = FieldDisturbances(cfg, distance_m=600.0, duration_s=10.0, seed=2)
    x = np.arange(0.0, 590.0, DX_M)
    soil = np.array([d.soil_m(u) for u in x])
    assert _peak(soil, DX_M) == pytest.approx(1.0 / 4.0, rel=0.2)        # cycles per metre
    assert math.sqrt(np.mean(soil ** 2)) == pytest.approx(cfg.soil_force_cm / 100.0, rel=0.05)
    for v in (6 / 3.6, 12 / 3.6):          # seen from the tool-bar at v: v / wavelength (Hz)
        t = np.arange(0.0, 580.0 / v, 0.01)
        assert _peak(np.array([d.soil_m(v * u) for u in t]), 0.01) == \
            pytest.approx(v / 4.0, rel=0.2)


def test_a_steady_side_force_displaces_the_floating_toolbar_by_its_displacement():
    imp = Implement()
    for _ in range(4000):                          # 20 s at 2 m/s, straight discs
        imp.step(0.005, 0.0, 2.0, 0.0, side_m=0.03)
    assert imp.y_m == pytest.approx(0.03, abs=1e-4)
    piv = Implement(Implement().cfg.replace(hitch="pivot"))   # floats on its loose arms
    for _ in range(4000):
        piv.step(0.005, 0.0, 2.0, 0.0, side_m=0.03)
    assert piv.y_m == pytest.approx(0.03, abs=1e-4)
    shift = Implement(Implement().cfg.replace(hitch="sideshift"))
    for _ in range(400):
        shift.step(0.005, 0.0, 2.0, 0.0, side_m=0.03)
    assert shift.y_m == pytest.approx(0.0, abs=1e-9)   # the cylinder holds it: ignored


def test_bounce_moves_the_camera_view_at_the_bounce_frequency():
    cfg = DisturbanceConfig(roll_deg=0.5)
    d = FieldDisturbances(cfg, distance_m=10.0, duration_s=300.0, seed=4)
    t = np.arange(0.0, 299.0, DT_S)
    view = np.array([d.view_cm(u) for u in t])
    assert _peak(view, DT_S) == pytest.approx(BOUNCE_HZ, rel=0.1)
    # camera 1 m up, tilted 30 deg: 100 tan(0.5 deg) / cos^2(30 deg) = 1.16 cm rms
    want = 100.0 * math.tan(math.radians(0.5)) / math.cos(math.radians(CAMERA_TILT_DEG)) ** 2
    assert math.sqrt(np.mean(view ** 2)) == pytest.approx(want, rel=0.03)


def test_row_wander_and_scatter_scale_with_difficulty_and_lean_with_height():
    rms = {}
    for k in ("gentle", "typical", "hard"):
        d = FieldDisturbances(DisturbanceConfig(difficulty=k), 300.0, 10.0, seed=1)
        rms[k] = float(np.sqrt(np.mean(d.row ** 2)))
    assert rms["typical"] == pytest.approx(DisturbanceConfig().row_wander_cm / 100.0, rel=1e-6)
    assert rms["gentle"] == pytest.approx(0.5 * rms["typical"], rel=1e-6)
    assert rms["hard"] == pytest.approx(1.8 * rms["typical"], rel=1e-6)
    cfg = DisturbanceConfig(plant_offset_cm=0.5, plant_lean_deg=10.0)
    assert plant_scatter_cm(cfg, 0.0) == pytest.approx(0.5)
    assert plant_scatter_cm(cfg, 20.0) == pytest.approx(math.hypot(0.5, 20 * math.tan(
        math.radians(10.0))))
    assert plant_scatter_cm(cfg, 8.0) < plant_scatter_cm(cfg, 12.0) < plant_scatter_cm(cfg, 20.0)


def test_valve_lag_lets_the_cylinder_coast_after_the_solenoid_closes():
    for lag, coast in ((0.0, 0.0), (0.1, 22.0 * 0.1)):
        c = Cylinder(75.0, 22.0, lag_s=lag)
        for _ in range(400):                       # 2 s open: the flow is full by then
            c.step(1.0, 0.005)
        opened = c.angle_deg
        for _ in range(400):                       # closed: flow decays with the lag
            c.step(0.0, 0.005)
        assert c.angle_deg - opened == pytest.approx(coast, abs=0.1)   # rate x lag
    c = Cylinder(75.0, 22.0, lag_s=0.1)
    c.step(1.0, 0.005)
    assert c.angle_deg < 22.0 * 0.005 * 0.1        # the flow builds up: slower start


def _field(plants, weeds=(), length_m=2.0):
    """A stand-in row field: plants (x cm, y cm), weeds (x cm, y cm)."""
    p = np.array(plants, float).reshape(-1, 2)
    return SimpleNamespace(length_m=length_m, plant_x_cm=p[:, 0], plant_y_cm=p[:, 1],
                           weed_xy_cm=np.array(weeds, float).reshape(-1, 2))


def _rods(field, height_cm, **cfg):
    return GuidingRods(RodsConfig(**cfg), AnalogControllerConfig(), field, height_cm, seed=1)


def test_rods_miss_plants_below_their_height_and_follow_tall_stiff_ones():
    row = [(x, 3.0) for x in np.arange(0.0, 200.0, 4.0)]       # soy: a stem every 4 cm, +3 cm
    short = _rods(_field(row), height_cm=3.0, contact_height_cm=6.0)
    assert short.feel_cm(100.0, 0.0) == 0.0                    # all pass under the rods
    assert short.step(0.01, 100.0, 0.0) == pytest.approx(AnalogControllerConfig().centre_voltage)
    tall = _rods(_field(row), height_cm=40.0, contact_height_cm=6.0, stiff_height_cm=18.0)
    n = CONTACT_LENGTH_CM / 4.0                                # stems within the trailing length
    assert tall.feel_cm(100.0, 0.0) == pytest.approx(3.0 * n / (n + 1.0), rel=0.05)
    mid = _rods(_field(row), height_cm=12.0, contact_height_cm=6.0, stiff_height_cm=18.0)
    assert 0.0 < mid.feel_cm(100.0, 0.0) < tall.feel_cm(100.0, 0.0)  # young stems bend
    # beyond their reach: nothing; the reading follows the rods' own position
    assert tall.feel_cm(100.0, -20.0) == 0.0
    assert tall.feel_cm(100.0, 1.0) == pytest.approx(2.0 * n / (n + 1.0), rel=0.05)
    # the voltage asks the hitch to move towards the row, full reach = full swing
    a = AnalogControllerConfig()
    for _ in range(100):
        v = tall.step(0.01, 100.0, 0.0)
    assert v == pytest.approx(a.centre_voltage + tall.feel_cm(100.0, 0.0) *
                              (a.max_voltage - a.centre_voltage) / RodsConfig().span_cm, rel=1e-3)


def test_corn_stems_hold_the_rods_where_soy_stems_of_the_same_height_bend():
    """A corn stalk is several times thicker than a soybean stem of the same height (bending
    stiffness ~ d^4): just above the rods' contact height it already holds them, a soybean
    stem there still bends away."""
    kw = dict(contact_height_cm=15.0, stiff_height_cm=25.0)
    row = [(x, 3.0) for x in np.arange(0.0, 200.0, 16.0)]      # one stem in the trailing length
    f_soy, f_corn = _field(row), _field(row)
    f_soy.crop, f_corn.crop = "soy", "corn"
    soy = _rods(f_soy, 18.0, **kw)
    assert list(soy.stiffness(np.array([10.0, 16.0, 20.0]))) == pytest.approx([0.0, 0.1, 0.5])
    assert list(soy.stiffness(np.array([10.0, 16.0, 20.0]), 20.0)) == pytest.approx([0.0, 1.0, 1.0])
    # same seed, same plant heights: every stem that reaches the rods holds them harder in corn
    felt = [(_rods(f_soy, 19.0, **kw).feel_cm(a, 0.0), _rods(f_corn, 19.0, **kw).feel_cm(a, 0.0))
            for a in np.arange(20.0, 200.0, 16.0)]
    assert all(c >= s_ for s_, c in felt)
    assert sum(c for _, c in felt) > 1.3 * sum(s_ for s_, _ in felt) > 0.0
    assert _rods(f_corn, 8.0, **kw).feel_cm(100.0, 0.0) == 0.0   # short corn still passes under


def test_rods_deflect_on_weeds_beside_the_row():
    weeds = [(x, -5.0) for x in np.arange(0.0, 200.0, 5.0)]
    r = _rods(_field([(1000.0, 0.0)], weeds, length_m=20.0), height_cm=60.0)
    assert r.feel_cm(100.0, 0.0) < -0.5                        # pushed towards the weeds
    none = _rods(_field([(1000.0, 0.0)], [], length_m=20.0), height_cm=60.0)
    assert none.feel_cm(100.0, 0.0) == 0.0


def test_rods_config_and_hitch_are_checked():
    with pytest.raises(ConfigError, match="stiff_height_cm: expected > contact_height_cm"):
        SimConfig.from_dict({"rods": {"contact_height_cm": 10.0, "stiff_height_cm": 8.0}})
    from ecu.config import EcuConfig
    from ecu.sim.simulator import Simulation

    cfg = EcuConfig()
    with pytest.raises(InputError, match="sim.row_sensor: rods drive the analog controller"):
        Simulation(SimConfig(row_sensor="rods"), cfg.replace(hitch=cfg.hitch.replace(
            output="j1939")), vision="truth")


def _p95(difficulty: str, sensor: str = "vision") -> float:
    from ecu.config import EcuConfig
    from ecu.sim.simulator import Simulation

    sim = SimConfig(duration_s=12.0, seed=1, row_sensor=sensor,
                    disturbance=DisturbanceConfig(difficulty=difficulty))
    return Simulation(sim, EcuConfig(), vision="truth").run().lateral_p95_cm


def test_field_difficulty_presets_order_gentle_typical_hard():
    g, t, h = (_p95(k) for k in ("gentle", "typical", "hard"))
    assert g < t < h, (g, t, h)


def test_est_metrics_are_the_vision_estimate_after_the_warm_up():
    from ecu.analysis import p95_abs, rmse
    from ecu.config import EcuConfig
    from ecu.sim.simulator import Simulation

    r = Simulation(SimConfig(duration_s=8.0, seed=2), EcuConfig(), vision="truth").run()
    est = np.array([np.nan if x["est_offset_cm"] is None else x["est_offset_cm"]
                    for x in r.trial if x["t_s"] >= 2.0])
    assert r.est_p95_cm == pytest.approx(p95_abs(est))
    assert r.est_rmse_cm == pytest.approx(rmse(est))
    assert r.settings["row_sensor"] == "vision" and r.settings["field_difficulty"] == "typical"
