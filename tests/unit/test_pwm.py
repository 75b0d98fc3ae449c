"""Controller output -> volts -> duty and back, with boundary sweeps at every edge."""

from __future__ import annotations

import math

import pytest

from ecu.control.config import PwmConfig
from ecu.control.pwm import (duty_for_volts, duty_limits, map_output, neutral_duty,
                             volts_for_duty, volts_for_output)
from ecu.errors import ConfigError, InputError

CFG = PwmConfig()  # 9.7 V supply, 0.10..8.0 V, centre 4.05 V, 0.04 V/unit
STEP = 9.7 / 255


def test_default_duty_limits_and_steps():
    lo, hi = duty_limits(CFG)
    assert (lo, hi) == (3, 210)   # ceil(0.1/9.7*255)=ceil(2.63), floor(8/9.7*255)=floor(210.3)
    assert hi - lo + 1 == 208     # "about 200 steps"
    assert neutral_duty(CFG) == 106  # round(4.05/9.7*255 = 106.47)


@pytest.mark.parametrize("volts,duty", [
    (0.10, 3), (0.10 + 1e-6, 3), (1.0, 26), (4.05, 106), (4.85, 128),
    (7.99, 210), (8.0, 210),
    # round half up at an exact half step (Python's round() would give 4, 100, 102)
    (3.5 * STEP + 1e-12, 4), (100.5 * STEP + 1e-12, 101), (101.5 * STEP + 1e-12, 102),
    (100.5 * STEP - 1e-9, 100),
])
def test_duty_for_volts(volts, duty):
    assert duty_for_volts(volts, CFG) == duty


@pytest.mark.parametrize("volts", [0.10 - 1e-6, 0.0, -1.0, 8.0 + 1e-6, 9.7, math.nan])
def test_duty_for_volts_outside_range(volts):
    with pytest.raises(InputError, match=r"volts: expected 0.1..8 V"):
        duty_for_volts(volts, CFG)


@pytest.mark.parametrize("duty", [0, 1, 3, 106, 210, 254, 255])
def test_volts_for_duty(duty):
    assert volts_for_duty(duty, CFG) == pytest.approx(duty * 9.7 / 255)


@pytest.mark.parametrize("duty", [-1, 256, 1.5, True])
def test_volts_for_duty_rejects(duty):
    with pytest.raises(InputError, match="duty: expected"):
        volts_for_duty(duty, CFG)


def test_round_trip_error_is_half_a_step():
    v = CFG.min_voltage
    while v <= CFG.max_voltage:
        back = volts_for_duty(duty_for_volts(v, CFG), CFG)
        assert abs(back - v) <= STEP + 1e-9  # half a step, or one step at a range edge
        if 3 * STEP <= v <= 210 * STEP:
            assert abs(back - v) <= STEP / 2 + 1e-9
        assert CFG.min_voltage <= back <= CFG.max_voltage
        v += 0.0137


# u sweeps: at, just inside and just outside both clamp edges (0.04 V/unit around 4.05 V)
U_HI = (8.0 - 4.05) / 0.04    # 98.75
U_LO = (0.10 - 4.05) / 0.04   # -98.75


@pytest.mark.parametrize("u,volts,clamped", [
    (0.0, 4.05, False),
    (U_HI - 0.01, 8.0 - 0.0004, False), (U_HI, 8.0, False), (U_HI + 0.01, 8.0, True),
    (1e6, 8.0, True),
    (U_LO + 0.01, 0.10 + 0.0004, False), (U_LO, 0.10, False), (U_LO - 0.01, 0.10, True),
    (-1e6, 0.10, True),
])
def test_map_output_edges(u, volts, clamped):
    cmd = map_output(u, CFG)
    assert cmd.volts == pytest.approx(volts, abs=1e-9)
    assert cmd.clamped == clamped
    assert cmd.volts_requested == pytest.approx(4.05 + 0.04 * u)
    assert cmd.duty == duty_for_volts(cmd.volts, CFG)
    assert 3 <= cmd.duty <= 210


def test_map_output_monotonic():
    duties = [map_output(u / 10, CFG).duty for u in range(-1200, 1201)]
    assert duties == sorted(duties)
    assert duties[0] == 3 and duties[-1] == 210


@pytest.mark.parametrize("u", [math.nan, math.inf, -math.inf])
def test_map_output_rejects_non_finite(u):
    with pytest.raises(InputError, match="u: expected a finite number"):
        volts_for_output(u, CFG)


@pytest.mark.parametrize("fields,match", [
    (dict(max_voltage=9.8), "max_voltage: expected <= supply_voltage 9.7 V, got 9.8"),
    (dict(min_voltage=8.5), "min_voltage: expected <= max_voltage 8 V, got 8.5"),
    (dict(centre_voltage=8.01), "centre_voltage: expected 0.1..8 V, got 8.01"),
    (dict(centre_voltage=0.09), "centre_voltage: expected 0.1..8 V, got 0.09"),
])
def test_config_cross_checks(fields, match):
    with pytest.raises(ConfigError, match=match):
        PwmConfig(**fields)


@pytest.mark.parametrize("cfg", [
    PwmConfig(supply_voltage=5.0, min_voltage=0.0, max_voltage=5.0, centre_voltage=2.5),
    PwmConfig(supply_voltage=12.0, min_voltage=1.0, max_voltage=11.0, centre_voltage=6.0,
              volts_per_unit=0.1),
])
def test_other_supplies_edges(cfg):
    lo, hi = duty_limits(cfg)
    assert volts_for_duty(lo, cfg) >= cfg.min_voltage - 1e-9
    assert volts_for_duty(hi, cfg) <= cfg.max_voltage + 1e-9
    assert map_output(-1e9, cfg).duty == lo
    assert map_output(1e9, cfg).duty == hi
    if cfg.min_voltage == 0.0 and cfg.max_voltage == cfg.supply_voltage:
        assert (lo, hi) == (0, 255)
