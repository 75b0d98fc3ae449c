"""`ecu firmware ping|status|set` against the emulator on a pty."""

from __future__ import annotations

import sys

import pytest

from ecu.cli import main
from ecu.sim.firmware_emu import PtyFirmware

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="pseudo terminals need Linux")


@pytest.fixture
def device(tmp_path):
    with PtyFirmware(tmp_path / "ttyFW") as dev:
        yield dev


def test_ping(device, capsys):
    assert main(["firmware", "--port", str(device.path), "ping"]) == 0
    assert capsys.readouterr().out.startswith("firmware 0.1.0, up ")


def test_set_then_status(device, capsys):
    assert main(["firmware", "--port", str(device.path), "set", "77"]) == 0
    assert device.emu.duty == 77
    assert main(["firmware", "--port", str(device.path), "status"]) == 0
    out = capsys.readouterr().out
    assert "duty 77 acknowledged" in out and "duty 77, timeouts 0, bad lines 0" in out


def test_bad_duty_and_missing_port(tmp_path, device, capsys):
    assert main(["firmware", "--port", str(device.path), "set", "300"]) == 2   # by the parser
    assert "argument duty: expected an integer 0..255, got 300" in capsys.readouterr().err
    assert main(["firmware", "--port", str(tmp_path / "nope"), "--wait", "0.2", "ping"]) == 2
    assert "no answer from the firmware" in capsys.readouterr().err
