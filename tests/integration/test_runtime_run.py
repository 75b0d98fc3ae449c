"""`ecu run --check` on the example configs, and the runtime's shutdown on a virtual bus."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

from ecu.cli import main
from ecu.config import EcuConfig, load_config
from ecu.runtime import EcuRuntime

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples").glob("*.toml"))


def _check_lines(out: str) -> list[tuple[str, str, str]]:
    """(status, item, reason) of each item line of `ecu run --check`."""
    return [m.groups() for m in (re.match(r"(ok|WARN|FAIL|--)\s+(.*?): (.*)$", line)
                                 for line in out.splitlines()) if m]


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_examples_check_passes_or_names_what_to_change(path, capsys):
    """Every example either passes `--check` here or fails with a named item (its config key)
    and a one-line reason; the ones for the implement say in a comment what to change."""
    cfg = load_config(path)
    text = path.read_text()
    assert cfg.hitch.output in text
    rc = main(["run", "--config", str(path), "--check"])
    cap = capsys.readouterr()
    assert "Traceback" not in cap.out + cap.err
    lines = _check_lines(cap.out)
    assert lines[0] == ("ok", "config", "valid")
    fails = [x for x in lines if x[0] == "FAIL"]
    last = cap.out.rstrip().splitlines()[-1]
    assert rc == (1 if fails else 0)
    assert last.startswith(f"check failed: {len(fails)} problem(s)" if fails else "check passed")
    for _, item, reason in lines[1:]:
        assert re.search(r"\[[a-z_.]+( = \w+)?\]$", item), item       # names the config key
        assert reason.strip(), item
    if "socketcan" in text:
        assert "CHANGE" in text and "--check" in text        # says what to change
    assert "loop://" not in text                              # never the echoing port


def test_check_reports_missing_hardware_clearly(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text('[ground]\nsource = "/nonexistent/video%03d.png"\n'
                 '[hitch.serial]\nport = "/dev/nonexistent-tty"\n')
    assert main(["run", "--config", str(p), "--check"]) == 1
    out = capsys.readouterr().out
    assert "FAIL ground camera [ground.source]" in out
    assert "FAIL serial port [hitch.serial.port]: /dev/nonexistent-tty" in out
    assert "check failed: 2 problem(s), 1 warning(s)" in out   # the virtual bus: a warning


def test_check_says_loop_is_not_a_firmware(tmp_path, capsys):
    p = tmp_path / "loop.toml"
    p.write_text('[hitch.serial]\nport = "loop://"\n')
    assert main(["run", "--config", str(p), "--check"]) == 1
    out = capsys.readouterr().out
    assert "FAIL serial port [hitch.serial.port]: loop://: not a firmware: our own line came " \
           "back: the port echoes (loop:// or a loopback)" in out
    assert "check passed" not in out


def test_check_on_a_virtual_bus_warns_that_nothing_else_can_be_on_it(tmp_path, capsys):
    p = tmp_path / "j.toml"
    p.write_text('[hitch]\noutput = "j1939"\n')
    assert main(["run", "--config", str(p), "--check"]) == 1
    out = capsys.readouterr().out
    assert "WARN CAN bus [isobus.bus]: virtual vcan0 opened, but it is a bus inside this " \
           "process" in out
    assert "FAIL hitch [hitch.output = j1939]: no J1939 hitch controller (NAME function 130, " \
           "hitch.controller_name_function) answered a Request for Address Claimed within 1 s; " \
           "virtual vcan0 is a bus inside this process" in out


@pytest.mark.parametrize("device", ["hitch", "valve"])
def test_check_asks_the_can_hitch_device(tmp_path, capsys, device):
    """--check asks the J1939 controller (Request for Address Claimed) or the CANopen valve
    (SDO upload) on the bus; here an emulator on a virtual channel of this process."""
    import threading
    import time
    import uuid

    import can

    from ecu.commands.emulate import _Hitch, _Valve

    channel = f"probe-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=channel)
    dev = _Hitch(bus, 0x90, 1) if device == "hitch" else _Valve(bus, 16)
    stop = threading.Event()

    def loop() -> None:
        while not stop.is_set():
            dev.tick(time.monotonic())
            time.sleep(0.002)
    th = threading.Thread(target=loop, daemon=True)
    th.start()
    try:
        if device == "hitch":     # claimed before we ask (a real controller is up long before)
            deadline = time.monotonic() + 10.0
            while not dev.emu.node.claimed and time.monotonic() < deadline:
                time.sleep(0.01)
        p = tmp_path / "c.toml"
        p.write_text(f'[isobus.bus]\ninterface = "virtual"\nchannel = "{channel}"\n'
                     f'[hitch]\noutput = "{"j1939" if device == "hitch" else "canopen"}"\n')
        assert main(["run", "--config", str(p), "--check"]) == 0
    finally:
        stop.set()
        th.join(2.0)
        dev.close()
        bus.shutdown()
    out = capsys.readouterr().out
    want = ("J1939 hitch controller answered from address 144 (NAME function 130)"
            if device == "hitch" else "CANopen valve node 16 answered (device type 0x")
    assert want in out and "check passed with 1 warning(s)" in out


@pytest.mark.parametrize("sensor", [None, 0x55, "error"])
def test_check_listens_for_the_hitch_angle_sensor(tmp_path, capsys, sensor):
    """With orientation.source bus, --check listens for the pivot's HitchAngle: it names the
    sender and its angle, the sensor's own error, or that none was heard."""
    import threading
    import time
    import uuid

    import can

    from ecu.isobus.hitch_angle import AngleState, build_hitch_angle, hitch_angle_db

    channel = f"angle-{uuid.uuid4().hex[:8]}"
    bus = can.Bus(interface="virtual", channel=channel)
    db = hitch_angle_db()
    stop = threading.Event()

    def loop() -> None:
        k = 0
        while not stop.is_set():
            state = AngleState.ERROR if sensor == "error" else AngleState.FULLY_FUNCTIONAL
            k += 1
            bus.send(build_hitch_angle(db, 2.5, state, 0x56 if sensor == "error" else sensor,
                                       counter=k))
            time.sleep(0.02)
    th = threading.Thread(target=loop, daemon=True)
    if sensor is not None:
        th.start()
    try:
        p = tmp_path / "c.toml"
        p.write_text(f'[isobus.bus]\ninterface = "virtual"\nchannel = "{channel}"\n'
                     '[hitch]\noutput = "j1939"\n[orientation]\nsource = "bus"\n')
        main(["run", "--config", str(p), "--check"])
    finally:
        stop.set()
        if sensor is not None:
            th.join(2.0)
        bus.shutdown()
    lines = {item: (st, why) for st, item, why in _check_lines(capsys.readouterr().out)}
    st, why = lines["hitch angle sensor [orientation.source = bus]"]
    if sensor is None:
        assert st == "FAIL" and why.startswith("no HitchAngle (PGN 65353) from any sender "
                                               "within 1 s; virtual")
    elif sensor == "error":
        assert (st, why) == ("FAIL", "HitchAngle from address 86: hitch angle sensor error")
    else:
        assert (st, why) == ("ok", "HitchAngle from address 85: +2.50 deg")


@pytest.mark.skipif(sys.platform != "linux", reason="pseudo terminals need Linux")
def test_check_does_the_firmware_handshake(tmp_path, capsys):
    from ecu.sim.firmware_emu import PtyFirmware

    with PtyFirmware(tmp_path / "ttyFW") as dev:
        p = tmp_path / "pwm.toml"
        p.write_text(f'[hitch.serial]\nport = "{dev.path}"\n')
        assert main(["run", "--config", str(p), "--check"]) == 0
    out = capsys.readouterr().out
    assert f"ok   serial port [hitch.serial.port]: {dev.path}: firmware 0.1.0 answered" in out
    assert "check passed with 1 warning(s)" in out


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


def test_run_on_the_virtual_bus_warns_that_it_is_alone(tmp_path, capsys):
    p = tmp_path / "v.toml"
    p.write_text('[isobus.bus]\ninterface = "virtual"\nchannel = "alone-1"\n'
                 '[hitch]\noutput = "j1939"\n')
    assert main(["run", "--config", str(p), "--duration", "0.2"]) == 0
    err = capsys.readouterr().err
    assert "ecu run: warning: isobus.bus.interface = virtual: alone-1 is a bus inside this " \
           "process: no tractor or hitch controller can be on it" in err
