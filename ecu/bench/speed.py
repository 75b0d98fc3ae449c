"""`ecu bench speed`: milliseconds per frame by stage, and frames/s, of every ground-speed method."""

from __future__ import annotations

import argparse
import time

NAME = "speed"
HELP = "ground-speed tracking: ms per frame by stage and fps per method (single-threaded)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=120, help="frames per method")
    parser.add_argument("--surface", default="gravel")
    parser.add_argument("--size", default="640x480", help="frame size WxH")
    parser.add_argument("--methods", default="default,phase,clorb,orb,sift",
                        help="comma-separated methods")


def run(args: argparse.Namespace) -> dict:
    from ecu.errors import UnsupportedError
    from ecu.sim.groundscene import Profile, ground_sequence
    from ecu.vision.ground_config import GroundConfig
    from ecu.vision.tracking import make_tracker

    w, h = (int(x) for x in args.size.lower().split("x"))
    frames = [f for f, _ in ground_sequence(args.surface, Profile(1.0, 5.0, 0.25), 25.0, 7,
                                            frames=args.frames, size=(w, h))]
    out: dict = {"frames": len(frames), "size": [w, h], "surface": args.surface, "methods": {}}
    cfg = GroundConfig()
    for method in [m.strip() for m in args.methods.split(",") if m.strip()]:
        try:
            tr = make_tracker(method, cfg)
        except UnsupportedError as e:
            out["methods"][method] = {"unsupported": str(e)}
            continue
        stages: dict[str, float] = {}
        total = []
        for rep in range(2):  # first pass warms caches; second is measured
            tr.reset()
            for i, f in enumerate(frames):
                t0 = time.perf_counter()
                tr.update(f, i / 25.0)
                dt = (time.perf_counter() - t0) * 1000.0
                if rep == 1 and i > 0:
                    total.append(dt)
                    for k, v in tr.stage_ms.items():
                        stages[k] = stages.get(k, 0.0) + v
        n = len(total)
        total.sort()
        mean = sum(total) / n
        out["methods"][method] = {
            "mean_ms": mean, "median_ms": total[n // 2], "p95_ms": total[min(n - 1, int(0.95 * n))],
            "fps": 1000.0 / mean,
            "stages_ms": {k: v / n for k, v in stages.items()}}
    return out
