"""The emulated CiA 408 valve's actuator: axis (cylinder) position control at the rig's
22 deg/s, deadband, fault reaction (centre), disabled valve holds; the shared cylinder model;
and the default CANopen gain matches the analog path's degrees per unit of PID output.

The valve is driven through :meth:`ValveEmu.apply_rpdo` and ``tick(now)`` on a fake clock (no
frames need to cross; the bus is only there because the emulator is a canopen LocalNode)."""

from __future__ import annotations

import pytest

from ecu.control.canopen_valve import CW_ACTIVE, SW_FAULT, raw_for_percent
from ecu.control.config import HitchConfig
from ecu.errors import InputError
from ecu.sim.actuator import ServoCylinder
from ecu.sim.config import AnalogControllerConfig, ImplementConfig
from ecu.sim.dynamics import sensitivity_deg_per_v
from ecu.sim.valve_canopen import RIG_RATE_PCT_PER_S, ValveEmu

DT = 1 / 16


@pytest.fixture
def valve(bus_factory):
    bus = bus_factory()
    emu = ValveEmu(bus, node_id=16)
    emu.silent = True                      # no transmissions: only the actuator is under test
    emu.local.sdo[0x6042].raw = 1          # set-point via bus
    emu.local.nmt.state = "OPERATIONAL"
    clock = {"t": 10.0}

    def run(pct: float | None, seconds: float, cw: int = CW_ACTIVE) -> list[float]:
        """Command ``pct`` (None: no RPDO) every DT for ``seconds``; positions after each tick."""
        out = []
        for _ in range(int(round(seconds / DT))):
            clock["t"] += DT
            if pct is not None:
                emu.apply_rpdo(cw, raw_for_percent(pct))
            emu.tick(clock["t"])
            out.append(emu.actual_pct)
        return out

    run(0.0, DT)
    assert emu.active
    yield emu, run
    emu.close()
    bus.shutdown()


def test_rig_rate_is_22_deg_per_s_over_75_deg():
    assert RIG_RATE_PCT_PER_S / 100.0 * ImplementConfig().travel_deg == pytest.approx(
        ImplementConfig().rate_deg_s)


def test_cylinder_moves_at_most_the_rig_rate_then_holds_the_set_point(valve):
    emu, run = valve
    pos = run(50.0, 1.0)
    assert pos[-1] == pytest.approx(RIG_RATE_PCT_PER_S, abs=0.05)       # rate-limited
    steps = [b - a for a, b in zip([0.0] + pos, pos)]
    assert max(steps) <= RIG_RATE_PCT_PER_S * DT + 1e-9
    assert emu.valve_pct == pytest.approx(100.0)                        # full flow
    pos = run(50.0, 1.0)
    assert pos[-1] == pytest.approx(50.0, abs=0.01)                     # reached, no overshoot
    assert max(pos) <= 50.0 + 1e-9
    assert emu.valve_pct == 0.0
    assert emu.actual_raw == raw_for_percent(50.0)


def test_small_set_point_changes_inside_the_deadband_do_not_move_it(valve):
    emu, run = valve
    run(20.0, 1.0)
    assert emu.actual_pct == pytest.approx(20.0, abs=0.01)
    run(20.4, 0.5)                                                      # 0.4 % < 0.5 % deadband
    assert emu.actual_pct == pytest.approx(20.0, abs=0.01)
    run(20.8, 0.5)                                                      # beyond: servo to it
    assert emu.actual_pct == pytest.approx(20.8, abs=0.01)


