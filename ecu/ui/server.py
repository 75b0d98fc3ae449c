"""The operator UI's HTTP / WebSocket server (aiohttp), in its own thread and event loop.

Endpoints (the page uses exactly the API scripts use):

* ``GET /`` the page, ``GET /static/...`` its files (vendored: the implement has no internet);
* ``GET /api/state`` the latest snapshot as JSON (``?history=1`` adds the plot rows);
* ``GET /api/frame/{camera}.jpg`` the newest camera view (``?w=`` a smaller width);
* ``GET /ws`` WebSocket push: ``{"type": "state", "state": ..., "history": [new rows]}`` text
  messages and camera views as binary messages (one byte camera index, then the JPEG); the
  client may send ``{"width": px}`` or ``{"frames": false}``;
* ``POST /api/config`` a partial config (``{"hitch": {"pid": {"kp": 1.2}}}``), ``POST
  /api/config/undo``, ``POST /api/config/save``, ``POST /api/guidance`` (``{"action":
  "engage" | "hold"}``): each needs ``Authorization: Bearer TOKEN``.

Rejections: another origin 403, a failed token 401 and after ``ui.auth_failures_per_min``
failures from one address 429, a body over ``ui.max_body_bytes`` 413, not JSON 415/400, a value
the schema or the limits refuse 400 with the schema's messages, the runtime not taking the
change within :data:`APPLY_TIMEOUT_S` 503.  A slow client is never waited for by anything but
its own sender: it gets the newest state and views when it is ready, older ones are dropped.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import logging
import math
import queue
import threading
import time
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from ecu.errors import ConfigError
from ecu.ui.auth import FailureLimiter, token_matches
from ecu.ui.bridge import UiBridge, validate_change
from ecu.ui.config import UiConfig, parse_bind
from ecu.ui.frames import CAMERAS, FrameEncoder, background_priority

log = logging.getLogger(__name__)

APPLY_TIMEOUT_S = 2.0        # the runtime applies a change between steps: ms, not s
PUSH_HZ = 5.0                # WebSocket state/view pushes per second per client
SEND_TIMEOUT_S = 5.0         # a client that takes longer to take one message is dropped
MAX_CLIENTS = 8              # WebSocket clients at once (more get 503)
OPERATOR_MAX_CHARS = 32
STOP_TIMEOUT_S = 2.0         # open connections get this long to close at stop


def _error(status: int, message: str, problems: list[str] | None = None,
           headers: dict[str, str] | None = None) -> web.Response:
    body = {"error": message}
    if problems is not None:
        body["problems"] = problems
    return web.json_response(body, status=status, headers=headers)


def _finite(v: Any) -> Any:
    """``v`` with every non-finite float replaced by None (recursively)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def _same_origin(request: web.Request) -> bool:
    """True unless the browser says the request comes from another site: an ``Origin`` that is
    not this host, or ``Sec-Fetch-Site: cross-site``.  Scripts without an Origin pass."""
    origin = request.headers.get("Origin")
    if origin is not None and origin != f"{request.scheme}://{request.host}":
        return False
    return request.headers.get("Sec-Fetch-Site", "same-origin") in ("same-origin", "none")


