"""The UI server over real HTTP and WebSocket, on a live ECU on the wall clock
(:class:`ecu.sim.wallclock.WallClockEcu`): every endpoint and every rejection."""

from __future__ import annotations

import asyncio
import json
import socket
import time

import aiohttp
import cv2
import numpy as np
import pytest

from ecu.config import EcuConfig
from ecu.sim.wallclock import WallClockEcu, rendered_frames
from ecu.ui.bridge import UiBridge
from ecu.ui.client import watch
from ecu.ui.config import UiConfig
from ecu.ui.server import UiServer

TOKEN = "test-token-0123456789abcdef"
UI = UiConfig(bind="127.0.0.1:0", auth_failures_per_min=100, max_body_bytes=2048)


@pytest.fixture(scope="module")
def frames():
    return rendered_frames(EcuConfig(), n=6)


@pytest.fixture(scope="module")
def live(tmp_path_factory, frames):
    """A stepping ECU with its UI bridge and server (config file in a temp dir)."""
    d = tmp_path_factory.mktemp("ui")
    cfg_path = d / "ecu.toml"
    cfg_path.write_text("[hitch.pid]\nkp = 1.0\n")
    cfg = EcuConfig.from_toml(cfg_path)
    bridge = UiBridge(cfg)
    ecu = WallClockEcu(cfg, frames=frames, ui=bridge).start()
    server = UiServer(bridge, UI, TOKEN, config_path=cfg_path)
    url = server.start()
    deadline = time.monotonic() + 20
    while bridge.latest() is None or not bridge.history():
        assert time.monotonic() < deadline, "the ECU published nothing"
        time.sleep(0.05)
    yield {"url": url, "server": server, "ecu": ecu, "bridge": bridge, "cfg_path": cfg_path}
    server.stop()
    ecu.stop()


def run(coro):
    return asyncio.run(coro)


async def _req(method, url, *, token=None, origin=None, body=None, data=None,
               ctype="application/json", headers=None):
    h = dict(headers or {})
    if token is not None:
        h["Authorization"] = f"Bearer {token}"
    if origin is not None:
        h["Origin"] = origin
    if body is not None:
        data = json.dumps(body)
    if data is not None and ctype:
        h["Content-Type"] = ctype
    async with aiohttp.ClientSession() as s:
        async with s.request(method, url, data=data, headers=h) as r:
            raw = await r.read()
            try:
                js = json.loads(raw)
            except ValueError:
                js = None
            return r.status, r.headers, js, raw


def post(live, path, **kw):
    return run(_req("POST", live["url"] + path.lstrip("/"), **kw))


def get(live, path, **kw):
    return run(_req("GET", live["url"] + path.lstrip("/"), **kw))


def wait_for(pred, timeout_s=10.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False


# ---------------------------------------------------------------- reading
def test_page_and_its_vendored_files(live):
    st, h, _, raw = get(live, "/")
    assert st == 200 and h["Content-Type"].startswith("text/html")
    page = raw.decode()
    assert "NEUTRAL" in page and "/static/app.js" in page and "/static/plot.js" in page
    assert "http" not in page.replace(' lang="en"', "")     # no CDN or other host
    for name in ("app.js", "plot.js", "app.css"):
        st, _, _, raw = get(live, f"/static/{name}")
        assert st == 200 and len(raw) > 500
    st, *_ = get(live, "/static/../server.py")
    assert st in (403, 404)


def test_state_is_the_latest_snapshot(live):
    st, _, js, _ = get(live, "/api/state")
    assert st == 200
    assert js["seq"] >= 1 and js["steps"] >= 1
    assert set(js["health"]) >= {"left_camera", "right_camera", "ground_camera", "row",
                                 "hitch", "bus", "network"}
    assert js["hitch"]["output"] == "pwm" and js["hitch"]["firmware"]["link"] in (
        "up", "connecting", "down")
    assert js["bus"]["fitted"] and "identity_number" in js["bus"]["name"]
    assert js["config"]["hitch.pid.kp"] == 1.0
    assert js["limits"]["hitch.pid.output_limit"] == {"kind": "max", "value": 100.0}
    st, _, js2, _ = get(live, "/api/state?history=1")
    rows = js2["history"]
    assert rows and len(rows[0]) == 13 and rows == sorted(rows)
    assert wait_for(lambda: get(live, "/api/state")[2]["seq"] > js["seq"])


def test_frame_endpoint(live):
    assert wait_for(lambda: get(live, "/api/frame/left_camera.jpg")[0] == 200)
    st, h, _, raw = get(live, "/api/frame/left_camera.jpg")
    assert h["Content-Type"] == "image/jpeg"
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[1] == UI.jpeg_width_px
    assert wait_for(lambda: get(live, "/api/frame/ground_camera.jpg?w=160")[0] == 200)
    raw = get(live, "/api/frame/ground_camera.jpg?w=160")[3]
    assert cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR).shape[1] == 160
    st, _, js, _ = get(live, "/api/frame/rear_camera.jpg")
    assert st == 404 and "expected one of left_camera" in js["error"]
    st, _, js, _ = get(live, "/api/frame/left_camera.jpg?w=wide")
    assert st == 400 and js["error"] == "w: expected a width in px, got 'wide'"


