"""Output files (issue 13): paths checked before work, CSV streamed and flushed every second,
a full disk is a recorded logging fault (never a traceback, never a half line), an existing
file is replaced only by a finished one."""

from __future__ import annotations

import errno
import os

import can
import pytest

from ecu.errors import InputError
from ecu.isobus.runner import BusRunner
from ecu.outputs import (FlushingLogger, StreamingCsv, atomic_output, check_output_dir,
                         check_output_file)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_output_paths_are_checked_with_a_one_line_error(tmp_path):
    with pytest.raises(InputError, match=r"--csv: cannot write .*does not exist"):
        check_output_file(tmp_path / "no" / "x.csv", "--csv")
    with pytest.raises(InputError, match=r"--out: .* is a directory"):
        check_output_file(tmp_path, "--out")
    assert check_output_file(tmp_path / "x.csv", "--csv") == tmp_path / "x.csv"
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match=r"--plot: cannot create directory"):
        check_output_dir(tmp_path / "f" / "sub", "--plot")
    assert check_output_dir(tmp_path / "a" / "b", "--plot").is_dir()


def test_streaming_csv_is_flushed_every_second_line_complete(tmp_path):
    clock = Clock()
    p = tmp_path / "t.csv"
    w = StreamingCsv(p, ["t_s", "x"], clock=clock)
    assert p.read_bytes() == b"t_s,x\r\n"
    for i in range(10):
        clock.t = i * 0.09
        w.write({"t_s": i, "x": "a,b"})
    assert p.read_bytes() == b"t_s,x\r\n"         # < 1 s: still collected
    clock.t = 1.0
    w.write({"t_s": 10})
    lines = p.read_text().splitlines()
    assert len(lines) == 12 and lines[1] == '0,"a,b"' and lines[-1] == "10,"
    w.close()
    assert w.rows == 11 and w.error is None


def test_streaming_csv_on_a_full_disk_records_the_fault_and_keeps_whole_lines(tmp_path,
                                                                              monkeypatch):
    clock = Clock()
    p = tmp_path / "t.csv"
    w = StreamingCsv(p, ["t_s"], clock=clock)
    w.write({"t_s": 1})
    clock.t = 1.0
    w.write({"t_s": 2})
    real_write = os.write
    calls = []

    def full(fd, data):
        calls.append(1)
        if len(calls) == 1:
            return real_write(fd, data[:3])   # a short write, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "write", full)
    for i in range(3, 40):
        w.write({"t_s": i * 1000})
    clock.t = 2.0
    w.write({"t_s": 99})
    w.close()
    assert w.error and "No space left" in w.error
    assert w.lost > 0
    assert p.read_bytes() == b"t_s\r\n1\r\n2\r\n"    # cut back to the last complete line


def test_bus_log_is_flushed_every_second_and_a_write_failure_is_not_a_bus_error(
        tmp_path, bus_factory, monkeypatch):
    clock = Clock()
    p = tmp_path / "bus.log"
    lg = FlushingLogger(p, clock=clock)
    frames = [can.Message(arbitration_id=0x18FEF180 + i, data=bytes(8), timestamp=1.0 + i)
              for i in range(5)]
    for f in frames[:3]:
        lg.on_message_received(f)
    assert p.read_bytes() == b""
    clock.t = 1.0
    lg.on_message_received(frames[3])
    assert len(list(can.LogReader(str(p)))) == 4      # on disk before stop()
    bus, other = bus_factory(), bus_factory()

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "write", full)
    runner = BusRunner(bus, clock=clock, listeners=[lg])
    clock.t = 2.0
    runner.send(can.Message(arbitration_id=0x18FEF100, data=bytes(8)))   # does not raise
    assert runner.tx == 1 and runner.tx_errors == 0
    assert lg.error and "No space left" in lg.error
    lg.stop()
    assert len(list(can.LogReader(str(p)))) == 4
    bus.shutdown()
    other.shutdown()


def test_atomic_output_keeps_the_old_file_when_the_run_fails(tmp_path):
    p = tmp_path / "out.csv"
    p.write_text("old\n")
    with pytest.raises(RuntimeError):
        with atomic_output(p) as fh:
            fh.write("half")
            raise RuntimeError("bad first frame")
    assert p.read_text() == "old\n" and os.listdir(tmp_path) == ["out.csv"]
    with atomic_output(p) as fh:
        fh.write("new\n")
    assert p.read_text() == "new\n" and os.listdir(tmp_path) == ["out.csv"]


def test_a_full_disk_under_the_bus_log_is_a_logging_fault_not_a_bus_fault(
        tmp_path, bus_factory, monkeypatch):
    from ecu.config import EcuConfig
    from ecu.health import State
    from ecu.runtime import EcuRuntime

    clock = Clock()
    bus = bus_factory()
    lg = FlushingLogger(tmp_path / "bus.log", clock=clock)
    ecu = EcuRuntime(EcuConfig(), bus, clock=clock, listeners=[lg])
    for i in range(100):
        clock.t = i * 0.01
        ecu.step(clock.t)
    assert ecu.node.claimed and ecu.health()["logging"].state is State.OK

    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "write", full)
    for i in range(100, 300):
        clock.t = i * 0.01
        ecu.step(clock.t)
    h = ecu.health()
    assert h["logging"].state is State.FAILED and "No space left" in h["logging"].reason
    assert h["bus"].state is State.OK and ecu.node.stats.send_failed == 0
    assert ecu.speed_sender.sent > 10 and ecu.errors == 0
    assert ecu.stats()["write_errors"]
    ecu.shutdown(clock.t)
    ecu.close()
    bus.shutdown()


def test_a_config_or_calibration_that_is_not_utf8_is_a_clear_error(tmp_path):
    from ecu.config import load_config
    from ecu.errors import CalibrationError, ConfigError
    from ecu.vision.calibration import CameraCalibration

    p = tmp_path / "bad.toml"
    p.write_bytes(b"[hitch]\noutput = \"\xff\xfe\"\n")
    with pytest.raises(ConfigError, match="not a UTF-8 text file"):
        load_config(p)
    with pytest.raises(CalibrationError, match="not a UTF-8 text file"):
        CameraCalibration.load(p)


@pytest.mark.parametrize("argv", [["firmware", "--port", "/dev/x", "ping"],
                                  ["firmware", "ping", "--port", "/dev/x"],
                                  ["firmware", "set", "7", "--port", "/dev/x", "--wait", "1"]])
def test_firmware_port_option_parses_before_and_after_the_action(argv):
    from ecu.cli import build_parser

    args = build_parser().parse_args(argv)
    assert args.port == "/dev/x"


@pytest.mark.parametrize("argv", [["firmware", "ping", "--port", "/dev/nonexistent-tty"],
                                  ["firmware", "--port", "/dev/nonexistent-tty", "ping"]])
def test_firmware_error_names_the_port_it_opened(argv, capsys):
    from ecu.cli import main

    assert main(argv + ["--wait", "0.2"]) == 2
    err = capsys.readouterr().err
    assert "cannot open /dev/nonexistent-tty" in err and "loop://" not in err


def test_crop_stages_sort_by_height_not_as_text():
    from ecu.analysis import _stage_order

    stages = ["10-15", ">15", "5-10", "<10", "unknown", "20-30"]
    assert sorted(stages, key=_stage_order) == ["<10", "5-10", "10-15", ">15", "20-30",
                                                 "unknown"]
