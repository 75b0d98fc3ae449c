"""Crashes and signals (issue 13): `ecu simulate` streams its trial CSV and bus log (kill -9
loses at most the last second, both files parse); SIGTERM / SIGINT stop it the way `ecu run`
stops (hitch neutral, heartbeat 255, files closed, summary) with exit 0 / 130; bad CLI input
and unwritable outputs fail at once with one line."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import can
import pytest

from ecu import dbc
from ecu.analysis import load_trial

ECU = [sys.executable, "-m", "ecu"]


def _start(tmp_path, duration: float = 60.0, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(ECU + ["simulate", "--vision", "truth", "--realtime", "--duration",
                                   str(duration), "--trial-csv", str(tmp_path / "t.csv"),
                                   "--bus-log", str(tmp_path / "b.log"), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _rows(path) -> int:
    try:
        return max(0, len(path.read_bytes().splitlines()) - 1)
    except OSError:
        return 0


def _wait_rows(proc, path, n: int, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while _rows(path) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < end, "no trial rows on disk"
        time.sleep(0.1)


def _last_t(path) -> float:
    try:
        return float(load_trial(path).t_s.max())
    except Exception:   # not there yet / header only
        return -1.0


def test_kill_9_loses_at_most_the_last_second_and_both_files_parse(tmp_path):
    proc = _start(tmp_path)
    csv_path, log_path = tmp_path / "t.csv", tmp_path / "b.log"
    try:
        _wait_rows(proc, csv_path, 1)
        first = _last_t(csv_path)
        # while it runs, the file on disk keeps growing (flushed every second, not at exit)
        end = time.monotonic() + 60.0
        while _last_t(csv_path) < first + 1.5:
            assert proc.poll() is None and time.monotonic() < end, "trial CSV not streamed"
            time.sleep(0.1)
        seen_t = _last_t(csv_path)
        seen_frames = len(list(can.LogReader(str(log_path))))
        proc.kill()
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    trial = load_trial(csv_path)          # parses: only whole lines on disk
    assert trial.t_s.max() >= seen_t
    frames = list(can.LogReader(str(log_path)))
    assert seen_frames > 0 and len(frames) >= seen_frames
    assert frames[-1].timestamp - frames[0].timestamp >= 1.0


@pytest.mark.parametrize("sig,rc", [(signal.SIGTERM, 0), (signal.SIGINT, 130)])
def test_sigterm_and_sigint_stop_the_simulation_cleanly(tmp_path, sig, rc):
    proc = _start(tmp_path)
    try:
        _wait_rows(proc, tmp_path / "t.csv", 20)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert proc.returncode == rc, err
    assert "Simulated trial" in out and f"stopped by {sig.name}" in out
    trial = load_trial(tmp_path / "t.csv")
    assert len(trial.t_s) >= 20
    db = dbc.load("isobus")
    hb = [db.decode(f) for f in can.LogReader(str(tmp_path / "b.log"))
          if f.is_extended_id and (f.arbitration_id >> 8) & 0x3FFFF == 0xF0E4]
    ours = [d.signals["HeartbeatSequenceNumber"] for d in hb if d is not None and d.source == 128]
    assert ours and ours[-1] == 255                   # graceful shutdown on the bus


def test_simulate_fault_option_injects_a_frozen_ground_camera(tmp_path):
    p = subprocess.run(ECU + ["simulate", "--vision", "truth", "--duration", "5", "--json",
                              "--fault", "camera_frozen:2:3:ground"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    import json

    r = json.loads(p.stdout)
    ev = [(e["component"], e["state"]) for e in r["health_events"] if 1.9 < e["t_s"] < 3.5]
    assert ("ground_camera", "degraded") in ev and ("ground_speed", "degraded") in ev
    assert r["speed_valid_pct"] < 95.0


@pytest.mark.parametrize("args,msg", [
    (["simulate", "--fault", "nosuch:1:2"], "KIND: expected one of"),
    (["simulate", "--fault", "bus_off:3:2"], "START < END"),
    (["simulate", "--trial-csv", "/nonexistent-dir/t.csv"], "--trial-csv: cannot write"),
    (["simulate", "--matrix", "--out", "/proc/nope"], "--out: cannot create directory"),
    (["rows", "a", "b", "--csv", "x.csv", "--max-frames", "-3"], "argument --max-frames: expected an integer >= 0, got -3"),
])
def test_bad_arguments_and_outputs_fail_at_once_with_one_line(tmp_path, args, msg):
    p = subprocess.run(ECU + args, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert p.returncode == 2 and msg in p.stderr and "Traceback" not in p.stderr, p.stderr