async def _ws_collect(url, seconds, origin=None, width=None):
    async with aiohttp.ClientSession() as s:
        return await watch(s, url, seconds, width=width,
                           headers={"Origin": origin} if origin else None)


def test_websocket_pushes_state_history_and_views(live):
    got = run(_ws_collect(live["url"], 3.0))
    assert got["states"] >= 3 and got["history"] >= 10
    assert got["cameras"] == {0, 1, 2} and got["all_jpeg"]
    assert got["last_state"]["seq"] >= 1


def test_cross_origin_websocket_is_rejected(live):
    async def go():
        async with aiohttp.ClientSession() as s:
            with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                await s.ws_connect(live["url"] + "ws", headers={"Origin": "http://evil.example"})
            return e.value.status
    assert run(go()) == 403


def test_a_client_that_never_reads_blocks_nothing(live):
    """A WebSocket client that stops reading: the ECU keeps its control rate and other clients
    keep getting pushes (views are dropped for it, never queued)."""
    host, port = live["server"].host, live["server"].port
    sock = socket.create_connection((host, port))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.sendall(f"GET /ws HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                 "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                 "Sec-WebSocket-Version: 13\r\n\r\n".encode())
    try:
        steps0 = live["ecu"].runtime.steps
        got = run(_ws_collect(live["url"], 3.0))
        steps = live["ecu"].runtime.steps - steps0
        assert got["states"] >= 3 and len(got["cameras"]) == 3
        assert steps >= 16            # nominal 48 in 3 s at 16 Hz; far more than a stall allows
    finally:
        sock.close()


# ---------------------------------------------------------------- changes and rejections
def test_change_without_or_with_a_wrong_token_is_401(live):
    body = {"hitch": {"pid": {"kp": 1.1}}}
    st, h, js, _ = post(live, "/api/config", body=body)
    assert st == 401 and h["WWW-Authenticate"] == "Bearer"
    assert "needs the token" in js["error"]
    st, *_ = post(live, "/api/config", body=body, token=TOKEN + "x")
    assert st == 401
    for path in ("/api/guidance", "/api/config/undo", "/api/config/save"):
        assert post(live, path, body={"action": "hold"})[0] == 401
    assert live["ecu"].runtime.cfg.hitch.pid.kp == 1.0


def test_cross_origin_change_is_403_even_with_the_token(live):
    st, _, js, _ = post(live, "/api/config", body={"hitch": {"pid": {"kp": 1.1}}}, token=TOKEN,
                        origin="http://evil.example")
    assert st == 403 and js["error"] == "cross-origin request rejected"
    st, *_ = post(live, "/api/config", body={"hitch": {"pid": {"kp": 1.1}}}, token=TOKEN,
                  headers={"Sec-Fetch-Site": "cross-site"})
    assert st == 403
    assert live["ecu"].runtime.cfg.hitch.pid.kp == 1.0


def test_oversized_body_is_413(live):
    big = {"hitch": {"pid": {"kp": 1.1}}, "pad": "x" * 4000}
    st, _, js, _ = post(live, "/api/config", body=big, token=TOKEN)
    assert st == 413 and "expected at most 2048 bytes" in js["error"]


def test_not_json_is_rejected(live):
    st, _, js, _ = post(live, "/api/config", data="kp=2", ctype="application/x-www-form-urlencoded",
                        token=TOKEN)
    assert st == 415 and "expected application/json" in js["error"]
    st, _, js, _ = post(live, "/api/config", data="{kp: 2", token=TOKEN)
    assert st == 400 and js["error"].startswith("body: expected JSON")


def test_out_of_range_value_gets_the_schema_message(live):
    st, _, js, _ = post(live, "/api/config", body={"hitch": {"pid": {"kp": 250}}}, token=TOKEN)
    assert st == 400
    assert js["problems"] == ["hitch.pid.kp: expected 0..100, got 250"]
    st, _, js, _ = post(live, "/api/config", body={"hitch": {"pid": {"output_limit": 150.0}}},
                        token=TOKEN)
    assert st == 400 and "may only tighten a limit" in js["problems"][0]
    st, _, js, _ = post(live, "/api/config", body={"hitch": {"output": "j1939"}}, token=TOKEN)
    assert st == 400 and js["problems"] == ["hitch.output: not tunable from the UI (restart "
                                            "with an edited config)"]
    assert live["ecu"].runtime.cfg.hitch.pid.kp == 1.0


