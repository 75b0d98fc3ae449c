"""J1939 hitch output against the emulated hitch controller on the virtual bus (fake clock):
address claim finds the controller, commands move the hitch, command loss -> neutral."""

from __future__ import annotations

import random

import pytest

from ecu.control.config import HitchConfig
from ecu.control.hitch import make_hitch_output
from ecu.control.j1939_hitch import HitchFault, HitchMode
from ecu.health import State
from ecu.isobus.name import Name
from ecu.isobus.node import Node
from ecu.isobus.runner import BusRunner
from ecu.sim.hitch_j1939 import HitchControllerEmu

DT = 1 / 16


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def rig(bus_factory):
    clock = Clock()
    ecu_bus, hitch_bus = bus_factory(), bus_factory()
    ecu_run, hitch_run = BusRunner(ecu_bus, clock), BusRunner(hitch_bus, clock)
    node = Node(Name(identity_number=7, manufacturer_code=1407, function=129, device_class=17,
                     industry_group=2, self_configurable=True), 128, ecu_run.send,
                rng=random.Random(1), label="ecu")
    ecu_run.add(node)
    emu = HitchControllerEmu.on_bus(hitch_run.send, rng=random.Random(2), rate_pct_per_s=40.0)
    hitch_run.add(emu.node)
    cfg = HitchConfig(output="j1939", j1939_percent_per_unit=1.0)   # u = % (transport tests)
    out = make_hitch_output(cfg, node=node)
    node.start(clock.t)
    emu.node.start(clock.t)

    def step(u: float | None, n: int = 1) -> None:
        for _ in range(n):
            clock.t += DT
            hitch_run.pump()
            ecu_run.pump()
            if u is not None:
                out.command(u, clock.t)
            out.tick(clock.t)

    # let both claims finish (<= 153 ms delay + 250 ms + 250 ms)
    for _ in range(16):
        step(None)
    assert node.claimed and emu.node.claimed
    yield clock, out, emu, step
    out.close()
    ecu_bus.shutdown()
    hitch_bus.shutdown()


def test_address_claim_finds_controller(rig):
    clock, out, emu, step = rig
    assert out.controller_address == emu.node.address
    assert out.health.state is State.DEGRADED or out.health.ok  # neutral frames already flow


def test_commands_move_hitch_and_status_comes_back(rig):
    clock, out, emu, step = rig
    step(30.0, 32)                             # 2 s at 16 Hz, 40 %/s: reaches 30 % in 0.75 s
    assert emu.mode is HitchMode.LATERAL_SETPOINT
    assert emu.position_pct == pytest.approx(30.0, abs=0.01)
    assert out.status.position_pct == pytest.approx(30.0, abs=0.02)
    assert out.status.fault is HitchFault.NONE
    assert out.health.ok
    assert out.last_command.percent == 30.0 and out.last_command.sent
    assert emu.bad_commands == 0 and out.bad_status == 0
    step(-200.0, 2)                            # clamped to -100 %
    assert out.last_command.percent == -100.0
    assert emu.target_pct == -100.0


def test_rate_limit(rig):
    clock, out, emu, step = rig
    step(100.0, 8)                             # 0.5 s at 40 %/s
    assert emu.position_pct == pytest.approx(20.0, abs=40 * DT + 0.01)
    assert emu.position_pct < 25.0


def test_command_loss_host_watchdog_goes_neutral(rig):
    clock, out, emu, step = rig
    step(20.0, 8)
    held = emu.position_pct
    step(None, 5)                              # 312 ms without command(): host watchdog trips
    assert out.in_neutral and out.counters.watchdog_trips == 1
    assert "no command" in out.neutral_reason
    assert out.last_command.neutral and out.last_command.percent == 0.0
    step(None, 1)                              # the neutral frame reaches the controller
    assert emu.mode is HitchMode.NEUTRAL
    step(None, 8)
    assert emu.position_pct == pytest.approx(held, abs=40 * DT * 5)
    assert out.health.state is State.DEGRADED


def test_controller_goes_neutral_by_itself_when_frames_stop(rig):
    clock, out, emu, step = rig
    step(50.0, 8)
    assert emu.mode is HitchMode.LATERAL_SETPOINT
    emu_before = emu.position_pct
    # the ECU falls silent (crashed): only the controller side keeps running
    for _ in range(6):
        clock.t += DT
        emu.tick(clock.t)
    assert emu.mode is HitchMode.NEUTRAL
    assert emu.fault is HitchFault.COMMAND_TIMEOUT and emu.timeouts == 1
    assert emu.position_pct - emu_before <= 40 * 0.25 + 1e-6   # moved only until the timeout


def test_no_controller_is_failed(bus_factory):
    clock = Clock()
    run = BusRunner(bus_factory(), clock)
    node = Node(Name(identity_number=9, manufacturer_code=1407, function=129, industry_group=2,
                     self_configurable=True), 128, run.send, rng=random.Random(3))
    run.add(node)
    out = make_hitch_output(HitchConfig(output="j1939"), node=node)
    node.start(clock.t)
    for _ in range(16):
        clock.t += DT
        run.pump()
        out.command(10.0, clock.t)
        out.tick(clock.t)
    assert node.claimed
    assert out.health.state is State.FAILED and "no hitch controller" in out.health.reason
    assert not out.last_command.sent
    run.bus.shutdown()


def test_explicit_controller_address_lookup(rig):
    clock, out, emu, step = rig
    step(10.0, 2)
    out._lookup = lambda: 0x33          # a callable replaces the claim table
    assert out.controller_address == 0x33
    step(10.0, 1)                       # the last frame to the emulator is delivered here
    before = emu.commands
    step(10.0, 12)
    assert emu.commands == before       # frames now go to 0x33, not to the emulator
    assert out.health.state is State.DEGRADED and "no status" in out.health.reason
