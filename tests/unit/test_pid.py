"""The thesis PID: tables of error sequences against the formula, clamps, freeze, reset, dt,
gain scheduling."""

from __future__ import annotations

import math

import pytest

from ecu.control.config import GainRow, PidConfig
from ecu.control.pid import Gains, Pid, gains_for_speed
from ecu.errors import ConfigError, InputError

T0 = 1.0 / 16.0


def thesis(errors: list[float], kp=1.0, ki=4.0, kd=0.5, n=16, m=8) -> float:
    """u_k straight from the written formula over the whole error history."""
    k = len(errors) - 1
    integral = sum(errors[max(0, k - n + 1):k + 1])
    diffs = [errors[j] - errors[j - 1] for j in range(max(1, k - m + 1), k + 1)]
    return kp * errors[k] + ki / n * integral + kd / m * sum(diffs)


SEQUENCES = {
    "zero": [0.0] * 20,
    "step": [5.0] * 30,
    "ramp": [0.5 * k for k in range(25)],
    "alternating": [(-1) ** k * 2.0 for k in range(20)],
    "negative_step": [0.0] * 3 + [-4.0] * 20,
    "single": [3.0],
}


@pytest.mark.parametrize("name", SEQUENCES)
def test_thesis_form_per_sample(name):
    errors = SEQUENCES[name]
    pid = Pid(PidConfig(output_limit=1e6, integral_limit=1e6))
    for k in range(len(errors)):
        u = pid.update(errors[k], T0)
        assert u == pytest.approx(thesis(errors[:k + 1]), abs=1e-12), f"sample {k}"


# (errors, expected u after the last one) by hand with Kp 1, Ki 4, Kd 0.5, N 16, M 8
HAND = [
    ([1.0], 1.0 + 4 / 16 * 1),                              # no difference yet
    ([0.0, 2.0], 2.0 + 4 / 16 * 2 + 0.5 / 8 * 2),
    ([2.0] * 16, 2.0 + 4.0 * 2.0 + 0.0),                    # full window: Ki * e
    ([2.0] * 40, 2.0 + 8.0),                                # window does not grow past N
    ([0.0] * 8 + [8.0], 8.0 + 4 / 16 * 8 + 0.5 / 8 * 8),
    ([float(k) for k in range(10)], 9 + 4 / 16 * 45 + 0.5 / 8 * 8),  # M=8 diffs of 1
]


@pytest.mark.parametrize("errors,expected", HAND)
def test_hand_table(errors, expected):
    pid = Pid(PidConfig(output_limit=1e6, integral_limit=1e6))
    for e in errors:
        u = pid.update(e, T0)
    assert u == pytest.approx(expected)


@pytest.mark.parametrize("limit,error,expected", [
    (10.0, 100.0, 10.0), (10.0, -100.0, -10.0), (10.0, 1.0, 1.0 + 0.25),
    (10.0, 8.0, 10.0), (10.0, 7.99, 7.99 + 4 / 16 * 7.99),  # 9.9875: just inside
])
def test_output_clamp(limit, error, expected):
    pid = Pid(PidConfig(output_limit=limit))
    u = pid.update(error, T0)
    assert u == pytest.approx(expected)
    assert pid.last.saturated == (abs(error + error / 4) > limit)


@pytest.mark.parametrize("ilimit", [0.0, 1.0, 5.0])
def test_integral_clamp(ilimit):
    pid = Pid(PidConfig(integral_limit=ilimit, kd=0.0))
    for _ in range(20):
        pid.update(10.0, T0)
    assert pid.last.i == pytest.approx(min(ilimit, 40.0))
    pid2 = Pid(PidConfig(integral_limit=ilimit, kd=0.0))
    for _ in range(20):
        pid2.update(-10.0, T0)
    assert pid2.last.i == pytest.approx(-min(ilimit, 40.0))


def test_reset_forgets_history():
    pid = Pid(PidConfig())
    for e in (3.0, 4.0, 5.0):
        pid.update(e, T0)
    pid.reset()
    assert pid.output == 0.0
    assert pid.update(2.0, T0) == pytest.approx(thesis([2.0]))


def test_freeze_holds_output_and_windows_and_no_kick_after():
    pid = Pid(PidConfig())
    for e in (1.0, 2.0, 3.0):
        u = pid.update(e, T0)
    pid.freeze()
    assert pid.frozen
    for e in (50.0, -50.0, 1e3):
        assert pid.update(e, T0) == u
    assert pid.last.frozen
    pid.unfreeze()
    u2 = pid.update(3.0, T0)
    # windows as if the frozen samples never happened, and no difference across the gap
    assert u2 == pytest.approx(3.0 + 4 / 16 * 9.0 + 0.5 / 8 * 2.0)


