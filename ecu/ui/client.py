"""A UI client for scripts, benchmarks and tests: watches ``/ws`` and counts what it gets."""

from __future__ import annotations

import json
import time
from typing import Any, Callable

import aiohttp


async def watch(session: aiohttp.ClientSession, url: str, seconds: float, *,
                width: int | None = None, headers: dict[str, str] | None = None,
                connected: Callable[[], None] | None = None) -> dict[str, Any]:
    """Take every push of ``url`` + ``ws`` for ``seconds`` (s): returns the number of state
    messages, the plot rows they carried, the camera views (count, bytes, camera indexes seen,
    whether each was a JPEG) and the seconds watched.  ``width`` asks for narrower views;
    ``connected`` is called once the socket is open."""
    got: dict[str, Any] = {"states": 0, "history": 0, "views": 0, "view_bytes": 0,
                           "cameras": set(), "all_jpeg": True, "last_state": None}
    async with session.ws_connect(url + "ws", headers=headers or {}, max_msg_size=0) as ws:
        if width:
            await ws.send_str(json.dumps({"width": width}))
        if connected is not None:
            connected()
        t0 = time.monotonic()
        end = t0 + seconds
        while time.monotonic() < end:
            try:
                m = await ws.receive(timeout=max(0.05, end - time.monotonic()))
            except TimeoutError:
                break
            if m.type == aiohttp.WSMsgType.TEXT:
                js = json.loads(m.data)
                got["states"] += js.get("type") == "state"
                got["history"] += len(js.get("history", ()))
                got["last_state"] = js.get("state")
            elif m.type == aiohttp.WSMsgType.BINARY:
                got["views"] += 1
                got["view_bytes"] += len(m.data)
                got["cameras"].add(m.data[0])
                got["all_jpeg"] &= m.data[1:3] == b"\xff\xd8"
            else:
                break
        got["seconds"] = time.monotonic() - t0
    return got
