"""The host link through real pyserial on a pseudo terminal served by the firmware emulator,
including unplug and reconnect.  The pty side runs in real time, so the test polls (short,
bounded waits for bytes to cross the pty; no timing is asserted)."""

from __future__ import annotations

import sys
import time

import pytest

from ecu.control import linecodec
from ecu.control.config import SerialConfig
from ecu.control.serial_link import LinkState, SerialLink, url_opener
from ecu.sim.firmware_emu import PtyFirmware, read_golden

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="pseudo terminals need Linux")


def run_until(link: SerialLink, cond, limit_s: float = 1.5) -> bool:
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        link.tick(time.monotonic())
        if cond():
            return True
        time.sleep(0.002)
    return False


@pytest.fixture
def device(tmp_path):
    with PtyFirmware(tmp_path / "ttyHITCH") as dev:
        yield dev


def test_golden_lines_over_a_pty(device):
    import serial

    port = serial.serial_for_url(str(device.path), baudrate=115200, timeout=0.5)
    try:
        steps = read_golden()
        for i, (kind, line) in enumerate(steps[:40]):
            if kind == "reset":
                device.emu.reset()
            elif kind == "send":
                port.write(line.encode() + b"\r\n")
                reply = port.readline().decode().rstrip("\r\n")
                want_kind, want = steps[i + 1]
                assert (reply == want) if want_kind == "reply" else reply.startswith(want), line
                linecodec.parse(reply)
    finally:
        port.close()


def test_link_on_pty_unplug_and_reconnect(device):
    cfg = SerialConfig(port=str(device.path), reply_timeout_s=0.2, reconnect_s=0.05,
                       connect_grace_s=0.5)
    link = SerialLink(cfg, neutral_duty=100, opener=url_opener(str(device.path)))
    try:
        assert run_until(link, lambda: link.up)
        assert device.emu.neutral == 100
        link.send_duty(42, time.monotonic())
        assert run_until(link, lambda: link.last_ack_duty == 42)
        assert device.emu.duty == 42

        device.unplug()
        assert run_until(link, lambda: link.state is LinkState.DOWN
                         or not link.send_duty(43, time.monotonic()))
        assert link.state is LinkState.DOWN
        assert not link.health(time.monotonic()).ok

        device.replug()
        assert run_until(link, lambda: link.up)
        assert link.counters.connects >= 2
        link.send_duty(200, time.monotonic())
        assert run_until(link, lambda: link.last_ack_duty == 200)
        assert device.emu.duty == 200 and device.emu.neutral == 100
    finally:
        link.close()
