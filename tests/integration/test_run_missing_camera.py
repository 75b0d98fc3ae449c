"""`ecu run` with a camera missing at start comes up (issue 13): claims its address, sends
"not available" ground speed, holds the hitch at neutral, reports the camera as failed and
keeps retrying it (a camera that appears later is used)."""

from __future__ import annotations

import subprocess
import sys
import time
import uuid

import can
import pytest

from ecu import dbc
from ecu.commands.run import ReopeningCamera
from ecu.errors import SourceError


def test_run_comes_up_without_its_ground_camera(tmp_path):
    log_path = tmp_path / "bus.log"
    cfg = tmp_path / "ecu.toml"
    cfg.write_text(f'[ground]\nsource = "{tmp_path}/missing%03d.png"\n'
                   f'[hitch]\noutput = "j1939"\n'
                   f'[isobus.bus]\ninterface = "virtual"\nchannel = "miss-{uuid.uuid4().hex[:8]}"\n'
                   f'log_file = "{log_path}"\n')
    p = subprocess.run([sys.executable, "-m", "ecu", "run", "--config", str(cfg),
                        "--duration", "2.5"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "health ground_camera: failed" in p.stderr and "retrying" in p.stderr
    db = dbc.load("isobus")
    dec = [db.decode(f) for f in can.LogReader(str(log_path))]
    dec = [d for d in dec if d is not None and d.source == 128]
    names = [d.name for d in dec]
    assert "AddressClaimed" in names
    speeds = [d.signals["GroundBasedSpeed"] for d in dec
              if d.name == "GroundBasedSpeedAndDistance"]
    assert len(speeds) >= 10 and all(str(v) == "NotAvailable" or v > 64 for v in speeds)
    assert [d.signals["HeartbeatSequenceNumber"] for d in dec
            if d.name == "Heartbeat"][-1] in (255, "Shutdown")


class _Cam:
    period_s = 0.04

    def __init__(self) -> None:
        self.closed = False

    def grab(self, now):
        return ["frame"]

    def close(self):
        self.closed = True


def test_reopening_camera_retries_until_the_camera_is_there():
    tries = []

    def opener():
        tries.append(1)
        if len(tries) < 3:
            raise SourceError("no such device")
        return _Cam()

    cam = ReopeningCamera(opener, 0.04, "left_camera", retry_s=0.2)
    try:
        msgs = []
        deadline = time.monotonic() + 10
        while not any("cannot open" in m for m in msgs) and time.monotonic() < deadline:
            with pytest.raises(SourceError) as e:
                cam.grab(0.0)
            msgs.append(str(e.value))
            time.sleep(0.005)
        assert "left_camera: cannot open: no such device (retrying every 0.2 s)" in msgs
        deadline = time.monotonic() + 10
        frames = None
        while frames is None and time.monotonic() < deadline:
            try:
                frames = cam.grab(0.0)
            except SourceError:
                time.sleep(0.01)
        assert frames == ["frame"] and len(tries) == 3
    finally:
        cam.close()
