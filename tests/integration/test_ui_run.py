"""`ecu run --ui`: the real-hardware command serves the UI (here with no cameras, a virtual
bus and a serial loopback that never answers: the page says why the hitch is in neutral)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.loads(r.read())


def test_ecu_run_serves_the_ui_and_takes_a_hold(tmp_path):
    cfg = tmp_path / "ecu.toml"
    cfg.write_text(f'[isobus.bus]\ninterface = "virtual"\nchannel = "ui-{uuid.uuid4().hex[:8]}"\n'
                   '[hitch.serial]\nport = "loop://"\n')
    proc = subprocess.Popen([sys.executable, "-m", "ecu.cli", "run", "--config", str(cfg), "--ui",
                             "--ui-bind", "127.0.0.1:0", "--duration", "8"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        url = proc.stdout.readline().split()[1]
        token_line = proc.stdout.readline()
        token = token_line.rsplit(" ", 1)[1].strip()
        assert token_line.startswith(f"UI token (saved with mode 0600 in {tmp_path / 'ui-token'}")
        end = time.monotonic() + 20
        while True:
            try:
                st = _get(url + "api/state")
                if st["hitch"]["neutral"] and st["health"].get("hitch", {}).get("reason"):
                    break
            except urllib.error.HTTPError:
                pass
            assert time.monotonic() < end, "no state with a hitch reason"
            time.sleep(0.2)
        assert st["hitch"]["output"] == "pwm" and st["hitch"]["firmware"]["link"] != "up"
        assert "serial link" in st["health"]["hitch"]["reason"]
        req = urllib.request.Request(url + "api/guidance", data=b'{"action": "hold"}',
                                     headers={"Content-Type": "application/json",
                                              "Authorization": f"Bearer {token}"})
        with urllib.request.urlopen(req, timeout=5) as r:
            assert json.loads(r.read())["engaged"] is False
        assert _get(url + "api/state")["guidance"]["hold"] == "operator hold (ui@127.0.0.1)"
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