@pytest.mark.parametrize("scale", [0.5, 1.0, 2.0])
def test_dt_weights_integral_and_derivative(scale):
    pid = Pid(PidConfig(output_limit=1e6, integral_limit=1e6))
    dt = T0 * scale
    pid.update(0.0, dt)
    u = pid.update(4.0, dt)
    assert pid.last.p == pytest.approx(4.0)
    assert pid.last.i == pytest.approx(4 / 16 * 4.0 * scale)
    assert pid.last.d == pytest.approx(0.5 / 8 * 4.0 / scale)
    assert u == pytest.approx(pid.last.p + pid.last.i + pid.last.d)


@pytest.mark.parametrize("dt", [0.0, -0.1, math.nan, math.inf])
def test_bad_dt_rejected(dt):
    with pytest.raises(InputError, match="dt_s: expected > 0 s"):
        Pid(PidConfig()).update(1.0, dt)


@pytest.mark.parametrize("e", [math.nan, math.inf, -math.inf])
def test_bad_error_rejected(e):
    with pytest.raises(InputError, match="error: expected a finite number"):
        Pid(PidConfig()).update(e, T0)


SCHEDULE = (GainRow(speed_mps=1.0, kp=2.0, ki=1.0, kd=0.1),
            GainRow(speed_mps=3.0, kp=0.5, ki=2.0, kd=0.2))


@pytest.mark.parametrize("speed,expected", [
    (None, Gains(1.0, 4.0, 0.5)), (0.0, Gains(1.0, 4.0, 0.5)), (0.999, Gains(1.0, 4.0, 0.5)),
    (1.0, Gains(2.0, 1.0, 0.1)), (2.999, Gains(2.0, 1.0, 0.1)), (3.0, Gains(0.5, 2.0, 0.2)),
    (15.0, Gains(0.5, 2.0, 0.2)), (-3.5, Gains(0.5, 2.0, 0.2)),  # reversing: |speed|
])
def test_gain_schedule_table(speed, expected):
    cfg = PidConfig(schedule=SCHEDULE)
    assert gains_for_speed(cfg, speed) == expected
    pid = Pid(cfg)
    u = pid.update(2.0, T0, speed_mps=speed)
    assert u == pytest.approx(expected.kp * 2 + expected.ki / 16 * 2)


def test_no_schedule_uses_base_gains():
    assert gains_for_speed(PidConfig(kp=3.0), 5.0) == Gains(3.0, 4.0, 0.5)


def test_unsorted_schedule_rejected():
    with pytest.raises(ConfigError, match=r"schedule\[1\].speed_mps: expected > 3 m/s"):
        PidConfig(schedule=(GainRow(speed_mps=3.0), GainRow(speed_mps=1.0)))


# ------------------------------------------------------------------ ki_hold: the true integral
def test_ki_hold_adds_the_integral_of_the_error_beside_the_window():
    pid = Pid(PidConfig(ki_hold=0.8, output_limit=1e6, integral_limit=1e6))
    errors = [2.0] * 40 + [-1.0] * 10
    for e in errors:
        u = pid.update(e, T0)
    hold = 0.8 * sum(errors) * T0
    assert u == pytest.approx(thesis(errors) + hold)
    assert pid.last.i == pytest.approx(4.0 / 16 * sum(errors[-16:]) + hold)


def _standing_error(ki_hold: float, seconds: float = 40.0) -> float:
    """A plant that must be held at u = 6 units to keep the error at 0 (a hitch holding an
    angle against the linkage's pull back): e' = (6 - u) / 0.5 s."""
    pid = Pid(PidConfig(ki_hold=ki_hold))
    e = 3.0
    for _ in range(int(seconds / T0)):
        u = pid.update(e, T0)
        e += (6.0 - u) / 0.5 * T0 * 0.2
    return e


def test_ki_hold_removes_the_standing_error_the_window_leaves():
    # the thesis form holds u = 6 with (Kp + Ki) e = 6: e = 1.2 cm for ever
    assert _standing_error(0.0) == pytest.approx(6.0 / 5.0, abs=0.01)
    assert abs(_standing_error(1.0)) < 0.01


def test_ki_hold_does_not_wind_up_behind_the_output_clamp():
    pid = Pid(PidConfig(ki_hold=2.0, output_limit=10.0))
    for _ in range(200):                       # 12.5 s pinned at the clamp
        assert pid.update(20.0, T0) == 10.0
    stuck = pid._hold
    assert stuck < 10.0                        # it stopped growing at the clamp
    # once the error turns, the output leaves the clamp within the window, not after
    # unwinding 12.5 s of integral
    outs = [pid.update(-2.0, T0) for _ in range(16)]
    assert outs[-1] < 0.0


def test_ki_hold_is_frozen_reset_and_kept_by_a_retune():
    pid = Pid(PidConfig(ki_hold=1.0))
    for _ in range(32):
        pid.update(1.0, T0)
    held = pid._hold
    assert held == pytest.approx(32 * T0)
    pid.freeze()
    pid.update(50.0, T0)
    assert pid._hold == held
    pid.unfreeze()
    again = pid.retuned(PidConfig(ki_hold=1.0, kp=2.0))
    assert again._hold == held
    assert pid.retuned(PidConfig())._hold == 0.0              # retuned to the thesis form
    pid.reset()
    assert pid._hold == 0.0