class UiServer:
    """Serves the UI for one :class:`~ecu.ui.bridge.UiBridge` (see the module docstring).

    :param bridge: snapshots in, change requests out.
    :param cfg: the ``[ui]`` section.
    :param token: the tuning token.
    :param config_path: the config file ``save`` writes (None: started on the defaults).
    :param bind: ``HOST:PORT`` overriding ``cfg.bind`` (port 0 = any free port).
    """

    def __init__(self, bridge: UiBridge, cfg: UiConfig, token: str, *,
                 config_path: str | Path | None = None, bind: str | None = None) -> None:
        self.bridge = bridge
        self.cfg = cfg
        self.token = token
        self.config_path = Path(config_path) if config_path else None
        self.host, self.port = parse_bind(bind or cfg.bind)
        self.limiter = FailureLimiter(cfg.auth_failures_per_min, 60.0, time.monotonic)
        self.clients = 0
        self._last_fetch = 0.0
        self.encoder = FrameEncoder(bridge.latest, cfg.jpeg_fps, cfg.jpeg_width_px,
                                    cfg.jpeg_quality, watched=self._watched)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stopping: asyncio.Event | None = None
        self._start_error: BaseException | None = None
        self._json_cache: tuple[int, str] = (-1, "")
        self.sent_states = 0
        self.sent_frames = 0
        self.dropped_clients = 0

    # ------------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}/"

    def start(self, timeout_s: float = 10.0) -> str:
        """Start the server thread and the encoder; returns the URL once it listens."""
        self._thread = threading.Thread(target=self._main, name="ui-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise ConfigError(f"ui.bind: the UI server did not start on {self.host}:{self.port} "
                              f"within {timeout_s:g} s")
        if self._start_error is not None:
            raise ConfigError(f"ui.bind: cannot listen on {self.host}:{self.port}: "
                              f"{self._start_error}")
        self.encoder.start()
        return self.url

    def stop(self, timeout_s: float = 5.0) -> None:
        """Close every client and the listener; stop the encoder."""
        self.encoder.stop()
        if self._loop is not None and self._stopping is not None:
            self._loop.call_soon_threadsafe(self._stopping.set)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _main(self) -> None:
        background_priority()
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        finally:
            loop.close()

    async def _serve(self) -> None:
        self._stopping = asyncio.Event()
        self._runner = web.AppRunner(self.app(), handle_signals=False, access_log=None,
                                     shutdown_timeout=STOP_TIMEOUT_S)
        try:
            await self._runner.setup()
            site = web.TCPSite(self._runner, self.host, self.port)
            await site.start()
            sock = site._server.sockets[0] if site._server else None  # type: ignore[union-attr]
            if sock is not None:
                self.port = sock.getsockname()[1]
        except OSError as e:
            self._start_error = e
            self._ready.set()
            await self._runner.cleanup()
            return
        self._ready.set()
        await self._stopping.wait()
        await self._runner.cleanup()

    def _watched(self) -> bool:
        return self.clients > 0 or time.monotonic() - self._last_fetch < 5.0

    # ------------------------------------------------------------------ app
    def app(self) -> web.Application:
        """The aiohttp application (also used directly by tests)."""
        app = web.Application(client_max_size=self.cfg.max_body_bytes)
        static = resources.files("ecu.ui") / "static"
        app.router.add_get("/", self._index)
        app.router.add_static("/static/", str(static), show_index=False)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/api/frame/{camera}.jpg", self._frame)
        app.router.add_get("/ws", self._ws)
        app.router.add_post("/api/config", self._post_config)
        app.router.add_post("/api/config/undo", self._post_undo)
        app.router.add_post("/api/config/save", self._post_save)
        app.router.add_post("/api/guidance", self._post_guidance)
        return app

    async def _index(self, request: web.Request) -> web.StreamResponse:
        page = resources.files("ecu.ui") / "static" / "index.html"
        return web.Response(text=page.read_text(encoding="utf-8"), content_type="text/html",
                            headers={"Cache-Control": "no-store"})

    def _state_json(self) -> str | None:
        snap = self.bridge.latest()
        if snap is None:
            return None
        seq, text = self._json_cache
        if seq != snap.seq:
            try:
                text = json.dumps(snap.state, allow_nan=False, separators=(",", ":"))
            except ValueError:      # a NaN somewhere: JSON has none, send null
                text = json.dumps(_finite(snap.state), separators=(",", ":"))
            self._json_cache = (snap.seq, text)
        return text

    async def _state(self, request: web.Request) -> web.Response:
        text = self._state_json()
        if text is None:
            return _error(503, "no snapshot yet (the ECU has not stepped)")
        if request.query.get("history") in ("1", "true"):
            hist = json.dumps(self.bridge.history(), allow_nan=False, separators=(",", ":"))
            text = f'{{"state":{text},"history":{hist}}}'
        return web.Response(text=text, content_type="application/json",
                            headers={"Cache-Control": "no-store"})

    async def _frame(self, request: web.Request) -> web.Response:
        cam = request.match_info["camera"]
        if cam not in CAMERAS:
            return _error(404, f"camera: expected one of {', '.join(CAMERAS)}, got {cam!r}")
        try:
            w = int(request.query.get("w", "0"))
        except ValueError:
            return _error(400, f"w: expected a width in px, got {request.query.get('w')!r}")
        self._last_fetch = time.monotonic()
        jpg = self.encoder.view(cam, self.encoder.width_for(w))
        if jpg is None:
            return _error(404, f"{cam}: no view yet")
        return web.Response(body=jpg.data, content_type="image/jpeg",
                            headers={"Cache-Control": "no-store", "X-Frame-Seq": str(jpg.seq)})

    # ------------------------------------------------------------------ WebSocket push
    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if not _same_origin(request):
            return _error(403, "cross-origin WebSocket rejected")
        if self.clients >= MAX_CLIENTS:
            return _error(503, f"too many clients (at most {MAX_CLIENTS})")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=4096)
        await ws.prepare(request)
        self.clients += 1
        opts = {"width": self.cfg.jpeg_width_px, "frames": True}
        sender = asyncio.ensure_future(self._push(ws, opts))
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    m = json.loads(msg.data)
                except ValueError:
                    continue
                if isinstance(m, dict):
                    if isinstance(m.get("width"), int):
                        opts["width"] = m["width"]
                    if isinstance(m.get("frames"), bool):
                        opts["frames"] = m["frames"]
        finally:
            self.clients -= 1
            sender.cancel()
            await asyncio.gather(sender, return_exceptions=True)
        return ws

    async def _push(self, ws: web.WebSocketResponse, opts: dict[str, Any]) -> None:
        """One client's sender: newest state and views at PUSH_HZ, nothing queued."""
        last_seq, hist_seq = -1, 0
        sent_view: dict[str, int] = {}
        try:
            while not ws.closed:
                snap = self.bridge.latest()
                if snap is not None and snap.seq != last_seq:
                    last_seq = snap.seq
                    rows = self.bridge.history(hist_seq)
                    if rows:
                        hist_seq = rows[-1][0]
                    text = f'{{"type":"state","state":{self._state_json()},' \
                           f'"history":{json.dumps(rows, separators=(",", ":"))}}}'
                    await asyncio.wait_for(ws.send_str(text), SEND_TIMEOUT_S)
                    self.sent_states += 1
                if opts["frames"]:
                    w = self.encoder.width_for(opts["width"])
                    for i, cam in enumerate(CAMERAS):
                        jpg = self.encoder.view(cam, w)
                        if jpg is not None and sent_view.get(cam) != jpg.seq:
                            sent_view[cam] = jpg.seq
                            await asyncio.wait_for(ws.send_bytes(bytes([i]) + jpg.data),
                                                   SEND_TIMEOUT_S)
                            self.sent_frames += 1
                await asyncio.sleep(1.0 / PUSH_HZ)
        except (TimeoutError, ConnectionError):
            self.dropped_clients += 1
            await ws.close()

    # ------------------------------------------------------------------ changes
    async def _guard(self, request: web.Request) -> tuple[Any, str] | web.Response:
        """Origin, rate limit, token, size and JSON checks of a change; (body, who) or the
        rejection."""
        peer = request.remote or "?"
        if not _same_origin(request):
            return _error(403, "cross-origin request rejected")
        wait = self.limiter.blocked(peer)
        if wait > 0:
            return _error(429, f"too many failed tokens from {peer}: try again in "
                               f"{wait:.0f} s", headers={"Retry-After": str(int(wait) + 1)})
        if not token_matches(self.token, request.headers.get("Authorization")):
            self.limiter.failed(peer)
            log.warning("UI: rejected a change from %s (missing or wrong token)", peer)
            return _error(401, "a change needs the token: Authorization: Bearer TOKEN",
                          headers={"WWW-Authenticate": "Bearer"})
        if request.content_length is not None and \
                request.content_length > self.cfg.max_body_bytes:
            return _error(413, f"body: expected at most {self.cfg.max_body_bytes} bytes, got "
                               f"{request.content_length}")
        if request.content_type != "application/json":
            return _error(415, f"Content-Type: expected application/json, got "
                               f"{request.content_type!r}")
        try:
            raw = await request.read()
        except web.HTTPRequestEntityTooLarge:
            return _error(413, f"body: expected at most {self.cfg.max_body_bytes} bytes")
        try:
            body = json.loads(raw) if raw.strip() else {}
        except ValueError as e:
            return _error(400, f"body: expected JSON, got invalid JSON ({e})")
        op = request.headers.get("X-Operator", "").strip()
        op = "".join(ch for ch in op if ch.isprintable())[:OPERATOR_MAX_CHARS]
        return body, f"{op}@{peer}" if op else f"ui@{peer}"

    async def _submit(self, kind: str, body: Any, who: str) -> web.Response:
        try:
            fut = self.bridge.submit(kind, body, who)
        except queue.Full:
            return _error(503, "the ECU is not taking changes (too many waiting)")
        try:
            res = await asyncio.wait_for(asyncio.wrap_future(fut), APPLY_TIMEOUT_S)
        except ConfigError as e:
            return _error(400, str(e), e.problems)
        except (TimeoutError, concurrent.futures.TimeoutError):
            return _error(503, f"the ECU did not apply the change within {APPLY_TIMEOUT_S:g} s "
                               f"(is it running?)")
        return web.json_response(res)

    async def _post_config(self, request: web.Request) -> web.Response:
        g = await self._guard(request)
        if isinstance(g, web.Response):
            return g
        body, who = g
        snap = self.bridge.latest()
        if snap is not None:       # reject at once with the schema's words; applied later
            try:
                validate_change(self.bridge.loaded, snap.cfg, body)
            except ConfigError as e:
                return _error(400, str(e), e.problems)
        return await self._submit("config", body, who)

    async def _post_undo(self, request: web.Request) -> web.Response:
        g = await self._guard(request)
        if isinstance(g, web.Response):
            return g
        return await self._submit("undo", None, g[1])

    async def _post_guidance(self, request: web.Request) -> web.Response:
        g = await self._guard(request)
        if isinstance(g, web.Response):
            return g
        body, who = g
        action = body.get("action") if isinstance(body, dict) else None
        if action not in ("engage", "hold"):
            return _error(400, f"action: expected one of engage, hold, got {action!r}")
        return await self._submit("guidance", action == "engage", who)

    async def _post_save(self, request: web.Request) -> web.Response:
        g = await self._guard(request)
        if isinstance(g, web.Response):
            return g
        if self.config_path is None:
            return _error(409, "save: the ECU runs on the embedded defaults (no --config "
                               "FILE to save to)")
        snap = self.bridge.latest()
        if snap is None:
            return _error(503, "no snapshot yet (the ECU has not stepped)")
        from ecu.ui.bridge import save_config

        try:
            backup = await asyncio.get_running_loop().run_in_executor(
                None, save_config, self.config_path, self.bridge.loaded, snap.cfg)
        except ConfigError as e:
            return _error(400, str(e), e.problems)
        except OSError as e:
            return _error(500, f"save: cannot write {self.config_path}: {e}")
        log.warning("config saved to %s by %s (previous kept as %s)", self.config_path,
                    g[1], backup)
        return web.json_response({"saved": str(self.config_path), "previous": str(backup)})
