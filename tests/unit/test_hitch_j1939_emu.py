"""The emulated J1939 hitch controller's actuator: lateral position loop (proportional band,
deadband), valve command as flow, neutral holds; and the default J1939 gain matches the analog
path's degrees per unit of controller output."""

from __future__ import annotations

import pytest

from ecu.control.config import HitchConfig
from ecu.control.j1939_hitch import HitchMode
from ecu.errors import InputError
from ecu.sim.config import AnalogControllerConfig, ImplementConfig
from ecu.sim.dynamics import sensitivity_deg_per_v
from ecu.sim.hitch_j1939 import HitchControllerEmu


class FakeNode:
    address = 0x90
    claimed = False          # no status frames: only the actuator is under test

    def subscribe(self, pgn, fn):
        pass

    def add_app(self, app):
        pass


def emu(**kw) -> HitchControllerEmu:
    return HitchControllerEmu(FakeNode(), **kw)


def run(e: HitchControllerEmu, seconds: float, dt: float = 0.005, t0: float = 0.0) -> float:
    t = t0
    e.tick(t)
    for _ in range(int(round(seconds / dt))):
        t += dt
        e.tick(t)
    return t


def lateral(e: HitchControllerEmu, target: float) -> None:
    e.mode, e.target_pct = HitchMode.LATERAL_SETPOINT, target
    e._last_cmd_at = None   # no watchdog in these actuator tests


def test_far_error_moves_at_full_rate():
    e = emu(rate_pct_per_s=40.0, gain_per_s=20.0)
    lateral(e, 50.0)
    run(e, 0.5)
    assert e.position_pct == pytest.approx(20.0, abs=0.01)
    assert e.valve_pct == 100.0


def test_proportional_band_near_the_target():
    e = emu(rate_pct_per_s=40.0, gain_per_s=20.0, deadband_pct=0.5)
    e.position_pct = 9.0
    lateral(e, 10.0)                  # 1 % error < rate / gain = 2 %: not saturated
    e.tick(0.0)
    e.tick(0.001)
    assert e.valve_pct == pytest.approx(20.0 * 1.0 / 40.0 * 100.0, rel=1e-3)
    run(e, 0.5, t0=0.001)             # 10 time constants
    assert e.position_pct == pytest.approx(10.0, abs=0.05)
    assert e.position_pct <= 10.0     # no overshoot


@pytest.mark.parametrize("err,moves", [(0.49, False), (0.51, True)])
def test_deadband_edge(err, moves):
    e = emu(deadband_pct=0.5)
    lateral(e, err)
    run(e, 0.2)
    assert (abs(e.position_pct) > 0.0) is moves


def test_deadband_hysteresis_closes_within_a_tenth():
    e = emu(deadband_pct=0.5)
    lateral(e, 5.0)
    run(e, 2.0)
    assert abs(e.position_pct - 5.0) <= 0.05
    assert e.valve_pct == 0.0
    e.target_pct = 5.3                # inside the deadband again: holds
    run(e, 0.5, t0=10.0)
    assert abs(e.position_pct - 5.0) <= 0.05


def test_valve_command_is_flow():
    e = emu(rate_pct_per_s=30.0)
    e.mode, e.valve_pct = HitchMode.VALVE_COMMAND, -50.0
    run(e, 1.0)
    assert e.position_pct == pytest.approx(-15.0, abs=0.01)


def test_neutral_holds():
    e = emu()
    e.position_pct = 12.0
    e.mode = HitchMode.NEUTRAL
    run(e, 1.0)
    assert e.position_pct == 12.0 and e.valve_pct == 0.0


@pytest.mark.parametrize("kw,field", [({"gain_per_s": 0.0}, "gain_per_s"),
                                      ({"deadband_pct": -0.1}, "deadband_pct"),
                                      ({"deadband_pct": 20.1}, "deadband_pct"),
                                      ({"rate_pct_per_s": 0.0}, "rate_pct_per_s")])
def test_bad_parameters_rejected(kw, field):
    with pytest.raises(InputError, match=field):
        emu(**kw)


def test_default_j1939_gain_matches_the_analog_path():
    """deg of stabilizer per unit of PID output: J1939 lateral vs the PWM / Auto-Guide path."""
    h = HitchConfig()
    analog_deg_per_unit = (h.pwm.volts_per_unit
                           * sensitivity_deg_per_v(AnalogControllerConfig().sensitivity))
    j1939_deg_per_unit = h.j1939_percent_per_unit / 100.0 * ImplementConfig().travel_deg
    assert j1939_deg_per_unit == pytest.approx(analog_deg_per_unit, rel=0.02)
