"""The host SerialLink against the REAL firmware ELF in simavr (ecu.sim.simavr_port).

Everything runs on a fake clock: the co-simulation advances the MCU to the clock at every port
call, so the timings below are simulated time, exact and repeatable.  Skips (with the reason)
when the AVR toolchain / simavr is missing; ``make test`` installs them as root.
"""

from __future__ import annotations

import pytest
import serial

from ecu.control import linecodec
from ecu.control.config import SerialConfig
from ecu.control.serial_link import LinkState, SerialLink
from ecu.health import State
from ecu.sim import simavr_port
from ecu.sim.firmware_emu import read_golden
from ecu.sim.simavr_port import SimavrFirmwarePort

pytestmark = pytest.mark.firmware

PWM_HZ = 16e6 / 128 / 256


class Clock:
    """Fake monotonic clock (seconds)."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def binaries(tmp_path_factory) -> tuple:
    why = simavr_port.unavailable_reason(tmp_path_factory.getbasetemp() / "none")
    if why:
        pytest.skip(why)
    build_dir = tmp_path_factory.mktemp("cosim")
    cosim, elf = simavr_port.build(build_dir)
    return cosim, elf


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def port_factory(binaries, clock):
    ports: list[SimavrFirmwarePort] = []

    def make(**kw) -> SimavrFirmwarePort:
        cosim, elf = binaries
        p = SimavrFirmwarePort(elf=elf, clock=clock, cosim=cosim, **kw)
        ports.append(p)
        return p

    yield make
    for p in ports:
        p.close()
        assert p._proc.poll() is not None, "co-simulation process left running"


def exchange(port: SimavrFirmwarePort, clock: Clock, line: str, limit_ms: int = 30) -> str:
    """Send one line, step the clock 0.5 ms at a time until a reply line arrives."""
    port.write(line.encode("latin-1") + b"\r\n")
    buf = b""
    for _ in range(2 * limit_ms):
        clock.t += 0.0005
        buf += port.read(port.in_waiting)
        if buf.endswith(b"\r\n"):
            return buf[:-2].decode("ascii")
    raise AssertionError(f"no reply to {line!r} within {limit_ms} ms (got {buf!r})")


def link_up(port: SimavrFirmwarePort, clock: Clock, neutral: int) -> SerialLink:
    cfg = SerialConfig(port="simavr", reply_timeout_s=0.05, connect_grace_s=0.5)
    link = SerialLink(cfg, neutral_duty=neutral, opener=lambda: port)
    for _ in range(20):
        link.tick(clock.t)
        if link.up:
            return link
        clock.t += 0.002
    raise AssertionError(f"link not up: {link.state} {link.last_error}")


def run(link: SerialLink, clock: Clock, seconds: float, duty: int | None = None,
        step_s: float = 0.005, must_send: bool = True) -> None:
    """Tick the link every step_s; with ``duty`` send it at 16 Hz like the control loop
    (asserting the link accepts each command unless ``must_send`` is False)."""
    next_cmd = clock.t
    end = clock.t + seconds
    while clock.t < end - 1e-9:
        if duty is not None and clock.t >= next_cmd - 1e-9:
            sent = link.send_duty(duty, clock.t)
            assert sent or not must_send, f"link refused a command: {link.last_error}"
            next_cmd += 1 / 16
        link.tick(clock.t)
        clock.t += step_s
    link.tick(clock.t)


# ------------------------------------------------------------------------------------------
def test_golden_lines_round_trip_through_the_real_elf(port_factory, clock) -> None:
    port = port_factory()
    steps = read_golden()
    checked = 0
    sent = None
    for kind, text in steps:
        if kind == "reset":
            port.reset_device()
            clock.t += 0.002
        elif kind == "send":
            sent = exchange(port, clock, text)
        else:
            assert sent is not None
            if kind == "reply":
                assert sent == text
            else:
                assert sent.startswith(text)
                linecodec.parse(sent)  # checksum must verify
            checked += 1
            sent = None
    assert checked == sum(1 for k, _ in steps if k in ("reply", "prefix")) >= 60
    assert (port.resets, port.watchdog_resets) == (1, 0)


def test_cosim_is_deterministic(port_factory, clock) -> None:
    def script() -> list[tuple]:
        clock.t = 5.0
        port = port_factory()
        out = []
        lines = [linecodec.frame(b) for b in ("PWM,77", "STA", "PNG", "NEU")]
        for k, line in enumerate(lines):
            clock.t += 0.003 * (k + 1)
            out.append((exchange(port, clock, line), port.pin_duty, port.pin.freq_hz,
                        port.sim_time_us))
        port.close()
        return out

    first, second = script(), script()
    assert first == second
    assert first[0][0] == linecodec.frame("ACK,77") and first[2][0].startswith("$PON,0.1.0,")


@pytest.mark.parametrize("duty", [0, 1, 64, 128, 254, 255])
def test_duty_commanded_by_the_link_appears_on_pd3(port_factory, clock, duty) -> None:
    port = port_factory()
    link = link_up(port, clock, neutral=100)
    run(link, clock, 0.1, duty=duty)
    assert link.last_ack_duty == duty and link.health(clock.t).ok
    pin = port.pin
    assert pin.output
    assert abs(port.pin_duty - duty / 255) < 0.005, (duty, pin)
    if duty in (0, 255):
        assert pin.freq_hz == 0 and pin.level == (duty == 255)  # constant, no spikes
    else:
        assert abs(pin.freq_hz / PWM_HZ - 1) < 0.01, pin
    c = link.counters
    assert c.naks == c.bad_replies == c.missed_replies == c.unexpected_replies == 0
    assert c.acked == c.sent


def test_silence_goes_neutral_within_250_to_260_ms(port_factory, clock) -> None:
    port = port_factory()
    link = link_up(port, clock, neutral=100)  # $CFG,100,250 went to the firmware
    run(link, clock, 0.1, duty=200)
    assert abs(port.pin_duty - 200 / 255) < 0.005
    t_cmd = clock.t
    assert link.send_duty(200, t_cmd)         # the last command
    neutral_at = None
    while clock.t < t_cmd + 0.3:
        clock.t += 0.0005
        link.tick(clock.t)
        d = port.pin_duty
        if neutral_at is None and abs(d - 100 / 255) < 0.005:
            neutral_at = clock.t
        if neutral_at is None:
            assert abs(d - 200 / 255) < 0.005, f"pin left duty 200 early: {d} at {clock.t - t_cmd}"
    assert neutral_at is not None, "firmware never went neutral"
    assert 0.250 <= neutral_at - t_cmd <= 0.260, neutral_at - t_cmd
    assert link.request_status(clock.t)
    run(link, clock, 0.01)
    assert link.last_status is not None
    assert (link.last_status.duty, link.last_status.timeouts) == (100, 1)
    assert link.health(clock.t).ok            # silence is the host's choice, not a link fault


def test_link_health_unplug_and_reconnect_to_a_fresh_mcu(port_factory, clock) -> None:
    ports: list[SimavrFirmwarePort] = []

    def opener() -> SimavrFirmwarePort:
        ports.append(port_factory())
        return ports[-1]

    cfg = SerialConfig(port="simavr", reply_timeout_s=0.05, reconnect_s=0.1,
                       connect_grace_s=0.5)
    link = SerialLink(cfg, neutral_duty=90, opener=opener)
    assert link.health(clock.t).state is State.FAILED
    link.tick(clock.t)
    assert link.state is LinkState.CONNECTING
    assert link.health(clock.t).state is State.DEGRADED
    run(link, clock, 0.02)
    assert link.up and link.health(clock.t).ok
    run(link, clock, 0.2, duty=30)
    assert abs(ports[0].pin_duty - 30 / 255) < 0.005
    assert link.ping(clock.t)
    run(link, clock, 0.01)
    assert link.last_pong is not None and link.last_pong.version == "0.1.0"
    assert 200 <= link.last_pong.uptime_ms <= 260

    ports[0].unplug()
    assert not link.send_duty(30, clock.t)   # the write fails: the link drops the port
    assert link.state is LinkState.DOWN and link.counters.io_errors == 1
    assert link.health(clock.t).state is State.FAILED
    assert not ports[0].is_open and ports[0]._proc.poll() is not None  # link closed it
    run(link, clock, 0.2, duty=40, must_send=False)  # reconnects: a new port is a power-on
    assert len(ports) == 2 and link.up
    assert link.counters.connects == 2
    assert abs(ports[1].pin_duty - 40 / 255) < 0.005
    with pytest.raises(serial.SerialException):
        ports[0].write(b"$PNG*59\r\n")


def test_bytes_before_the_uart_is_enabled_are_lost_and_the_link_recovers(port_factory,
                                                                          clock) -> None:
    port = port_factory(boot_s=0.0)              # power-on at the open: $CFG hits a booting MCU
    cfg = SerialConfig(port="simavr", reply_timeout_s=0.05, connect_grace_s=0.5)
    link = SerialLink(cfg, neutral_duty=100, opener=lambda: port)
    run(link, clock, 0.02)
    assert link.state is LinkState.CONNECTING and link.counters.naks == 1  # garbled $CFG
    run(link, clock, 0.05)                       # $CFG sent again after reply_timeout_s
    assert link.up and link.counters.connects == 1
    assert link.health(clock.t).state is State.DEGRADED   # the NAK is recent
    run(link, clock, 1.0, duty=128, step_s=0.0625)
    assert link.health(clock.t).ok