def test_tune_applies_live_then_undo(live):
    rt = live["ecu"].runtime
    st, _, js, _ = post(live, "/api/config", body={"hitch": {"pid": {"kp": 1.4}}}, token=TOKEN,
                        headers={"X-Operator": "anna"})
    assert st == 200 and js["changed"] == ["hitch.pid.kp 1.0 -> 1.4"]
    assert rt.pid.cfg.kp == 1.4
    assert get(live, "/api/state")[2]["config"]["hitch.pid.kp"] == 1.4
    ev = [e for e in rt.events if e.component == "config"][-1]
    assert ev.reason == "hitch.pid.kp 1.0 -> 1.4 by anna@127.0.0.1"
    assert wait_for(lambda: rt.last_record.kp == 1.4)
    st, _, js, _ = post(live, "/api/config/undo", body={}, token=TOKEN)
    assert st == 200 and js["changed"] == ["hitch.pid.kp 1.4 -> 1.0"]
    assert rt.pid.cfg.kp == 1.0


def test_hold_and_engage(live):
    rt = live["ecu"].runtime
    st, _, js, _ = post(live, "/api/guidance", body={"action": "hold"}, token=TOKEN)
    assert st == 200 and js["engaged"] is False
    assert wait_for(lambda: rt._hitch_neutral and rt._hitch_neutral_reason.startswith(
        "operator hold"))
    assert wait_for(lambda: get(live, "/api/state")[2]["hitch"]["neutral_reason"]
                    == "operator hold (ui@127.0.0.1)")
    st, _, js, _ = post(live, "/api/guidance", body={"action": "fly"}, token=TOKEN)
    assert st == 400 and js["error"] == "action: expected one of engage, hold, got 'fly'"
    st, *_ = post(live, "/api/guidance", body={"action": "engage"}, token=TOKEN)
    assert st == 200
    assert wait_for(lambda: not rt._hitch_neutral)


def test_save_writes_the_file_and_keeps_the_previous(live):
    p = live["cfg_path"]
    before = p.read_text()
    assert post(live, "/api/config", body={"hitch": {"pid": {"kd": 0.7}}}, token=TOKEN)[0] == 200
    st, _, js, _ = post(live, "/api/config/save", body={}, token=TOKEN)
    assert st == 200 and js["saved"] == str(p)
    assert (p.parent / "ecu.toml.prev").read_text() == before
    assert EcuConfig.from_toml(p).hitch.pid.kd == 0.7
    post(live, "/api/config/undo", body={}, token=TOKEN)


def test_save_without_a_config_file_is_409_and_no_runtime_is_503(tmp_path):
    bridge = UiBridge(EcuConfig())           # nobody steps it
    server = UiServer(bridge, UI, TOKEN)
    url = server.start()
    try:
        lv = {"url": url}
        st, _, js, _ = post(lv, "/api/config/save", body={}, token=TOKEN)
        assert st == 409 and "embedded defaults" in js["error"]
        st, _, js, _ = post(lv, "/api/config", body={"hitch": {"pid": {"kp": 1.2}}}, token=TOKEN)
        assert st == 503 and "did not apply the change" in js["error"]
        assert get(lv, "/api/state")[0] == 503
    finally:
        server.stop()


def test_failed_tokens_are_rate_limited(tmp_path):
    bridge = UiBridge(EcuConfig())
    server = UiServer(bridge, UI.replace(auth_failures_per_min=3), TOKEN)
    url = server.start()
    try:
        lv = {"url": url}
        codes = [post(lv, "/api/guidance", body={"action": "hold"}, token="guess%d" % i)[0]
                 for i in range(5)]
        assert codes == [401, 401, 401, 429, 429]
        st, h, js, _ = post(lv, "/api/guidance", body={"action": "hold"}, token=TOKEN)
        assert st == 429 and int(h["Retry-After"]) > 0 and "too many failed tokens" in js["error"]
    finally:
        server.stop()


def test_bind_in_use_is_a_clear_error(live):
    from ecu.errors import ConfigError

    s = UiServer(live["bridge"], UI, TOKEN, bind=f"127.0.0.1:{live['server'].port}")
    with pytest.raises(ConfigError, match=r"ui.bind: cannot listen on 127.0.0.1:\d+"):
        s.start()


def test_a_non_finite_value_is_sent_as_null(monkeypatch):
    from ecu.ui.bridge import Snapshot

    bridge = UiBridge(EcuConfig())
    snap = Snapshot(1, {"seq": 1, "speed": {"optical_mps": float("nan")}, "t": float("inf")},
                    {}, EcuConfig())
    monkeypatch.setattr(bridge, "latest", lambda: snap)
    server = UiServer(bridge, UI, TOKEN)
    url = server.start()
    try:
        st, _, js, _ = get({"url": url}, "/api/state")
        assert st == 200 and js == {"seq": 1, "speed": {"optical_mps": None}, "t": None}
    finally:
        server.stop()
