"""The operator UI in a real browser: Debian's headless chromium opens the UI of an
``ecu simulate --ui --realtime`` run, waits for the live camera views and the plots to update,
takes screenshots at phone and tablet widths, enters the token, tunes Kp in the page and finds
the change applied in the trial log.

The browser is driven over the Chrome DevTools Protocol (its WebSocket, with aiohttp: no
driver binary).  ``make test`` installs chromium with apt when root (tools/install-test-tools);
without it the test is skipped and says so.  ``ROWSIGHT_UI_SCREENSHOTS=DIR`` also writes the
screenshots there (how docs/ui-phone.png and docs/ui-tablet.png were made).
"""

from __future__ import annotations

import asyncio
import base64
import csv
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import aiohttp
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DURATION_S = 40.0          # simulated field time (real time: --realtime)
PHONE = (412, 915)         # CSS px
TABLET = (1024, 1366)
NEW_KP = 1.25

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (make test "
                                "installs it with apt when root: tools/install-test-tools)")


class Cdp:
    """A minimal Chrome DevTools Protocol client on one page target."""

    def __init__(self, ws: aiohttp.ClientWebSocketResponse) -> None:
        self.ws = ws
        self.n = 0
        self.errors: list[str] = []       # uncaught exceptions in the page

    async def call(self, method: str, **params) -> dict:
        self.n += 1
        mid = self.n
        await self.ws.send_str(json.dumps({"id": mid, "method": method, "params": params}))
        while True:
            m = await asyncio.wait_for(self.ws.receive(), 30.0)
            if m.type != aiohttp.WSMsgType.TEXT:
                raise RuntimeError(f"CDP connection closed: {m}")
            js = json.loads(m.data)
            if js.get("method") == "Runtime.exceptionThrown":
                self.errors.append(json.dumps(js["params"]["exceptionDetails"])[:500])
            if js.get("id") == mid:
                if "error" in js:
                    raise RuntimeError(f"{method}: {js['error']}")
                return js.get("result", {})

    async def js(self, expr: str):
        r = await self.call("Runtime.evaluate", expression=expr, returnByValue=True,
                            awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expr}: {r['exceptionDetails']}")
        return r["result"].get("value")

    async def until(self, expr: str, timeout_s: float, what: str):
        end = time.monotonic() + timeout_s
        last = None
        while time.monotonic() < end:
            last = await self.js(expr)
            if last:
                return last
            await asyncio.sleep(0.25)
        raise AssertionError(f"timed out waiting for {what} (last: {last!r})")

    async def screenshot(self, path: Path, size: tuple[int, int]) -> None:
        await self.call("Emulation.setDeviceMetricsOverride", width=size[0], height=size[1],
                        deviceScaleFactor=1, mobile=size[0] < 600)
        await asyncio.sleep(1.0)          # a push or two at the new size
        shot = await self.call("Page.captureScreenshot", format="png", captureBeyondViewport=True)
        path.write_bytes(base64.b64decode(shot["data"]))


def _start_simulation(tmp: Path) -> tuple[subprocess.Popen, str, str]:
    cfg = tmp / "ecu.toml"
    cfg.write_text("[hitch.pid]\nkp = 1.0\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "ecu.cli", "--config", str(cfg), "simulate", "--ui",
         "--ui-bind", "127.0.0.1:0", "--realtime", "--duration", str(DURATION_S),
         "--trial-csv", str(tmp / "trial.csv")],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=tmp)
    url = token = None
    end = time.monotonic() + 60
    while time.monotonic() < end and (url is None or token is None):
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("UI: "):
            url = line.split()[1]
        m = re.search(r"UI token \(saved with mode 0600 in (.+); shown only now\): (\S+)", line)
        if m:
            token = m.group(2)
            assert Path(m.group(1)) == tmp / "ui-token"
    if url is None or token is None:
        proc.kill()
        raise AssertionError("ecu simulate --ui did not print its URL and token")
    assert (tmp / "ui-token").read_text().strip() == token
    return proc, url, token


def _start_browser(tmp: Path) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
         "--disable-extensions", "--remote-debugging-port=0", "--remote-debugging-address=127.0.0.1",
         f"--user-data-dir={tmp / 'profile'}", f"--window-size={PHONE[0]},{PHONE[1]}",
         "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 60
    while time.monotonic() < end:
        line = proc.stderr.readline()
        if not line:
            break
        m = re.search(r"DevTools listening on ws://([\d.]+:\d+)/", line)
        if m:
            return proc, m.group(1)
    proc.kill()
    raise AssertionError("chromium did not start its DevTools endpoint")


