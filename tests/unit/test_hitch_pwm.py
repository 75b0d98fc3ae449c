"""PWM-over-serial hitch output: factory, volts/duty to the firmware, host watchdog, neutral."""

from __future__ import annotations

import pytest

from ecu.control.config import HitchConfig, SerialConfig
from ecu.control.hitch import make_hitch_output
from ecu.control.pwm_output import PwmSerialOutput, serial_neutral_duty
from ecu.errors import ConfigError
from ecu.health import State
from ecu.sim.firmware_emu import FakeSerialPort

DT = 1 / 16


class Clock:
    t = 10.0

    def __call__(self) -> float:
        return self.t


def rig(**serial_kw):
    clock = Clock()
    port = FakeSerialPort(clock=clock)
    cfg = HitchConfig(output="pwm", serial=SerialConfig(**serial_kw))
    out = make_hitch_output(cfg, port=lambda: port)
    out.tick(clock.t)
    out.tick(clock.t)
    return clock, port, out


def test_factory_and_neutral_duty():
    clock, port, out = rig()
    assert isinstance(out, PwmSerialOutput)
    assert out.link.up
    assert serial_neutral_duty(HitchConfig()) == 106           # duty of the 4.05 V centre
    assert serial_neutral_duty(HitchConfig(serial=SerialConfig(neutral_duty=128))) == 128
    assert port.emu.neutral == 106 and port.emu.timeout_ms == 250


@pytest.mark.parametrize("u,duty,volts", [(0.0, 106, 106 * 9.7 / 255), (50.0, 159, 6.05),
                                          (1e3, 210, 8.0), (-1e3, 3, 0.10)])
def test_command_reaches_firmware(u, duty, volts):
    clock, port, out = rig()
    clock.t += DT
    cmd = out.command(u, clock.t)
    out.tick(clock.t)
    assert cmd.duty == duty and cmd.sent
    assert cmd.volts == pytest.approx(volts if u else 4.05)
    assert port.emu.duty == duty
    assert out.health.ok


def test_watchdog_edges_and_neutral_at_control_rate():
    clock, port, out = rig()
    clock.t += DT
    out.command(80.0, clock.t)
    t0 = clock.t
    clock.t = t0 + 0.25                          # exactly the timeout: not yet
    out.tick(clock.t)
    assert not out.in_neutral
    clock.t = t0 + 0.2501                        # just past
    out.tick(clock.t)
    assert out.in_neutral and out.counters.watchdog_trips == 1
    out.tick(clock.t)
    assert port.emu.duty == 106 and out.last_command.neutral
    sent = port.written.count(b"$NEU")
    for _ in range(16):                          # 1 s: neutral keeps going out at 16 Hz
        clock.t += DT
        out.tick(clock.t)
    assert port.written.count(b"$NEU") - sent == 16
    assert port.emu.timeouts == 0                # the firmware never had to time out itself
    assert out.health.state is State.DEGRADED and "no command" in out.health.reason
    clock.t += DT
    out.command(0.0, clock.t)
    assert not out.in_neutral


def test_explicit_neutral_and_close():
    clock, port, out = rig()
    out.command(30.0, clock.t)
    out.tick(clock.t)
    out.neutral(clock.t, "row lost")
    out.tick(clock.t)
    assert port.emu.duty == 106 and out.neutral_reason == "row lost"
    assert out.health.ok                         # neutral on purpose is healthy
    out.close()
    assert not port.is_open


def test_unplugged_port_fails_health_without_raising():
    clock, port, out = rig()
    port.unplug()
    clock.t += DT
    cmd = out.command(10.0, clock.t)
    out.tick(clock.t)
    assert not cmd.sent
    assert out.health.state is State.FAILED


@pytest.mark.parametrize("output,kw,match", [
    ("j1939", {}, "j1939 needs an isobus node"), ("canopen", {}, "canopen needs a CAN bus")])
def test_factory_needs_transport(output, kw, match):
    with pytest.raises(ConfigError, match=match):
        make_hitch_output(HitchConfig(output=output), **kw)


def test_board_version_once_per_connection_and_status_every_second():
    from ecu.control.pwm_output import STATUS_PERIOD_S
    from ecu.sim.firmware_emu import VERSION

    clock, port, out = rig()
    for _ in range(int(2 * STATUS_PERIOD_S / DT)):   # 2 s at the control rate
        clock.t += DT
        out.tick(clock.t)
    assert port.written.count(b"$PNG") == 1
    assert port.written.count(b"$STA") in (2, 3)     # at 0, 1 (and 2) s
    assert out.link.last_pong.version == VERSION
    assert out.link.last_status.duty == port.emu.duty
    assert out.link.counters.missed_replies == 0 and out.link.counters.unexpected_replies == 0
    port.unplug()                                     # a reconnect asks the version again
    clock.t += DT
    out.tick(clock.t)

    def replug():
        port.unplugged, port.is_open = False, True
        return port

    out.link.opener = replug
    for _ in range(40):
        clock.t += DT
        out.tick(clock.t)
    assert out.link.up and out.link.counters.connects == 2
    assert port.written.count(b"$PNG") == 2


def test_outputs_by_name_state_unit_and_address_need_and_base_imports_none():
    import subprocess
    import sys

    from ecu.control.hitch import OUTPUTS, HitchOutput, output_class

    got = {n: output_class(n) for n in OUTPUTS}
    assert all(issubclass(c, HitchOutput) and c.kind == n for n, c in got.items())
    assert {n: (c.unit, c.needs_address, c.on_bus) for n, c in got.items()} == {
        "pwm": ("V", False, False), "j1939": ("%", True, True), "canopen": ("%", True, True)}
    with pytest.raises(ConfigError, match="expected one of pwm, j1939, canopen, got 'x'"):
        output_class("x")
    code = ("import sys, ecu.control.hitch; print(sorted(m for m in sys.modules if m in "
            "('ecu.control.pwm_output', 'ecu.control.j1939_hitch', 'ecu.control.canopen_valve',"
            " 'ecu.control.serial_link')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_only_the_canopen_output_needs_a_bus_object_of_its_own():
    from ecu.control.hitch import OUTPUTS, output_class

    assert {n for n in OUTPUTS if output_class(n).own_bus} == {"canopen"}
