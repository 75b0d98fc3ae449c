"""`ecu bench ui`: the control loop's latency and rate with and without streaming UI clients.

The ECU runs on the wall clock the way ``ecu run`` does (:class:`ecu.sim.wallclock.WallClockEcu`:
rendered frames replayed by paced camera threads at 25 fps, the PWM path on the firmware
emulator, a virtual CAN bus), with the UI server started.  Segments of ``--segment-s`` alternate
(A B B A ...) between

* ``without_clients``: the runtime has no UI attached (no snapshots published, nothing
  encoded): the figures of an ECU without a UI;
* ``with_clients``: the UI bridge attached and ``--clients`` WebSocket clients in another
  process (browsers would be on the operator's phone; here they share the ECU's 2 cores, which
  is the worse case) taking every state push and every camera view;

so a change of the machine's load during the run affects both alike.  Latency is the
runtime's own: capture time of the oldest frame used -> the hitch command left (ms; it includes
the frame's wait for the next 16 Hz control step).  ``control_step_ms`` is the wall time of the
``step()`` calls that ran the control; ``steps_per_s`` the control steps per second (16
nominal); ``loops_per_s`` all ``step()`` calls.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from typing import Any

import numpy as np

from ecu.cli import count, positive

NAME = "ui"
HELP = ("control latency and rate with and without two streaming UI clients (wall clock; "
        "about 2 x pairs x (segment + 1 s) + 5 s: 75 s with the defaults)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--segment-s", type=positive("s"), default=10.0,
                   help="length of one segment (10 s)")
    p.add_argument("--pairs", type=count(1), default=3,
                   help="segment pairs (each mode runs this many segments; default 3)")
    p.add_argument("--clients", type=count(1), default=2, help="streaming clients (default 2)")


def stream_clients(url: str, n: int, seconds: float) -> None:
    """Run ``n`` WebSocket clients on ``url`` for ``seconds``, each taking every message;
    print ``ready`` once all are connected and a JSON line of counts at the end."""
    import asyncio

    import aiohttp

    from ecu.ui.client import watch

    async def main() -> None:
        ready = asyncio.Event()
        up: list[int] = []

        def connected() -> None:
            up.append(1)
            if len(up) == n:
                ready.set()

        async with aiohttp.ClientSession() as s:
            tasks = [asyncio.ensure_future(watch(s, url, seconds, connected=connected))
                     for _ in range(n)]
            await asyncio.wait_for(ready.wait(), 30.0)
            print("ready", flush=True)
            outs = await asyncio.gather(*tasks)
        print(json.dumps([{k: o[k] for k in ("states", "views", "view_bytes", "seconds")}
                          for o in outs]), flush=True)

    asyncio.run(main())


def _pct(a: list[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(a) * 1000.0, q)) if a else None


def _summary(lat: list[float], step: list[float], steps: int, loops: int,
             wall_s: float) -> dict[str, Any]:
    return {"p50_ms": _pct(lat, 50), "p99_ms": _pct(lat, 99), "mean_ms":
            float(np.mean(lat) * 1000.0) if lat else None, "n": len(lat),
            "steps_per_s": steps / wall_s, "loops_per_s": loops / wall_s,
            "control_step_p50_ms": _pct(step, 50), "control_step_p99_ms": _pct(step, 99),
            "wall_s": wall_s}


def run(args: argparse.Namespace) -> dict:
    from ecu.bench import progress_of
    from ecu.config import EcuConfig
    from ecu.sim.wallclock import WallClockEcu
    from ecu.ui.bridge import UiBridge
    from ecu.ui.config import UiConfig
    from ecu.ui.server import UiServer

    cfg = EcuConfig()
    ui_cfg = UiConfig(bind="127.0.0.1:0")
    bridge = UiBridge(cfg, history_s=ui_cfg.history_s, snapshot_hz=ui_cfg.snapshot_hz)
    ecu = WallClockEcu(cfg)
    server = UiServer(bridge, ui_cfg, "bench-token-not-used-0123")
    url = server.start()
    ecu.start()
    rt = ecu.runtime
    acc: dict[str, dict[str, Any]] = {m: {"lat": [], "step": [], "steps": 0, "loops": 0,
                                          "wall": 0.0, "clients": []}
                                      for m in ("without_clients", "with_clients")}
    try:
        time.sleep(3.0)                               # address claim, serial link, first rows
        order = []
        for k in range(args.pairs):
            order += ["without_clients", "with_clients"][:: 1 if k % 2 == 0 else -1]
        bar = progress_of(args, len(order))
        for mode in order:
            bar.advance(0, note=mode.replace("_", " "))
            clients = None
            if mode == "with_clients":
                rt.ui = bridge
                clients = subprocess.Popen(
                    [sys.executable, "-c", "import sys; from ecu.bench.ui import stream_clients;"
                     f" stream_clients({url!r}, {args.clients}, {args.segment_s + 2.0})"],
                    stdout=subprocess.PIPE, text=True)
                if clients.stdout.readline().strip() != "ready":
                    raise RuntimeError("the UI clients did not connect")
                time.sleep(1.0)                       # first full pushes and views
            else:
                rt.ui = None
                time.sleep(1.0)
            n0, s0, st0, l0 = len(rt.latency.values), len(ecu.control_step_s), rt.steps, ecu.loops
            t0 = time.monotonic()
            time.sleep(args.segment_s)
            a = acc[mode]
            a["wall"] += time.monotonic() - t0
            a["lat"] += list(rt.latency.values)[n0:]
            a["step"] += list(ecu.control_step_s)[s0:]
            a["steps"] += rt.steps - st0
            a["loops"] += ecu.loops - l0
            if clients is not None:
                out, _ = clients.communicate(timeout=30)
                a["clients"].append(json.loads(out.strip().splitlines()[-1]))
            bar.advance()
    finally:
        rt.ui = None
        server.stop()
        ecu.stop()
    res: dict[str, Any] = {}
    for mode, a in acc.items():
        res[mode] = _summary(a["lat"], a["step"], a["steps"], a["loops"], a["wall"])
    seen = [c for s in acc["with_clients"]["clients"] for c in s]
    res["with_clients"]["clients"] = args.clients
    for key in ("states", "views"):
        res["with_clients"][f"per_client_{key}_per_s"] = \
            sum(c[key] for c in seen) / sum(c["seconds"] for c in seen) if seen else None
    w, c = res["without_clients"], res["with_clients"]
    res["ratio"] = {k: (c[k] / w[k] if w[k] else None)
                    for k in ("p50_ms", "p99_ms", "steps_per_s", "control_step_p50_ms")}
    res["segments"] = {"segment_s": args.segment_s, "pairs": args.pairs}
    return res