def test_rpdo_loss_faults_and_centres_the_cylinder_at_the_rig_rate(valve):
    emu, run = valve
    run(40.0, 2.0)
    assert emu.actual_pct == pytest.approx(40.0, abs=0.01)
    pos = run(None, 1.0)                                  # RPDO event timer 250 ms
    assert emu.fault and emu.rpdo_timeouts == 1 and emu.status_word() & SW_FAULT
    assert pos[2] == pytest.approx(40.0, abs=0.01)        # within the deadline: still holding
    assert 40.0 - pos[-1] == pytest.approx(RIG_RATE_PCT_PER_S * 0.75, abs=RIG_RATE_PCT_PER_S * DT)
    run(None, 2.0)
    assert emu.actual_pct == pytest.approx(0.0, abs=0.01)


def test_disabled_valve_holds_the_cylinder(valve):
    emu, run = valve
    run(-30.0, 2.0)
    assert emu.actual_pct == pytest.approx(-30.0, abs=0.01)
    run(60.0, 1.0, cw=0)                                  # not ACTIVE: the set-point does not act
    assert not emu.active and not emu.fault
    assert emu.actual_pct == pytest.approx(-30.0, abs=0.01) and emu.valve_pct == 0.0


def test_servo_cylinder_flow_hold_and_limits():
    c = ServoCylinder(rate_pct_per_s=20.0)
    assert c.flow(50.0, 1.0) == pytest.approx(10.0)       # half flow, half speed
    assert c.flow(100.0, 10.0) == 100.0                   # end stop
    assert c.hold() == 100.0 and c.valve_pct == 0.0
    assert c.servo(-500.0, 100.0) == -100.0               # target clamped to the stroke


@pytest.mark.parametrize("kw,field", [({"gain_per_s": 0.0}, "gain_per_s"),
                                      ({"deadband_pct": 20.1}, "deadband_pct"),
                                      ({"rate_pct_per_s": 0.0}, "rate_pct_per_s")])
def test_bad_parameters_rejected(kw, field):
    args = {"rate_pct_per_s": 29.3, **kw}
    with pytest.raises(InputError, match=field):
        ServoCylinder(**args)


def test_default_canopen_gain_matches_the_analog_path():
    """deg of stabilizer per unit of PID output: CANopen set-point vs the PWM / Auto-Guide."""
    h = HitchConfig()
    analog_deg_per_unit = (h.pwm.volts_per_unit
                           * sensitivity_deg_per_v(AnalogControllerConfig().sensitivity))
    canopen_deg_per_unit = h.canopen_percent_per_unit / 100.0 * ImplementConfig().travel_deg
    assert canopen_deg_per_unit == pytest.approx(analog_deg_per_unit, rel=0.02)


def test_canopen_output_scales_the_pid_output(bus_factory):
    from ecu.control.canopen_valve import CanopenValveOutput

    bus = bus_factory()
    out = CanopenValveOutput(HitchConfig(output="canopen", canopen_percent_per_unit=0.5), bus)
    try:
        assert out.percent_for(10.0) == pytest.approx(5.0)
        assert out.percent_for(-1000.0) == -100.0
    finally:
        out.close()
        bus.shutdown()


def test_boot_up_message_comes_before_any_heartbeat_and_0x1017_sets_the_period(bus_factory):
    """CANopen: a node's first frame on 0x700+id is its boot-up (0); heartbeats follow at the
    producer time of 0x1017, sent from tick(now) only (no canopen heartbeat thread)."""
    import time

    bus, rx = bus_factory(), bus_factory()
    emu = ValveEmu(bus, node_id=16)
    try:
        emu.local.sdo[0x1017].raw = 200            # a write must not start canopen's own thread
        for k in range(11):                        # 0.0 .. 1.0 s in 0.1 s steps
            emu.tick(k * 0.1)
        time.sleep(0.05)
        hb = []
        while (m := rx.recv(0.02)) is not None:
            if m.arbitration_id == 0x700 + 16:
                hb.append(bytes(m.data))
        assert hb[0] == b"\x00"                    # boot-up first
        assert hb[1:] == [b"\x7f"] * 6             # pre-operational, every 200 ms over 1 s
    finally:
        emu.close()
        bus.shutdown()
        rx.shutdown()
