"""`ecu run --check` on the example configs, and the runtime's shutdown on a virtual bus."""

from __future__ import annotations

from pathlib import Path

import pytest

from ecu.cli import main
from ecu.config import EcuConfig, load_config
from ecu.runtime import EcuRuntime

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.toml"))


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_examples_load_and_check(path, capsys):
    cfg = load_config(path)
    assert cfg.hitch.output in path.read_text()
    assert main(["run", "--config", str(path), "--check"]) == 0
    out = capsys.readouterr().out
    assert "ok   config: valid" in out and "check passed" in out


def test_check_reports_missing_hardware_clearly(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text('[ground]\nsource = "/nonexistent/video%03d.png"\n'
                 '[hitch.serial]\nport = "/dev/nonexistent-tty"\n')
    assert main(["run", "--config", str(p), "--check"]) == 1
    out = capsys.readouterr().out
    assert "FAIL ground camera" in out and "FAIL serial port" in out
    assert "check failed: 2 problem(s)" in out


def test_bad_config_is_a_clear_error(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text("[hitch]\noutput = \"steam\"\n")
    assert main(["run", "--config", str(p), "--check"]) == 2
    assert "hitch.output: expected one of pwm, j1939, canopen" in capsys.readouterr().err


def test_shutdown_sends_heartbeat_255_and_no_crash_without_sources(bus_factory):
    bus = bus_factory()
    spy = bus_factory()
    clock = {"t": 0.0}
    ecu = EcuRuntime(EcuConfig(), bus, clock=lambda: clock["t"])
    for i in range(200):
        clock["t"] = t = i * 0.01
        ecu.step(t)
    assert ecu.node.claimed, ecu.node.state
    ecu.shutdown(t)
    ecu.close()
    bus.shutdown()
    frames = []
    while (m := spy.recv(0)) is not None:
        frames.append(m)
    hb = [m for m in frames if (m.arbitration_id >> 8) & 0x3FFFF == 0xF0E4]
    assert hb and hb[-1].data[0] == 255
    assert ecu.errors == 0
    spy.shutdown()
