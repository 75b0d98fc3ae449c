"""CANopen valve output against the emulated CiA 408 valve on the virtual bus.

Both sides run their timeouts on one fake clock; canopen delivers frames in notifier threads,
so after each side's turn the simulator's CANopen barrier waits until the other side's notifier
has handled every frame sent so far and the output's SDO set-up thread has ended (no fixed
sleep: a loaded machine only makes the test slower, never different) -- no timing is asserted."""

from __future__ import annotations

import pytest

from ecu.control.canopen_valve import SW_FAULT, percent_for_raw, raw_for_percent
from ecu.control.config import HitchConfig
from ecu.control.hitch import make_hitch_output
from ecu.health import State
from ecu.sim.simulator import CanopenBarrier
from ecu.sim.valve_canopen import ValveEmu

DT = 1 / 16


@pytest.fixture
def rig(bus_factory):
    ecu_bus, valve_bus, spy = bus_factory(), bus_factory(), bus_factory()
    # transport tests: u = % (canopen_percent_per_unit 1.0) and a fast cylinder (400 %/s) so a
    # set-point is reached within a few control steps; the rig's dynamics are tested in
    # tests/unit/test_valve_canopen.py and tests/integration/test_simulate_truth.py
    emu = ValveEmu(valve_bus, node_id=16, rate_pct_per_s=400.0)
    out = make_hitch_output(HitchConfig(output="canopen", canopen_node_id=16,
                                        canopen_percent_per_unit=1.0), bus=ecu_bus)
    clock = {"t": 50.0}
    barrier = CanopenBarrier(spy, out.network.notifier, emu.network.notifier, 16,
                             settle=out.wait_setup)

    def step(u, n=1, ecu_alive=True):
        for _ in range(n):
            clock["t"] += DT
            emu.tick(clock["t"])
            barrier.sync()
            if ecu_alive:
                if u is not None:
                    out.command(u, clock["t"])
                out.tick(clock["t"])
                barrier.sync()
            assert barrier.timeouts == 0, "CANopen frames did not cross within 5 s"

    # warm-up: boot-up, heartbeat, SDO setup and NMT start, then the first TPDO status (a
    # failed setup would be retried after 1 s of fake time: 16 steps)
    for _ in range(40):
        if out.health.ok and emu.active:
            break
        step(0.0)
    assert out.health.ok and emu.active, out.health
    yield clock, out, emu, step
    out.close()
    emu.close()
    ecu_bus.shutdown()
    valve_bus.shutdown()
    spy.shutdown()


@pytest.mark.parametrize("pct,raw", [(0, 0), (100, 16384), (-100, -16384), (50, 8192),
                                     (150, 16384), (-0.01, -2)])
def test_scaling(pct, raw):
    assert raw_for_percent(pct) == raw
    assert percent_for_raw(16384) == 100.0


def test_setup_command_and_status(rig):
    clock, out, emu, step = rig
    step(40.0, 24)
    assert emu.nmt_state == "OPERATIONAL" and emu.active
    assert emu.setpoint == raw_for_percent(40.0)
    assert emu.actual_pct == pytest.approx(40.0, abs=0.01)
    assert out.actual_pct == pytest.approx(40.0, abs=0.01)
    assert out.health.ok, out.health
    assert out.last_command.sent and out.last_command.percent == 40.0


def test_command_loss_goes_neutral(rig):
    clock, out, emu, step = rig
    step(60.0, 16)
    assert emu.actual_pct == pytest.approx(60.0, abs=0.01)
    step(None, 10)                             # runtime stops calling command(): host watchdog
    assert out.in_neutral and out.counters.watchdog_trips == 1
    assert emu.setpoint == 0 and emu.actual_pct == pytest.approx(0.0, abs=0.01)
    assert not emu.fault                       # neutral by command, RPDOs kept flowing


def test_ecu_silent_valve_rpdo_deadline(rig):
    clock, out, emu, step = rig
    step(-30.0, 16)
    assert emu.actual_pct == pytest.approx(-30.0, abs=0.01)
    step(None, 8, ecu_alive=False)             # no RPDO for 0.5 s > 250 ms event timer
    assert emu.fault and emu.rpdo_timeouts == 1
    assert emu.actual_pct == pytest.approx(0.0, abs=0.01)
    assert emu.status_word() & SW_FAULT


def test_latched_valve_fault_is_reset_by_the_ecu(rig):
    """A gap in the RPDOs (a stalled host, a bus hiccup) latches the valve's fault; once
    commands flow again the output sees the fault bit, resets it by itself and steers again."""
    clock, out, emu, step = rig
    step(-30.0, 16)
    step(None, 8, ecu_alive=False)             # the valve's RPDO deadline fires
    assert emu.fault
    step(-30.0, 2)                             # ECU back: status shows the fault
    assert out.health.state is State.DEGRADED and "fault" in out.health.reason, out.health
    step(-30.0, 16)
    assert not emu.fault and out.fault_resets >= 1
    assert out.health.ok, out.health
    assert emu.actual_pct == pytest.approx(-30.0, abs=0.01)
    resets = out.fault_resets
    step(-30.0, 16)                            # no fault, no further resets
    assert out.fault_resets == resets and not emu.fault


def test_heartbeat_loss_fault_and_recovery(rig):
    clock, out, emu, step = rig
    step(20.0, 16)
    assert out.health.ok
    emu.silent = True                          # the valve vanishes
    step(20.0, 8)
    assert out.health.state is State.FAILED and "heartbeat lost" in out.health.reason
    assert not out.last_command.sent
    emu.silent = False                         # back: set up again, commands flow
    step(20.0, 24)
    assert out.health.ok, out.health
    assert out.setups >= 2 or emu.active
    assert emu.actual_pct == pytest.approx(20.0, abs=0.01)


def test_a_stall_of_our_own_is_not_a_lost_valve(rig):
    """After a host stall longer than the heartbeat timeout the first tick does not call the
    valve lost (its heartbeats may still be queued): the valve is not set up again when they
    arrive.  If none arrives by the next tick, the loss is declared then."""
    clock, out, emu, step = rig
    step(20.0, 16)
    setups = out.setups
    emu.silent = True                          # nothing reaches us during the stall
    clock["t"] += 0.5                          # the ECU did not run for 0.5 s > 0.3 s timeout
    out.command(20.0, clock["t"])
    out.tick(clock["t"])
    assert out.health.state is State.DEGRADED and "stall" in out.health.reason, out.health
    assert out.last_command.sent
    emu.silent = False                         # the queued heartbeats come in
    step(20.0, 8)
    assert out.health.ok, out.health
    assert out.setups == setups and emu.nmt_state == "OPERATIONAL"
    emu.silent = True                          # now a real loss after a stall: one tick late
    clock["t"] += 0.5
    out.tick(clock["t"])
    assert out.health.state is State.DEGRADED
    clock["t"] += DT
    out.tick(clock["t"])
    assert out.health.state is State.FAILED and "heartbeat lost" in out.health.reason
