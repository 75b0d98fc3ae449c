"""Our ECU node and the tractor emulator on python-can virtual buses, on a simulated clock."""

from __future__ import annotations

import random

import can
import pytest

from ecu import cli
from ecu.commands.monitor import monitor
from ecu.isobus.config import NameConfig
from ecu.isobus.name import Name
from ecu.isobus.node import Node
from ecu.isobus.runner import BusRunner
from ecu.isobus.speed import GnssSpeedReceiver, GroundSpeedSender, WheelSpeedReceiver, wheel_slip
from ecu.isobus.states import Direction
from ecu.sim.tractor import Tractor


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def run_loop(bus_factory, seconds, truth=lambda t: 2.0, optical=lambda t: 2.0, listeners=(),
             seed=3):
    clock = Clock()
    ecu_bus, tr_bus = bus_factory(), bus_factory()
    try:
        ecu_runner = BusRunner(ecu_bus, clock=clock, listeners=listeners, log_offset_s=0.0)
        node = ecu_runner.add(Node(Name.from_config(NameConfig()), 128, ecu_runner.send,
                                   random.Random(seed)))
        sender = GroundSpeedSender(node)
        node.add_app(sender)
        wheel, gnss = WheelSpeedReceiver(), GnssSpeedReceiver()
        wheel.attach(node)
        gnss.attach(node)
        tr_runner = BusRunner(tr_bus, clock=clock, loopback=True, log_offset_s=0.0)
        tractor = tr_runner.add(Tractor(tr_runner.send, truth, random.Random(seed + 1)))
        node.start(0.0)
        slips = []
        rng = random.Random(seed)
        while clock.now < seconds:
            clock.now += rng.uniform(0.001, 0.006)
            sender.update(optical(clock.now), Direction.FORWARD, now=clock.now)
            ecu_runner.pump()
            tr_runner.pump()
            s = wheel_slip(truth(clock.now), wheel.reading(clock.now))
            if s is not None:
                slips.append(s)
        for lst in listeners:
            lst.stop()
        return node, tractor, wheel, gnss, slips, clock
    finally:
        ecu_bus.shutdown()
        tr_bus.shutdown()


def test_tractor_and_ecu_claim_exchange_speeds(bus_factory):
    node, tractor, wheel, gnss, slips, clock = run_loop(bus_factory, 8.0,
                                                        optical=lambda t: 2.03)
    assert node.address == 128 and tractor.tecu.address == 240 and tractor.gnss.address == 28
    assert {240, 28} <= set(node.address_table)
    assert 128 in tractor.tecu.address_table
    # the tractor's request for address claimed was answered
    assert node.stats.requests_answered >= 1
    # our receivers see valid wheel and GNSS speeds
    w, g = wheel.reading(clock.now), gnss.reading(clock.now)
    assert w.valid and w.source == 240 and w.direction is Direction.FORWARD
    assert g.valid and g.source == 28 and abs(g.speed_mps - 2.0) < 0.25
    assert wheel.malformed == 0 and gnss.malformed == 0
    # slip 5..15 %, varying
    assert min(slips) >= 0.05 - 1e-3 and max(slips) <= 0.15 + 1e-3
    assert max(slips) - min(slips) > 0.005
    # the tractor logged our speed next to its truth
    s = tractor.summary()
    assert s["valid"] >= 70 and s["ecu_addresses"] == [128]
    assert s["mean_error_mps"] == pytest.approx(0.03, abs=0.002)
    assert s["mean_period_s"] == pytest.approx(0.1, abs=0.002)


def test_tractor_sees_not_available_when_our_speed_goes_stale(bus_factory):
    stop_at = 3.0
    node, tractor, *_ = run_loop(bus_factory, 5.0, optical=lambda t: 2.0)
    assert all(r.ours_mps is not None for r in tractor.records)
    # now with the optical speed invalid (NaN) for the second half
    node, tractor, *_ = run_loop(bus_factory, 5.0,
                                 optical=lambda t: 2.0 if t < stop_at else float("nan"))
    late = [r for r in tractor.records if r.time_s > stop_at + 0.01]
    early = [r for r in tractor.records if r.time_s < stop_at]
    assert late and all(r.ours_mps is None for r in late)
    assert early and all(r.ours_mps is not None for r in early)


def test_bus_log_is_candump_format_and_monitor_decodes_it(bus_factory, tmp_path, capsys):
    path = tmp_path / "bus.log"
    logger = can.Logger(str(path))
    run_loop(bus_factory, 3.0, listeners=[logger])
    lines = path.read_text().splitlines()
    assert lines and all(line.startswith("(") for line in lines)
    assert any(" 0CFE4980#" in line for line in lines)  # our ground speed, priority 3, SA 128
    frames = list(can.LogReader(str(path)))
    import io
    out = io.StringIO()
    stats = monitor(frames, out)
    rows = {(r["name"], r["source"]): r for r in stats.rows()}
    gb = rows[("GroundBasedSpeedAndDistance", 128)]
    assert gb["mean_period_ms"] == pytest.approx(100.0, abs=1.0) and gb["jitter_max_ms"] < 10
    assert "GroundBasedSpeed=2 m/s" in out.getvalue()
    assert ("HeartbeatSequenceNumber=Initial") in out.getvalue()
    # the command line gives the same, with the summary at the end
    assert cli.main(["monitor", str(path)]) == 0
    text = capsys.readouterr().out
    assert "GroundBasedSpeedAndDistance" in text and "frames decoded:" in text.splitlines()[-1]


def test_monitor_needs_a_source(capsys):
    assert cli.main(["monitor"]) == 2
    assert "LOGFILE" in capsys.readouterr().err


def test_monitor_reports_malformed_frames(tmp_path):
    import io
    bad = can.Message(arbitration_id=0x0CFE4980, is_extended_id=True, data=b"\x01\x02",
                      timestamp=1.0)
    stats = monitor([bad], io.StringIO())
    assert stats.malformed == 1 and stats.frames == 0


def test_monitor_live_mode_ends_after_duration(bus_factory, channel, capsys):
    import threading
    import time

    from ecu import dbc

    db = dbc.load("isobus")
    tx = bus_factory()
    result = {}
    th = threading.Thread(target=lambda: result.setdefault(
        "rc", cli.main(["monitor", "-i", "virtual", "-c", channel, "--duration", "0.6"])))
    th.start()
    time.sleep(0.15)  # let the monitor open its bus (real-time CLI, not a timing assertion)
    for i in range(3):
        tx.send(db.encode("Heartbeat", {"HeartbeatSequenceNumber": i}, source=0x80))
    th.join(5)
    tx.shutdown()
    assert result.get("rc") == 0
    out = capsys.readouterr().out
    assert out.count("Heartbeat (61668)") >= 3 and "frames decoded: 3" in out


def test_tractor_command_runs_standalone(channel, tmp_path, capsys):
    log = tmp_path / "t.log"
    rc = cli.main(["tractor", "-i", "virtual", "-c", channel, "--duration", "0.8",
                   "--speed-kmh", "7.2", "--log", str(log), "--seed", "1"])
    assert rc == 0
    assert "tecu_address: 240" in capsys.readouterr().out
    frames = list(can.LogReader(str(log)))
    assert any((f.arbitration_id & 0xFFFFFF) == 0xFE48F0 for f in frames)  # wheel speed from 240


def test_tractor_command_rejects_bad_speed(capsys):
    assert cli.main(["tractor", "--speed-kmh", "nan", "--duration", "1"]) == 2
    assert "--speed-kmh" in capsys.readouterr().err