async def _drive(devtools: str, url: str, token: str, out: Path) -> dict:
    async with aiohttp.ClientSession() as s:
        async with s.get(f"http://{devtools}/json/list") as r:
            pages = [t for t in await r.json() if t["type"] == "page"]
        async with s.ws_connect(pages[0]["webSocketDebuggerUrl"], max_msg_size=0) as ws:
            cdp = Cdp(ws)
            await cdp.call("Page.enable")
            await cdp.call("Runtime.enable")
            await cdp.call("Emulation.setDeviceMetricsOverride", width=PHONE[0],
                           height=PHONE[1], deviceScaleFactor=1, mobile=True)
            await cdp.call("Page.navigate", url=url)
            await cdp.until("typeof ecuUi !== 'undefined' && ecuUi.states > 0", 30, "a state")
            # live images: every camera shown more than once, with real pixels
            await cdp.until("['left_camera','right_camera','ground_camera'].every(c => "
                            "(ecuUi.views[c] || 0) >= 2 && "
                            "document.getElementById('cam-' + c).naturalWidth > 0)", 40,
                            "live camera views")
            # plots: each drawn with data, and still updating
            plot_frames = "['offset', 'control', 'speed', 'latency'].map(k => ecuUi.plots[k].frames)"
            before = await cdp.js(plot_frames)   # (canopy height: only when the ECU estimates it)
            await cdp.until(f"{plot_frames}.every((n, i) => n > {json.dumps(before)}[i] + 1)", 20,
                            "the plots to update")
            # three seconds of plot history before the screenshots
            rows_shown = await cdp.until("ecuUi.history.length >= 48 && ecuUi.history.length",
                                         30, "3 s of plot history")
            mode = await cdp.js("document.getElementById('mode').textContent")
            await cdp.screenshot(out / "ui-phone.png", PHONE)
            await cdp.screenshot(out / "ui-tablet.png", TABLET)
            # tuning without the token is refused in the page
            await cdp.js("localStorage.removeItem('ecu-token'); const i = document.getElementById"
                         f"('f-hitch-pid-kp'); i.value = '{NEW_KP}'; i.dispatchEvent(new Event("
                         "'input')); document.getElementById('tune-form').requestSubmit(); 1")
            refused = await cdp.until("document.getElementById('tune-msg').textContent"
                                      ".startsWith('apply refused') && document.getElementById("
                                      "'tune-msg').textContent", 10, "the refusal")
            # the operator enters the token once, then applies the gain
            await cdp.js(f"document.getElementById('token').value = '{token}'; document."
                         "getElementById('token-form').requestSubmit(); document.getElementById("
                         "'tune-form').requestSubmit(); 1")
            applied = await cdp.until("document.getElementById('tune-msg').className === 'msg ok'"
                                      " && document.getElementById('tune-msg').textContent", 10,
                                      "the change to be applied")
            shown = await cdp.until(f"ecuUi.state.pid.kp === {NEW_KP} && ecuUi.state.pid.kp", 10,
                                    "the new gain in use")
            sched_rows = await cdp.js("document.querySelectorAll('#schedule tbody tr').length")
            return {"rows": rows_shown, "mode": mode, "refused": refused, "applied": applied,
                    "shown": shown, "schedule_rows": sched_rows, "errors": cdp.errors}


def test_operator_tunes_kp_in_a_real_browser(tmp_path):
    shots = Path(os.environ.get("ROWSIGHT_UI_SCREENSHOTS", tmp_path))
    sim, url, token = _start_simulation(tmp_path)
    browser = None
    try:
        browser, devtools = _start_browser(tmp_path)
        res = asyncio.run(_drive(devtools, url, token, shots))
    except BaseException:
        sim.kill()
        raise
    finally:
        if browser is not None:
            browser.terminate()
            browser.wait(10)
    assert res["errors"] == []                   # no uncaught exception in the page
    assert res["rows"] >= 48
    assert res["schedule_rows"] == 0             # the loaded config has no gain schedule
    assert res["mode"] in ("GUIDING", "NEUTRAL")
    assert res["refused"].startswith("apply refused (401)")
    assert res["applied"] == f"apply: hitch.pid.kp 1.0 -> {NEW_KP}"
    assert res["shown"] == NEW_KP
    for name in ("ui-phone.png", "ui-tablet.png"):
        png = (shots / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert sim.wait(DURATION_S * 3 + 60) == 0
    with (tmp_path / "trial.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    changed = [i for i, r in enumerate(rows) if r["change"]]
    assert len(changed) == 1
    i = changed[0]
    assert rows[i]["change"] == f"hitch.pid.kp 1.0 -> {NEW_KP} by ui@127.0.0.1"
    assert float(rows[i - 1]["kp"]) == 1.0
    assert {float(r["kp"]) for r in rows[i:] if r["kp"]} == {NEW_KP}
